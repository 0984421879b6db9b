"""Running episodes: one batched world per (method, scenario), in this process or in worker processes.

Every episode is fixed by ``(seed, episode index)`` alone (:func:`sim.world.episode_seed`), so which
worker runs it and which other episodes share its batch change nothing: the same seeds give the same
records for any ``--workers``.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue as queue_module
import signal
import sys
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numba
import numpy as np

from planners import EpisodeInfo
from sim.metrics import episode_metrics
from sim.scenario import Scenario
from sim.trajectory import Trajectory, TrajectoryRecorder
from sim.world import CrowdWorld, episode_seed

from .methods import act_all, make_planners, show_truth


@dataclass(frozen=True)
class Job:
    """Episodes of one method in one scenario."""

    method: str
    scenario: Scenario
    tasks: tuple[tuple[int, int], ...]
    """(seed, episode index) pairs."""
    method_options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Outputs:
    """What to write besides the records."""

    trajectory_dir: Path | None = None
    render_dir: Path | None = None
    render_episodes: int = 0
    """Render episodes with index below this, for every seed."""
    render_stride: int = 1
    """Keep every k-th state in the animations (smaller GIFs)."""
    render_colors: int = 32
    """GIF palette size."""
    render_fps: float | None = None
    """Frames per second of the animations (None: real time)."""


def file_stem(method: str, scenario: str, seed: int, episode: int) -> str:
    safe = lambda s: "".join(c if c.isalnum() or c in "-_." else "_" for c in s)  # noqa: E731
    return f"{safe(method)}__{safe(scenario)}__seed{seed}__ep{episode:05d}"


def episode_int_seed(seed: int, episode: int) -> int:
    """An integer seed for the planner of this episode (derived, independent of the world's)."""
    return int(episode_seed(seed, episode).spawn(1)[0].generate_state(1, np.uint32)[0])


def _record(job: Job, seed: int, episode: int, traj: Trajectory, diagnostics: dict) -> dict:
    m = episode_metrics(traj)
    return {
        "method": job.method,
        "scenario": job.scenario.name,
        "seed": seed,
        "episode": episode,
        "outcome": m.outcome,
        "steps": m.steps,
        "time": m.time,
        "path_length": m.path_length,
        "danger_steps": m.danger_steps,
        "itr": m.itr,
        "danger_distances": list(m.danger_distances),
        **diagnostics,
    }


def _stack_step_records(records: list[dict]) -> dict[str, np.ndarray]:
    """Per-step planner arrays stacked over the episode (row t: the decision taken at step t)."""
    if not records or not records[0]:
        return {}
    return {key: np.stack([r[key] for r in records]) for key in records[0]}


def _write_outputs(job: Job, seed: int, episode: int, traj: Trajectory, outputs: Outputs) -> None:
    stem = file_stem(job.method, job.scenario.name, seed, episode)
    if outputs.trajectory_dir is not None:
        traj.save(outputs.trajectory_dir / f"{stem}.npz")
    if outputs.render_dir is not None and episode < outputs.render_episodes:
        from sim.render import animate_trajectory, planner_overlays, plot_trajectory

        label = f"{job.method} | {job.scenario.name} | seed {seed} ep {episode}"
        plot_trajectory(traj, outputs.render_dir / f"{stem}.png", label=label)
        animate_trajectory(
            traj,
            outputs.render_dir / f"{stem}.gif",
            outputs.render_dir / f"{stem}.mp4",
            label=label,
            overlays=planner_overlays(traj),
            stride=outputs.render_stride,
            colors=outputs.render_colors,
            fps=outputs.render_fps,
            sensor_range=job.scenario.config.robot.sensor_range,
        )


def _never() -> bool:
    return False


class StepObserver(Protocol):
    """Sees every step of :func:`run_job`'s batched world (what ``coverage-report`` and ``gst-data`` use)."""

    def setup(self, world: CrowdWorld) -> None:
        """Called once, with the world of B slots."""

    def start(self, envs: list[int], tasks: list[tuple[int, int]]) -> None:
        """Slots ``envs`` begin the episodes ``tasks`` ((seed, episode) each)."""

    def step(self, observation, active: np.ndarray) -> None:
        """This step's batched observation, before the planners act; ``active`` (B,) marks live slots."""

    def finish(self, env: int, task: tuple[int, int], trajectory: Trajectory) -> None:
        """Slot ``env`` finished episode ``task``."""


def run_job(
    job: Job,
    outputs: Outputs,
    batch_size: int = 32,
    stop: Callable[[], bool] = _never,
    observer: StepObserver | None = None,
) -> Iterator[dict]:
    """Run a job's episodes in one batched world; yield each record as its episode finishes.

    A slot that finishes takes the next pending episode, so the batch stays full. ``stop`` is polled
    between steps; when it returns True the job raises KeyboardInterrupt there (a safe point: no file
    half-written, no kernel interrupted). ``observer`` (optional) sees every step.
    """
    if not job.tasks:
        return
    config = job.scenario.config
    B = min(batch_size, len(job.tasks))
    world = CrowdWorld(config, B)
    if observer is not None:
        observer.setup(world)
    planners, batched = make_planners(job.method, B, job.method_options)
    with _torch_on_one_thread():
        yield from _run_episodes(job, outputs, world, planners, batched, stop, observer)


@contextlib.contextmanager
def _torch_on_one_thread():
    """Torch (the learned policies, GST) on one thread while episodes run, then as it was. Each call
    infers for one scene, where a second thread gains nothing on an idle machine (GST: 3.0 against
    3.0 ms) and loses badly on a busy one (OpenMP's threads wait on each other: 65 to 165 ms against
    3 to 4 ms beside one training run); workers stay on one thread for good."""
    torch = sys.modules.get("torch")  # the methods that use it imported it while their planners were made
    if torch is None:
        yield
        return
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        if not _single_threaded:
            torch.set_num_threads(threads)


def _run_episodes(
    job: Job,
    outputs: Outputs,
    world: CrowdWorld,
    planners: list,
    batched: bool,
    stop: Callable[[], bool],
    observer: StepObserver | None,
) -> Iterator[dict]:
    """The episode loop of :func:`run_job`, its world and planners made."""
    B = world.num_envs
    recorder = TrajectoryRecorder(world)
    info = EpisodeInfo.from_scenario(job.scenario)
    pending = deque(job.tasks)
    slot_task: list[tuple[int, int] | None] = [None] * B
    # per-step arrays a planner exposes (plans, disks) are kept for renders and trajectory files
    keep_steps = outputs.trajectory_dir is not None or outputs.render_dir is not None
    step_records: list[list[dict]] = [[] for _ in range(B)]
    episodic_batch = batched and hasattr(planners[0], "reset_envs")  # one planner, a state per environment

    def start(envs: list[int]) -> None:
        assigned, idle = envs[: len(pending)], envs[len(pending) :]
        tasks = [pending.popleft() for _ in assigned]
        if idle:  # keep idle slots in a valid state; they are never recorded
            world.reset([np.random.SeedSequence(0)] * len(idle), idle)
        for b in idle:
            slot_task[b] = None
        if not assigned:
            return
        world.reset([episode_seed(s, e) for s, e in tasks], assigned)
        recorder.start(np.array(assigned))
        seeds = [episode_int_seed(s, e) for s, e in tasks]
        if episodic_batch:
            planners[0].reset_envs(assigned, seeds, info)
        for b, task, seed in zip(assigned, tasks, seeds):
            slot_task[b] = task
            step_records[b] = []
            if not episodic_batch:
                planners[0 if batched else b].reset(seed, info)
        if observer is not None:
            observer.start(assigned, tasks)

    start(list(range(B)))
    while any(t is not None for t in slot_task):
        if stop():
            raise KeyboardInterrupt
        active = np.array([t is not None for t in slot_task])
        obs = world.observe()
        if observer is not None:
            observer.step(obs, active)
        if batched:
            actions = act_all(planners, True, obs, world, active)
            if episodic_batch and keep_steps and hasattr(planners[0], "step_record"):
                for b in np.flatnonzero(active):
                    step_records[b].append(planners[0].step_record(int(b)))
        else:
            actions = np.zeros((B, 2))
            show_truth(planners, world, active)
            for b in np.flatnonzero(active):
                actions[b] = planners[b].act(obs[b])
                if keep_steps and hasattr(planners[b], "step_record"):
                    step_records[b].append(planners[b].step_record())
        actions[~active] = 0.0
        result = world.step(actions)
        recorder.record(np.flatnonzero(active))
        finished = np.flatnonzero(result.done & active)
        for b in finished:
            seed, episode = slot_task[b]
            traj = recorder.trajectory(b)
            traj.extras.update(_stack_step_records(step_records[b]))
            diagnostics = {}
            planner_diag = getattr(planners[0 if batched else b], "episode_diagnostics", None)
            if callable(planner_diag):
                diagnostics = dict(planner_diag(int(b)) if episodic_batch else planner_diag())
            _write_outputs(job, seed, episode, traj, outputs)
            if observer is not None:
                observer.finish(int(b), (seed, episode), traj)
            yield _record(job, seed, episode, traj, diagnostics)
        if len(finished):
            start(list(finished))


_single_threaded = False
"""True in worker processes: the workers already use every core, so each computes on one thread."""


def _worker(jobs: list[Job], outputs: Outputs, batch_size: int, queue, parent: int) -> None:
    global _single_threaded
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop its workers
    _single_threaded = True
    numba.set_num_threads(1)
    orphaned = lambda: os.getppid() != parent  # noqa: E731  the parent was killed: stop, do not hang on
    try:
        for job in jobs:
            for record in run_job(job, outputs, batch_size, stop=orphaned):
                queue.put(("record", record))
        queue.put(("done", None))
    except KeyboardInterrupt:
        if orphaned():
            os._exit(1)
        queue.put(("error", traceback.format_exc()))
    except BaseException:  # report, never hang the parent
        queue.put(("error", traceback.format_exc()))


def split_jobs(jobs: list[Job], workers: int) -> list[list[Job]]:
    """Deal every job's tasks round-robin to ``workers`` workers (balanced, order-independent)."""
    parts: list[list[Job]] = [[] for _ in range(workers)]
    for job in jobs:
        for w in range(workers):
            tasks = job.tasks[w::workers]
            if tasks:
                parts[w].append(Job(job.method, job.scenario, tasks, job.method_options))
    return [p for p in parts if p]


class WorkerError(RuntimeError):
    """A worker process failed; the message holds its traceback."""


def run_jobs(
    jobs: list[Job],
    outputs: Outputs,
    workers: int = 1,
    batch_size: int = 32,
    on_record: Callable[[dict], None] = lambda r: None,
    stop: Callable[[], bool] = _never,
) -> None:
    """Run every job, calling ``on_record`` in this process for each finished episode.

    Raises KeyboardInterrupt at a safe point once ``stop()`` is true.
    """
    if workers <= 1:
        for job in jobs:
            for record in run_job(job, outputs, batch_size, stop):
                on_record(record)
        return
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    parts = split_jobs(jobs, workers)
    procs = [
        ctx.Process(target=_worker, args=(part, outputs, batch_size, queue, os.getpid()), daemon=True) for part in parts
    ]
    for p in procs:
        p.start()
    try:
        running = len(procs)
        while running:
            if stop():
                raise KeyboardInterrupt
            try:
                kind, payload = queue.get(timeout=0.5)
            except queue_module.Empty:
                if not any(p.is_alive() for p in procs):
                    raise WorkerError("worker processes exited without finishing (killed?)") from None
                continue
            if kind == "record":
                on_record(payload)
            elif kind == "done":
                running -= 1
            else:
                raise WorkerError(payload)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join()
