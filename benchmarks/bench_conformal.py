"""DtACI and uncertainty-pipeline timing.

Prints, in one run,
  - one DtACI update of 128 envs x 20 humans x 5 horizons x 3 experts, vectorized, next to the same
    update run stream by stream, as the authors' code does it (one small object per human and horizon,
    numpy over its 3 experts), and next to a scalar-Python loop over streams and experts; with ratios;
  - the uncertainty pipeline's time per batched step (tracking, scoring, DtACI, prediction) with the
    constant-velocity predictor and with GST (B = 128, H = 20), GST's packing beside the full scene;
  - the same on one scene (what an evaluated GST policy runs each step): the traced model beside the
    model run op by op;
  - one traced GST call on 64 scenes of 14 people (a training rollout's bucket): the positions alone, as
    the predictor asks for them, beside the full forward (with the spread heads that training reads), which
    gives the same positions.
Run: ``python benchmarks/bench_conformal.py [--repeats 20]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from targets import Targets, add_check_flag  # benchmarks/ is the script's directory

from conformal import ConstantVelocityPredictor, DtACI, UncertaintyPipeline
from sim.config import WorldConfig
from sim.world import CrowdWorld, episode_seed

ENVS, HUMANS, HORIZON = 128, 20, 5
GAMMAS, ALPHA, SIGMA, ETA = (0.05, 0.1, 0.2), 0.1, 1e-3, 2.72


def loop_update(experts: list, weights: list, scores: np.ndarray) -> None:
    """The DtACI update stream by stream, expert by expert (the reference)."""
    for s in range(len(experts)):
        for k in range(HORIZON):
            score = float(scores[s, k])
            d, w = experts[s][k], weights[s][k]
            tilted = []
            for m in range(len(GAMMAS)):
                miss = score - d[m]
                loss = (1 - ALPHA) * miss if miss > 0 else ALPHA * -miss
                tilted.append(w[m] * math.exp(-ETA * loss))
                d[m] -= GAMMAS[m] * (ALPHA - (1.0 if d[m] < score else 0.0))
            total = sum(tilted)
            for m in range(len(GAMMAS)):
                w[m] = (1 - SIGMA) * tilted[m] / total + SIGMA / len(GAMMAS)


class PerStreamDtACI:
    """One stream with numpy over its experts, the way the authors' DtACI class is written."""

    def __init__(self, init: float):
        self.gammas = np.array(GAMMAS)
        self.d = np.full(len(GAMMAS), init)
        self.w = np.full(len(GAMMAS), 1 / len(GAMMAS))

    def update(self, score: float) -> None:
        miss = score - self.d
        losses = np.where(miss > 0, (1 - ALPHA) * miss, -ALPHA * miss)
        self.d = self.d - self.gammas * (ALPHA - (self.d < score).astype(float))
        tilted = self.w * np.exp(-ETA * losses)
        self.w = (1 - SIGMA) * tilted / tilted.sum() + SIGMA / len(GAMMAS)


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def bench_dtaci(repeats: int) -> tuple[float, float, float]:
    streams = ENVS * HUMANS
    rng = np.random.default_rng(0)
    scores = np.abs(rng.normal(0, 0.2, (streams, HORIZON)))
    dtaci = DtACI(streams, HORIZON, alpha=ALPHA, gammas=GAMMAS, sigma=SIGMA, eta=ETA)
    objects = [[PerStreamDtACI(0.1 * (k + 1)) for k in range(HORIZON)] for _ in range(streams)]
    experts = [[[0.1 * (k + 1)] * 3 for k in range(HORIZON)] for _ in range(streams)]
    weights = [[[1 / 3] * 3 for _ in range(HORIZON)] for _ in range(streams)]

    def per_stream():
        for s, row in enumerate(objects):
            for k, stream in enumerate(row):
                stream.update(scores[s, k])

    dtaci.update(scores)  # compile
    vec = best_of(lambda: dtaci.update(scores), repeats)
    objs = best_of(per_stream, 2)
    loop = best_of(lambda: loop_update(experts, weights, scores), 2)
    return vec, objs, loop


def full_scene_prediction(gst, history):
    """The reference for GST's packing: the model run on all H slots of all B scenes."""
    import torch

    with torch.inference_mode():
        *_, positions = gst.model(
            torch.as_tensor(history.pos[:, :, -5:], dtype=torch.float32), torch.as_tensor(history.valid[:, :, -5:])
        )
    return positions.numpy().astype(np.float64)


