"""Serial against parallel (numba threads) builds of the ORCA and DtACI kernels, by batch size.

Prints the time of one call of each build for several batch sizes and the smallest batch at which the
threads win, beside the thresholds the library uses (``sim.orca.PARALLEL_MIN_ENVS``,
``conformal.dtaci.PARALLEL_MIN_STREAMS``, both environment settings). Run it on the machine that will
train or evaluate, loaded as it will be: ``python benchmarks/bench_kernels.py [--repeats 30]``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numba
import numpy as np
from targets import Targets, add_check_flag  # benchmarks/ is the script's directory

from conformal import dtaci
from sim import orca
from sim.config import WorldConfig
from sim.world import CrowdWorld, episode_seed

BATCHES = (8, 32, 128, 512)


def best_time(call, repeats: int) -> float:
    call()
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return best


def orca_times(B: int, repeats: int) -> tuple[float, float]:
    world = CrowdWorld(WorldConfig(), B)
    world.reset([episode_seed(0, b) for b in range(B)])
    saved, out = orca.PARALLEL_MIN_ENVS, []
    for threshold in (10**9, 1):  # serial, then parallel
        orca.PARALLEL_MIN_ENVS = threshold
        out.append(best_time(lambda: world.human_policy.velocities(world), repeats))
    orca.PARALLEL_MIN_ENVS = saved
    return out[0], out[1]


def dtaci_times(B: int, repeats: int) -> tuple[float, float]:
    streams = B * 20
    rng = np.random.default_rng(0)
    d = dtaci.DtACI(streams, 5)
    scores = rng.exponential(0.2, (streams, 5))
    saved, out = dtaci.PARALLEL_MIN_STREAMS, []
    for threshold in (10**9, 1):
        dtaci.PARALLEL_MIN_STREAMS = threshold
        out.append(best_time(lambda: d.update(scores), repeats))
    dtaci.PARALLEL_MIN_STREAMS = saved
    return out[0], out[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    add_check_flag(parser)
    args = parser.parse_args()
    print(f"numba threads: {numba.get_num_threads()}")
    targets = Targets()
    for name, timer, unit, threshold in (
        ("ORCA", orca_times, "envs", orca.PARALLEL_MIN_ENVS),
        ("DtACI", dtaci_times, "streams", dtaci.PARALLEL_MIN_STREAMS),
    ):
        crossover = None
        for B in BATCHES:
            serial, parallel = timer(B, args.repeats)
            size = B if name == "ORCA" else B * 20
            print(
                f"{name:5s} {size:6d} {unit}: serial {serial * 1e3:8.3f} ms  parallel {parallel * 1e3:8.3f} ms  "
                f"({serial / parallel:.2f}x)"
            )
            if crossover is None and parallel < serial:
                crossover = size
            chosen = parallel if size >= threshold else serial
            targets.at_most(
                f"{name} at {size} {unit}: chosen build / faster build", chosen / min(serial, parallel), 1.25, "x"
            )
        print(f"{name}: threads first win at {crossover or 'no batch measured'} {unit}; library threshold {threshold}")
    return targets.report(args.check)


if __name__ == "__main__":
    sys.exit(main())
