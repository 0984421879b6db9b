"""Human motion models behind one protocol: ``velocities(world) -> (B, H, 2)``.

Each model reads the world's current state (humans, and the robot when it is visible) and returns
the velocity every human takes for the next step; the world integrates. Groups are not a separate
model: they change the preferred velocity (:meth:`CrowdWorld.preferred_velocities`) and shrink the
clearance between members, under either ORCA or social force.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from .orca import run_orca
from .social_force import social_force_velocities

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
    velocities, radii padded by ``radius_padding + safety_space``, and solves for its own velocity.
    """

    def velocities(self, world: CrowdWorld) -> np.ndarray:
        cfg = world.config
        pad = cfg.orca.padding
        pos, vel, radius, present = world.agents_seen_by_humans()
        n_envs, n_agents = radius.shape
        n_humans = world.num_humans
        orca_radius = radius + pad
        group = np.full((n_envs, n_agents), -1, dtype=np.int64)
        group[:, :n_humans] = world.human_group
        shrink = 0.0
        if cfg.humans.groups is not None:
            shrink = 2.0 * (pad - cfg.orca.radius_padding - cfg.humans.groups.member_safety_space)
        pref = np.zeros((n_envs, n_agents, 2))
        pref[:, :n_humans] = world.preferred_velocities()
        max_speed = np.zeros((n_envs, n_agents))
        max_speed[:, :n_humans] = world.human_v_max
        compute = np.zeros((n_envs, n_agents), dtype=bool)
        compute[:, :n_humans] = True
        out = run_orca(pos, vel, orca_radius, pref, max_speed, present, compute, cfg.orca.neighbor_dist,
                       cfg.orca.max_neighbors, cfg.orca.time_horizon, cfg.dt, cfg.orca.precision, group,
                       max(shrink, 0.0))
        return out[:, :n_humans]


class SocialForceHumans:
    """Every human follows social force, pushed by all other humans (and the robot when visible)."""

    def velocities(self, world: CrowdWorld) -> np.ndarray:
        cfg = world.config
        pos, _, radius, present = world.agents_seen_by_humans()
        n_humans = world.num_humans
        sf = cfg.social_force
        return social_force_velocities(
            world.human_pos, world.human_vel, world.human_radius, world.preferred_velocities(social_force=True),
            world.human_v_max, pos, radius, present, cfg.dt, sf.A, sf.B, sf.KI, exclude_self=True,
        )[:, :n_humans]


def make_human_policy(policy: str) -> HumanPolicy:
    """The motion model named in ``HumanConfig.policy``."""
    if policy == "orca":
        return ORCAHumans()
    if policy == "social_force":
        return SocialForceHumans()
    raise ValueError(f"unknown human policy {policy!r}; expected 'orca' or 'social_force'")
