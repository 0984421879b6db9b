"""The learner's observation: one token per human and one for the robot (DESIGN section 5).

| token | numbers | content                                                                          |
|-------|---------|----------------------------------------------------------------------------------|
| human | 12 (+5) | position relative to the robot now and at the K = 5 predicted steps (x, y) x 6,  |
|       |         | then, with radii, the K DtACI radii clipped to ``radius_clip``                    |
| robot | 9       | velocity (2), position (2), radius, goal relative to the robot (2), v_max,       |
|       |         | heading                                                                          |

Humans are sorted by current distance, observed ones first. Unobserved slots hold the authors' filler
(every position ``FAR`` m away, radii 0) and are masked; the nearest slot is never masked, so attention
over an empty scene still has one (far-away) key. The authors' code puts the goal in world coordinates;
here it is relative to the robot (the same information, invariant to where the episode happens).
"""

from __future__ import annotations

import numpy as np

FAR = 15.0
"""Relative position (m, in x and in y) that fills unobserved slots, as in the authors' code."""

ROBOT_FEATURES = 9


def human_feature_count(use_radii: bool, horizon: int = 5) -> int:
    """Numbers per human token: (1 + K) relative positions, plus K radii when ``use_radii``."""
    return 2 * (1 + horizon) + (horizon if use_radii else 0)


def human_tokens(
    robot_pos: np.ndarray,
    human_pos: np.ndarray,
    mask: np.ndarray,
    predictions: np.ndarray,
    radii: np.ndarray,
    use_radii: bool = True,
    radius_clip: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Tokens (B, H, F) float32 and attention mask (B, H) bool, sorted nearest first.

    ``robot_pos`` (B, 2); ``human_pos`` (B, H, 2), ``mask`` (B, H) the observed humans; ``predictions``
    (B, H, K, 2) and ``radii`` (B, H, K) from the uncertainty pipeline.
    """
    B, H = mask.shape
    K = predictions.shape[2]
    rel = np.concatenate([human_pos[:, :, None], predictions], axis=2) - robot_pos[:, None, None, :]
    rel = np.where(mask[..., None, None], rel, FAR).reshape(B, H, 2 * (1 + K))
    parts = [rel]
    if use_radii:
        parts.append(np.where(mask[..., None], np.clip(radii, 0.0, radius_clip), 0.0))
    tokens = np.concatenate(parts, axis=-1)
    dist = np.where(mask, np.linalg.norm(human_pos - robot_pos[:, None], axis=-1), np.inf)
    order = np.argsort(dist, axis=1, kind="stable")
    tokens = np.take_along_axis(tokens, order[..., None], axis=1).astype(np.float32)
    attend = np.take_along_axis(mask, order, axis=1)
    attend[:, 0] = True
    return tokens, attend


def robot_token(
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    robot_goal: np.ndarray,
    robot_radius: float,
    v_max: float,
    heading: np.ndarray,
) -> np.ndarray:
    """(B, 9) float32: velocity, position, radius, goal relative to the robot, v_max, heading (rad)."""
    B = robot_pos.shape[0]
    return np.concatenate(
        [
            robot_vel,
            robot_pos,
            np.full((B, 1), robot_radius),
            robot_goal - robot_pos,
            np.full((B, 1), v_max),
            heading[:, None],
        ],
        axis=1,
    ).astype(np.float32)


def update_heading(heading: np.ndarray, robot_vel: np.ndarray, min_speed: float = 1e-3) -> np.ndarray:
    """The direction of motion (rad), kept while the robot stands still."""
    speed = np.linalg.norm(robot_vel, axis=-1)
    return np.where(speed > min_speed, np.arctan2(robot_vel[:, 1], robot_vel[:, 0]), heading)
