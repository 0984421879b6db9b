"""Batched ORCA (optimal reciprocal collision avoidance) velocities, compiled with numba.

This reproduces the agent-agent part of RVO2 (van den Berg et al., "Reciprocal n-body collision
avoidance", 2011) as the CrowdNav family calls it: every agent builds one ORCA half-plane per
neighbour, nearest neighbour first, then solves the 2-D linear program of the paper (incremental
``linear_program_2`` with the ``linear_program_3`` fallback that minimises the largest violation when
the half-planes are infeasible). There are no static obstacles in this simulator.

The kernels are generic over the float type. In float32 they perform RVO2's single-precision
operations in RVO2's order and give its velocities bit for bit; in float64 they are more accurate, and
differ from RVO2 where float32 rounding decides a branch (agents in exact contact, infeasible linear
programs). ``tests/test_orca_rvo2.py`` measures both. :func:`run_orca` is the convenient entry point.

All public kernels take batched arrays: ``(B, N, 2)`` positions and velocities, ``(B, N)`` radii,
preferred velocities and maximum speeds, and boolean ``present`` (the agent exists and is seen by the
others) and ``compute`` (its new velocity is wanted) masks.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np

#: RVO2's tolerance for parallel lines (``RVO_EPSILON``).
EPSILON = 1e-5

# Every kernel is generic over float32 / float64: constants are derived from the inputs' dtype (an
# untyped literal would promote float32 arithmetic to float64), and a vector is divided by a scalar as
# RVO2's ``Vector2::operator/`` does it, by multiplying with the reciprocal. In float32 the kernel then
# performs RVO2's operations in RVO2's order.


@numba.njit(cache=True)
def typed_constants(dtype):
    """(0, 1, 0.5, EPSILON) in ``dtype``."""
    c = np.empty(4, dtype=dtype)
    c[0], c[1], c[2], c[3] = 0.0, 1.0, 0.5, EPSILON
    return c


@numba.njit(cache=True, inline="always")
def _det(ax, ay, bx, by):
    """2-D cross product (determinant of the 2x2 matrix with rows a, b)."""
    return ax * by - ay * bx


@numba.njit(cache=True)
def linear_program_1(pt, dr, line_no, radius, opt_x, opt_y, direction_opt, c):
    """Optimise on line ``line_no`` subject to lines ``0..line_no-1`` and the speed circle.

    Returns ``(feasible, x, y)``. With ``direction_opt`` the objective is the extreme point in the
    direction ``opt``; otherwise the point closest to ``opt``.
    """
    px, py = pt[line_no, 0], pt[line_no, 1]
    dx, dy = dr[line_no, 0], dr[line_no, 1]
    zero, eps = c[0], c[3]
    dot = px * dx + py * dy
    discriminant = dot * dot + radius * radius - (px * px + py * py)
    if discriminant < zero:
        # The speed circle lies entirely on the wrong side of this line.
        return False, zero, zero
    sqrt_disc = math.sqrt(discriminant)
    t_left = -dot - sqrt_disc
    t_right = -dot + sqrt_disc

    for i in range(line_no):
        denominator = _det(dx, dy, dr[i, 0], dr[i, 1])
        numerator = _det(dr[i, 0], dr[i, 1], px - pt[i, 0], py - pt[i, 1])
        if abs(denominator) <= eps:
            # Lines are (almost) parallel: either line i excludes line_no entirely or not at all.
            if numerator < zero:
                return False, zero, zero
            continue
        t = numerator / denominator
        if denominator >= zero:
            t_right = min(t_right, t)  # line i bounds line_no on the right
        else:
            t_left = max(t_left, t)  # line i bounds line_no on the left
        if t_left > t_right:
            return False, zero, zero

    if direction_opt:
        t = t_right if opt_x * dx + opt_y * dy > zero else t_left
    else:
        t = dx * (opt_x - px) + dy * (opt_y - py)
        if t < t_left:
            t = t_left
        elif t > t_right:
            t = t_right
    return True, px + t * dx, py + t * dy


@numba.njit(cache=True)
def linear_program_2(pt, dr, n_lines, radius, opt_x, opt_y, direction_opt, c):
    """Incremental 2-D LP over ``n_lines`` half-planes inside the speed circle.

    Returns ``(fail_line, x, y)``: ``fail_line == n_lines`` on success, otherwise the index of the first
    line that made the program infeasible, with the result found before it.
    """
    zero, one = c[0], c[1]
    if direction_opt:
        # opt is a unit vector here.
        rx, ry = opt_x * radius, opt_y * radius
    elif opt_x * opt_x + opt_y * opt_y > radius * radius:
        inv_norm = one / math.sqrt(opt_x * opt_x + opt_y * opt_y)
        rx, ry = (opt_x * inv_norm) * radius, (opt_y * inv_norm) * radius
    else:
        rx, ry = opt_x, opt_y

    for i in range(n_lines):
        if _det(dr[i, 0], dr[i, 1], pt[i, 0] - rx, pt[i, 1] - ry) > zero:
            # The current optimum violates half-plane i: the new optimum lies on line i.
            ok, nx, ny = linear_program_1(pt, dr, i, radius, opt_x, opt_y, direction_opt, c)
            if not ok:
                return i, rx, ry
            rx, ry = nx, ny
    return n_lines, rx, ry


@numba.njit(cache=True)
def linear_program_3(pt, dr, n_lines, begin_line, radius, rx, ry, proj_pt, proj_dr, c):
    """Minimise the largest violation of lines ``begin_line..n_lines-1`` (infeasible case).

    Every agent line is treated as soft: a 1-D LP in the space of the projected lines finds the
    velocity that is least inside the worst violated half-plane.
    """
    zero, one, half, eps = c[0], c[1], c[2], c[3]
    distance = zero
    for i in range(begin_line, n_lines):
        if _det(dr[i, 0], dr[i, 1], pt[i, 0] - rx, pt[i, 1] - ry) > distance:
            n_proj = 0
            for j in range(i):
                determinant = _det(dr[i, 0], dr[i, 1], dr[j, 0], dr[j, 1])
                if abs(determinant) <= eps:
                    if dr[i, 0] * dr[j, 0] + dr[i, 1] * dr[j, 1] > zero:
                        continue  # parallel, same direction: line j is implied by line i
                    # parallel, opposite directions: the bisector is the midline
                    qx = half * (pt[i, 0] + pt[j, 0])
                    qy = half * (pt[i, 1] + pt[j, 1])
                else:
                    s = _det(dr[j, 0], dr[j, 1], pt[i, 0] - pt[j, 0], pt[i, 1] - pt[j, 1]) / determinant
                    qx = pt[i, 0] + s * dr[i, 0]
                    qy = pt[i, 1] + s * dr[i, 1]
                ux = dr[j, 0] - dr[i, 0]
                uy = dr[j, 1] - dr[i, 1]
                inv_norm = one / math.sqrt(ux * ux + uy * uy)
                proj_pt[n_proj, 0] = qx
                proj_pt[n_proj, 1] = qy
                proj_dr[n_proj, 0] = ux * inv_norm
                proj_dr[n_proj, 1] = uy * inv_norm
                n_proj += 1

            fail, nx, ny = linear_program_2(proj_pt, proj_dr, n_proj, radius, -dr[i, 1], dr[i, 0], True, c)
            # Failure here can only come from rounding: the current result is kept then.
            if fail >= n_proj:
                rx, ry = nx, ny
            distance = _det(dr[i, 0], dr[i, 1], pt[i, 0] - rx, pt[i, 1] - ry)
    return rx, ry


@numba.njit(cache=True)
def orca_half_plane(
    rel_pos_x,
    rel_pos_y,
    rel_vel_x,
    rel_vel_y,
    vel_x,
    vel_y,
    combined_radius,
    inv_time_horizon,
    inv_time_step,
    responsibility,
    c,
):
    """The ORCA half-plane of one agent against one neighbour.

    ``rel_pos`` is neighbour minus agent, ``rel_vel`` agent minus neighbour. Returns the line as
    ``(point_x, point_y, dir_x, dir_y, defined)``; permitted velocities lie to the left of the direction.
    ``defined`` is False when the two agents share position and velocity exactly: the half-plane has no
    direction there (RVO2 computes NaN, which every later comparison ignores), so it is left out.
    ``responsibility`` is the share of the avoidance this agent takes (0.5 is reciprocal); ``c`` holds
    the typed constants (0, 1, 0.5, epsilon).
    """
    zero, one = c[0], c[1]
    dist_sq = rel_pos_x * rel_pos_x + rel_pos_y * rel_pos_y
    combined_radius_sq = combined_radius * combined_radius
    if dist_sq > combined_radius_sq:
        # No collision: w points from the centre of the truncation disk to the relative velocity.
        wx = rel_vel_x - inv_time_horizon * rel_pos_x
        wy = rel_vel_y - inv_time_horizon * rel_pos_y
        w_len_sq = wx * wx + wy * wy
        dot = wx * rel_pos_x + wy * rel_pos_y
        if dot < zero and dot * dot > combined_radius_sq * w_len_sq:
            # Closest boundary point lies on the truncation (cut-off) circle.
            w_len = math.sqrt(w_len_sq)
            inv_len = one / w_len
            ux_w, uy_w = wx * inv_len, wy * inv_len
            dir_x, dir_y = uy_w, -ux_w
            scale = combined_radius * inv_time_horizon - w_len
            u_x, u_y = scale * ux_w, scale * uy_w
        else:
            # Closest boundary point lies on one of the two legs of the velocity-obstacle cone.
            leg = math.sqrt(dist_sq - combined_radius_sq)
            inv_dist_sq = one / dist_sq
            if _det(rel_pos_x, rel_pos_y, wx, wy) > zero:
                dir_x = (rel_pos_x * leg - rel_pos_y * combined_radius) * inv_dist_sq
                dir_y = (rel_pos_x * combined_radius + rel_pos_y * leg) * inv_dist_sq
            else:
                dir_x = -(rel_pos_x * leg + rel_pos_y * combined_radius) * inv_dist_sq
                dir_y = -(-rel_pos_x * combined_radius + rel_pos_y * leg) * inv_dist_sq
            proj = rel_vel_x * dir_x + rel_vel_y * dir_y
            u_x = proj * dir_x - rel_vel_x
            u_y = proj * dir_y - rel_vel_y
    else:
        # Already overlapping: resolve within one time step (cut-off circle of radius r/dt).
        wx = rel_vel_x - inv_time_step * rel_pos_x
        wy = rel_vel_y - inv_time_step * rel_pos_y
        w_len = math.sqrt(wx * wx + wy * wy)
        if not w_len > zero:
            # Exactly coincident relative state: RVO2's line is NaN and constrains nothing.
            return zero, zero, zero, zero, False
        inv_len = one / w_len
        ux_w, uy_w = wx * inv_len, wy * inv_len
        dir_x, dir_y = uy_w, -ux_w
        scale = combined_radius * inv_time_step - w_len
        u_x, u_y = scale * ux_w, scale * uy_w
    return vel_x + responsibility * u_x, vel_y + responsibility * u_y, dir_x, dir_y, True


@numba.njit(cache=True)
def _sorted_neighbours(b, i, pos, present, n_agents, range_sq, max_neighbours, nb_idx, nb_dist):
    """Indices of agent i's neighbours (present, centre distance^2 < range_sq), nearest first.

    Neighbours at exactly equal distances keep their index order (RVO2 keeps its kd-tree's visiting
    order, which may differ); the order changes the velocity only when the linear program is
    degenerate. A neighbour tied with the farthest kept one when ``max_neighbours`` is reached is left
    out, as in RVO2."""
    count = 0
    for j in range(n_agents):
        if j == i or not present[b, j]:
            continue
        dx = pos[b, i, 0] - pos[b, j, 0]
        dy = pos[b, i, 1] - pos[b, j, 1]
        d = dx * dx + dy * dy
        if d >= range_sq:
            continue
        # insertion sort, keeping at most max_neighbours nearest
        if count < max_neighbours:
            count += 1
        elif d >= nb_dist[count - 1]:
            continue
        k = count - 1
        while k > 0 and d < nb_dist[k - 1]:
            nb_dist[k] = nb_dist[k - 1]
            nb_idx[k] = nb_idx[k - 1]
            k -= 1
        nb_dist[k] = d
        nb_idx[k] = j
    return count


@numba.njit(cache=True)
def _orca_env(
    b,
    pos,
    vel,
    radius,
    pref_vel,
    max_speed,
    present,
    compute,
    neighbour_dist,
    max_neighbours,
    inv_tau,
    inv_dt,
    shrink,
    c,
    out,
    group,
    lines,
    nb_idx,
    nb_dist,
):
    """ORCA velocities of every computed agent of environment b. Scratch space (``lines``: half-planes
    and projected lines; neighbour indices and distances) is per environment, so environments can
    run on different threads."""
    n_agents = pos.shape[1]
    half = c[2]
    pt, dr, proj_pt, proj_dr = lines[b, 0], lines[b, 1], lines[b, 2], lines[b, 3]
    nb_idx, nb_dist = nb_idx[b], nb_dist[b]
    for i in range(n_agents):
        if not compute[b, i]:
            out[b, i, 0] = vel[b, i, 0]
            out[b, i, 1] = vel[b, i, 1]
            continue
        # RVO2 squares the agent's neighbour distance in the agents' float type
        range_sq = neighbour_dist[b, i] * neighbour_dist[b, i]
        n_nb = _sorted_neighbours(b, i, pos, present, n_agents, range_sq, max_neighbours, nb_idx, nb_dist)
        n_lines = 0
        for k in range(n_nb):
            j = nb_idx[k]
            combined = radius[b, i] + radius[b, j]
            if group[b, i] >= 0 and group[b, i] == group[b, j]:
                combined -= shrink
            px, py, dx, dy, defined = orca_half_plane(
                pos[b, j, 0] - pos[b, i, 0],
                pos[b, j, 1] - pos[b, i, 1],
                vel[b, i, 0] - vel[b, j, 0],
                vel[b, i, 1] - vel[b, j, 1],
                vel[b, i, 0],
                vel[b, i, 1],
                combined,
                inv_tau,
                inv_dt,
                half,
                c,
            )
            if defined:
                pt[n_lines, 0], pt[n_lines, 1], dr[n_lines, 0], dr[n_lines, 1] = px, py, dx, dy
                n_lines += 1
        fail, rx, ry = linear_program_2(
            pt, dr, n_lines, max_speed[b, i], pref_vel[b, i, 0], pref_vel[b, i, 1], False, c
        )
        if fail < n_lines:
            rx, ry = linear_program_3(pt, dr, n_lines, fail, max_speed[b, i], rx, ry, proj_pt, proj_dr, c)
        out[b, i, 0] = rx
        out[b, i, 1] = ry


@numba.njit(cache=True)
def _orca_setup(pos, max_neighbours, time_horizon, time_step, same_group_shrink):
    """Constants in the agents' float type and per-environment scratch space for the drivers below."""
    n_envs, n_agents = pos.shape[0], pos.shape[1]
    if max_neighbours < 0 or max_neighbours > n_agents:
        max_neighbours = n_agents
    c = typed_constants(pos.dtype)
    one = c[1]
    params = np.empty(3, dtype=pos.dtype)
    params[0], params[1], params[2] = time_horizon, time_step, same_group_shrink
    tau, dt, shrink = params[0], params[1], params[2]
    lines = np.empty((n_envs, 4, n_agents, 2), dtype=pos.dtype)
    nb_idx = np.empty((n_envs, n_agents), dtype=np.int64)
    nb_dist = np.empty((n_envs, n_agents), dtype=pos.dtype)
    return max_neighbours, c, one / tau, one / dt, shrink, lines, nb_idx, nb_dist


