"""Compiled random events of one environment: spawning humans and groups, changing goals.

Each kernel takes that environment's own ``numpy.random.Generator`` (numba draws from it exactly as
numpy would), so an episode depends only on its seed, never on which other environments share the
batch. Rejection sampling gives up the clearance rule after ``max_tries`` attempts rather than loop
forever in an over-full scene.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _clear_of_agents(b, x, y, r, skip_lo, skip_hi, hpos, hgoal, hrad, hactive, n_humans,
                     rpos, rgoal, robot_radius, margin):
    """True if (x, y) with radius r keeps ``margin`` from the robot's and every other human's
    position and goal. Humans with index in [skip_lo, skip_hi) or not active are ignored."""
    min_d = r + robot_radius + margin
    for px, py in ((rpos[b, 0], rpos[b, 1]), (rgoal[b, 0], rgoal[b, 1])):
        if (x - px) ** 2 + (y - py) ** 2 < min_d * min_d:
            return False
    for j in range(n_humans):
        if (skip_lo <= j < skip_hi) or not hactive[b, j]:
            continue
        min_d = r + hrad[b, j] + margin
        if (x - hpos[b, j, 0]) ** 2 + (y - hpos[b, j, 1]) ** 2 < min_d * min_d:
            return False
        if (x - hgoal[b, j, 0]) ** 2 + (y - hgoal[b, j, 1]) ** 2 < min_d * min_d:
            return False
    return True


@numba.njit(cache=True)
def _draw_attributes(rng, b, h, hrad, hvmax, hpref, hrush, hnd, radius_lo, radius_hi, vpref_lo, vpref_hi,
                     orca_pref_speed, rushing_fraction, rushing_speed, nd_lo, nd_hi):
    hrad[b, h] = rng.uniform(radius_lo, radius_hi)
    hnd[b, h] = rng.uniform(nd_lo, nd_hi)
    v = rng.uniform(vpref_lo, vpref_hi)
    rush = rng.random() < rushing_fraction
    if rush:
        v = rushing_speed
    hvmax[b, h] = v
    hrush[b, h] = rush
    # CrowdNav's ORCA aims for a unit-speed preferred velocity; rushers aim for their full speed.
    hpref[b, h] = v if (orca_pref_speed <= 0.0 or rush) else orca_pref_speed


@numba.njit(cache=True)
def spawn_individuals(rng, b, slots, hpos, hvel, hgoal, hrad, hvmax, hpref, hrush, hnd, hid, hgroup,
                      hoffset, hactive, next_id, rpos, rgoal, robot_radius, circle_radius, spawn_noise,
                      margin, radius_lo, radius_hi, vpref_lo, vpref_hi, orca_pref_speed,
                      rushing_fraction, rushing_speed, nd_lo, nd_hi, max_tries):
    """Circle-crossing spawn of the humans in ``slots`` of env b (CrowdNav++'s rule).

    A human appears on the circle plus a one-sided ``U(0, spawn_noise)`` offset and heads for the
    opposite point. Returns how many spawns had to give up the clearance rule.
    """
    n_humans = hpos.shape[1]
    relaxed = 0
    for h in slots:
        hactive[b, h] = False
        _draw_attributes(rng, b, h, hrad, hvmax, hpref, hrush, hnd, radius_lo, radius_hi, vpref_lo,
                         vpref_hi, orca_pref_speed, rushing_fraction, rushing_speed, nd_lo, nd_hi)
        x = y = 0.0
        for attempt in range(max_tries):
            angle = rng.random() * 2.0 * math.pi
            x = circle_radius * math.cos(angle) + rng.uniform(0.0, 1.0) * spawn_noise
            y = circle_radius * math.sin(angle) + rng.uniform(0.0, 1.0) * spawn_noise
            if _clear_of_agents(b, x, y, hrad[b, h], h, h + 1, hpos, hgoal, hrad, hactive, n_humans,
                                rpos, rgoal, robot_radius, margin):
                break
            if attempt == max_tries - 1:
                relaxed += 1
        hpos[b, h, 0], hpos[b, h, 1] = x, y
        hgoal[b, h, 0], hgoal[b, h, 1] = -x, -y
        hvel[b, h, 0] = hvel[b, h, 1] = 0.0
        hid[b, h] = next_id[b]
        next_id[b] += 1
        hgroup[b, h] = -1
        hoffset[b, h, 0] = hoffset[b, h, 1] = 0.0
        hactive[b, h] = True
    return relaxed


@numba.njit(cache=True)
def spawn_group(rng, b, members, group, hpos, hvel, hgoal, hrad, hvmax, hpref, hrush, hnd, hid, hgroup,
                hoffset, hactive, next_id, ggoal, rpos, rgoal, robot_radius, circle_radius,
                spawn_noise, margin, spread, radius_lo, radius_hi, vpref_lo, vpref_hi,
                orca_pref_speed, rushing_fraction, rushing_speed, nd_lo, nd_hi, max_tries):
    """Spawn a whole group (slots ``members``) around a centre on the circle.

    Members share one speed (so the group stays together) and one goal, the point opposite the
    centre, each keeping its offset from the centre as its slot in the formation.
    Returns how many placements had to give up the clearance rule.
    """
    n_humans = hpos.shape[1]
    relaxed = 0
    for h in members:
        hactive[b, h] = False
    lo, hi = members.min(), members.max() + 1
    _draw_attributes(rng, b, members[0], hrad, hvmax, hpref, hrush, hnd, radius_lo, radius_hi, vpref_lo,
                     vpref_hi, orca_pref_speed, rushing_fraction, rushing_speed, nd_lo, nd_hi)
    for h in members:
        hvmax[b, h] = hvmax[b, members[0]]
        hpref[b, h] = hpref[b, members[0]]
        hrush[b, h] = hrush[b, members[0]]
        hrad[b, h] = rng.uniform(radius_lo, radius_hi)
        hnd[b, h] = rng.uniform(nd_lo, nd_hi)
    cx = cy = 0.0
    for attempt in range(max_tries):
        angle = rng.random() * 2.0 * math.pi
        cx = circle_radius * math.cos(angle) + rng.uniform(0.0, 1.0) * spawn_noise
        cy = circle_radius * math.sin(angle) + rng.uniform(0.0, 1.0) * spawn_noise
        if _clear_of_agents(b, cx, cy, spread + radius_hi, lo, hi, hpos, hgoal, hrad, hactive,
                            n_humans, rpos, rgoal, robot_radius, 0.0):
            break
        if attempt == max_tries - 1:
            relaxed += 1
    ggoal[b, group, 0], ggoal[b, group, 1] = -cx, -cy
    for h in members:
        x = y = 0.0
        for attempt in range(max_tries):
            # uniform in a disk around the centre, widened slowly when members do not fit
            rho = spread * (1.0 + attempt / 50.0) * math.sqrt(rng.random())
            phi = rng.random() * 2.0 * math.pi
            x = cx + rho * math.cos(phi)
            y = cy + rho * math.sin(phi)
            ok = True
            for j in members:
                if not hactive[b, j]:
                    continue
                d = hrad[b, h] + hrad[b, j]
                if (x - hpos[b, j, 0]) ** 2 + (y - hpos[b, j, 1]) ** 2 < d * d:
                    ok = False
                    break
            if ok:
                break
            if attempt == max_tries - 1:
                relaxed += 1
        hpos[b, h, 0], hpos[b, h, 1] = x, y
        hoffset[b, h, 0], hoffset[b, h, 1] = x - cx, y - cy
        hgoal[b, h, 0] = -cx + (x - cx)
        hgoal[b, h, 1] = -cy + (y - cy)
        hvel[b, h, 0] = hvel[b, h, 1] = 0.0
        hid[b, h] = next_id[b]
        next_id[b] += 1
        hgroup[b, h] = group
        hactive[b, h] = True
    return relaxed


@numba.njit(cache=True)
def change_goals(rng, b, hpos, hgoal, hrad, hvmax, hgroup, hoffset, hactive, ggoal, rpos, rgoal,
                 robot_radius, circle_radius, goal_noise_scale, margin, prob, max_tries):
    """Random goal changes of env b (CrowdNav++'s ``update_human_goals_randomly``).

    Every individual, and every group as a whole, takes a new goal with probability ``prob``: a point
    on the circle plus ``(U - 0.5) * v_pref`` noise, kept clear of other agents and their goals.
    """
    n_humans = hpos.shape[1]
    n_groups = ggoal.shape[1]
    for h in range(n_humans):
        if hgroup[b, h] >= 0 or not hactive[b, h]:
            continue
        if rng.random() > prob:
            continue
        gx = gy = 0.0
        for _ in range(max_tries):
            angle = rng.random() * 2.0 * math.pi
            gx = circle_radius * math.cos(angle) + (rng.random() - 0.5) * hvmax[b, h] * goal_noise_scale
            gy = circle_radius * math.sin(angle) + (rng.random() - 0.5) * hvmax[b, h] * goal_noise_scale
            if _clear_of_agents(b, gx, gy, hrad[b, h], h, h + 1, hpos, hgoal, hrad, hactive, n_humans,
                                rpos, rgoal, robot_radius, margin):
                break
        hgoal[b, h, 0], hgoal[b, h, 1] = gx, gy
    for g in range(n_groups):
        first = -1
        for h in range(n_humans):
            if hgroup[b, h] == g:
                first = h
                break
        if first < 0:
            continue
        if rng.random() > prob:
            continue
        angle = rng.random() * 2.0 * math.pi
        gx = circle_radius * math.cos(angle) + (rng.random() - 0.5) * hvmax[b, first] * goal_noise_scale
        gy = circle_radius * math.sin(angle) + (rng.random() - 0.5) * hvmax[b, first] * goal_noise_scale
        ggoal[b, g, 0], ggoal[b, g, 1] = gx, gy
        for h in range(n_humans):
            if hgroup[b, h] == g:
                hgoal[b, h, 0] = gx + hoffset[b, h, 0]
                hgoal[b, h, 1] = gy + hoffset[b, h, 1]


def partition_into_groups(rng: np.random.Generator, n_humans: int, size_lo: int, size_hi: int) -> list[np.ndarray]:
    """Split slots 0..n-1 into consecutive groups with sizes in [size_lo, size_hi].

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
    bounds = np.cumsum([0] + sizes)
    return [np.arange(bounds[i], bounds[i + 1]) for i in range(len(sizes))]