def bench_pipeline(predictor, steps: int, envs: int = ENVS) -> float:
    world = CrowdWorld(WorldConfig(), envs)
    world.reset([episode_seed(0, e) for e in range(envs)])
    pipeline = UncertaintyPipeline(envs, HUMANS, predictor, 0.25)
    observations = []
    for _ in range(steps + 3):
        observations.append(world.observe())
        world.step(np.zeros((envs, 2)))
    for obs in observations[:3]:  # warm-up
        pipeline.update(obs.human_pos, obs.human_id, obs.human_mask)
    start = time.perf_counter()
    for obs in observations[3:]:
        pipeline.update(obs.human_pos, obs.human_id, obs.human_mask)
    return (time.perf_counter() - start) / steps


def bench_positions_alone(repeats: int) -> tuple[float, float]:
    """Seconds per traced GST call: positions alone, and the full forward (the reference)."""
    import torch

    from conformal.gst import GSTPredictor

    model = GSTPredictor.pretrained().model
    rng = np.random.default_rng(0)
    pos = torch.as_tensor(np.cumsum(rng.normal(0, 0.2, (64, 14, 5, 2)), axis=2) * 3, dtype=torch.float32)
    valid = torch.as_tensor(rng.random((64, 14, 5)) < 0.9)
    with torch.inference_mode(), torch.jit.optimized_execution(False):
        alone = torch.jit.trace_module(model, {"predict_positions": (pos, valid)}, check_trace=False)
        full = torch.jit.trace(model, (pos, valid), check_trace=False)
        assert torch.equal(alone.predict_positions(pos, valid), full(pos, valid)[-1])
        return (
            best_of(lambda: alone.predict_positions(pos, valid), repeats),
            best_of(lambda: full(pos, valid), repeats),
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--steps", type=int, default=30)
    add_check_flag(parser)
    args = parser.parse_args()
    vec, objs, loop = bench_dtaci(args.repeats)
    print(
        f"DtACI update, {ENVS} x {HUMANS} x {HORIZON} streams x 3 experts: vectorized {vec * 1e3:.3f} ms; "
        f"per-stream objects (numpy over experts) {objs * 1e3:.1f} ms, ratio {objs / vec:,.0f}x (target >= 100); "
        f"scalar-Python loop {loop * 1e3:.1f} ms, ratio {loop / vec:,.0f}x"
    )
    cv = bench_pipeline(ConstantVelocityPredictor(), args.steps)
    print(f"pipeline step (B={ENVS}, H={HUMANS}) with CV:  {cv * 1e3:.2f} ms")
    try:
        from conformal.gst import DEFAULT_WEIGHTS, GSTPredictor

        packed = GSTPredictor.pretrained()
        full = GSTPredictor.pretrained()
        full.predict = lambda history: full_scene_prediction(full, history)
        gst = bench_pipeline(packed, args.steps)
        gst_full = bench_pipeline(full, args.steps)
        print(
            f"pipeline step (B={ENVS}, H={HUMANS}) with GST: {gst * 1e3:.2f} ms (only people seen in the window, "
            f"scenes grouped by head count); every slot of every scene {gst_full * 1e3:.2f} ms, ratio "
            f"{gst_full / gst:.2f}x"
        )
        eager = GSTPredictor.load(DEFAULT_WEIGHTS)
        eager.traced = False
        one_traced = bench_pipeline(GSTPredictor.load(DEFAULT_WEIGHTS), args.steps, envs=1)
        one_eager = bench_pipeline(eager, args.steps, envs=1)
        print(
            f"pipeline step (B=1, H={HUMANS}, an evaluated policy's call) with GST: traced {one_traced * 1e3:.2f} ms; "
            f"the model run op by op {one_eager * 1e3:.2f} ms, ratio {one_eager / one_traced:.2f}x"
        )
        alone, forward = bench_positions_alone(args.repeats)
        print(
            f"GST call (64 scenes x 14 people, traced): positions alone {alone * 1e3:.2f} ms; the full forward "
            f"{forward * 1e3:.2f} ms, ratio {forward / alone:.2f}x (the same positions, checked)"
        )
    except (ImportError, FileNotFoundError) as err:
        print(f"GST skipped: {err}")
    targets = Targets()
    targets.at_least("DtACI vectorized vs per-stream objects", objs / vec, 100, "x")
    return targets.report(args.check)


if __name__ == "__main__":
    sys.exit(main())
