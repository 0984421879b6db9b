"""The field's navigation metrics, computed from recorded trajectories (DESIGN section 7).

Per episode (:func:`episode_metrics`):

- outcome, steps, time (s), path length (m);
- danger steps: decision steps t = 0..T-1 at which the robot centre at t lies within
  ``robot_radius + human_radius`` of the ground-truth position, at any of the next ``horizon`` steps,
  of a human it observes at t (same identity; a person replaced in the slot does not count). The
  human radius is the nominal 0.3 m by default, as the authors' code uses; ``true_radius=True`` uses
  each human's own radius. For each danger step, the smallest centre distance among the intruding
  future points is kept;
- ITR: danger steps / T.

Aggregated (:func:`aggregate`): SR, CR, TR (fractions of episodes), NT (mean time of successes),
PL (mean path length of all episodes), ITR (mean of per-episode ITR), SD (mean over all danger steps
of all episodes of their smallest distance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .trajectory import Trajectory

NOMINAL_HUMAN_RADIUS = 0.3
METRIC_KEYS = ("sr", "cr", "tr", "nt", "pl", "itr", "sd")


@dataclass(frozen=True)
class EpisodeMetrics:
    outcome: str
    steps: int
    time: float
    path_length: float
    danger_steps: int
    danger_distances: tuple[float, ...] = field(default=())
    """Smallest intruding centre distance (m) of each danger step, in time order."""

    @property
    def itr(self) -> float:
        """Fraction of decision steps that were danger steps."""
        return self.danger_steps / self.steps if self.steps else 0.0


def danger_steps(
    traj: Trajectory, horizon: int = 5, true_radius: bool = False, nominal_radius: float = NOMINAL_HUMAN_RADIUS
) -> tuple[np.ndarray, np.ndarray]:
    """Per decision step t < T: whether it is a danger step (T,) and its smallest intruding distance
    (T,) (NaN where not a danger step)."""
    T = traj.steps
    if T == 0:
        return np.zeros(0, dtype=bool), np.zeros(0)
    t = np.arange(T)[:, None]
    k = np.arange(1, horizon + 1)[None, :]
    future = t + k  # (T, K)
    in_record = future <= T
    future = np.minimum(future, T)
    fut_pos = traj.human_pos[future]  # (T, K, H, 2)
    same_person = traj.human_id[future] == traj.human_id[t]  # (T, K, H)
    watched = traj.human_visible[:T][:, None, :]  # observed at t
    valid = in_record[..., None] & same_person & watched
    dist = np.linalg.norm(fut_pos - traj.robot_pos[:T, None, None, :], axis=-1)  # (T, K, H)
    human_r = traj.human_radius[future] if true_radius else nominal_radius
    intruding = valid & (dist < traj.robot_radius + human_r)
    is_danger = intruding.any(axis=(1, 2))
    closest = np.where(intruding, dist, np.inf).min(axis=(1, 2))
    return is_danger, np.where(is_danger, closest, np.nan)


def episode_metrics(traj: Trajectory, horizon: int = 5, true_radius: bool = False) -> EpisodeMetrics:
    """Metrics of one recorded episode."""
    is_danger, closest = danger_steps(traj, horizon, true_radius)
    path = float(np.linalg.norm(np.diff(traj.robot_pos, axis=0), axis=1).sum())
    return EpisodeMetrics(
        outcome=traj.outcome,
        steps=traj.steps,
        time=traj.steps * traj.dt,
        path_length=path,
        danger_steps=int(is_danger.sum()),
        danger_distances=tuple(float(d) for d in closest[is_danger]),
    )


def aggregate(episodes: list[EpisodeMetrics]) -> dict[str, float]:
    """SR, CR, TR, NT, PL, ITR, SD of a set of episodes (fractions, seconds, metres; NaN if undefined)."""
    n = len(episodes)
    if n == 0:
        return {key: math.nan for key in METRIC_KEYS}
    outcomes = np.array([e.outcome for e in episodes])
    success_times = [e.time for e in episodes if e.outcome == "success"]
    distances = [d for e in episodes for d in e.danger_distances]
    return {
        "sr": float(np.mean(outcomes == "success")),
        "cr": float(np.mean(outcomes == "collision")),
        "tr": float(np.mean(outcomes == "timeout")),
        "nt": float(np.mean(success_times)) if success_times else math.nan,
        "pl": float(np.mean([e.path_length for e in episodes])),
        "itr": float(np.mean([e.itr for e in episodes])),
        "sd": float(np.mean(distances)) if distances else math.nan,
    }
