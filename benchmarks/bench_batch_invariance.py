"""Why ``evaluate`` runs a learned policy one scene per call: what a batched call would gain, and what it
would cost in reproducibility.

For the shipped policy network and the shipped GST model, on one torch thread (as ``evaluate`` runs them),
it times B one-scene calls against one call on all B scenes and counts the scenes whose outputs differ, in
any bit, between the two. A scene's numbers that depend on which other scenes share its call would make an
episode's record depend on ``--workers`` and ``--batch-size``, which the harness promises it does not.

    python benchmarks/bench_batch_invariance.py [--batches 2 8 32] [--trials 10] [--policy ours-gst-bc]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np
import torch

from conformal.gst import GSTPredictor
from rl.policy import LoadedPolicy, shipped_policy


def _timed(fn, repeats: int = 3) -> float:
    """Best wall time of ``repeats`` calls (s)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


@dataclass
class Tally:
    """Scenes whose outputs differ between the batched call and their own, and the time of each way."""

    differing: int = 0
    scenes: int = 0
    one_by_one_s: float = 0.0
    batched_s: float = 0.0

    def add(self, call, inputs: tuple[torch.Tensor, ...], B: int) -> None:
        """``call(*inputs)`` gives a tuple of outputs, each with the scene on axis 0, as every input has."""
        scene = lambda b: tuple(x[b : b + 1] for x in inputs)  # noqa: E731
        with torch.inference_mode():
            together = call(*inputs)
            for b in range(B):
                alone = call(*scene(b))
                self.differing += int(not all(torch.equal(a[0], t[b]) for a, t in zip(alone, together, strict=True)))
            self.scenes += B
            self.one_by_one_s += _timed(lambda: [call(*scene(b)) for b in range(B)])
            self.batched_s += _timed(lambda: call(*inputs))

    def row(self, name: str, B: int, trials: int) -> str:
        one, batched = 1e3 * self.one_by_one_s / trials, 1e3 * self.batched_s / trials
        rows = f"{self.differing}/{self.scenes}"
        return f"{name:<22} {B:>3} {rows:>15} {one:>11.2f} {batched:>10.2f} {one / batched:>8.1f}x"


def policy_tally(net, B: int, trials: int, rng: np.random.Generator) -> Tally:
    """One step of the policy (action mean and GRU state) for B scenes of 20 human slots."""
    F = net.human_mlp[0].in_features

    def step(humans, mask, robot, state):  # scene on axis 0 of every input and output
        mean, _, final = net(humans[None], mask[None], robot[None], state, torch.zeros(1, len(robot), dtype=bool))
        return mean[0], final

    tally = Tally()
    for _ in range(trials):
        humans = torch.from_numpy(rng.normal(size=(B, 20, F)).astype(np.float32))
        mask = torch.from_numpy(rng.random((B, 20)) < 0.5)
        mask[:, 0] = True
        robot = torch.from_numpy(rng.normal(size=(B, 9)).astype(np.float32))
        state = torch.from_numpy(rng.normal(size=(B, net.config.gru_hidden)).astype(np.float32))
        tally.add(step, (humans, mask, robot, state), B)
    return tally


def gst_tally(gst: GSTPredictor, B: int, people: int, trials: int, rng: np.random.Generator) -> Tally:
    """GST's call on B scenes of ``people`` people each, over its observed window."""
    T = gst.model.cfg.obs_len
    tally = Tally()
    for _ in range(trials):
        pos = torch.from_numpy((3 * rng.normal(size=(B, people, T, 2))).astype(np.float32))
        valid = torch.from_numpy(rng.random((B, people, T)) < 0.8)
        valid[:, :, -1] = True
        tally.add(lambda p, v: (gst._run(p, v),), (pos, valid), B)
    return tally


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[2, 8, 32])
    parser.add_argument("--people", type=int, nargs="+", default=[3, 8, 20], help="GST scenes' sizes")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--policy", default="ours-gst-bc", help="shipped learned method whose network to use")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    net = LoadedPolicy.load(shipped_policy(args.policy)).net
    gst = GSTPredictor.pretrained()
    print(f"{'model':<22} {'B':>3} {'rows differing':>15} {'B calls ms':>11} {'1 call ms':>10} {'speed-up':>9}")
    for B in args.batches:
        print(policy_tally(net, B, args.trials, rng).row(args.policy, B, args.trials))
    for people in args.people:
        for B in args.batches:
            print(gst_tally(gst, B, people, args.trials, rng).row(f"gst, {people} people", B, args.trials))


if __name__ == "__main__":
    main()
