"""Why ``evaluate`` runs a learned policy one scene per call: what a batched call would gain, and when a
scene's numbers would depend on the scenes that share its call.

For the shipped policy network and the shipped GST model, on one torch thread (as ``evaluate`` runs them),
it draws 64 scenes, runs them in one call (the reference), then in chunks of B scenes, and counts the
scenes whose outputs differ, in any bit, from the reference; beside it, the time of the 64/B calls against
the one. Were a scene's numbers to depend on what shares its call, an episode's record would depend on
``--workers`` and ``--batch-size``, which the harness promises it does not.

    python benchmarks/bench_batch_invariance.py [--batches 1 2 3 4 8 32] [--people 3 8 20] [--trials 5]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np
import torch

from conformal.gst import GSTPredictor
from rl.policy import LoadedPolicy, shipped_policy

SCENES = 64
"""Scenes of the reference call."""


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
    """Scenes whose outputs in chunks of B differ from their outputs in one call of all, and the time of each."""

    differing: int = 0
    scenes: int = 0
    chunked_s: float = 0.0
    one_call_s: float = 0.0

    def add(self, call, inputs: tuple[torch.Tensor, ...], B: int, rng: np.random.Generator) -> None:
        """``call(*inputs)`` gives a tuple of outputs, each with the scene on axis 0, as every input has.
        The chunks take the scenes in a random order, so a scene's place in its call changes too."""
        order = torch.from_numpy(rng.permutation(SCENES))
        chunks = [order[i : i + B] for i in range(0, SCENES, B)]
        take = lambda rows: tuple(x[rows] for x in inputs)  # noqa: E731
        with torch.inference_mode():
            reference = call(*inputs)
            for rows in chunks:
                outputs = call(*take(rows))
                same = torch.ones(len(rows), dtype=torch.bool)
                for out, ref in zip(outputs, reference, strict=True):
                    same &= (out == ref[rows]).flatten(1).all(1)
                self.differing += int((~same).sum())
            self.scenes += SCENES
            self.chunked_s += _timed(lambda: [call(*take(rows)) for rows in chunks])
            self.one_call_s += _timed(lambda: call(*inputs))

    def row(self, name: str, B: int) -> str:
        chunked, one = 1e3 * self.chunked_s, 1e3 * self.one_call_s
        rows = f"{self.differing}/{self.scenes}"
        return f"{name:<22} {B:>3} {rows:>15} {chunked:>12.2f} {one:>11.2f} {chunked / one:>8.1f}x"


def policy_tally(net, B: int, trials: int, rng: np.random.Generator) -> Tally:
    """One step of the policy (action mean and GRU state) for scenes of 20 human slots."""
    F = net.human_mlp[0].in_features

    def step(humans, mask, robot, state):  # scene on axis 0 of every input and output
        mean, _, final = net(humans[None], mask[None], robot[None], state, torch.zeros(1, len(robot), dtype=bool))
        return mean[0], final

    tally = Tally()
    for _ in range(trials):
        humans = torch.from_numpy(rng.normal(size=(SCENES, 20, F)).astype(np.float32))
        mask = torch.from_numpy(rng.random((SCENES, 20)) < 0.5)
        mask[:, 0] = True
        robot = torch.from_numpy(rng.normal(size=(SCENES, 9)).astype(np.float32))
        state = torch.from_numpy(rng.normal(size=(SCENES, net.config.gru_hidden)).astype(np.float32))
        tally.add(step, (humans, mask, robot, state), B, rng)
    return tally


def gst_tally(gst: GSTPredictor, B: int, people: int, trials: int, rng: np.random.Generator) -> Tally:
    """GST's call on scenes of ``people`` people each, over its observed window."""
    T = gst.model.cfg.obs_len
    tally = Tally()
    for _ in range(trials):
        pos = torch.from_numpy((3 * rng.normal(size=(SCENES, people, T, 2))).astype(np.float32))
        valid = torch.from_numpy(rng.random((SCENES, people, T)) < 0.8)
        valid[:, :, -1] = True
        tally.add(lambda p, v: (gst._run(p, v),), (pos, valid), B, rng)
    return tally


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 2, 3, 4, 8, 32], help="scenes per chunk")
    parser.add_argument("--people", type=int, nargs="+", default=[3, 8, 20], help="GST scenes' sizes")
    parser.add_argument("--trials", type=int, default=5, help="draws of 64 scenes per row")
    parser.add_argument("--policy", default="ours-gst-bc", help="shipped learned method whose network to use")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    net = LoadedPolicy.load(shipped_policy(args.policy)).net
    gst = GSTPredictor.pretrained()
    print(f"{SCENES} scenes in chunks of B against one call of all {SCENES}; times summed over {args.trials} draws")
    print(f"{'model':<22} {'B':>3} {'rows differing':>15} {'chunks ms':>12} {'one call ms':>11} {'ratio':>9}")
    for B in args.batches:
        print(policy_tally(net, B, args.trials, rng).row(args.policy, B))
    for people in args.people:
        for B in args.batches:
            print(gst_tally(gst, B, people, args.trials, rng).row(f"gst, {people} people", B))


if __name__ == "__main__":
    main()
