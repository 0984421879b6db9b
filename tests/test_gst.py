"""GST: model shapes and masking, the loss, a short training run, and the shipped weights."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch  # a dev dependency: the GST tests must not be skipped silently

from conformal import ConstantVelocityPredictor, History, UncertaintyPipeline
from conformal.gst import DEFAULT_WEIGHTS, GSTConfig, GSTPredictor, GumbelSocialTransformer, gaussian_nll
from conformal.gst.train import TrainConfig, train
from harness.gst_data import collect, save_npz, track_numbers, windows
from harness.gst_eval import displacement_errors
from sim.scenario import get_scenario


def scene(S=3, N=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.cumsum(torch.randn(S, N, 5, 2, generator=g) * 0.2, dim=2)
    valid = torch.rand(S, N, 5, generator=g) > 0.2
    return pos, valid


@pytest.mark.parametrize("edge_heads", [0, 4])
def test_model_shapes_and_invisible_humans_do_not_matter(edge_heads):
    model = GumbelSocialTransformer(GSTConfig(edge_heads=edge_heads)).eval()
    pos, valid = scene()
    valid[:, -1, :] = False  # the last slot is never observed
    mean, log_std, corr, positions = model(pos, valid)
    assert mean.shape == (3, 6, 5, 2) and log_std.shape == (3, 6, 5, 2) and corr.shape == (3, 6, 5)
    assert positions.shape == (3, 6, 5, 2) and torch.isfinite(positions[:, :-1]).all()
    moved = pos.clone()
    moved[:, -1] += 100.0
    other = model(moved, valid)[3]
    torch.testing.assert_close(other[:, :-1], positions[:, :-1])


def test_constant_velocity_is_the_untrained_starting_point():
    model = GumbelSocialTransformer(GSTConfig())  # untrained: the heads start at zero
    pos = torch.zeros(1, 1, 5, 2)
    pos[0, 0, :, 0] = torch.arange(5) * 0.25
    positions = model(pos, torch.ones(1, 1, 5, dtype=torch.bool))[3]
    torch.testing.assert_close(positions[0, 0, :, 0], 1.0 + 0.25 * torch.arange(1, 6, dtype=torch.float32))


def test_gaussian_nll_matches_scipy():
    from scipy.stats import multivariate_normal

    mean, log_std, corr = torch.tensor([0.1, -0.2]), torch.tensor([np.log(0.5), np.log(0.3)]), torch.tensor(0.4)
    x = torch.tensor([0.3, 0.1])
    sx, sy = 0.5, 0.3
    cov = [[sx * sx, 0.4 * sx * sy], [0.4 * sx * sy, sy * sy]]
    expected = -multivariate_normal(mean.numpy(), cov).logpdf(x.numpy()) - np.log(2 * np.pi)
    assert float(gaussian_nll(mean, log_std, corr, x)) == pytest.approx(expected, rel=1e-5)


def test_track_numbers_split_on_reentry_and_identity_change():
    visible = np.array([[1, 1], [1, 1], [0, 1], [1, 1], [1, 1]], dtype=bool)
    ids = np.array([[0, 5], [0, 5], [0, 5], [0, 6], [0, 6]])
    tracks = track_numbers(visible, ids)
    assert tracks[0, 0] == tracks[1, 0] != tracks[3, 0] == tracks[4, 0] and tracks[2, 0] == -1
    assert tracks[2, 1] == tracks[0, 1] != tracks[3, 1]


def test_windows_respect_tracks():
    T, H = 14, 1
    pos = np.stack([np.arange(T + 1) * 0.25, np.zeros(T + 1)], axis=1)[:, None]
    visible = np.ones((T + 1, H), bool)
    visible[6] = False  # leaves view at step 6
    data = windows(pos, visible, np.zeros((T + 1, H), int))
    # the scene at t = 8: steps 4..5 belong to the earlier track, 6 unseen, 7..8 the current one
    t8 = [i for i in range(len(data["obs_pos"])) if np.isclose(data["obs_pos"][i, 0, -1, 0], 2.0)][0]
    np.testing.assert_array_equal(data["obs_valid"][t8, 0], [False, False, False, True, True])
    assert data["fut_valid"][t8, 0].all() and np.isclose(data["fut_pos"][t8, 0, -1, 0], 3.25)


def test_short_training_run_learns_and_resumes(tmp_path):
    scenario = get_scenario("default")
    for name, seed in (("train", 1), ("val", 2)):
        save_npz(tmp_path / f"{name}.npz", collect(scenario, 4, seed, stride=4), {"scenario": scenario.to_dict()})
    cfg = TrainConfig(
        train=str(tmp_path / "train.npz"),
        val=str(tmp_path / "val.npz"),
        run=str(tmp_path / "run"),
        epochs=2,
        batch_size=32,
    )
    first = train(cfg)
    assert (tmp_path / "run" / "checkpoint.pt").exists() and (tmp_path / "run" / "gst.pt").exists()
    assert first["history"][1]["train_nll"] < first["history"][0]["train_nll"]
    more = train(TrainConfig(**{**cfg.__dict__, "epochs": 3}))  # resumes after epoch 2
    assert [h["epoch"] for h in more["history"]] == [1, 2, 3]
    loaded = GSTPredictor.load(tmp_path / "run" / "gst.pt", dt=0.25)
    assert loaded.horizon == 5
    with pytest.raises(ValueError, match="dt"):
        GSTPredictor.load(tmp_path / "run" / "gst.pt", dt=0.1)


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no shipped weights")
def test_shipped_weights_beat_constant_velocity_in_distribution():
    gst = GSTPredictor.pretrained(dt=0.25)
    data = collect(get_scenario("default"), 16, seed=777)
    g_ade, _ = displacement_errors(gst, data, 0.25)
    c_ade, _ = displacement_errors(ConstantVelocityPredictor(), data, 0.25)
    assert len(g_ade) > 1000
    assert g_ade.mean() < 0.9 * c_ade.mean()


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no shipped weights")
def test_gst_runs_in_the_pipeline():
    gst = GSTPredictor.pretrained()
    pipe = UncertaintyPipeline(2, 4, gst, 0.25)
    pos = np.zeros((2, 4, 2))
    for t in range(7):
        pos[:, :, 0] = 0.25 * t
        pos[:, :, 1] = np.arange(4)
        est = pipe.update(pos.copy(), np.tile(np.arange(4), (2, 1)), np.ones((2, 4), bool))
    assert est.predictions.shape == (2, 4, 5, 2) and np.isfinite(est.predictions).all()
    np.testing.assert_allclose(est.predictions[:, :, -1, 0], 0.25 * 11, atol=0.2)  # walking straight on
    history = History(np.zeros((1, 2, 5, 2)), np.zeros((1, 2, 5), bool), 0.25)
    assert gst.predict(history).shape == (1, 2, 5, 2)


@pytest.mark.parametrize("buckets", [1, 3, 16])
def test_packing_seen_people_gives_the_full_scene_prediction(buckets):
    """predict() runs only people seen in the window, grouped by head count; tracked rows must match
    the model run on every slot of every scene."""
    gst = GSTPredictor.pretrained()
    gst.buckets, gst.min_bucket = buckets, 1
    rng = np.random.default_rng(3)
    S, N = 10, 20
    pos = np.cumsum(rng.normal(0, 0.2, (S, N, 5, 2)), axis=2) + rng.uniform(-5, 5, (S, N, 1, 2))
    valid = rng.random((S, N, 5)) < rng.uniform(0.0, 0.6, (S, 1, 1))  # scenes from empty to crowded
    valid[0] = False
    valid[1, 4, :-1] = True  # seen earlier, not now: still a neighbour in the early steps
    valid[1, 4, -1] = False
    with torch.inference_mode():
        full = gst.model(torch.as_tensor(pos, dtype=torch.float32), torch.as_tensor(valid))[3].numpy()
    packed = gst.predict(History(pos, valid, 0.25))
    tracked = valid[..., -1]
    assert packed.shape == (S, N, 5, 2) and np.isfinite(packed).all()
    np.testing.assert_allclose(packed[tracked], full[tracked], atol=2e-5)
    np.testing.assert_array_equal(packed[~valid.any(-1)], np.repeat(pos[:, :, -1:], 5, axis=2)[~valid.any(-1)])


def test_the_shipped_weights_give_the_recorded_predictions():
    """The shipped GST on a fixed input (4 scenes of 6 people, some unseen) gives the positions recorded in
    tests/data when its results were made (the same numbers the results page's GST cells were made with);
    a change to the model's arithmetic that moves a prediction shows here. The tolerance allows another
    machine's floating point, not a changed step."""
    recorded = np.load(Path(__file__).with_name("data") / "gst_reference.npz")
    predictor = GSTPredictor.load(DEFAULT_WEIGHTS)
    with torch.inference_mode():
        full = predictor.model(torch.as_tensor(recorded["pos"]), torch.as_tensor(recorded["valid"]))[3].numpy()
        alone = predictor._run(torch.as_tensor(recorded["pos"]), torch.as_tensor(recorded["valid"])).numpy()
    np.testing.assert_allclose(full, recorded["positions"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(alone, recorded["positions"], atol=1e-5, rtol=0)


def test_positions_alone_are_the_full_forward_positions_to_the_bit():
    """predict_positions() skips the spread heads; what it returns must be exactly forward()'s positions,
    for any scene count, crowd size or visibility."""
    model = GSTPredictor.load(DEFAULT_WEIGHTS).model
    rng = np.random.default_rng(11)
    for S, N in [(1, 1), (1, 20), (7, 13), (64, 20)]:
        pos = np.cumsum(rng.normal(0, 0.2, (S, N, 5, 2)), axis=2) + rng.uniform(-5, 5, (S, N, 1, 2))
        pos, valid = torch.as_tensor(pos, dtype=torch.float32), torch.as_tensor(rng.random((S, N, 5)) < 0.7)
        with torch.inference_mode():
            full, alone = model(pos, valid)[3], model.predict_positions(pos, valid)
        assert torch.equal(alone, full), f"{S} x {N}"


def test_the_traced_predictor_gives_the_eager_model_numbers_to_the_bit():
    """predict() runs a trace of the model made on its first call (here on one scene of two people); any
    later scene count or crowd size must give exactly the eager model's predictions."""
    eager, traced = GSTPredictor.load(DEFAULT_WEIGHTS), GSTPredictor.load(DEFAULT_WEIGHTS)
    eager.traced = False
    rng = np.random.default_rng(5)
    for S, N in [(1, 2), (1, 20), (7, 13), (32, 20)]:
        pos = np.cumsum(rng.normal(0, 0.2, (S, N, 5, 2)), axis=2) + rng.uniform(-5, 5, (S, N, 1, 2))
        valid = rng.random((S, N, 5)) < 0.7
        history = History(pos, valid, 0.25)
        np.testing.assert_array_equal(traced.predict(history), eager.predict(history), err_msg=f"{S} x {N}")
    from conformal.gst.predictor import _TRACES

    assert isinstance(_TRACES[traced.model], torch.jit.ScriptModule) and eager.model not in _TRACES
    assert GSTPredictor.pretrained().model is GSTPredictor.pretrained().model  # loaded once, traced once


def test_loading_the_weights_leaves_torch_s_random_numbers_alone():
    """A training run seeds torch, then builds its environment (loading GST the first time in a process)
    and its networks: the networks' initial weights must not depend on whether GST was loaded before."""
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    GSTPredictor.load(DEFAULT_WEIGHTS)
    assert torch.equal(torch.rand(3), expected)


def test_scene_groups_run_side_by_side_to_the_same_numbers(monkeypatch):
    """A training batch (128 scenes, 20 people, crowds from empty to full) runs in two groups; on one torch
    thread their calls run at once on a pool of two threads, and the predictions are exactly those of the
    calls in turn. With more torch threads, or in a forked process, the pool is not the parent's."""
    import common.threads
    import conformal.gst.predictor as gst_module

    rng = np.random.default_rng(4)
    S, N = 128, 20
    pos = np.cumsum(rng.normal(0, 0.2, (S, N, 5, 2)), axis=2) + rng.uniform(-5, 5, (S, N, 1, 2))
    history = History(pos, rng.random((S, N, 5)) < rng.uniform(0.0, 0.9, (S, 1, 1)), 0.25)
    in_turn, side_by_side = GSTPredictor.pretrained(), GSTPredictor.pretrained()
    in_turn.side_by_side = False
    pools = []
    real_pool = common.threads.one_thread_pool
    monkeypatch.setattr(gst_module, "one_thread_pool", lambda n: pools.append(n) or real_pool(n))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        expected = in_turn.predict(history)
        assert pools == []
        np.testing.assert_array_equal(side_by_side.predict(history), expected)
        assert pools == [2]
        torch.set_num_threads(2)
        side_by_side.predict(history)
        assert pools == [2]  # in turn, on torch's threads
    finally:
        torch.set_num_threads(before)
    first = real_pool(2)
    assert real_pool(2) is first
    monkeypatch.setattr(common.threads.os, "getpid", lambda: -1)
    assert real_pool(2) is not first


def test_fixed_shapes_give_a_scene_the_same_forecast_whatever_is_forecast_with_it():
    """With ``fixed_shapes`` (a batched evaluation's GST) a scene's predictions are exactly the same predicted
    alone, in a chunk of 3 or 5 scenes, or among 48, and match the full-scene model as the grouping does."""
    rng = np.random.default_rng(8)
    S, N = 48, 20
    pos = np.cumsum(rng.normal(0, 0.2, (S, N, 5, 2)), axis=2) + rng.uniform(-5, 5, (S, N, 1, 2))
    valid = rng.random((S, N, 5)) < rng.uniform(0.0, 0.9, (S, 1, 1))  # crowds from empty to full
    gst = GSTPredictor.pretrained()
    fixed = dataclasses.replace(gst, fixed_shapes=True)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)  # as evaluate runs it
        together = fixed.predict(History(pos, valid, 0.25))
        for chunk in (1, 3, 5):
            order = rng.permutation(S)
            for start in range(0, S, chunk):
                rows = order[start : start + chunk]
                alone = fixed.predict(History(pos[rows], valid[rows], 0.25))
                np.testing.assert_array_equal(alone, together[rows], err_msg=f"chunks of {chunk}")
        grouped = gst.predict(History(pos, valid, 0.25))
    finally:
        torch.set_num_threads(before)
    tracked = valid[..., -1]
    np.testing.assert_allclose(together[tracked], grouped[tracked], atol=2e-5)
    np.testing.assert_array_equal(together[~valid.any(-1)], grouped[~valid.any(-1)])


@pytest.mark.parametrize("trace_fails", [False, True])
def test_a_dropped_predictor_frees_its_model_and_its_trace(monkeypatch, trace_fails):
    """The trace cache must not keep a model alive once no predictor holds it, also where tracing is
    unavailable and the model runs as is (a cache value holding its own key would never be freed)."""
    import gc
    import weakref

    from conformal.gst import predictor as module

    def no_jit(*args, **kwargs):
        raise RuntimeError("torch.jit unavailable")

    if trace_fails:
        monkeypatch.setattr(torch.jit, "trace_module", no_jit)
    predictor = GSTPredictor.load(DEFAULT_WEIGHTS)
    pos = np.cumsum(np.full((1, 3, 5, 2), 0.1), axis=2)
    predictor.predict(History(pos, np.ones((1, 3, 5), bool), 0.25))
    assert predictor.model in module._TRACES
    model = weakref.ref(predictor.model)
    del predictor
    gc.collect()
    assert model() is None
