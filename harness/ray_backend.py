"""The same episode tasks on Ray: ``evaluate --backend ray [--address ADDR]``.

Every job is cut into chunks of ``chunk`` episodes; each chunk is one Ray task that runs
:func:`~harness.runner.run_job` on its episodes (one thread per task) and returns their records. A task
whose worker dies is run again by Ray (``max_retries``): an episode is fixed by its seed alone, so the rerun
gives the same records, and only a finished task's records are kept, so nothing is counted twice. The
driver appends records to ``episodes.jsonl`` as tasks finish; a killed driver loses only the tasks in
flight, and ``--resume`` submits what is missing. ``summary.json`` equals the local back end's for the same
seeds (tested).

Without ``--address`` a local Ray instance is started with ``--workers`` CPUs (and stopped at the end);
``--address auto`` or ``ray://host:10001`` joins a running cluster.
"""

from __future__ import annotations

import os
import statistics
from collections.abc import Callable

from common.stopping import init_ray_keeping_signals

from .runner import Job, Outputs, run_job

KILL_ONCE_ENV = "CROWDNAV_TEST_KILL_WORKER_ONCE"
"""Tests only: a file path; the first task to find it missing creates it and kills its own worker."""


def _run_chunk(job: Job, outputs: Outputs, batch_size: int) -> list[dict]:
    import numba

    from . import runner

    runner._single_threaded = True  # one task per CPU: each computes on one thread
    numba.set_num_threads(1)
    marker = os.environ.get(KILL_ONCE_ENV)
    if marker and not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)  # a lost worker, as when a machine goes away
    return list(run_job(job, outputs, batch_size))


def chunks(jobs: list[Job], size: int) -> list[Job]:
    """Every job's tasks in pieces of ``size`` episodes."""
    return [
        Job(job.method, job.scenario, job.tasks[i : i + size], job.method_options)
        for job in jobs
        for i in range(0, len(job.tasks), size)
    ]


def run_jobs_ray(
    jobs: list[Job],
    outputs: Outputs,
    workers: int = 1,
    batch_size: int = 32,
    on_record: Callable[[dict], None] = lambda r: None,
    stop: Callable[[], bool] = lambda: False,
    address: str | None = None,
    chunk: int = 16,
    max_retries: int = 3,
) -> None:
    """Run every job's episodes as Ray tasks, calling ``on_record`` here for each finished episode.

    Raises KeyboardInterrupt at a safe point once ``stop()`` is true (tasks in flight are cancelled)."""
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"address": address} if address else {"num_cpus": max(1, workers), "include_dashboard": False}
        init_ray_keeping_signals(
            ignore_reinit_error=True,
            runtime_env={
                "env_vars": {
                    k: v for k, v in os.environ.items() if k in (KILL_ONCE_ENV, "PYTHONPATH", "NUMBA_CACHE_DIR")
                }
            },
            **kwargs,
        )
    remote = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_run_chunk)
    pending = [remote.remote(piece, outputs, min(batch_size, chunk)) for piece in chunks(jobs, chunk)]
    try:
        while pending:
            if stop():
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise KeyboardInterrupt
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in done:
                for record in ray.get(ref):
                    on_record(record)
    finally:
        if started_here:
            ray.shutdown()


def measure_scaling(
    worker_counts: list[int],
    method: str = "mpc",
    scenario: str = "default",
    episodes: int = 96,
    seed: int = 0,
    rounds: int = 3,
) -> dict:
    """Episodes per second of ``method`` on a local Ray instance with each number of workers: the median of
    ``rounds`` timings per point, the worker counts taken in turn, forwards then backwards, so that a slow
    spell of a shared machine falls on several points rather than all of one (one round on this project's
    2-core machine moved the efficiency between 55 and 122 % from one run to the next).

    Each timing starts its own instance (not timed) and warms every worker with one episode (numba's
    cached kernels load, solvers build) before the timed run of ``episodes`` episodes.
    """
    import time

    import ray

    from sim.scenario import get_scenario

    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds!r}")
    world = get_scenario(scenario)

    def timed_rate(workers: int) -> float:
        init_ray_keeping_signals(num_cpus=workers, include_dashboard=False)
        try:
            warm = Job(method, world, tuple((seed + 1, e) for e in range(workers)))
            run_jobs_ray([warm], Outputs(), workers=workers, chunk=1)
            job = Job(method, world, tuple((seed, e) for e in range(episodes)))
            start = time.perf_counter()
            run_jobs_ray([job], Outputs(), workers=workers, chunk=max(1, episodes // (4 * workers)))
            return episodes / (time.perf_counter() - start)
        finally:
            ray.shutdown()

    timings: dict[str, list[float]] = {str(w): [] for w in worker_counts}
    for round_index in range(rounds):
        for workers in worker_counts if round_index % 2 == 0 else worker_counts[::-1]:
            timings[str(workers)].append(timed_rate(workers))
    return {
        "method": method,
        "scenario": scenario,
        "episodes": episodes,
        "cpus": os.cpu_count() or 1,
        "episodes_per_s": {w: statistics.median(r) for w, r in timings.items()},
        "episodes_per_s_rounds": timings,
    }
