"""End-to-end training throughput of the learner, beside the time of its parts.

For the CPU preset with the CV predictor (with and without the Lagrangian: plain PPO skips the cost critic's
update), the CPU preset with GST, the wide preset (the CPU one twice as wide) and the paper preset (128 envs x
30 steps, 5 epochs), it runs a few PPO-Lagrangian iterations and prints environment steps per second including
the updates, and the seconds per iteration spent in the world's step, the uncertainty pipeline (predictor +
DtACI + tokens), the rollout's network forwards and the update. The reference is CrowdNav++'s reported
training speed (about 204 env-steps/s on a desktop with a GPU, its shipped progress logs). ``cv-in-turn`` and
``gst-in-turn`` are the same runs with everything in turn (on one torch thread training runs the cost critic's
update beside the policy's, and GST's scene groups side by side: the same numbers); the ratio to
them is what that gains.

    python benchmarks/bench_train.py [--iterations 3] [--threads 1] [--check]
        [--presets cv cv-in-turn plain gst gst-in-turn wide paper]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import torch
from targets import Targets, add_check_flag  # benchmarks/ is the script's directory

from rl.config import TrainConfig
from rl.ppo_lag import Trainer

CROWDNAVPP_SPS = 204.0


class Timed:
    """Wraps a callable and sums its wall time."""

    def __init__(self, fn):
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def measure(config: TrainConfig, iterations: int, out, in_turn: bool = False) -> dict[str, float]:
    trainer = Trainer(config, out, log=lambda line: None)
    env = trainer.env
    if in_turn:
        trainer.cost_critic_side_by_side = False
        if hasattr(env.predictor, "side_by_side"):  # GST's (a predictor of this run's own)
            env.predictor.side_by_side = False
    world_step = Timed(env.world.step)
    env.world.step = world_step
    observe = Timed(env._observe)
    env._observe = observe
    policy_forward = Timed(trainer.policy.forward)
    critic_forward = Timed(trainer.cost_critic.forward)
    trainer.rollout()  # warm-up: numba compilation, allocator
    trainer.update(trainer.rollout())
    for timer in (world_step, observe, policy_forward, critic_forward):
        timer.seconds = 0.0
    trainer.policy.forward, trainer.cost_critic.forward = policy_forward, critic_forward
    rollout = update = 0.0
    for _ in range(iterations):
        start = time.perf_counter()
        buf = trainer.rollout()
        rollout += time.perf_counter() - start
        kept = policy_forward.seconds, critic_forward.seconds  # the update's forwards are not the rollout's
        start = time.perf_counter()
        trainer.update(buf)
        update += time.perf_counter() - start
        policy_forward.seconds, critic_forward.seconds = kept
    steps = iterations * config.batch_size
    return {
        "sps": steps / (rollout + update),
        "env": world_step.seconds / iterations,
        "pipeline": observe.seconds / iterations,
        "forward": (policy_forward.seconds + critic_forward.seconds) / iterations,
        "rollout": rollout / iterations,
        "update": update / iterations,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (numba follows)")
    parser.add_argument(
        "--presets",
        nargs="+",
        choices=("cv", "cv-in-turn", "plain", "gst", "gst-in-turn", "wide", "paper"),
        default=["cv", "cv-in-turn", "plain", "gst", "gst-in-turn", "wide", "paper"],
        help="which to measure (default all; the paper preset takes minutes)",
    )
    add_check_flag(parser)
    args = parser.parse_args()
    import tempfile

    base = TrainConfig(eval_every=0, checkpoint_minutes=1e9, torch_threads=args.threads)
    gst = dataclasses.replace(base, env=dataclasses.replace(base.env, predictor="gst"))
    presets = {  # name: (label, (config, everything in turn))
        "cv": ("cpu preset, CV", (base, False)),
        "cv-in-turn": ("  CV in turn", (base, True)),
        "plain": ("cpu preset, no λ", (dataclasses.replace(base, lagrangian=False), False)),  # the ablations
        "gst": ("cpu preset, GST", (gst, False)),
        "gst-in-turn": ("  GST in turn", (gst, True)),
        "wide": ("wide preset, CV", (dataclasses.replace(base, network="wide"), False)),
        "paper": (
            "paper preset, CV",
            (dataclasses.replace(base, network="paper", minibatches=32, clip=0.08, lr=3e-5, cost_lr=1.5e-5), False),
        ),
    }
    variants = dict(presets[key] for key in args.presets)
    print(
        f"torch {torch.__version__}, {args.threads} threads; {base.num_envs} envs x {base.num_steps} steps, "
        f"{base.epochs} epochs per iteration"
    )
    results = {}
    with tempfile.TemporaryDirectory() as out:
        for name, (config, in_turn) in variants.items():
            r = measure(config, args.iterations, out, in_turn)
            results[name] = r
            print(
                f"{name:18s} {r['sps']:7.0f} env-steps/s  ({r['sps'] / CROWDNAVPP_SPS:4.1f}x CrowdNav++'s "
                f"{CROWDNAVPP_SPS:.0f}) | per iteration: env {r['env']:.2f} s, pipeline {r['pipeline']:.2f} s, "
                f"rollout forwards {r['forward']:.2f} s (rollout {r['rollout']:.2f} s), update {r['update']:.2f} s"
            )
    for side, turn in (("cpu preset, CV", "  CV in turn"), ("cpu preset, GST", "  GST in turn")):
        if side in results and turn in results:
            a, b = results[side], results[turn]
            print(
                f"{side}, side by side against in turn: {a['sps'] / b['sps']:.2f}x end to end (update "
                f"{a['update']:.2f} s against {b['update']:.2f}, pipeline {a['pipeline']:.2f} s against "
                f"{b['pipeline']:.2f})"
            )
    targets = Targets()
    if "cpu preset, CV" in results:
        targets.at_least("cpu preset, CV, end to end", results["cpu preset, CV"]["sps"], 1000, " env-steps/s")
    return targets.report(args.check)


if __name__ == "__main__":
    sys.exit(main())