# Two drivers with their own names, not one function compiled twice: numba's on-disk cache keys a
# function by name and signature, not by the parallel flag, so the second build would load the first.
@numba.njit(cache=True, parallel=True)
def _orca_parallel(
    pos,
    vel,
    radius,
    pref_vel,
    max_speed,
    present,
    compute,
    neighbour_dist,
    max_neighbours,
    time_horizon,
    time_step,
    out,
    group,
    same_group_shrink,
):
    max_nb, c, inv_tau, inv_dt, shrink, lines, nb_idx, nb_dist = _orca_setup(
        pos, max_neighbours, time_horizon, time_step, same_group_shrink
    )
    for b in numba.prange(pos.shape[0]):
        _orca_env(
            b,
            pos,
            vel,
            radius,
            pref_vel,
            max_speed,
            present,
            compute,
            neighbour_dist,
            max_nb,
            inv_tau,
            inv_dt,
            shrink,
            c,
            out,
            group,
            lines,
            nb_idx,
            nb_dist,
        )
    return out


@numba.njit(cache=True)
def _orca_serial(
    pos,
    vel,
    radius,
    pref_vel,
    max_speed,
    present,
    compute,
    neighbour_dist,
    max_neighbours,
    time_horizon,
    time_step,
    out,
    group,
    same_group_shrink,
):
    max_nb, c, inv_tau, inv_dt, shrink, lines, nb_idx, nb_dist = _orca_setup(
        pos, max_neighbours, time_horizon, time_step, same_group_shrink
    )
    for b in range(pos.shape[0]):
        _orca_env(
            b,
            pos,
            vel,
            radius,
            pref_vel,
            max_speed,
            present,
            compute,
            neighbour_dist,
            max_nb,
            inv_tau,
            inv_dt,
            shrink,
            c,
            out,
            group,
            lines,
            nb_idx,
            nb_dist,
        )
    return out


