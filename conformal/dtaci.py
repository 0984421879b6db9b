"""Dynamically-tuned adaptive conformal inference (DtACI, Gibbs & Candes 2022), vectorized over streams.

A stream is one (human, horizon) pair: its nonconformity score at time t is the prediction error
``|| p(t) - p_hat_k(t - k) ||`` and DtACI tracks an online radius that covers it with frequency about
``1 - alpha``. Each stream runs M experts, one per learning rate gamma_m:

    err_m   = 1 if d_m < score else 0
    d_m    <- d_m - gamma_m (alpha - err_m)                       (expert step)
    w~_m    = w_m exp(-eta loss(d_m, score))
    w_m    <- (1 - sigma) w~_m / sum(w~) + sigma / M              (weight step)

Both steps use the estimates in force before the score arrived. ``loss="quantile"`` is the
(1 - alpha)-quantile pinball loss in score space (under-coverage costs 1 - alpha per metre, over-coverage
alpha), whose minimiser is the radius that covers 1 - alpha of the scores; ``loss="paper"`` is the
paper's eq. (4) as printed (and as the authors' code computes it): the alpha-level pinball loss, which
favours the smaller radius.

The radius handed to a planner is a summary of the experts' discrete distribution: ``"mean"`` (the
weighted mean, default), ``"sample"`` (one expert drawn by weight, as the authors' code does) or
``"max"`` (the largest expert).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numba
import numpy as np

LOSSES = ("quantile", "paper")
SUMMARIES = ("mean", "sample", "max")


@numba.njit(cache=True)
def _update_stream(experts, weights, scores, valid, s, gammas, alpha, sigma, eta, under_cost, over_cost):
    """In-place DtACI step of stream s at every horizon with a valid score (see the module docstring).

    The weight step runs in the log domain, shifted by the smallest loss, so the weights sum to one for
    any finite score (a plain ``exp(-eta loss)`` underflows to zero for scores of a few hundred metres).
    No scratch arrays: an allocation per stream would cost more than the update."""
    K, M = experts.shape[1], experts.shape[2]
    for k in range(K):
        score = scores[s, k]
        if not valid[s, k] or not math.isfinite(score):
            continue
        least = math.inf
        for m in range(M):
            d = experts[s, k, m]
            loss = under_cost * (score - d) if score > d else over_cost * (d - score)
            least = min(least, loss)
        total = 0.0
        for m in range(M):
            d = experts[s, k, m]  # the expert and weight in force before the score
            loss = under_cost * (score - d) if score > d else over_cost * (d - score)
            tilted = weights[s, k, m] * math.exp(-eta * (loss - least))
            weights[s, k, m] = tilted
            total += tilted
            experts[s, k, m] = d - gammas[m] * (alpha - (1.0 if d < score else 0.0))
        for m in range(M):
            # total is 0 only with sigma = 0 after the best expert's weight died out: start over, uniform
            share = weights[s, k, m] / total if total > 0.0 else 1.0 / M
            weights[s, k, m] = (1.0 - sigma) * share + sigma / M


def _costs(alpha, quantile):
    """(cost per metre of a score above the radius, cost per metre below)."""
    return ((1.0 - alpha), alpha) if quantile else (alpha, (1.0 - alpha))


# Two drivers with their own names, not one function compiled twice: numba's on-disk cache keys a
# function by name and signature, not by the parallel flag, so the second build would load the first.
@numba.njit(cache=True, parallel=True)
def _update_parallel(experts, weights, scores, valid, gammas, alpha, sigma, eta, under_cost, over_cost):
    for s in numba.prange(experts.shape[0]):
        _update_stream(experts, weights, scores, valid, s, gammas, alpha, sigma, eta, under_cost, over_cost)


@numba.njit(cache=True)
def _update_serial(experts, weights, scores, valid, gammas, alpha, sigma, eta, under_cost, over_cost):
    for s in range(experts.shape[0]):
        _update_stream(experts, weights, scores, valid, s, gammas, alpha, sigma, eta, under_cost, over_cost)


PARALLEL_MIN_STREAMS = int(os.environ.get("CROWDNAV_DTACI_PARALLEL_MIN_STREAMS", "5120"))
"""Fewer streams (humans x environments) than this are updated on one thread. The threaded update wins
1.5x on an otherwise idle pair of cores (``benchmarks/bench_kernels.py``) but spins against any other
busy process (a trainer beside an evaluation ran 10x slower), so it is kept for large batches. Set the
environment variable to change it; ``NUMBA_NUM_THREADS`` sets the thread count."""


class DtACI:
    """DtACI for ``num_streams`` streams x ``horizon`` horizons, all updated in one call.

    Arguments mirror the paper's constants: ``gammas`` are the experts' learning rates, ``init`` the
    initial radius of each horizon (m), ``sigma`` the weight-sharing rate, ``eta`` the weight learning
    rate. Arrays passed to :meth:`update` have shape ``(num_streams, horizon)``.
    """

    def __init__(
        self,
        num_streams: int,
        horizon: int = 5,
        alpha: float = 0.1,
        gammas: Sequence[float] = (0.05, 0.1, 0.2),
        init: Sequence[float] = (0.1, 0.2, 0.3, 0.4, 0.5),
        sigma: float = 1e-3,
        eta: float = 2.72,
        loss: str = "quantile",
    ):
        if not isinstance(num_streams, (int, np.integer)) or num_streams < 1:
            raise ValueError(f"num_streams must be a positive integer, got {num_streams!r}")
        if not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if not 0.0 < float(alpha) < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
        gammas = np.asarray(gammas, dtype=np.float64).ravel()
        if gammas.size == 0:
            raise ValueError("gammas must hold at least one learning rate, got an empty sequence")
        if np.any(gammas <= 0) or not np.all(np.isfinite(gammas)):
            raise ValueError(f"gammas must be positive and finite, got {gammas.tolist()}")
        init = (
            np.broadcast_to(np.asarray(init, dtype=np.float64), (horizon,))
            if np.ndim(init) == 0
            else np.asarray(init, dtype=np.float64)
        )
        if init.shape != (horizon,):
            raise ValueError(f"init must hold one radius per horizon ({horizon}), got {init.tolist()}")
        if not 0.0 <= sigma <= 1.0:
            raise ValueError(f"sigma must lie in [0, 1], got {sigma!r}")
        if not eta > 0:
            raise ValueError(f"eta must be positive, got {eta!r}")
        if loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
        self.num_streams, self.horizon = int(num_streams), int(horizon)
        self.alpha, self.sigma, self.eta, self.loss = float(alpha), float(sigma), float(eta), loss
        self.gammas = gammas
        self.init = init.copy()
        M = gammas.size
        self._experts = np.empty((self.num_streams, self.horizon, M))
        self._weights = np.empty((self.num_streams, self.horizon, M))
        self.reset()

    @property
    def num_experts(self) -> int:
        return self.gammas.size

    @property
    def experts(self) -> np.ndarray:
        """Every expert's radius (num_streams, horizon, M), m."""
        return self._experts

    @property
    def weights(self) -> np.ndarray:
        """The experts' probabilities (num_streams, horizon, M), summing to 1 over M."""
        return self._weights

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restart the streams where ``mask`` (num_streams,) is True (all if None): initial radii,
        uniform weights."""
        if mask is None:
            rows = slice(None)
        else:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (self.num_streams,):
                raise ValueError(f"mask must have shape ({self.num_streams},), got {mask.shape}")
            rows = mask
        self._experts[rows] = self.init[:, None]
        self._weights[rows] = 1.0 / self.num_experts

    def update(self, scores: np.ndarray, valid: np.ndarray | None = None) -> None:
        """Feed this step's scores (num_streams, horizon); streams with ``valid`` False are left alone."""
        scores = np.asarray(scores, dtype=np.float64)
        shape = (self.num_streams, self.horizon)
        if scores.shape != shape:
            raise ValueError(f"scores must have shape {shape}, got {scores.shape}")
        if valid is None:
            valid = np.ones(shape, dtype=bool)
        else:
            valid = np.asarray(valid, dtype=bool)
            if valid.shape != shape:
                raise ValueError(f"valid must have shape {shape}, got {valid.shape}")
        kernel = _update_parallel if self.num_streams >= PARALLEL_MIN_STREAMS else _update_serial
        kernel(
            self._experts,
            self._weights,
            np.ascontiguousarray(scores),
            np.ascontiguousarray(valid),
            self.gammas,
            self.alpha,
            self.sigma,
            self.eta,
            *_costs(self.alpha, self.loss == "quantile"),
        )

    def radius(self, mode: str = "mean", rng: np.random.Generator | None = None) -> np.ndarray:
        """The radius of every stream (num_streams, horizon), m: a summary of the experts' distribution."""
        if mode == "mean":
            return np.sum(self._weights * self._experts, axis=-1)
        if mode == "max":
            return self._experts.max(axis=-1)
        if mode == "sample":
            if rng is None:
                raise ValueError("radius(mode='sample') needs rng (a numpy Generator)")
            cdf = np.cumsum(self._weights, axis=-1)
            u = rng.random(cdf.shape[:-1])[..., None] * cdf[..., -1:]
            pick = np.minimum((u >= cdf).sum(axis=-1), self.num_experts - 1)
            return np.take_along_axis(self._experts, pick[..., None], axis=-1)[..., 0]
        raise ValueError(f"mode must be one of {SUMMARIES}, got {mode!r}")
