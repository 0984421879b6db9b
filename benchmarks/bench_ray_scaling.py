"""Evaluation throughput on Ray against the number of workers, beside the ideal line and the local back end.

Each point is a fresh local Ray instance with that many CPUs (local processes standing in for machines);
the local back end runs the same episodes with the same number of worker processes in the same run, so the
ratio shows what Ray's scheduling costs. Writes the JSON and figure the results page shows.

    python benchmarks/bench_ray_scaling.py [--workers 1 2] [--episodes 96] [--rounds 3] [--out docs/img]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from targets import Targets, add_check_flag  # benchmarks/ is the script's directory

from harness.ray_backend import measure_scaling
from harness.records import write_atomic
from harness.report import plot_scaling
from harness.runner import Job, Outputs, run_jobs
from sim.scenario import get_scenario


def local_rate(workers: int, method: str, scenario: str, episodes: int) -> float:
    world = get_scenario(scenario)
    run_jobs([Job(method, world, tuple((1, e) for e in range(workers)))], Outputs(), workers=workers)  # warm
    job = Job(method, world, tuple((0, e) for e in range(episodes)))
    start = time.perf_counter()
    run_jobs([job], Outputs(), workers=workers, batch_size=max(1, episodes // (4 * workers)))
    return episodes / (time.perf_counter() - start)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    p.add_argument("--episodes", type=int, default=96, help="timed episodes per point (default 96)")
    p.add_argument("--rounds", type=int, default=3, help="Ray timings per point, their median kept (default 3)")
    p.add_argument("--method", default="mpc", help="method evaluated (default mpc)")
    p.add_argument("--scenario", default="default", help="scenario (default default)")
    p.add_argument("--out", type=Path, default=None, help="write ray_scaling.json and ray_scaling.png here")
    add_check_flag(p)
    args = p.parse_args()
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    scaling = measure_scaling(args.workers, args.method, args.scenario, args.episodes, rounds=args.rounds)
    rates = {int(w): r for w, r in scaling["episodes_per_s"].items()}
    first = min(rates)
    targets = Targets()
    print(
        f"{args.method} on {args.scenario}, {args.episodes} episodes per point, median of {args.rounds} Ray "
        f"timings, {scaling['cpus']} CPUs"
    )
    print(f"{'workers':>7} {'ray eps/s':>10} {'local eps/s':>12} {'ray/local':>10} {'ideal':>7} {'efficiency':>10}")
    for w in sorted(rates):
        local = local_rate(w, args.method, args.scenario, args.episodes)
        ideal = rates[first] * w / first
        ratio, efficiency = rates[w] / local, rates[w] / ideal
        print(f"{w:>7} {rates[w]:>10.2f} {local:>12.2f} {ratio:>10.2f} {ideal:>7.2f} {efficiency:>10.0%}")
        scaling.setdefault("local_episodes_per_s", {})[str(w)] = local
        targets.at_least(f"ray/local at {w} workers", rates[w] / local, 0.8)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_atomic(args.out / "ray_scaling.json", json.dumps(scaling, indent=2) + "\n")
        plot_scaling(scaling, args.out / "ray_scaling.png")
    return targets.report(args.check)


if __name__ == "__main__":
    sys.exit(main())