PARALLEL_MIN_ENVS = int(os.environ.get("CROWDNAV_ORCA_PARALLEL_MIN_ENVS", "1024"))
"""Batches smaller than this run on one thread. Measured on 2 busy cores (``benchmarks/bench_kernels.py``):
the threaded build lost at every batch up to 512 environments (7.9 against 2.8 ms at 512), so it is
kept for very large batches. Set the environment variable to change it; ``NUMBA_NUM_THREADS`` sets the
thread count."""


def orca_velocities(
    pos,
    vel,
    radius,
    pref_vel,
    max_speed,
    present,
    compute,
    neighbour_dist,
    max_neighbours,
    time_horizon,
    time_step,
    out,
    group,
    same_group_shrink,
):
    """New ORCA velocities for every agent with ``compute`` set; others get their current velocity.

    Shapes: pos, vel, pref_vel, out (B, N, 2); radius, max_speed, neighbour_dist (B, N); present,
    compute (B, N) bool; group (B, N) int. Each agent considers the others within its own
    ``neighbour_dist`` (centre to centre), as RVO2 agents do. The float arrays share one dtype (float32
    reproduces RVO2's arithmetic, float64 is more accurate). ``radius`` is the radius ORCA uses (padding
    included). ``max_neighbours < 0`` means all. Two agents of the same group (``group >= 0``) use a
    combined radius smaller by ``same_group_shrink``, so members walk closer together than strangers;
    with all groups -1 this is plain RVO2. Batches of at least ``PARALLEL_MIN_ENVS`` environments are
    spread over numba's threads; each is computed independently, so the result does not depend on the
    thread count or on the batch.
    """
    kernel = _orca_parallel if pos.shape[0] >= PARALLEL_MIN_ENVS else _orca_serial
    return kernel(
        pos,
        vel,
        radius,
        pref_vel,
        max_speed,
        present,
        compute,
        neighbour_dist,
        max_neighbours,
        time_horizon,
        time_step,
        out,
        group,
        same_group_shrink,
    )


