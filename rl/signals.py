"""Reward and cost of the learner, as plain functions of one step's state (DESIGN section 5).

Reward (``"paper"``): +10 on success, -20 on collision, otherwise 2 x the metres gained towards the goal
(:func:`sim.env.rewards`). ``"crowdnavpp"`` is CrowdNav++'s: a step whose closest human boundary is nearer
than 0.25 m earns ``2.5 (d_min - 0.25)`` instead of the progress term, and every step adds the
prediction-intrusion penalty: the worst ``-20 / 2^(k+1)`` over humans and predicted steps k = 1..K whose
predicted centre lies within ``r_robot + 0.3`` m of the robot's centre.

Cost: ``2.5 x`` the largest intrusion (m) of the robot centre into any disk of radius
``r_robot + r_h + 0.25`` around an observed human's current position, or ``r_robot + r_h + delta_{h,k}``
around its first K' = 2 predicted positions (DtACI radii ``delta``, clipped to 1 m as the authors do).
Optionally (``robot_vel`` given) each predicted disk k is compared with where the robot will be k steps on
if it holds its velocity, ``p + k dt v``, rather than where it is now: the same disks, but a robot heading
into one at speed pays for it before it gets there, and one moving away pays less.
"""

from __future__ import annotations

import numpy as np

from sim.env import COLLISION_PENALTY, rewards
from sim.world import COLLISION, SUCCESS, StepResult

REWARDS = ("paper", "crowdnavpp")


def intrusion_cost(
    robot_pos: np.ndarray,
    robot_radius: float,
    human_pos: np.ndarray,
    human_radius: np.ndarray,
    mask: np.ndarray,
    predictions: np.ndarray,
    radii: np.ndarray,
    personal_space: float = 0.25,
    prediction_steps: int = 2,
    factor: float = 2.5,
    radius_clip: float = 1.0,
    robot_vel: np.ndarray | None = None,
    dt: float = 0.25,
) -> np.ndarray:
    """(B,) cost of each environment's step: ``factor`` x the largest intrusion into a conformal disk.

    Shapes: robot_pos (B, 2); human_pos (B, H, 2); human_radius, mask (B, H); predictions (B, H, K, 2);
    radii (B, H, K); robot_vel (B, 2) or None (the robot where it is now for every disk); ``dt`` the
    predictions' step (s).
    """
    K = prediction_steps
    centres = np.concatenate([human_pos[:, :, None], predictions[:, :, :K]], axis=2)  # (B, H, 1 + K, 2)
    buffers = np.concatenate(
        [np.full(radii.shape[:2] + (1,), personal_space), np.clip(radii[:, :, :K], 0.0, radius_clip)], axis=2
    )
    reach = robot_radius + human_radius[..., None] + buffers
    robot_at = robot_pos[:, None, :]  # (B, 1, 2): now, for every disk
    if robot_vel is not None:  # (B, 1 + K, 2): now, then k steps on at its velocity
        robot_at = robot_at + dt * np.arange(K + 1)[None, :, None] * robot_vel[:, None, :]
    distance = np.linalg.norm(centres - robot_at[:, None], axis=-1)
    intrusion = np.where(mask[..., None], np.maximum(reach - distance, 0.0), 0.0)
    return factor * intrusion.reshape(intrusion.shape[0], -1).max(axis=1, initial=0.0)


def crowdnavpp_reward(
    result: StepResult,
    robot_pos: np.ndarray,
    robot_radius: float,
    human_pos: np.ndarray,
    human_radius: np.ndarray,
    mask: np.ndarray,
    predictions: np.ndarray,
    discomfort_dist: float = 0.25,
    discomfort_factor: float = 2.5,
    nominal_human_radius: float = 0.3,
) -> np.ndarray:
    """(B,) CrowdNav++'s reward (module docstring)."""
    reward = rewards(result)
    gap = np.linalg.norm(human_pos - robot_pos[:, None], axis=-1) - robot_radius - human_radius
    d_min = np.where(mask, gap, np.inf).min(axis=1, initial=np.inf)
    ended = result.done & np.isin(result.outcome, (SUCCESS, COLLISION))
    uncomfortable = ~ended & (d_min < discomfort_dist)
    reward = np.where(uncomfortable, discomfort_factor * (d_min - discomfort_dist), reward)
    K = predictions.shape[2]
    weights = COLLISION_PENALTY / 2.0 ** (np.arange(1, K + 1) + 1)  # -5, -2.5, ..., per predicted step
    near = np.linalg.norm(predictions - robot_pos[:, None, None, :], axis=-1) < robot_radius + nominal_human_radius
    near &= mask[..., None]
    penalty = np.where(near, weights, 0.0).reshape(near.shape[0], -1).min(axis=1, initial=0.0)
    return reward + np.where(ended, 0.0, penalty)
