"""Compiled per-step arithmetic of the world: preferred velocities, integration and scoring, sensing.

Fused into a few numba loops so that a step costs a handful of calls whatever the batch size (one
environment included, which is what a gymnasium user steps).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

RUNNING, SUCCESS, COLLISION, TIMEOUT = 0, 1, 2, 3


@numba.njit(cache=True)
def goal_directed_into(pos, goal, speed, out):
    """CrowdNav's ORCA preferred velocity into ``out``: ``speed`` towards the goal, the full offset within."""
    for b in range(pos.shape[0]):
        for h in range(pos.shape[1]):
            dx = goal[b, h, 0] - pos[b, h, 0]
            dy = goal[b, h, 1] - pos[b, h, 1]
            dist = math.sqrt(dx * dx + dy * dy)
            scale = speed[b, h] / dist if dist > speed[b, h] else 1.0
            out[b, h, 0] = dx * scale
            out[b, h, 1] = dy * scale
    return out


@numba.njit(cache=True)
def gather_agents(
    crowd,
    human_pref,
    robot_pos,
    robot_vel,
    robot_radius,
    include_robot,
    padding,
    pos,
    vel,
    radius,
    pref,
    vmax,
    present,
    compute,
    group,
    neighbor_dist,
):
    """Fill ORCA's agent arrays (any float dtype) from the :class:`~sim.spawn.Crowd`: humans, then the
    robot when it is visible.

    The robot and standing people are present (others avoid them) but not computed (they keep their
    velocity, zero for the standing); radii get ``padding``.
    """
    B, H = crowd.pos.shape[0], crowd.pos.shape[1]
    for b in range(B):
        for h in range(H):
            pos[b, h, 0], pos[b, h, 1] = crowd.pos[b, h, 0], crowd.pos[b, h, 1]
            vel[b, h, 0], vel[b, h, 1] = crowd.vel[b, h, 0], crowd.vel[b, h, 1]
            pref[b, h, 0], pref[b, h, 1] = human_pref[b, h, 0], human_pref[b, h, 1]
            radius[b, h] = crowd.radius[b, h] + padding
            vmax[b, h] = crowd.v_max[b, h]
            present[b, h] = crowd.active[b, h]
            compute[b, h] = not crowd.standing[b, h]
            group[b, h] = crowd.group[b, h]
            neighbor_dist[b, h] = crowd.neighbor_dist[b, h]
        if include_robot:
            pos[b, H, 0], pos[b, H, 1] = robot_pos[b, 0], robot_pos[b, 1]
            vel[b, H, 0], vel[b, H, 1] = robot_vel[b, 0], robot_vel[b, 1]
            pref[b, H, 0] = pref[b, H, 1] = 0.0
            radius[b, H] = robot_radius + padding
            vmax[b, H] = 0.0
            present[b, H] = True
            compute[b, H] = False
            group[b, H] = -1
            neighbor_dist[b, H] = 0.0


class StepFlags(NamedTuple):
    """What :func:`advance` reports per environment (written in place)."""

    progress: np.ndarray
    """(B,) metres gained towards the goal."""
    done: np.ndarray
    """(B,) the episode ended at this step."""
    goal_change_due: np.ndarray
    """(B,) a random goal change is due."""
    at_goal: np.ndarray
    """(B, H) walking humans within their radius of their goal."""


class StepRules(NamedTuple):
    """The world's scalars that :func:`advance` needs."""

    v_max: float
    dt: float
    robot_radius: float
    max_steps: int
    swept: bool
    goal_change_every: int
    score: bool = True
    """False: the robot is not scored (no collision, success or time limit): a roll-out of the crowd."""


