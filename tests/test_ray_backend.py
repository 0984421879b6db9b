"""evaluate on Ray: the local back end's summary, a lost worker retried without duplicates, a killed driver
resumed without losses (a small local Ray instance)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from harness.cli import main
from harness.records import EpisodeLog

ARGS = ["--method", "orca", "--episodes", "6", "--seeds", "0", "1", "--quiet"]


@pytest.fixture(scope="module")
def local_summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    assert main(ARGS + ["--out", str(out)]) == 0
    return (out / "summary.json").read_text()


def test_ray_backend_gives_the_local_summary(tmp_path, local_summary):
    out = tmp_path / "ray"
    assert main(ARGS + ["--backend", "ray", "--workers", "2", "--out", str(out)]) == 0
    assert (out / "summary.json").read_text() == local_summary


def test_a_lost_worker_is_retried_without_duplicate_or_missing_episodes(tmp_path, local_summary, monkeypatch):
    from harness.ray_backend import KILL_ONCE_ENV

    marker = tmp_path / "killed-once"
    monkeypatch.setenv(KILL_ONCE_ENV, str(marker))
    out = tmp_path / "ray"
    assert main(ARGS + ["--backend", "ray", "--workers", "2", "--out", str(out)]) == 0
    assert marker.exists()  # a worker did die
    lines = (out / "episodes.jsonl").read_text().splitlines()
    keys = [(r["seed"], r["episode"]) for r in map(json.loads, lines)]
    assert len(keys) == len(set(keys)) == 12
    assert (out / "summary.json").read_text() == local_summary


def test_a_killed_driver_resumes_without_losing_episodes(tmp_path, wait_for_lines):
    out = tmp_path / "killed"
    args = [
        sys.executable,
        "-m",
        "harness.cli",
        "--method",
        "orca",
        "--episodes",
        "200",
        "--seeds",
        "0",
        "--backend",
        "ray",
        "--workers",
        "2",
        "--quiet",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        args,
        cwd=Path(__file__).parents[1],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    log = out / "episodes.jsonl"
    wait_for_lines(log, 16, timeout=240, poll=0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and the Ray processes it started
    proc.wait(timeout=60)
    kept = len(EpisodeLog.read(log))
    assert 16 <= kept < 200
    resumed = subprocess.run(args + ["--resume"], cwd=Path(__file__).parents[1], capture_output=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr.decode()[-2000:]
    final = EpisodeLog.read(log)
    assert len(final) == 200 and len({r["episode"] for r in final}) == 200


def test_sigterm_stops_a_ray_driver_cleanly_and_records_the_invocation(tmp_path, wait_for_lines):
    """ray.init installs a SIGTERM handler that kills the driver; evaluate's own must win (exit 130, the
    invocation's wall time in run.json), as on the local back end."""
    out = tmp_path / "stopped"
    args = [sys.executable, "-m", "harness.cli", "--method", "orca", "--episodes", "400", "--seeds", "0"]
    args += ["--backend", "ray", "--workers", "1", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(args, cwd=Path(__file__).parents[1], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    log = out / "episodes.jsonl"
    wait_for_lines(log, 16, timeout=240, poll=0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err.decode()[-2000:]
    invocations = json.loads((out / "run.json").read_text())["invocations"]
    assert [i.get("exit_status") for i in invocations] == [130] and invocations[0]["wall_s"] > 0
    assert invocations[0]["episodes_run"] == len(EpisodeLog.read(log)) < 400


def test_every_ray_start_keeps_the_callers_signal_handlers(monkeypatch):
    """Both Ray starts (evaluate's and the suite's scaling measurement) go through one helper that puts
    the caller's SIGINT/SIGTERM handlers back after ray.init replaced them."""
    import ray

    from harness import ray_backend

    def ray_init_taking_the_signals(**kwargs):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    def caller(signum, frame):
        pass

    monkeypatch.setattr(ray, "init", ray_init_taking_the_signals)
    monkeypatch.setattr(ray, "shutdown", lambda: None)
    monkeypatch.setattr(ray_backend, "run_jobs_ray", lambda *a, **k: None)
    previous = {sig: signal.signal(sig, caller) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        ray_backend.init_ray_keeping_signals(num_cpus=1)
        assert signal.getsignal(signal.SIGTERM) is caller and signal.getsignal(signal.SIGINT) is caller
        signal.signal(signal.SIGTERM, caller)
        ray_backend.measure_scaling([1], episodes=1)
        assert signal.getsignal(signal.SIGTERM) is caller and signal.getsignal(signal.SIGINT) is caller
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def test_scaling_is_the_median_of_rounds_taken_forwards_then_backwards(monkeypatch):
    """Each point's rate is the median of its timings, and the worker counts alternate in order between
    rounds, so that a slow spell of the machine does not fall on one point alone."""
    import time

    import ray

    from harness import ray_backend

    clock = [0.0]
    order = []
    seconds = iter([1.0, 4.0, 8.0, 2.0, 1.0, 1.0])  # timed runs in order: 1, 2 | 2, 1 | 1, 2 workers

    def run(jobs, outputs, workers, chunk):
        if len(jobs[0].tasks) > workers:  # the timed run, not the warm-up
            order.append(workers)
            clock[0] += next(seconds)

    monkeypatch.setattr(ray_backend, "init_ray_keeping_signals", lambda **kwargs: None)
    monkeypatch.setattr(ray, "shutdown", lambda: None)
    monkeypatch.setattr(ray_backend, "run_jobs_ray", run)
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])
    scaling = ray_backend.measure_scaling([1, 2], episodes=8, rounds=3)
    assert order == [1, 2, 2, 1, 1, 2]
    assert scaling["episodes_per_s_rounds"] == {"1": [8.0, 4.0, 8.0], "2": [2.0, 1.0, 8.0]}
    assert scaling["episodes_per_s"] == {"1": 8.0, "2": 2.0}
    with pytest.raises(ValueError, match="rounds must be >= 1, got 0"):
        ray_backend.measure_scaling([1], rounds=0)
