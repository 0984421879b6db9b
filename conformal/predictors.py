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


@dataclass
class TruthPredictor:
    """The crowd's true next positions, shown to it by the caller before each step (:meth:`show`): a
    privileged predictor, for diagnostics only. A robot never has this; the simulator rolls a copy of the
    crowd forward (:meth:`sim.world.CrowdWorld.human_futures`), which is exact where people do not see the
    robot. A planner run on it tells what perfect prediction would buy: what is left is the planner's own
    choice (``evaluate --method mpc --predictor truth``).

    A person replaced in their slot within the horizon (someone new walks in) is predicted to stay where
    they were last seen in it.
    """

    horizon: int = 5
    """Steps predicted: the same as the other predictors' (the MPC extends every prediction beyond it alike)."""
    name: str = "truth"

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"TruthPredictor.horizon must be an integer >= 1, got {self.horizon!r}")
        self._future: tuple[np.ndarray, np.ndarray] | None = None

    def show(self, future_pos: np.ndarray, same_person: np.ndarray) -> None:
        """This step's truth: ``future_pos`` (B, S, H, 2) every slot's position 1..S steps ahead (S >=
        ``horizon``), ``same_person`` (B, S, H) True while the slot still holds the person it holds now.
        Used by the next :meth:`predict` only."""
        future_pos, same_person = np.asarray(future_pos, dtype=np.float64), np.asarray(same_person, dtype=bool)
        if future_pos.ndim != 4 or future_pos.shape[-1] != 2 or same_person.shape != future_pos.shape[:-1]:
            raise ValueError(
                f"show expects future_pos (B, S, H, 2) and same_person (B, S, H), got {future_pos.shape} "
                f"and {same_person.shape}"
            )
        if future_pos.shape[1] < self.horizon:
            raise ValueError(f"show needs at least {self.horizon} future steps, got {future_pos.shape[1]}")
        self._future = (future_pos[:, : self.horizon], np.cumprod(same_person[:, : self.horizon], axis=1).astype(bool))

    def predict(self, history: History) -> np.ndarray:
        if self._future is None:
            raise RuntimeError(
                "TruthPredictor.predict before show(): the caller must show it the crowd's true future every "
                "step (the evaluation harness does, for --predictor truth)"
            )
        pos, same = self._future
        self._future = None
        if pos.shape[0] != history.pos.shape[0] or pos.shape[2] != history.pos.shape[1]:
            raise ValueError(
                f"the future shown has {pos.shape[0]} environments x {pos.shape[2]} slots, the history "
                f"{history.pos.shape[0]} x {history.pos.shape[1]}"
            )
        # index of the last step at which the slot still holds its person (0: now), for every step ahead
        seen_until = same.sum(axis=1)  # (B, H)
        step = np.minimum(np.arange(1, self.horizon + 1)[None, :, None], seen_until[:, None, :])  # (B, K, H)
        stacked = np.concatenate([history.pos[:, None, :, -1], pos], axis=1)  # (B, 1 + K, H, 2)
        held = np.take_along_axis(stacked, step[..., None], axis=1)  # (B, K, H, 2)
        return held.transpose(0, 2, 1, 3)