@numba.njit(cache=True)
def advance(actions, robot_vel, robots, crowd, new_vel, step_count, outcome, rules, flags):
    """Integrate robot and humans one step, score the robot, flag the crowd's events.

    Actions longer than ``v_max`` are scaled to ``v_max``. Collision (centre distance below the sum of
    radii, at the end of the step or with ``swept`` anywhere along it) takes precedence over success
    (centre within the robot radius of the goal), which takes precedence over the time limit.
    ``robots`` and ``crowd`` are the world's :class:`~sim.spawn.Robots` and :class:`~sim.spawn.Crowd`.
    """
    B, H = crowd.pos.shape[0], crowd.pos.shape[1]
    v_max, dt, robot_radius = rules.v_max, rules.dt, rules.robot_radius
    for b in range(B):
        ax, ay = actions[b, 0], actions[b, 1]
        speed = math.sqrt(ax * ax + ay * ay)
        if speed > v_max:
            ax, ay = ax * (v_max / speed), ay * (v_max / speed)
        running = outcome[b] == RUNNING
        gx, gy = robots.goal[b, 0], robots.goal[b, 1]
        r0x, r0y = robots.pos[b, 0], robots.pos[b, 1]
        dist_before = math.sqrt((gx - r0x) ** 2 + (gy - r0y) ** 2)
        r1x, r1y = r0x + ax * dt, r0y + ay * dt
        robots.pos[b, 0], robots.pos[b, 1] = r1x, r1y
        robot_vel[b, 0], robot_vel[b, 1] = ax, ay
        collided = False
        for h in range(H):
            h0x, h0y = crowd.pos[b, h, 0], crowd.pos[b, h, 1]
            vx, vy = new_vel[b, h, 0], new_vel[b, h, 1]
            h1x, h1y = h0x + vx * dt, h0y + vy * dt
            crowd.pos[b, h, 0], crowd.pos[b, h, 1] = h1x, h1y
            crowd.vel[b, h, 0], crowd.vel[b, h, 1] = vx, vy
            if not crowd.active[b, h]:
                continue
            reach = robot_radius + crowd.radius[b, h]
            ex, ey = h1x - r1x, h1y - r1y
            d_sq = ex * ex + ey * ey
            if rules.swept:
                sx, sy = h0x - r0x, h0y - r0y
                mx, my = ex - sx, ey - sy
                m_sq = mx * mx + my * my
                s = 0.0
                if m_sq > 1e-12:
                    s = min(1.0, max(0.0, -(sx * mx + sy * my) / m_sq))
                cx, cy = sx + s * mx, sy + s * my
                d_sq = cx * cx + cy * cy
            if d_sq < reach * reach:
                collided = True
        step_count[b] += 1
        dist_after = math.sqrt((gx - r1x) ** 2 + (gy - r1y) ** 2)
        flags.done[b] = False
        flags.progress[b] = 0.0
        if running and rules.score:
            if collided:
                outcome[b] = COLLISION
            elif dist_after < robot_radius:
                outcome[b] = SUCCESS
            elif step_count[b] >= rules.max_steps:
                outcome[b] = TIMEOUT
            flags.done[b] = outcome[b] != RUNNING
            flags.progress[b] = dist_before - dist_after
        live = running and not flags.done[b]
        flags.goal_change_due[b] = live and step_count[b] % rules.goal_change_every == 0
        for h in range(H):
            dx = crowd.goal[b, h, 0] - crowd.pos[b, h, 0]
            dy = crowd.goal[b, h, 1] - crowd.pos[b, h, 1]
            walking = crowd.active[b, h] and not crowd.standing[b, h]
            flags.at_goal[b, h] = live and walking and dx * dx + dy * dy < crowd.radius[b, h] ** 2


@numba.njit(cache=True)
def sense(robot_pos, human_pos, human_radius, human_active, robot_radius, sensor_range, observed):
    """Humans whose boundary is within ``sensor_range`` of the robot's boundary (360 degrees)."""
    for b in range(human_pos.shape[0]):
        for h in range(human_pos.shape[1]):
            dx = human_pos[b, h, 0] - robot_pos[b, 0]
            dy = human_pos[b, h, 1] - robot_pos[b, 1]
            gap = math.sqrt(dx * dx + dy * dy) - human_radius[b, h] - robot_radius
            observed[b, h] = human_active[b, h] and gap <= sensor_range


@numba.njit(cache=True)
def masked_humans(human_pos, human_vel, human_radius, human_id, observed):
    """Copies of the human arrays with unobserved humans zeroed (id -1)."""
    B, H = human_pos.shape[0], human_pos.shape[1]
    pos = np.zeros((B, H, 2))
    vel = np.zeros((B, H, 2))
    radius = np.zeros((B, H))
    ids = np.full((B, H), -1, dtype=np.int64)
    for b in range(B):
        for h in range(H):
            if observed[b, h]:
                pos[b, h, 0], pos[b, h, 1] = human_pos[b, h, 0], human_pos[b, h, 1]
                vel[b, h, 0], vel[b, h, 1] = human_vel[b, h, 0], human_vel[b, h, 1]
                radius[b, h] = human_radius[b, h]
                ids[b, h] = human_id[b, h]
    return pos, vel, radius, ids


@numba.njit(cache=True)
def gym_observation(robot_pos, robot_vel, robot_goal, human_pos, human_vel, human_radius, human_id, observed):
    """The gym observation arrays (float32, int32 ids, int8 mask) with unobserved humans zeroed."""
    pos, vel, radius, ids = masked_humans(human_pos, human_vel, human_radius, human_id, observed)
    return (
        robot_pos.astype(np.float32),
        robot_vel.astype(np.float32),
        robot_goal.astype(np.float32),
        pos.astype(np.float32),
        vel.astype(np.float32),
        radius.astype(np.float32),
        ids.astype(np.int32),
        observed.astype(np.int8),
    )
