"""A route around standing people, as the MPC's reference: the cure for the freezing robot.

The MPC's own horizon is 2 s. Its reference used to be the straight line to the goal, so a person
standing on that line (or two people with a gap too narrow between them) made a local minimum: the plan
that minimises the distance to the straight line parks the robot in front of them, at its clearance,
for ever. Here the reference follows the shortest path to the goal around every observed person who
stands still, each inflated to the clearance the MPC keeps (robot radius + their radius + personal
space + margin); the people who walk are left to the MPC's disk constraints, as before.

The path is found by A* on an occupancy grid around the robot, the goal and the standing people, with
8-connected moves, then shortened to straight segments wherever the segment keeps clear of every
inflated disk. When the straight line to the goal is already clear (most steps in a moving crowd) the
reference is exactly the straight line it always was.
"""

from __future__ import annotations

import heapq
import math

import numba
import numpy as np


@numba.njit(cache=True)
def _astar(blocked, start, goal):
    """Cells from ``start`` to ``goal`` (row, col) on the boolean grid, 8-connected, or an empty array."""
    rows, cols = blocked.shape
    cost = np.full((rows, cols), np.inf)
    parent = np.full((rows, cols), -1, dtype=np.int64)
    done = np.zeros((rows, cols), dtype=np.bool_)
    sr, sc = start
    gr, gc = goal
    cost[sr, sc] = 0.0
    heap = [(math.hypot(gr - sr, gc - sc), sr, sc)]
    steps = (
        (1, 0, 1.0),
        (-1, 0, 1.0),
        (0, 1, 1.0),
        (0, -1, 1.0),
        (1, 1, 1.4142135623730951),
        (1, -1, 1.4142135623730951),
        (-1, 1, 1.4142135623730951),
        (-1, -1, 1.4142135623730951),
    )
    while heap:
        _, r, c = heapq.heappop(heap)
        if done[r, c]:
            continue
        done[r, c] = True
        if r == gr and c == gc:
            break
        for dr, dc, length in steps:
            nr, nc = r + dr, c + dc
            if nr < 0 or nc < 0 or nr >= rows or nc >= cols or blocked[nr, nc] or done[nr, nc]:
                continue
            if dr != 0 and dc != 0 and (blocked[r, nc] or blocked[nr, c]):
                continue  # no cutting corners between two blocked cells
            new = cost[r, c] + length
            if new < cost[nr, nc]:
                cost[nr, nc] = new
                parent[nr, nc] = r * cols + c
                heapq.heappush(heap, (new + math.hypot(gr - nr, gc - nc), nr, nc))
    if not done[gr, gc]:
        return np.empty((0, 2), dtype=np.int64)
    path = [(gr, gc)]
    r, c = gr, gc
    while parent[r, c] >= 0:
        index = parent[r, c]
        r, c = index // cols, index % cols
        path.append((r, c))
    out = np.empty((len(path), 2), dtype=np.int64)
    for i in range(len(path)):
        out[i, 0], out[i, 1] = path[len(path) - 1 - i]
    return out


@numba.njit(cache=True)
def _mark_disks(blocked, lo_x, lo_y, cell, centres, radii):
    """Set the cells whose centre lies inside a disk (each disk visits only its bounding box)."""
    rows, cols = blocked.shape
    for i in range(centres.shape[0]):
        cx, cy, r = centres[i, 0], centres[i, 1], radii[i]
        c0, c1 = max(0, int((cx - r - lo_x) / cell)), min(cols - 1, int((cx + r - lo_x) / cell) + 1)
        r0, r1 = max(0, int((cy - r - lo_y) / cell)), min(rows - 1, int((cy + r - lo_y) / cell) + 1)
        for row in range(r0, r1 + 1):
            y = lo_y + row * cell
            for col in range(c0, c1 + 1):
                x = lo_x + col * cell
                if (x - cx) ** 2 + (y - cy) ** 2 < r * r:
                    blocked[row, col] = True


