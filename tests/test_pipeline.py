"""Constant-velocity predictor and the uncertainty pipeline (tracks, scores, resets)."""

from __future__ import annotations

import numpy as np
import pytest

from conformal import ConstantVelocityPredictor, DtACIConfig, History, UncertaintyPipeline

INIT = np.array([0.1, 0.2, 0.3, 0.4, 0.5])


def test_cv_extrapolates_the_last_displacement():
    pos = np.zeros((1, 2, 5, 2))
    pos[0, 0, :, 0] = np.arange(5) * 0.25  # 1 m/s along x
    valid = np.ones((1, 2, 5), bool)
    valid[0, 1, :-1] = False  # slot 1: a track seen once
    pos[0, 1, -1] = [3.0, 4.0]
    pred = ConstantVelocityPredictor().predict(History(pos, valid, 0.25))
    np.testing.assert_allclose(pred[0, 0, :, 0], 1.0 + 0.25 * np.arange(1, 6))
    np.testing.assert_allclose(pred[0, 1], np.tile([3.0, 4.0], (5, 1)))


def test_history_validates_shapes():
    with pytest.raises(ValueError, match="History.pos"):
        History(np.zeros((2, 3, 2)), np.zeros((2, 3), bool), 0.25)
    with pytest.raises(ValueError, match="History.valid"):
        History(np.zeros((1, 2, 5, 2)), np.zeros((1, 2, 4), bool), 0.25)


def walker(t, speed=1.0):
    return np.array([[[speed * 0.25 * t, 0.0], [5.0, 5.0]]])


def test_scores_compare_with_the_prediction_made_k_steps_ago():
    pipe = UncertaintyPipeline(1, 2, ConstantVelocityPredictor(), 0.25)
    ids = np.array([[7, 8]])
    mask = np.array([[True, False]])
    for t in range(8):
        est = pipe.update(walker(t), ids, mask)
        if t == 0:
            assert not est.score_valid.any()
            np.testing.assert_allclose(est.radii[0, 0], INIT)
        # horizon k is scored once the track is older than k steps
        np.testing.assert_array_equal(est.score_valid[0, 0], np.arange(1, 6) <= t)
        assert not est.score_valid[0, 1].any() and not est.mask[0, 1]
        if t >= 1:
            # predictions made at age 1 stood still: error k * 0.25 after k steps; later ones are exact
            expected = np.where(np.arange(1, 6) == t, 0.25 * np.arange(1, 6), 0.0)
            np.testing.assert_allclose(est.scores[0, 0][est.score_valid[0, 0]], expected[: min(t, 5)], atol=1e-12)
    np.testing.assert_allclose(est.predictions[0, 0, :, 0], 0.25 * (7 + np.arange(1, 6)))
    assert np.all(est.predictions[0, 1] == 0) and np.all(est.radii[0, 1] == 0)


def test_leaving_view_and_new_identity_restart_the_track():
    pipe = UncertaintyPipeline(1, 2, ConstantVelocityPredictor(), 0.25)
    ids = np.array([[1, 2]])
    both = np.array([[True, True]])
    for t in range(10):
        est = pipe.update(walker(t), ids, both)
    assert not np.allclose(est.radii[0, 0], INIT)  # adapted (errors are zero: radii shrink)
    # slot 0 leaves view for one step, slot 1 gets a new person
    pipe.update(walker(10), np.array([[1, 3]]), np.array([[False, True]]))
    assert pipe.age[0, 0] == 0 and pipe.age[0, 1] == 1
    est = pipe.update(walker(11), np.array([[1, 3]]), both)
    assert pipe.age[0, 0] == 1 and pipe.age[0, 1] == 2
    np.testing.assert_allclose(est.radii[0, 0], INIT)  # back in view: a new track
    assert not est.score_valid[0, 0].any()
    assert est.score_valid[0, 1, 0] and not est.score_valid[0, 1, 1]
    # the new track predicts from its own history only: stand still at first sight
    np.testing.assert_allclose(est.predictions[0, 0], np.tile(walker(11)[0, 0], (5, 1)))


def test_reset_forgets_environments():
    pipe = UncertaintyPipeline(2, 1, ConstantVelocityPredictor(), 0.25)
    for t in range(6):
        pipe.update(np.full((2, 1, 2), 0.1 * t), np.zeros((2, 1), int), np.ones((2, 1), bool))
    pipe.reset([1])
    assert pipe.age[1, 0] == 0 and pipe.age[0, 0] == 6
    np.testing.assert_allclose(pipe.dtaci.experts[1], np.tile(INIT[:, None], (1, 3)))


