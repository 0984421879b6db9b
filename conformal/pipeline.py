"""The uncertainty pipeline the MPC, the RL env and the robot loop share.

Fed the humans the robot observes at every step, it keeps each person's track, asks a predictor for
K future positions, scores every horizon against the prediction made k steps earlier for the same
track, updates DtACI, and returns predictions (B, H, K, 2) with radii (B, H, K).

A track is one person seen continuously: it ends when the person leaves the sensor range or the slot's
identity changes, and a person who comes back starts a new track (fresh history, DtACI streams reset to
the initial radii). Streams are (environment, slot) x horizon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dtaci import LOSSES, SUMMARIES, DtACI
from .predictors import History, Predictor

DTACI_PRESETS = ("default", "authors")


@dataclass(frozen=True)
class DtACIConfig:
    """DtACI constants (DESIGN section 4), validated on construction (:class:`DtACI` checks the same)."""

    alpha: float = 0.1
    """Target miscoverage: radii aim to cover 1 - alpha of the errors."""
    gammas: tuple[float, ...] = (0.05, 0.1, 0.2)
    """The experts' learning rates (m per step); one expert each."""
    init: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5)
    """Initial radius (m) of horizons 1..K."""
    sigma: float = 1e-3
    """Weight-sharing rate: how fast the mixture can switch experts."""
    eta: float = 2.72
    """Learning rate of the experts' weights."""
    loss: str = "quantile"
    """``"quantile"`` ((1 - alpha)-quantile pinball) or ``"paper"`` (eq. 4 as printed)."""
    summary: str = "mean"
    """Radius handed out: ``"mean"``, ``"sample"`` (the authors') or ``"max"`` of the experts."""
    clip: float | None = None
    """Largest radius handed out (m); None: no limit (the authors clip at 1 m)."""
    keep_across_gaps: bool = False
    """Keep a person's DtACI streams when they leave the sensor range and come back (the authors' code;
    only a new identity restarts them). False: a person who comes back starts afresh."""

    def __post_init__(self) -> None:
        numbers = (self.alpha, self.sigma, self.eta, *self.gammas, *self.init)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in numbers):
            raise ValueError(
                f"dtaci: every number must be finite, got alpha={self.alpha!r}, sigma={self.sigma!r}, "
                f"eta={self.eta!r}, gammas={self.gammas!r}, init={self.init!r}"
            )
        if not 0 < self.alpha < 1:
            raise ValueError(f"dtaci.alpha must lie in (0, 1), got {self.alpha!r}")
        if not self.gammas or min(self.gammas) <= 0:
            raise ValueError(f"dtaci.gammas must be one or more positive learning rates, got {self.gammas!r}")
        if not self.init or min(self.init) < 0:
            raise ValueError(f"dtaci.init must be one or more radii >= 0, got {self.init!r}")
        if not 0 <= self.sigma <= 1:
            raise ValueError(f"dtaci.sigma must lie in [0, 1], got {self.sigma!r}")
        if not self.eta > 0:
            raise ValueError(f"dtaci.eta must be > 0, got {self.eta!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"dtaci.loss must be one of {LOSSES}, got {self.loss!r}")
        if self.summary not in SUMMARIES:
            raise ValueError(f"dtaci.summary must be one of {SUMMARIES}, got {self.summary!r}")
        if self.clip is not None and not (isinstance(self.clip, (int, float)) and 0 < self.clip < math.inf):
            raise ValueError(f"dtaci.clip must be a finite number > 0 or null, got {self.clip!r}")

    @classmethod
    def preset(cls, name: str) -> DtACIConfig:
        """``"default"``: the settings above; ``"authors"``: what the authors' code does (eq. 4's loss,
        a sampled expert, radii clipped to 1 m, streams kept across gaps in view)."""
        if name == "default":
            return cls()
        if name == "authors":
            return cls(loss="paper", summary="sample", clip=1.0, keep_across_gaps=True)
        raise ValueError(f"unknown DtACI preset {name!r}; available: {', '.join(DTACI_PRESETS)}")


@dataclass(frozen=True)
class UncertaintyEstimate:
    """The pipeline's output for one step.

    | field          | shape        | meaning                                                        |
    |----------------|--------------|----------------------------------------------------------------|
    | predictions    | (B, H, K, 2) | predicted positions at t + k dt (m); zero where not tracked    |
    | radii          | (B, H, K)    | DtACI radii (m, >= 0) around each prediction                   |
    | mask           | (B, H)       | True where the human is tracked (observed now)                 |
    | scores         | (B, H, K)    | this step's errors of the predictions made k steps ago (m)     |
    | score_valid    | (B, H, K)    | True where that prediction exists for the same track           |
    | radii_before   | (B, H, K)    | the radii in force before this step's update                   |
    | radii_at_pred  | (B, H, K)    | the radius handed out with each scored prediction, k steps ago |
    | covered_prob   | (B, H, K)    | P(score <= radius) under the experts' distribution before the  |
    |                |              | update: DtACI's own (randomised) coverage of this step's score |
    """

    predictions: np.ndarray
    radii: np.ndarray
    mask: np.ndarray
    scores: np.ndarray
    score_valid: np.ndarray
    radii_before: np.ndarray
    radii_at_pred: np.ndarray
    covered_prob: np.ndarray


class UncertaintyPipeline:
    """Tracks, predicts and quantifies uncertainty for B environments x H human slots."""

    def __init__(
        self,
        num_envs: int,
        num_humans: int,
        predictor: Predictor,
        dt: float,
        history_len: int = 5,
        dtaci: DtACIConfig = DtACIConfig(),
        seed: int = 0,
    ):
        if history_len < 2:
            raise ValueError(f"history_len must be >= 2, got {history_len!r}")
        K = predictor.horizon
        if len(dtaci.init) != K:
            raise ValueError(f"dtaci.init holds {len(dtaci.init)} radii but the predictor has horizon {K}")
        self.B, self.H, self.K, self.T = int(num_envs), int(num_humans), K, int(history_len)
        self.predictor, self.dt, self.config = predictor, float(dt), dtaci
        self.dtaci = DtACI(
            self.B * self.H,
            K,
            alpha=dtaci.alpha,
            gammas=dtaci.gammas,
            init=dtaci.init,
            sigma=dtaci.sigma,
            eta=dtaci.eta,
            loss=dtaci.loss,
        )
        self.rng = np.random.default_rng(seed)
        B, H, T = self.B, self.H, self.T
        self.hist_pos = np.zeros((B, H, T, 2))
        self.hist_valid = np.zeros((B, H, T), dtype=bool)
        self.track_id = np.full((B, H), -1, dtype=np.int64)
        self.last_id = np.full((B, H), -1, dtype=np.int64)
        """Who each slot's DtACI streams belong to (kept while the person is out of view)."""
        self.age = np.zeros((B, H), dtype=np.int64)
        """Consecutive steps the current track has been observed (0: not tracked)."""
        self.past_pred = np.zeros((B, H, K, K, 2))
        """past_pred[:, :, j] is the prediction made j + 1 steps ago (all K horizons)."""
        self.past_radii = np.zeros((B, H, K, K))
        self.radii = np.broadcast_to(np.asarray(dtaci.init), (B, H, K)).copy()

    def reset(self, env_indices=None, seed: int | None = None) -> None:
        """Forget every track of the given environments (new episodes); ``seed`` restarts the generator
        behind ``summary="sample"``, so an episode does not depend on the episodes before it."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        envs = slice(None) if env_indices is None else np.asarray(env_indices, dtype=np.int64)
        self.hist_valid[envs] = False
        self.track_id[envs] = -1
        self.last_id[envs] = -1
        self.age[envs] = 0
        stream_mask = np.zeros((self.B, self.H), dtype=bool)
        stream_mask[envs] = True
        self.dtaci.reset(stream_mask.ravel())
        self.radii[envs] = np.asarray(self.config.init)

    def update(
        self, human_pos: np.ndarray, human_id: np.ndarray, human_mask: np.ndarray, env_indices=None
    ) -> UncertaintyEstimate:
        """One step: the currently observed humans (n, H, 2), their ids (n, H) and mask (n, H).

        ``env_indices`` (n,) names the environments these rows belong to (default: all B, in order); the
        other environments are left as they are. A trainer uses it to give environments it has just reset
        their first step without stepping the others twice. The estimate has the same n rows.
        """
        B, H, K = self.B, self.H, self.K
        rows = np.arange(B) if env_indices is None else np.asarray(env_indices, dtype=np.int64).ravel()
        n = len(rows)
        if human_pos.shape != (n, H, 2) or human_id.shape != (n, H) or human_mask.shape != (n, H):
            raise ValueError(
                f"update expects human_pos ({n}, {H}, 2), human_id and human_mask ({n}, {H}); got "
                f"{human_pos.shape}, {human_id.shape}, {human_mask.shape}"
            )
        mask = np.asarray(human_mask, dtype=bool)
        age = self.age[rows]
        continuing = mask & (age > 0) & (human_id == self.track_id[rows])
        starting = mask & ~continuing
        age = np.where(continuing, age + 1, np.where(starting, 1, 0))
        self.age[rows] = age
        self.track_id[rows] = np.where(mask, human_id, -1)

        # score every horizon against the prediction made k steps ago for this track
        horizons = np.arange(1, K + 1)
        past_pred, past_radii = self.past_pred[rows], self.past_radii[rows]
        made_ago = past_pred[:, :, horizons - 1, horizons - 1]  # (n, H, K, 2): horizon k from k steps ago
        scores = np.linalg.norm(human_pos[:, :, None, :] - made_ago, axis=-1)
        score_valid = mask[..., None] & (age[..., None] > horizons)
        radii_at_pred = past_radii[:, :, horizons - 1, horizons - 1]
        fresh = starting
        if self.config.keep_across_gaps:  # someone coming back into view keeps their streams
            fresh = starting & (human_id != self.last_id[rows])
        if fresh.any():
            self.dtaci.reset(self._streams(rows, fresh))
        self.last_id[rows] = np.where(mask, human_id, self.last_id[rows])
        radii_before = self._current_radii()[rows]
        M = self.dtaci.num_experts
        experts = self.dtaci.experts.reshape(B, H, K, M)[rows]
        weights = self.dtaci.weights.reshape(B, H, K, M)[rows]
        covered_prob = np.minimum(np.sum(weights * (scores[..., None] <= experts), axis=-1), 1.0)
        all_scores, all_valid = np.zeros((B, H, K)), np.zeros((B, H, K), dtype=bool)
        all_scores[rows], all_valid[rows] = scores, score_valid
        self.dtaci.update(all_scores.reshape(B * H, K), all_valid.reshape(B * H, K))

        # history window, newest last; a new track forgets the slot's past
        hist_pos = np.roll(self.hist_pos[rows], -1, axis=2)
        hist_valid = np.roll(self.hist_valid[rows], -1, axis=2)
        hist_valid[starting, :-1] = False
        hist_pos[..., -1, :] = np.where(mask[..., None], human_pos, 0.0)
        hist_valid[..., -1] = mask
        self.hist_pos[rows], self.hist_valid[rows] = hist_pos, hist_valid

        predictions = self.predictor.predict(History(hist_pos, hist_valid, self.dt))
        predictions = np.where(mask[..., None, None], predictions, 0.0)
        radii = self._current_radii()[rows]
        self.radii[rows] = radii
        past_pred = np.roll(past_pred, 1, axis=2)
        past_pred[:, :, 0] = predictions
        past_radii = np.roll(past_radii, 1, axis=2)
        past_radii[:, :, 0] = radii
        self.past_pred[rows], self.past_radii[rows] = past_pred, past_radii
        return UncertaintyEstimate(
            predictions=predictions,
            radii=np.where(mask[..., None], radii, 0.0),
            mask=mask,
            scores=np.where(score_valid, scores, 0.0),
            score_valid=score_valid,
            radii_before=radii_before,
            radii_at_pred=radii_at_pred,
            covered_prob=np.where(score_valid, covered_prob, 0.0),
        )

    def state_dict(self) -> dict:
        """Tracks, histories, past predictions, DtACI experts and weights and the generator, as plain data."""
        arrays = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        return {
            "arrays": arrays,
            "dtaci": {"experts": self.dtaci.experts.copy(), "weights": self.dtaci.weights.copy()},
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        for key, value in state["arrays"].items():
            target = getattr(self, key, None)
            if isinstance(target, np.ndarray) and target.shape == value.shape:
                target[...] = value
        self.dtaci.experts[...] = state["dtaci"]["experts"]
        self.dtaci.weights[...] = state["dtaci"]["weights"]
        self.rng.bit_generator.state = state["rng"]

    def _streams(self, rows: np.ndarray, per_row: np.ndarray) -> np.ndarray:
        """(B * H,) stream mask that is ``per_row`` (n, H) on the given rows and False elsewhere."""
        out = np.zeros((self.B, self.H), dtype=bool)
        out[rows] = per_row
        return out.ravel()

    def _current_radii(self) -> np.ndarray:
        r = self.dtaci.radius(self.config.summary, rng=self.rng).reshape(self.B, self.H, self.K)
        return np.clip(r, 0.0, self.config.clip)
