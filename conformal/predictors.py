"""Trajectory predictors behind one protocol, and the constant-velocity predictor.

A predictor maps the observed history of the humans of B environments to K future positions each, at
dt spacing. Histories are fixed-length windows, oldest first; ``valid`` marks the steps at which the
same person was observed (a track that started recently has invalid early steps).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class History:
    """Observed positions of H tracked humans in B environments over the last T steps.

    | field  | shape        | meaning                                                   |
    |--------|--------------|-----------------------------------------------------------|
    | pos    | (B, H, T, 2) | positions (m), oldest first; index -1 is now              |
    | valid  | (B, H, T)    | True where that step belongs to the current track         |
    | dt     | float        | time between steps (s)                                    |
    """

    pos: np.ndarray
    valid: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        if self.pos.ndim != 4 or self.pos.shape[-1] != 2:
            raise ValueError(f"History.pos must have shape (B, H, T, 2), got {self.pos.shape}")
        if self.valid.shape != self.pos.shape[:-1]:
            raise ValueError(f"History.valid must have shape {self.pos.shape[:-1]}, got {self.valid.shape}")
        if not self.dt > 0:
            raise ValueError(f"History.dt must be positive, got {self.dt!r}")

    @property
    def tracked(self) -> np.ndarray:
        """(B, H) True where the human is observed now."""
        return self.valid[..., -1]


@runtime_checkable
class Predictor(Protocol):
    """Predicts ``horizon`` future positions of every tracked human."""

    name: str
    horizon: int

    def predict(self, history: History) -> np.ndarray:
        """(B, H, horizon, 2) predicted positions at t + dt, ..., t + horizon dt (m); rows of untracked
        humans are unspecified."""
        ...


@dataclass
class ConstantVelocityPredictor:
    """Extrapolates the last observed displacement: ``p(t + k dt) = p(t) + k (p(t) - p(t - dt))``.

    The velocity comes from displacement, not from the sensor's velocity, as in the authors' code, so
    it is compared with a learned predictor on equal terms. A track seen only once is predicted to
    stand still.
    """

    horizon: int = 5
    name: str = "cv"

    def predict(self, history: History) -> np.ndarray:
        pos, valid = history.pos, history.valid
        step = np.where((valid[..., -1] & valid[..., -2])[..., None], pos[..., -1, :] - pos[..., -2, :], 0.0)
        k = np.arange(1, self.horizon + 1, dtype=np.float64)[None, None, :, None]
        return pos[..., -1, None, :] + k * step[..., None, :]
