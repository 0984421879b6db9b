"""Human motion models behind one protocol: ``velocities(world) -> (B, H, 2)``.

Each model reads the world's current state (humans, and the robot when it is visible) and returns
the velocity every human takes for the next step; the world integrates. Groups are not a separate
model: they change the preferred velocity (:meth:`CrowdWorld.preferred_velocities`) and shrink the
clearance between members, under either ORCA or social force.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from .orca import orca_velocities
from .social_force import social_force_velocities
from .step_kernels import gather_agents

if TYPE_CHECKING:
    from .world import CrowdWorld


class HumanPolicy(Protocol):
    """Anything that moves the crowd."""

    def velocities(self, world: CrowdWorld) -> np.ndarray:
        """New velocity of every human, shape (B, H, 2)."""
        ...


class ORCAHumans:
    """Every human runs ORCA against all other humans (and the robot when visible).

    Equivalent to CrowdNav's per-human RVO2 query: each human sees the others' current positions and
    velocities, radii padded by ``radius_padding + safety_space``, and solves for its own velocity. The
    agent arrays are kept between steps in the kernel's precision (float32 reproduces RVO2).
    """

    def __init__(self) -> None:
        self._buffers: dict | None = None

    def _arrays(self, n_envs: int, n_agents: int, dtype: np.dtype) -> dict:
        key = (n_envs, n_agents, dtype)
        if self._buffers is None or self._buffers["key"] != key:
            self._buffers = {
                "key": key,
                "pos": np.zeros((n_envs, n_agents, 2), dtype), "vel": np.zeros((n_envs, n_agents, 2), dtype),
                "radius": np.zeros((n_envs, n_agents), dtype), "pref": np.zeros((n_envs, n_agents, 2), dtype),
                "vmax": np.zeros((n_envs, n_agents), dtype), "out": np.zeros((n_envs, n_agents, 2), dtype),
                "present": np.zeros((n_envs, n_agents), bool), "compute": np.zeros((n_envs, n_agents), bool),
                "group": np.full((n_envs, n_agents), -1, np.int64),
                "neighbor_dist": np.zeros((n_envs, n_agents), dtype),
            }
        return self._buffers

    def velocities(self, world: CrowdWorld) -> np.ndarray:
        cfg = world.config
        visible = cfg.robot.visible
        n_humans = world.num_humans
        a = self._arrays(world.num_envs, n_humans + int(visible), np.dtype(cfg.orca.precision))
        shrink = 0.0
        if cfg.humans.groups is not None:
            shrink = max(0.0, 2.0 * (cfg.orca.safety_space - cfg.humans.groups.member_safety_space))
        gather_agents(world.crowd, world.preferred_velocities(), world.robot_pos, world.robot_vel, cfg.robot.radius,
                      visible, cfg.orca.padding, a["pos"], a["vel"], a["radius"], a["pref"], a["vmax"], a["present"],
                      a["compute"], a["group"], a["neighbor_dist"])
        orca_velocities(a["pos"], a["vel"], a["radius"], a["pref"], a["vmax"], a["present"], a["compute"],
                        a["neighbor_dist"], cfg.orca.max_neighbors, cfg.orca.time_horizon, cfg.dt, a["out"],
                        a["group"], shrink)
        return a["out"][:, :n_humans].astype(np.float64)


class SocialForceHumans:
    """Every human follows social force, pushed by all other humans (and the robot when visible)."""

    def velocities(self, world: CrowdWorld) -> np.ndarray:
        cfg = world.config
        pos, _, radius, present = world.agents_seen_by_humans()
        n_humans = world.num_humans
        sf = cfg.social_force
        velocities = social_force_velocities(
            world.human_pos, world.human_vel, world.human_radius, world.preferred_velocities(social_force=True),
            world.human_v_max, pos, radius, present, cfg.dt, sf.A, sf.B, sf.KI, exclude_self=True,
        )[:, :n_humans]
        return np.where(world.human_standing[..., None], 0.0, velocities)  # the standing stay put


def make_human_policy(policy: str) -> HumanPolicy:
    """The motion model named in ``HumanConfig.policy``."""
    if policy == "orca":
        return ORCAHumans()
    if policy == "social_force":
        return SocialForceHumans()
    raise ValueError(f"unknown human policy {policy!r}; expected 'orca' or 'social_force'")