def run_orca(
    pos,
    vel,
    radius,
    pref_vel,
    max_speed,
    present,
    compute,
    neighbour_dist,
    max_neighbours,
    time_horizon,
    time_step,
    precision="float32",
    group=None,
    same_group_shrink=0.0,
):
    """:func:`orca_velocities` on float64 arrays, computed in ``precision``; returns float64 (B, N, 2).

    ``neighbour_dist`` is one distance for every agent or an array (B, N) of per-agent distances."""
    dtype = np.dtype(precision)
    neighbour_dist = np.broadcast_to(np.asarray(neighbour_dist, dtype=np.float64), radius.shape)
    cast = lambda a: np.ascontiguousarray(a, dtype=dtype)  # noqa: E731
    if group is None:
        group = np.full(radius.shape, -1, dtype=np.int64)
    out = np.empty(pos.shape, dtype=dtype)
    orca_velocities(
        cast(pos),
        cast(vel),
        cast(radius),
        cast(pref_vel),
        cast(max_speed),
        np.ascontiguousarray(present, dtype=bool),
        np.ascontiguousarray(compute, dtype=bool),
        cast(neighbour_dist),
        int(max_neighbours),
        float(time_horizon),
        float(time_step),
        out,
        np.ascontiguousarray(group, dtype=np.int64),
        float(same_group_shrink),
    )
    return out.astype(np.float64)


def goal_directed_velocity(pos: np.ndarray, goal: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """CrowdNav's ORCA preferred velocity: ``speed`` towards the goal, or the full offset once closer.

    With ``speed == 1`` this is exactly CrowdNav's rule (unit vector, or ``goal - pos`` within 1 m).
    """
    offset = goal - pos
    dist = np.linalg.norm(offset, axis=-1, keepdims=True)
    speed = np.asarray(speed)[..., None]
    scale = np.where(dist > speed, speed / np.maximum(dist, 1e-12), 1.0)
    return offset * scale
