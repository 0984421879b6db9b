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
from .step_kernels import gather_agents, goal_directed_into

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
                "pos": np.zeros((n_envs, n_agents, 2), dtype),
                "vel": np.zeros((n_envs, n_agents, 2), dtype),
                "radius": np.zeros((n_envs, n_agents), dtype),
                "pref": np.zeros((n_envs, n_agents, 2), dtype),
                "vmax": np.zeros((n_envs, n_agents), dtype),
                "out": np.zeros((n_envs, n_agents, 2), dtype),
                "present": np.zeros((n_envs, n_agents), bool),
                "compute": np.zeros((n_envs, n_agents), bool),
                "group": np.full((n_envs, n_agents), -1, np.int64),
                "neighbor_dist": np.zeros((n_envs, n_agents), dtype),
            }
        return self._buffers

    def velocities(self, world: CrowdWorld) -> np.ndarray:
        groups = world.config.humans.groups
        if groups is not None and groups.as_unit:
            return self._unit_velocities(world)
        return self._member_velocities(world)

    def _unit_velocities(self, world: CrowdWorld) -> np.ndarray:
        """Every group is one ORCA agent (at its first member's slot): a disk round its members at their
        centroid, moving at the members' mean velocity towards the group goal; the members take the group's
        new velocity plus a pull towards their slot in the formation. Individuals are agents of their own."""
        cfg = world.config
        c = world.crowd
        B, H = world.num_envs, world.num_humans
        centroids, counts = world.group_centroids()
        in_group = c.group >= 0
        g = np.where(in_group, c.group, 0)
        first = np.full((B, H), H)
        rows = np.repeat(np.arange(B), H)
        np.minimum.at(first, (rows, g.ravel()), np.where(in_group, np.arange(H)[None], H).ravel())
        leader = in_group & (np.take_along_axis(first, g, axis=1) == np.arange(H)[None])
        centre = np.take_along_axis(centroids, g[..., None], axis=1)  # each member's group centre
        extent = np.linalg.norm(c.pos - centre, axis=-1) + c.radius
        group_extent = np.zeros((B, H))
        np.maximum.at(group_extent, (rows, g.ravel()), np.where(in_group, extent, 0.0).ravel())
        sums = np.zeros((B, H, 2))
        np.add.at(sums, (rows, g.ravel()), np.where(in_group[..., None], c.vel, 0.0).reshape(-1, 2))
        group_vel = sums / np.maximum(counts, 1)[..., None]
        own = lambda grouped, alone: np.where(
            in_group[..., None] if grouped.ndim == 3 else in_group,  # noqa: E731
            grouped,
            alone,
        )
        pos = own(centre, c.pos)
        vel = own(np.take_along_axis(group_vel, g[..., None], axis=1), c.vel)
        radius = own(np.take_along_axis(group_extent, g, axis=1), c.radius)
        goal = own(np.take_along_axis(c.group_goal, g[..., None], axis=1), c.goal)
        pref = goal_directed_into(pos, goal, c.pref_speed, np.empty_like(pos))
        agent_present = c.active & (~in_group | leader)
        visible = cfg.robot.visible
        n = H + int(visible)
        dtype = np.dtype(cfg.orca.precision)
        cast = lambda a: np.ascontiguousarray(a, dtype=dtype)  # noqa: E731
        a_pos, a_vel, a_rad = np.zeros((B, n, 2)), np.zeros((B, n, 2)), np.zeros((B, n))
        a_pos[:, :H], a_vel[:, :H], a_rad[:, :H] = pos, vel, radius + cfg.orca.padding
        a_present = np.zeros((B, n), bool)
        a_present[:, :H] = agent_present
        a_compute = a_present.copy()
        a_pref, a_vmax, a_nd = np.zeros((B, n, 2)), np.zeros((B, n)), np.zeros((B, n))
        a_pref[:, :H], a_vmax[:, :H], a_nd[:, :H] = pref, c.v_max, c.neighbor_dist
        if visible:
            a_pos[:, H], a_vel[:, H] = world.robot_pos, world.robot_vel
            a_rad[:, H] = cfg.robot.radius + cfg.orca.padding
            a_present[:, H] = True
        out = np.zeros((B, n, 2), dtype)
        orca_velocities(
            cast(a_pos),
            cast(a_vel),
            cast(a_rad),
            cast(a_pref),
            cast(a_vmax),
            a_present,
            a_compute,
            cast(a_nd),
            cfg.orca.max_neighbors,
            cfg.orca.time_horizon,
            cfg.dt,
            out,
            np.full((B, n), -1, np.int64),
            0.0,
        )
        new = out[:, :H].astype(np.float64)
        group_new = np.zeros((B, H, 2))
        np.add.at(group_new, (rows, g.ravel()), np.where(leader[..., None], new, 0.0).reshape(-1, 2))
        slot = centre + c.offset
        members = np.take_along_axis(group_new, g[..., None], axis=1) + cfg.humans.groups.cohesion_gain * (slot - c.pos)
        speed = np.linalg.norm(members, axis=-1, keepdims=True)
        cap = c.v_max[..., None]
        members = members * np.where(speed > cap, cap / np.maximum(speed, 1e-12), 1.0)
        return np.where(in_group[..., None], members, new)

    def _member_velocities(self, world: CrowdWorld) -> np.ndarray:
        cfg = world.config
        visible = cfg.robot.visible
        n_humans = world.num_humans
        a = self._arrays(world.num_envs, n_humans + int(visible), np.dtype(cfg.orca.precision))
        shrink = 0.0
        if cfg.humans.groups is not None:
            shrink = max(0.0, 2.0 * (cfg.orca.safety_space - cfg.humans.groups.member_safety_space))
        gather_agents(
            world.crowd,
            world.preferred_velocities(),
            world.robot_pos,
            world.robot_vel,
            cfg.robot.radius,
            visible,
            cfg.orca.padding,
            a["pos"],
            a["vel"],
            a["radius"],
            a["pref"],
            a["vmax"],
            a["present"],
            a["compute"],
            a["group"],
            a["neighbor_dist"],
        )
        orca_velocities(
            a["pos"],
            a["vel"],
            a["radius"],
            a["pref"],
            a["vmax"],
            a["present"],
            a["compute"],
            a["neighbor_dist"],
            cfg.orca.max_neighbors,
            cfg.orca.time_horizon,
            cfg.dt,
            a["out"],
            a["group"],
            shrink,
        )
        return a["out"][:, :n_humans].astype(np.float64)


class SocialForceHumans:
    """Every human follows social force, pushed by all other humans (and the robot when visible)."""

    def velocities(self, world: CrowdWorld) -> np.ndarray:
        cfg = world.config
        pos, _, radius, present = world.agents_seen_by_humans()
        n_humans = world.num_humans
        sf = cfg.social_force
        velocities = social_force_velocities(
            world.human_pos,
            world.human_vel,
            world.human_radius,
            world.preferred_velocities(social_force=True),
            world.human_v_max,
            pos,
            radius,
            present,
            cfg.dt,
            sf.A,
            sf.B,
            sf.KI,
            exclude_self=True,
        )[:, :n_humans]
        return np.where(world.human_standing[..., None], 0.0, velocities)  # the standing stay put


def make_human_policy(policy: str) -> HumanPolicy:
    """The motion model named in ``HumanConfig.policy``."""
    if policy == "orca":
        return ORCAHumans()
    if policy == "social_force":
        return SocialForceHumans()
    raise ValueError(f"unknown human policy {policy!r}; expected 'orca' or 'social_force'")
