"""Compiled random events of one environment: spawning humans, groups and standing people, changing goals.

Each kernel takes that environment's own ``numpy.random.Generator`` (numba draws from it exactly as
numpy would), so an episode depends only on its seed, never on which other environments share the
batch. Rejection sampling gives up the clearance rule after ``max_tries`` attempts rather than loop
forever in an over-full scene. The world's arrays travel as two named groups, :class:`Crowd` and
:class:`Robots`, and the rules as :class:`SpawnRules`, so no two arrays can be swapped by position.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np


class Crowd(NamedTuple):
    """Every human array of the world, (B, H, ...): the kernels read and write them in place."""

    pos: np.ndarray
    vel: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    v_max: np.ndarray
    """Maximum speed (the human's v_pref)."""
    pref_speed: np.ndarray
    """Magnitude of the preferred velocity ORCA aims for."""
    rushing: np.ndarray
    neighbor_dist: np.ndarray
    id: np.ndarray
    group: np.ndarray
    """Group index, -1 for individuals."""
    offset: np.ndarray
    """Group members' slot in the formation (offset from the group centre)."""
    active: np.ndarray
    standing: np.ndarray
    """Standing people (never move, never retarget, never replaced)."""
    next_id: np.ndarray
    """(B,) the identity the next new person gets."""
    group_goal: np.ndarray
    """(B, G, 2) each group's goal."""


class Robots(NamedTuple):
    """The robot arrays the spawn rules keep clear of, (B, 2)."""

    pos: np.ndarray
    goal: np.ndarray


class SpawnRules(NamedTuple):
    """The numbers of :class:`~sim.config.HumanConfig` the kernels need (m, m/s)."""

    robot_radius: float
    circle_radius: float
    spawn_noise: float
    margin: float
    radius_lo: float
    radius_hi: float
    vpref_lo: float
    vpref_hi: float
    orca_pref_speed: float
    """<= 0: aim for v_pref."""
    rushing_fraction: float
    rushing_speed: float
    nd_lo: float
    nd_hi: float
    group_spread: float
    group_abreast: bool
    group_gap: float
    group_clear_formation: bool
    goal_noise_scale: float
    goal_change_prob: float
    standing_spread: float
    standing_area: float
    standing_gap: float
    max_tries: int


@numba.njit(cache=True)
def _clear_of_agents(b, x, y, r, skip_lo, skip_hi, crowd, robots, rules, margin):
    """True if (x, y) with radius r keeps ``margin`` from the robot's and every other human's position
    and goal. Humans with index in [skip_lo, skip_hi) or not active are ignored."""
    min_d = r + rules.robot_radius + margin
    for px, py in ((robots.pos[b, 0], robots.pos[b, 1]), (robots.goal[b, 0], robots.goal[b, 1])):
        if (x - px) ** 2 + (y - py) ** 2 < min_d * min_d:
            return False
    for j in range(crowd.pos.shape[1]):
        if (skip_lo <= j < skip_hi) or not crowd.active[b, j]:
            continue
        min_d = r + crowd.radius[b, j] + margin
        if (x - crowd.pos[b, j, 0]) ** 2 + (y - crowd.pos[b, j, 1]) ** 2 < min_d * min_d:
            return False
        if (x - crowd.goal[b, j, 0]) ** 2 + (y - crowd.goal[b, j, 1]) ** 2 < min_d * min_d:
            return False
    return True


@numba.njit(cache=True)
def _draw_attributes(rng, b, h, crowd, rules):
    crowd.radius[b, h] = rng.uniform(rules.radius_lo, rules.radius_hi)
    crowd.neighbor_dist[b, h] = rng.uniform(rules.nd_lo, rules.nd_hi)
    v = rng.uniform(rules.vpref_lo, rules.vpref_hi)
    rush = rng.random() < rules.rushing_fraction
    if rush:
        v = rules.rushing_speed
    crowd.v_max[b, h] = v
    crowd.rushing[b, h] = rush
    # CrowdNav's ORCA aims for a unit-speed preferred velocity; rushers aim for their full speed.
    crowd.pref_speed[b, h] = v if (rules.orca_pref_speed <= 0.0 or rush) else rules.orca_pref_speed


@numba.njit(cache=True)
def _new_identity(b, h, crowd):
    crowd.id[b, h] = crowd.next_id[b]
    crowd.next_id[b] += 1


@numba.njit(cache=True)
def spawn_individuals(rng, b, slots, crowd, robots, rules):
    """Circle-crossing spawn of the humans in ``slots`` of env b (CrowdNav++'s rule).

    A human appears on the circle plus a one-sided ``U(0, spawn_noise)`` offset and heads for the
    opposite point. Returns how many spawns had to give up the clearance rule.
    """
    relaxed = 0
    for h in slots:
        crowd.active[b, h] = False
        _draw_attributes(rng, b, h, crowd, rules)
        x = y = 0.0
        for attempt in range(rules.max_tries):
            angle = rng.random() * 2.0 * math.pi
            x = rules.circle_radius * math.cos(angle) + rng.uniform(0.0, 1.0) * rules.spawn_noise
            y = rules.circle_radius * math.sin(angle) + rng.uniform(0.0, 1.0) * rules.spawn_noise
            if _clear_of_agents(b, x, y, crowd.radius[b, h], h, h + 1, crowd, robots, rules, rules.margin):
                break
            if attempt == rules.max_tries - 1:
                relaxed += 1
        crowd.pos[b, h, 0], crowd.pos[b, h, 1] = x, y
        crowd.goal[b, h, 0], crowd.goal[b, h, 1] = -x, -y
        crowd.vel[b, h, 0] = crowd.vel[b, h, 1] = 0.0
        _new_identity(b, h, crowd)
        crowd.group[b, h] = -1
        crowd.offset[b, h, 0] = crowd.offset[b, h, 1] = 0.0
        crowd.standing[b, h] = False
        crowd.active[b, h] = True
    return relaxed


@numba.njit(cache=True)
def _place_members(rng, b, members, cx, cy, spread, gap, crowd, rules):
    """Members of a cluster around (cx, cy), uniform in a disk of radius ``spread`` (widened slowly when
    they do not fit), each at least ``gap`` beyond the radii from the members already placed.
    Returns how many placements had to give up."""
    relaxed = 0
    for h in members:
        x = y = 0.0
        for attempt in range(rules.max_tries):
            rho = spread * (1.0 + attempt / 50.0) * math.sqrt(rng.random())
            phi = rng.random() * 2.0 * math.pi
            x = cx + rho * math.cos(phi)
            y = cy + rho * math.sin(phi)
            ok = True
            for j in members:
                if not crowd.active[b, j]:
                    continue
                d = crowd.radius[b, h] + crowd.radius[b, j] + gap
                if (x - crowd.pos[b, j, 0]) ** 2 + (y - crowd.pos[b, j, 1]) ** 2 < d * d:
                    ok = False
                    break
            if ok:
                break
            if attempt == rules.max_tries - 1:
                relaxed += 1
        crowd.pos[b, h, 0], crowd.pos[b, h, 1] = x, y
        crowd.offset[b, h, 0], crowd.offset[b, h, 1] = x - cx, y - cy
        crowd.vel[b, h, 0] = crowd.vel[b, h, 1] = 0.0
        _new_identity(b, h, crowd)
        crowd.active[b, h] = True
    return relaxed


@numba.njit(cache=True)
def _line_length(b, members, gap, crowd):
    """End to end length (m) of ``members`` side by side, ``gap`` apart beyond their radii."""
    width = 0.0
    for h in members:
        width += 2.0 * crowd.radius[b, h] + gap
    return width - gap


@numba.njit(cache=True)
def _line_up(b, members, cx, cy, hx, hy, gap, crowd):
    """Members side by side through (cx, cy), across the heading (hx, hy), ``gap`` apart beyond radii."""
    norm = math.sqrt(hx * hx + hy * hy)
    px, py = (-hy / norm, hx / norm) if norm > 0 else (1.0, 0.0)
    along = -0.5 * _line_length(b, members, gap, crowd)
    for h in members:
        r = crowd.radius[b, h]
        along += r
        crowd.pos[b, h, 0], crowd.pos[b, h, 1] = cx + along * px, cy + along * py
        crowd.offset[b, h, 0], crowd.offset[b, h, 1] = along * px, along * py
        crowd.vel[b, h, 0] = crowd.vel[b, h, 1] = 0.0
        _new_identity(b, h, crowd)
        crowd.active[b, h] = True
        along += r + gap


@numba.njit(cache=True)
def _group_reach(b, members, crowd, rules):
    """The radius round a group's centre that its spawn keeps clear, and the margin beyond it.

    ``spawn_clearance="centre"`` (the rule until December 2026): ``spawn_spread`` plus the largest radius,
    no margin. ``"formation"``: at least that, and for an ``abreast`` line its half-width (a line of 5
    reaches about 2.2 m from its centre, beyond the 1.5 m of the old rule, so it could spawn on the robot),
    with ``spawn_margin`` beyond it, as for people who walk alone."""
    reach = rules.group_spread + rules.radius_hi
    if not rules.group_clear_formation:
        return reach, 0.0
    if rules.group_abreast:
        reach = max(reach, 0.5 * _line_length(b, members, rules.group_gap, crowd))
    return reach, rules.margin


@numba.njit(cache=True)
def spawn_group(rng, b, members, group, crowd, robots, rules):
    """Spawn a whole group (slots ``members``) around a centre on the circle.

    Members share one speed (so the group stays together) and one goal, the point opposite the
    centre, each keeping its offset from the centre as its slot in the formation.
    Returns how many placements had to give up the clearance rule.
    """
    relaxed = 0
    for h in members:
        crowd.active[b, h] = False
    lo, hi = members.min(), members.max() + 1
    first = members[0]
    _draw_attributes(rng, b, first, crowd, rules)
    for h in members:
        crowd.v_max[b, h] = crowd.v_max[b, first]
        crowd.pref_speed[b, h] = crowd.pref_speed[b, first]
        crowd.rushing[b, h] = crowd.rushing[b, first]
        crowd.radius[b, h] = rng.uniform(rules.radius_lo, rules.radius_hi)
        crowd.neighbor_dist[b, h] = rng.uniform(rules.nd_lo, rules.nd_hi)
    reach, margin = _group_reach(b, members, crowd, rules)
    cx = cy = 0.0
    for attempt in range(rules.max_tries):
        angle = rng.random() * 2.0 * math.pi
        cx = rules.circle_radius * math.cos(angle) + rng.uniform(0.0, 1.0) * rules.spawn_noise
        cy = rules.circle_radius * math.sin(angle) + rng.uniform(0.0, 1.0) * rules.spawn_noise
        if _clear_of_agents(b, cx, cy, reach, lo, hi, crowd, robots, rules, margin):
            break
        if attempt == rules.max_tries - 1:
            relaxed += 1
    crowd.group_goal[b, group, 0], crowd.group_goal[b, group, 1] = -cx, -cy
    if rules.group_abreast:
        _line_up(b, members, cx, cy, -cx - cx, -cy - cy, rules.group_gap, crowd)
    else:
        relaxed += _place_members(rng, b, members, cx, cy, rules.group_spread, 0.0, crowd, rules)
    for h in members:
        crowd.goal[b, h, 0] = -cx + crowd.offset[b, h, 0]
        crowd.goal[b, h, 1] = -cy + crowd.offset[b, h, 1]
        crowd.group[b, h] = group
        crowd.standing[b, h] = False
    return relaxed


@numba.njit(cache=True)
def spawn_standing(rng, b, members, crowd, robots, rules):
    """A cluster of people standing still (slots ``members``: one person waiting, or a few talking),
    somewhere in ``[-standing_area, standing_area]^2``, its edge at least ``standing_gap`` beyond every
    radius from the robot's start and goal and from the other standing people (a path always remains).
    A cluster that finds no such place stands outside the arena. Returns how many had to."""
    relaxed = 0
    for h in members:
        crowd.active[b, h] = False
        crowd.radius[b, h] = rng.uniform(rules.radius_lo, rules.radius_hi)
        crowd.neighbor_dist[b, h] = rng.uniform(rules.nd_lo, rules.nd_hi)
        crowd.v_max[b, h] = crowd.pref_speed[b, h] = 0.0
        crowd.rushing[b, h] = False
    lo, hi = members.min(), members.max() + 1
    spread = rules.standing_spread if len(members) > 1 else 0.0
    reach = spread + rules.radius_hi
    a = rules.standing_area
    cx = cy = 0.0
    for attempt in range(rules.max_tries):
        cx, cy = rng.uniform(-a, a), rng.uniform(-a, a)
        if _clear_of_agents(b, cx, cy, reach, lo, hi, crowd, robots, rules, rules.standing_gap + spread):
            break
        if attempt == rules.max_tries - 1:
            # no room left: they stand outside the arena rather than on the robot's way or goal
            relaxed += 1
            angle = rng.random() * 2.0 * math.pi
            cx = (rules.circle_radius + 2.0 * reach) * math.cos(angle)
            cy = (rules.circle_radius + 2.0 * reach) * math.sin(angle)
    relaxed += _place_members(rng, b, members, cx, cy, spread, 0.05, crowd, rules)
    for h in members:
        crowd.goal[b, h, 0], crowd.goal[b, h, 1] = crowd.pos[b, h, 0], crowd.pos[b, h, 1]
        crowd.group[b, h] = -1
        crowd.offset[b, h, 0] = crowd.offset[b, h, 1] = 0.0
        crowd.standing[b, h] = True
    return relaxed


@numba.njit(cache=True)
def change_goals(rng, b, crowd, robots, rules):
    """Random goal changes of env b (CrowdNav++'s ``update_human_goals_randomly``).

    Every walking individual, and every group as a whole, takes a new goal with probability
    ``goal_change_prob``: a point on the circle plus ``(U - 0.5) * v_pref`` noise, kept clear of other
    agents and their goals. Standing people stay.
    """
    n_humans = crowd.pos.shape[1]
    n_groups = crowd.group_goal.shape[1]
    for h in range(n_humans):
        if crowd.group[b, h] >= 0 or not crowd.active[b, h] or crowd.standing[b, h]:
            continue
        if rng.random() > rules.goal_change_prob:
            continue
        gx = gy = 0.0
        noise = crowd.v_max[b, h] * rules.goal_noise_scale
        for _ in range(rules.max_tries):
            angle = rng.random() * 2.0 * math.pi
            gx = rules.circle_radius * math.cos(angle) + (rng.random() - 0.5) * noise
            gy = rules.circle_radius * math.sin(angle) + (rng.random() - 0.5) * noise
            if _clear_of_agents(b, gx, gy, crowd.radius[b, h], h, h + 1, crowd, robots, rules, rules.margin):
                break
        crowd.goal[b, h, 0], crowd.goal[b, h, 1] = gx, gy
    for g in range(n_groups):
        first = -1
        for h in range(n_humans):
            if crowd.group[b, h] == g:
                first = h
                break
        if first < 0:
            continue
        if rng.random() > rules.goal_change_prob:
            continue
        angle = rng.random() * 2.0 * math.pi
        noise = crowd.v_max[b, first] * rules.goal_noise_scale
        gx = rules.circle_radius * math.cos(angle) + (rng.random() - 0.5) * noise
        gy = rules.circle_radius * math.sin(angle) + (rng.random() - 0.5) * noise
        if rules.group_abreast:  # the line turns to face the new heading
            cx = cy = 0.0
            count = 0
            for h in range(n_humans):
                if crowd.group[b, h] == g:
                    cx += crowd.pos[b, h, 0]
                    cy += crowd.pos[b, h, 1]
                    count += 1
            cx, cy = cx / count, cy / count
            old = math.atan2(crowd.group_goal[b, g, 1] - cy, crowd.group_goal[b, g, 0] - cx)
            turn = math.atan2(gy - cy, gx - cx) - old
            cs, sn = math.cos(turn), math.sin(turn)
            for h in range(n_humans):
                if crowd.group[b, h] == g:
                    ox, oy = crowd.offset[b, h, 0], crowd.offset[b, h, 1]
                    crowd.offset[b, h, 0], crowd.offset[b, h, 1] = cs * ox - sn * oy, sn * ox + cs * oy
        crowd.group_goal[b, g, 0], crowd.group_goal[b, g, 1] = gx, gy
        for h in range(n_humans):
            if crowd.group[b, h] == g:
                crowd.goal[b, h, 0] = gx + crowd.offset[b, h, 0]
                crowd.goal[b, h, 1] = gy + crowd.offset[b, h, 1]


def partition_into_groups(
    rng: np.random.Generator, n_humans: int, size_lo: int, size_hi: int, first: int = 0
) -> list[np.ndarray]:
    """Split slots first..first+n-1 into consecutive groups with sizes in [size_lo, size_hi].

    Sizes are drawn uniformly; the last group absorbs the remainder so no group falls below
    ``size_lo`` (when n allows it).
    """
    sizes: list[int] = []
    remaining = n_humans
    while remaining > 0:
        size = int(rng.integers(size_lo, size_hi + 1))
        if remaining - size < size_lo and remaining - size != 0:
            size = remaining if remaining <= size_hi else remaining - size_lo
        size = min(size, remaining)
        sizes.append(size)
        remaining -= size
    bounds = first + np.cumsum([0] + sizes)
    return [np.arange(bounds[i], bounds[i + 1]) for i in range(len(sizes))]
