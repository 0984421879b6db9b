"""DtACI against a plain per-stream implementation written from the equations, value for value."""

from __future__ import annotations

import numpy as np
import pytest

from conformal.dtaci import DtACI


class ReferenceStream:
    """One stream, one horizon: the equations of DESIGN section 4, scalar Python."""

    def __init__(self, init, gammas, alpha, sigma, eta, loss):
        self.d = [float(init)] * len(gammas)
        self.w = [1.0 / len(gammas)] * len(gammas)
        self.gammas, self.alpha, self.sigma, self.eta, self.loss = list(gammas), alpha, sigma, eta, loss

    def _loss(self, d, s):
        if s > d:  # under-coverage
            return (1 - self.alpha) * (s - d) if self.loss == "quantile" else self.alpha * (s - d)
        return self.alpha * (d - s) if self.loss == "quantile" else (1 - self.alpha) * (d - s)

    def update(self, s):
        losses = [self._loss(d, s) for d in self.d]
        new_d = [d - g * (self.alpha - (1.0 if d < s else 0.0)) for d, g in zip(self.d, self.gammas)]
        tilted = [w * np.exp(-self.eta * lo) for w, lo in zip(self.w, losses)]
        total = sum(tilted)
        self.w = [(1 - self.sigma) * t / total + self.sigma / len(self.w) for t in tilted]
        self.d = new_d

    def mean(self):
        return sum(w * d for w, d in zip(self.w, self.d))


@pytest.mark.parametrize("loss", ["quantile", "paper"])
def test_matches_per_stream_loop(loss):
    rng = np.random.default_rng(0)
    S, K, T = 7, 5, 300
    init = (0.1, 0.2, 0.3, 0.4, 0.5)
    gammas = (0.05, 0.1, 0.2)
    vec = DtACI(S, K, alpha=0.1, gammas=gammas, init=init, sigma=1e-3, eta=2.72, loss=loss)
    ref = [[ReferenceStream(init[k], gammas, 0.1, 1e-3, 2.72, loss) for k in range(K)] for _ in range(S)]
    for t in range(T):
        scores = np.abs(rng.normal(0, 0.2, (S, K))) * (1 + np.arange(K))
        valid = rng.random((S, K)) > 0.2
        vec.update(scores, valid)
        for s in range(S):
            for k in range(K):
                if valid[s, k]:
                    ref[s][k].update(scores[s, k])
        if t % 37 == 0:  # a human re-appears: its streams restart
            mask = rng.random(S) < 0.3
            vec.reset(mask)
            for s in np.flatnonzero(mask):
                ref[s] = [ReferenceStream(init[k], gammas, 0.1, 1e-3, 2.72, loss) for k in range(K)]
        expected_d = np.array([[ref[s][k].d for k in range(K)] for s in range(S)])
        expected_w = np.array([[ref[s][k].w for k in range(K)] for s in range(S)])
        np.testing.assert_allclose(vec.experts, expected_d, rtol=0, atol=1e-12)
        np.testing.assert_allclose(vec.weights, expected_w, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            vec.radius("mean"), [[ref[s][k].mean() for k in range(K)] for s in range(S)], atol=1e-12
        )


def test_shapes_and_summaries():
    dt = DtACI(4)
    assert dt.experts.shape == (4, 5, 3) and dt.weights.shape == (4, 5, 3)
    np.testing.assert_allclose(dt.radius(), np.tile([0.1, 0.2, 0.3, 0.4, 0.5], (4, 1)))
    np.testing.assert_allclose(dt.weights.sum(-1), 1.0)
    dt.update(np.full((4, 5), 10.0))  # every expert misses: radii grow by gamma (1 - alpha)
    np.testing.assert_allclose(dt.experts[0, 0], 0.1 + np.array([0.05, 0.1, 0.2]) * 0.9)
    np.testing.assert_allclose(dt.radius("max"), dt.experts.max(-1))
    draws = dt.radius("sample", rng=np.random.default_rng(1))
    assert np.all(np.isin(draws[0, 0], dt.experts[0, 0]))
    with pytest.raises(ValueError, match="rng"):
        dt.radius("sample")
    with pytest.raises(ValueError, match="mode"):
        dt.radius("median")


def test_sample_follows_the_weights():
    dt = DtACI(20000, 1, init=(0.3,), gammas=(0.05, 0.1, 0.2))
    dt._weights[:] = [0.2, 0.5, 0.3]
    dt._experts[:] = [1.0, 2.0, 3.0]
    draws = dt.radius("sample", rng=np.random.default_rng(3))[:, 0]
    np.testing.assert_allclose([np.mean(draws == v) for v in (1.0, 2.0, 3.0)], [0.2, 0.5, 0.3], atol=0.015)


