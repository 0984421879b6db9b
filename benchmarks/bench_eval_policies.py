"""Evaluation throughput of learned policies: ``evaluate --batch-policies`` against the default one-scene calls.

For each method it runs the same episodes of one scenario in one process (``harness.runner.run_jobs``, one
worker, batches of ``--batch-size``) both ways and prints episodes per second and the ratio, beside the share
of episodes whose outcome and length agree (the two paths differ in the last bits, so some episodes part ways).

    python benchmarks/bench_eval_policies.py [--methods ours-gst-bc ours-cv-bc ours-gst-bc+fallback]
        [--episodes 64] [--scenario default] [--batch-size 32]
"""

from __future__ import annotations

import argparse
import time

from harness.runner import Job, Outputs, run_jobs
from sim.scenario import get_scenario


def episodes_per_second(method: str, scenario, episodes: int, batch_size: int, batch_policies: bool):
    """(episodes/s, records by episode) of one method's episodes."""
    options = {"batch_policies": True} if batch_policies else {}
    job = Job(method, scenario, tuple((0, e) for e in range(episodes)), options)
    records = {}
    start = time.perf_counter()
    run_jobs([job], Outputs(), workers=1, batch_size=batch_size, on_record=lambda r: records.update({r["episode"]: r}))
    return episodes / (time.perf_counter() - start), records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=["ours-gst-bc", "ours-cv-bc", "ours-gst-bc+fallback"])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--batch-size", type=int, default=32)
    args = parser.parse_args()
    scenario = get_scenario(args.scenario)
    for method in args.methods:  # load the policy (and GST, and its trace) before timing
        episodes_per_second(method, scenario, 1, 1, False)
    print(f"{args.episodes} episodes of {args.scenario}, batches of {args.batch_size}, one process")
    print(f"{'method':<24} {'one scene eps/s':>16} {'batched eps/s':>14} {'ratio':>7} {'same outcome, steps':>20}")
    for method in args.methods:
        single, single_records = episodes_per_second(method, scenario, args.episodes, args.batch_size, False)
        batched, batched_records = episodes_per_second(method, scenario, args.episodes, args.batch_size, True)
        same = sum(
            (a["outcome"], a["steps"]) == (batched_records[e]["outcome"], batched_records[e]["steps"])
            for e, a in single_records.items()
        )
        print(
            f"{method:<24} {single:>16.2f} {batched:>14.2f} {batched / single:>6.1f}x "
            f"{f'{same}/{len(single_records)}':>20}"
        )


if __name__ == "__main__":
    main()
