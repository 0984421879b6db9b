"""A SORT-style tracker for 2-D person detections: what turns a detector's output into the tracks the
uncertainty pipeline follows (Bewley et al., "Simple online and realtime tracking", 2016).

Every track is a constant-velocity Kalman filter on (x, y, vx, vy). Each frame: predict every track, assign
detections to tracks by the Hungarian method (scipy) on the distance to the prediction, gated at
``gate`` metres; matched tracks are corrected, unmatched detections start tentative tracks, and tracks
unseen for ``max_age`` frames are dropped. A track is *confirmed* (reported) once it was matched in
``min_hits`` frames, and keeps its identity for life: identities are never reused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings (m, s)."""

    dt: float = 0.25
    """Time between frames (s), when the caller gives no timestamps."""
    gate: float = 1.0
    """Largest distance (m) between a prediction and a detection that may be matched."""
    min_hits: int = 2
    """Matches before a track is reported."""
    max_age: int = 4
    """Frames a track survives without a match (it is predicted meanwhile)."""
    position_noise: float = 0.05
    """Detection noise (m, standard deviation)."""
    acceleration_noise: float = 1.0
    """Process noise: how abruptly people change velocity (m/s^2)."""

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.gate > 0 and self.position_noise > 0 and self.acceleration_noise > 0):
            raise ValueError(f"tracker: dt, gate and the noises must be > 0, got {self}")
        if self.min_hits < 1 or self.max_age < 0:
            raise ValueError(f"tracker: min_hits must be >= 1 and max_age >= 0, got {self}")


@dataclass
class Track:
    id: int
    x: np.ndarray
    """State (x, y, vx, vy)."""
    P: np.ndarray
    hits: int = 1
    misses: int = 0
    radius: float = 0.3

    @property
    def position(self) -> np.ndarray:
        return self.x[:2]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[2:]


@dataclass
class Tracker:
    """Multi-person tracker; call :meth:`update` with each frame's detections."""

    config: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        self.tracks: list[Track] = []
        self._next_id = 0
        self.time: float | None = None

    def reset(self) -> None:
        self.__post_init__()

    def _matrices(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.config.acceleration_noise**2
        G = np.array([[0.5 * dt * dt, 0], [0, 0.5 * dt * dt], [dt, 0], [0, dt]])
        return F, q * G @ G.T

    def update(self, detections: np.ndarray, time: float | None = None, radii: np.ndarray | None = None) -> list[Track]:
        """Detections (n, 2) of this frame (m, any fixed frame), at ``time`` (s); returns confirmed tracks."""
        detections = np.asarray(detections, dtype=float).reshape(-1, 2)
        if not np.isfinite(detections).all():
            detections = detections[np.isfinite(detections).all(axis=1)]
        dt = self.config.dt if time is None or self.time is None else max(time - self.time, 1e-3)
        self.time = time if time is not None else (self.time or 0.0) + dt
        F, Q = self._matrices(dt)
        for t in self.tracks:
            t.x = F @ t.x
            t.P = F @ t.P @ F.T + Q
        matches, unmatched = self._assign(detections)
        R = np.eye(2) * self.config.position_noise**2
        H = np.eye(2, 4)
        for ti, di in matches:
            t = self.tracks[ti]
            S = H @ t.P @ H.T + R
            K = t.P @ H.T @ np.linalg.inv(S)
            t.x = t.x + K @ (detections[di] - H @ t.x)
            t.P = (np.eye(4) - K @ H) @ t.P
            t.hits += 1
            t.misses = 0
            if radii is not None:
                t.radius = float(radii[di])
        matched_tracks = {ti for ti, _ in matches}
        for ti, t in enumerate(self.tracks):
            if ti not in matched_tracks:
                t.misses += 1
        self.tracks = [t for t in self.tracks if t.misses <= self.config.max_age]
        for di in unmatched:
            P = np.diag([self.config.position_noise**2] * 2 + [1.0, 1.0])  # velocity unknown: 1 m/s std
            radius = float(radii[di]) if radii is not None else 0.3
            self.tracks.append(Track(self._next_id, np.concatenate([detections[di], [0.0, 0.0]]), P, radius=radius))
            self._next_id += 1
        return self.confirmed()

    def _assign(self, detections: np.ndarray) -> tuple[list[tuple[int, int]], list[int]]:
        if not self.tracks or not len(detections):
            return [], list(range(len(detections)))
        predicted = np.array([t.position for t in self.tracks])
        cost = np.linalg.norm(predicted[:, None] - detections[None], axis=-1)
        big = 1e6
        rows, cols = linear_sum_assignment(np.where(cost <= self.config.gate, cost, big))
        matches = [(r, c) for r, c in zip(rows, cols) if cost[r, c] <= self.config.gate]
        used = {c for _, c in matches}
        return matches, [d for d in range(len(detections)) if d not in used]

    def confirmed(self) -> list[Track]:
        """Tracks matched at least ``min_hits`` times and matched in this frame."""
        return [t for t in self.tracks if t.hits >= self.config.min_hits and t.misses == 0]


def tracks_to_slots(tracks: list[Track], num_slots: int, slots: dict[int, int]) -> tuple[np.ndarray, ...]:
    """Confirmed tracks as the fixed-slot arrays planners read: positions (H, 2), velocities (H, 2), radii
    (H,), ids (H,), mask (H,). ``slots`` maps track id -> slot and is updated in place: a track keeps its
    slot while it lives; a new one takes a free slot (tracks beyond ``num_slots`` are left out)."""
    alive = {t.id for t in tracks}
    for tid in [tid for tid in slots if tid not in alive]:
        del slots[tid]
    free = [s for s in range(num_slots) if s not in slots.values()]
    pos, vel = np.zeros((num_slots, 2)), np.zeros((num_slots, 2))
    radius, ids, mask = np.zeros(num_slots), np.full(num_slots, -1, dtype=np.int64), np.zeros(num_slots, bool)
    for t in sorted(tracks, key=lambda t: t.id):
        if t.id not in slots:
            if not free:
                continue
            slots[t.id] = free.pop(0)
        s = slots[t.id]
        pos[s], vel[s], radius[s], ids[s], mask[s] = t.position, t.velocity, t.radius, t.id, True
    return pos, vel, radius, ids, mask