def test_invalid_scores_leave_streams_alone():
    dt = DtACI(3)
    before_d, before_w = dt.experts.copy(), dt.weights.copy()
    dt.update(np.ones((3, 5)), np.zeros((3, 5), bool))
    np.testing.assert_array_equal(dt.experts, before_d)
    np.testing.assert_array_equal(dt.weights, before_w)
    dt.update(np.full((3, 5), np.nan))  # NaN scores count as missing
    np.testing.assert_array_equal(dt.experts, before_d)


def test_long_run_coverage_is_near_one_minus_alpha():
    rng = np.random.default_rng(7)
    dt = DtACI(200, 1, init=(0.5,))
    covered = []
    for _ in range(2000):
        scores = rng.exponential(0.3, (200, 1))
        prob = np.sum(dt.weights * (scores[..., None] <= dt.experts), axis=-1)
        covered.append(prob.mean())
        dt.update(scores)
    assert abs(np.mean(covered[200:]) - 0.9) < 0.01


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": 1.5}, "alpha"),
        ({"gammas": ()}, "gammas"),
        ({"gammas": (0.1, -0.1)}, "gammas"),
        ({"init": (0.1, 0.2)}, "init"),
        ({"loss": "hinge"}, "loss"),
        ({"sigma": 2.0}, "sigma"),
        ({"eta": 0.0}, "eta"),
        ({"horizon": 0}, "horizon"),
    ],
)
def test_bad_arguments_name_themselves(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DtACI(3, **kwargs)
    with pytest.raises(ValueError, match="num_streams"):
        DtACI(0)


def test_shape_mismatch_is_a_clear_error():
    dt = DtACI(3)
    with pytest.raises(ValueError, match="scores must have shape"):
        dt.update(np.ones((2, 5)))
    with pytest.raises(ValueError, match="valid must have shape"):
        dt.update(np.ones((3, 5)), np.ones((3, 4), bool))
    with pytest.raises(ValueError, match="mask must have shape"):
        dt.reset(np.ones(4, bool))


def test_parallel_and_serial_kernels_are_cached_apart():
    # numba's on-disk cache keys a kernel by its Python function's name, not by the parallel flag: one
    # function compiled both ways made whichever build was cached first serve both
    from conformal import dtaci
    from sim import orca

    for parallel, serial in ((dtaci._update_parallel, dtaci._update_serial), (orca._orca_parallel, orca._orca_serial)):
        assert parallel.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")
        assert parallel.py_func.__qualname__ != serial.py_func.__qualname__


def test_serial_and_parallel_updates_agree():
    from conformal import dtaci

    rng = np.random.default_rng(3)
    scores, valid = np.abs(rng.normal(0, 0.3, (700, 5))), rng.random((700, 5)) > 0.2
    gammas = np.array([0.05, 0.1, 0.2])
    states = [(np.full((700, 5, 3), 0.2), np.full((700, 5, 3), 1 / 3)) for _ in range(2)]
    for kernel, (experts, weights) in zip((dtaci._update_serial, dtaci._update_parallel), states):
        for _ in range(5):
            kernel(experts, weights, scores, valid, gammas, 0.1, 1e-3, 2.72, 0.9, 0.1)
    assert np.array_equal(states[0][0], states[1][0]) and np.array_equal(states[0][1], states[1][1])


@pytest.mark.parametrize("sigma", [1e-3, 0.0])
def test_weights_sum_to_one_for_huge_and_mixed_scores(sigma):
    # a plain exp(-eta * loss) underflows: the weights summed to 0.99998 at 300 m and divided by zero at 400 m
    d = DtACI(4, 5, sigma=sigma)
    rng = np.random.default_rng(0)
    for scores in (
        np.full((4, 5), 400.0),
        np.full((4, 5), 1e6),
        rng.uniform(0, 1e5, (4, 5)),
        np.array([[1e300, 0.0, 3.0, 1e-9, 250.0]] * 4),
        rng.uniform(0, 1, (4, 5)),
    ):
        experts, weights = d.experts.copy(), d.weights.copy()
        d.update(scores)
        np.testing.assert_allclose(d.weights.sum(axis=-1), 1.0, rtol=1e-12)
        assert np.isfinite(d.weights).all() and np.isfinite(d.experts).all() and (d.weights >= 0).all()
        # against the weight step done in log space with numpy (the relative weights must survive)
        s = scores[..., None]
        loss = np.where(s > experts, 0.9 * (s - experts), 0.1 * (experts - s))
        log_w = np.log(weights) - 2.72 * (loss - loss.min(axis=-1, keepdims=True))
        w = np.exp(log_w - log_w.max(axis=-1, keepdims=True))
        expected = (1 - sigma) * w / w.sum(axis=-1, keepdims=True) + sigma / 3
        np.testing.assert_allclose(d.weights, expected, rtol=1e-9, atol=1e-300)
