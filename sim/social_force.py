"""Batched social force velocities (CrowdNav's circular specification of Helbing's model)."""

from __future__ import annotations

import numpy as np


def social_force_velocities(
    pos: np.ndarray,
    vel: np.ndarray,
    radius: np.ndarray,
    desired_vel: np.ndarray,
    max_speed: np.ndarray,
    others_pos: np.ndarray,
    others_radius: np.ndarray,
    others_mask: np.ndarray,
    dt: float,
    A: float,
    B: float,
    KI: float,
    exclude_self: bool,
) -> np.ndarray:
    """One social-force velocity update for every agent.

    ``v' = v + dt * (KI (v_des - v) + sum_j A exp((r_i + r_j - d_ij) / B) n_ij)``, then ``|v'| <= v_max``,
    with ``n_ij`` the unit vector from j to i.

    Shapes: pos, vel, desired_vel (B, N, 2); radius, max_speed (B, N); others_pos (B, M, 2);
    others_radius, others_mask (B, M). With ``exclude_self`` the agents are also the first N others
    and agent i ignores other i.
    """
    delta = pos[:, :, None, :] - others_pos[:, None, :, :]  # (B, N, M, 2), from j to i
    dist = np.linalg.norm(delta, axis=-1)
    mask = np.broadcast_to(others_mask[:, None, :], dist.shape).copy()
    if exclude_self:
        n = pos.shape[1]
        mask[:, np.arange(n), np.arange(n)] = False
    safe_dist = np.where(mask, np.maximum(dist, 1e-9), 1.0)
    magnitude = A * np.exp((radius[:, :, None] + others_radius[:, None, :] - safe_dist) / B)
    push = np.where(mask[..., None], magnitude[..., None] * delta / safe_dist[..., None], 0.0).sum(axis=2)
    new_vel = vel + dt * (KI * (desired_vel - vel) + push)
    speed = np.linalg.norm(new_vel, axis=-1, keepdims=True)
    scale = np.where(speed > max_speed[..., None], max_speed[..., None] / np.maximum(speed, 1e-12), 1.0)
    return new_vel * scale


def desired_velocity(pos: np.ndarray, goal: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Social force's desired velocity: full ``speed`` towards the goal (zero at the goal)."""
    offset = goal - pos
    dist = np.linalg.norm(offset, axis=-1, keepdims=True)
    return np.where(dist > 1e-9, offset / np.maximum(dist, 1e-9), 0.0) * np.asarray(speed)[..., None]