def test_coverage_probability_and_summaries():
    pipe = UncertaintyPipeline(1, 1, ConstantVelocityPredictor(), 0.25, dtaci=DtACIConfig(summary="max"))
    rng = np.random.default_rng(0)
    pos = np.zeros((1, 1, 2))
    for t in range(30):
        pos = pos + rng.normal(0, 0.1, (1, 1, 2))
        est = pipe.update(pos, np.zeros((1, 1), int), np.ones((1, 1), bool))
        assert np.all((0 <= est.covered_prob) & (est.covered_prob <= 1))
        np.testing.assert_allclose(est.radii[0, 0], np.maximum(pipe.dtaci.experts[0].max(-1), 0))


def test_bad_configuration():
    with pytest.raises(ValueError, match="horizon"):
        UncertaintyPipeline(1, 1, ConstantVelocityPredictor(horizon=3), 0.25)
    with pytest.raises(ValueError, match="history_len"):
        UncertaintyPipeline(1, 1, ConstantVelocityPredictor(), 0.25, history_len=1)
    pipe = UncertaintyPipeline(1, 2, ConstantVelocityPredictor(), 0.25)
    with pytest.raises(ValueError, match="update expects"):
        pipe.update(np.zeros((1, 3, 2)), np.zeros((1, 3), int), np.ones((1, 3), bool))


def test_authors_preset_clips_samples_and_keeps_streams_across_gaps():
    from conformal import DtACIConfig

    authors = DtACIConfig.preset("authors")
    assert (authors.loss, authors.summary, authors.clip, authors.keep_across_gaps) == ("paper", "sample", 1.0, True)
    with pytest.raises(ValueError, match="preset"):
        DtACIConfig.preset("mine")

    def run(config, gap, steps=24):
        p = UncertaintyPipeline(1, 1, ConstantVelocityPredictor(), 0.25, dtaci=config, seed=0)
        pos, ids = np.zeros((1, 1, 2)), np.array([[5]])
        for t in range(steps):  # a person walking with a 2 m jitter: big errors, growing radii
            seen = not (gap and 20 <= t < 23)
            pos = pos + [[[0.2, 2.0 * (-1) ** t]]]
            est = p.update(pos, ids, np.array([[seen]]))
        return est.radii[0, 0], p

    kept, _ = run(DtACIConfig(keep_across_gaps=True), gap=True)
    reset, _ = run(DtACIConfig(), gap=True)
    np.testing.assert_allclose(reset, DtACIConfig().init)  # back in view at t = 23: restarted ...
    assert (kept > reset + 0.5).all()  # ... while the kept streams remember the person's big errors
    clipped, _ = run(DtACIConfig(clip=1.0), gap=False, steps=40)
    assert clipped.max() <= 1.0 and run(DtACIConfig(), gap=False, steps=40)[0].max() > 1.0


def test_truth_predictor_returns_what_it_was_shown_and_holds_a_replaced_slot():
    from conformal import History, TruthPredictor

    B, H, S = 2, 3, 6
    rng = np.random.default_rng(0)
    now = rng.normal(size=(B, H, 2))
    future = rng.normal(size=(B, S, H, 2))
    same = np.ones((B, S, H), dtype=bool)
    same[0, 2, 1] = False  # slot 1 of env 0 holds someone new from step 3 (and back at step 5: still someone else)
    same[1, 0, 2] = False  # slot 2 of env 1 from step 1
    history = History(np.repeat(now[:, :, None], 4, axis=2), np.ones((B, H, 4), dtype=bool), 0.25)
    predictor = TruthPredictor()
    predictor.show(future, same)
    predicted = predictor.predict(history)
    assert predicted.shape == (B, H, 5, 2)
    np.testing.assert_array_equal(predicted[1, :2], future[1, :5, :2].transpose(1, 0, 2))
    np.testing.assert_array_equal(predicted[0, 1, :2], future[0, :2, 1])
    np.testing.assert_array_equal(predicted[0, 1, 2:], np.repeat(future[0, 1:2, 1], 3, axis=0))  # held at step 2
    np.testing.assert_array_equal(predicted[1, 2], np.repeat(now[1, 2][None], 5, axis=0))  # held where seen now
    with pytest.raises(RuntimeError, match="before show"):
        predictor.predict(history)  # each showing is used once
    with pytest.raises(ValueError, match="at least 5 future steps"):
        predictor.show(future[:, :4], same[:, :4])
    predictor.show(future[:1], same[:1])
    with pytest.raises(ValueError, match="1 environments x 3 slots, the history 2 x 3"):
        predictor.predict(history)