def segment_clear(a: np.ndarray, b: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> bool:
    """Whether the segment a-b keeps out of every disk (centres (n, 2), radii (n,))."""
    if len(centres) == 0:
        return True
    d = b - a
    length_sq = float(d @ d)
    t = np.clip(((centres - a) @ d) / length_sq, 0.0, 1.0) if length_sq > 0 else np.zeros(len(centres))
    closest = a + t[:, None] * d
    return bool(np.all(np.linalg.norm(centres - closest, axis=1) >= radii))


def route(
    start: np.ndarray, goal: np.ndarray, centres: np.ndarray, radii: np.ndarray, cell: float = 0.1, border: float = 2.0
) -> np.ndarray:
    """Waypoints (M, 2) from ``start`` to ``goal`` around the disks, start and goal included; just the two
    when the straight line is clear or no way around exists."""
    direct = np.stack([start, goal])
    if segment_clear(start, goal, centres, radii):
        return direct
    lo = np.minimum(np.minimum(start, goal), (centres - radii[:, None]).min(axis=0)) - border
    hi = np.maximum(np.maximum(start, goal), (centres + radii[:, None]).max(axis=0)) + border
    nx, ny = (np.ceil((hi - lo) / cell).astype(int) + 1).tolist()
    blocked = np.zeros((ny, nx), dtype=bool)  # rows = y, cols = x
    _mark_disks(
        blocked,
        float(lo[0]),
        float(lo[1]),
        float(cell),
        np.ascontiguousarray(centres, dtype=np.float64),
        np.asarray(radii, dtype=np.float64) + 0.5 * cell,
    )  # half a cell: the grid's own error
    index = lambda p: (int(round((p[1] - lo[1]) / cell)), int(round((p[0] - lo[0]) / cell)))  # noqa: E731
    s, g = index(start), index(goal)
    if blocked[g]:
        return direct
    blocked[s] = False
    cells = _astar(blocked, np.array(s), np.array(g))
    if len(cells) == 0:
        return direct
    inner = lo + cell * cells[1:-1, ::-1]  # (row, col) -> (x, y)
    path = np.concatenate([[start], inner, [goal]])
    return _shortcut(path, centres, radii)


def _visible_from(a: np.ndarray, points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(J,) whether each segment a-points[j] keeps out of every disk (all segments at once)."""
    d = points - a  # (J, 2)
    length_sq = np.maximum(np.sum(d * d, axis=1), 1e-12)
    t = np.clip(((centres[None] - a) * d[:, None]).sum(-1) / length_sq[:, None], 0.0, 1.0)  # (J, n)
    closest = a + t[..., None] * d[:, None]
    return np.all(np.linalg.norm(centres[None] - closest, axis=-1) >= radii, axis=1)


def _shortcut(path: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight shortening: from each kept point, jump to the farthest point still visible."""
    kept, i = [path[0]], 0
    while i < len(path) - 1:
        visible = np.flatnonzero(_visible_from(path[i], path[i + 2 :], centres, radii))
        i = i + 2 + int(visible[-1]) if len(visible) else i + 1
        kept.append(path[i])
    return np.array(kept)


def walk(waypoints: np.ndarray, speed: float, dt: float, horizon: int) -> np.ndarray:
    """Points r_1..r_N along the polyline at ``speed``, stopping at its end."""
    segments = np.diff(waypoints, axis=0)
    lengths = np.linalg.norm(segments, axis=1)
    total = float(lengths.sum())
    along = np.minimum(np.arange(1, horizon + 1) * speed * dt, total)
    ends = np.cumsum(lengths)
    k = np.minimum(np.searchsorted(ends, along, side="left"), len(lengths) - 1)
    start_of = ends[k] - lengths[k]
    frac = np.where(lengths[k] > 0, (along - start_of) / np.maximum(lengths[k], 1e-12), 0.0)
    return waypoints[k] + frac[:, None] * segments[k]
