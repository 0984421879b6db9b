"""``gst-data``: trajectory windows for training and testing GST, as the robot observes them.

Episodes are driven by a robot planner (ORCA by default); only humans inside the robot's sensor range
are recorded, and a person who leaves the range and comes back starts a new track (a new identity for
the predictor). Each sample is one scene (one environment at one time t) with, for every slot,

| array     | shape          | meaning                                                  |
|-----------|----------------|----------------------------------------------------------|
| obs_pos   | (N, H, 5, 2)   | positions at t-4 .. t (m)                                |
| obs_valid | (N, H, 5)      | the step belongs to the track observed at t              |
| fut_pos   | (N, H, 5, 2)   | positions at t+1 .. t+5 (m)                              |
| fut_valid | (N, H, 5)      | the same track is still observed then                    |

    gst-data --scenario default --episodes 600 --seed 1000 --out data/gst/default_train.npz
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common import atomic_output, version
from common.cli import plain
from sim.config import ConfigError
from sim.scenario import Scenario, get_scenario

from .methods import UnknownMethodError, check_method
from .runner import Job, Outputs, run_job


def track_numbers(visible: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(T, H) track number per slot: increments whenever a person comes into view or the slot's
    identity changes; -1 where unobserved."""
    T = visible.shape[0]
    starts = visible.copy()
    starts[1:] &= ~(visible[:-1] & (ids[1:] == ids[:-1]))
    counter = np.cumsum(starts, axis=0)
    return np.where(visible, counter, -1) if T else counter


def windows(
    pos: np.ndarray, visible: np.ndarray, ids: np.ndarray, obs_len: int = 5, pred_len: int = 5, stride: int = 1
) -> dict[str, np.ndarray]:
    """All scenes of one recorded episode (pos (T+1, H, 2), visible and ids (T+1, H))."""
    track = track_numbers(visible, ids)
    n = pos.shape[0]
    t = np.arange(0, n, stride)
    obs_idx = t[:, None] + np.arange(-obs_len + 1, 1)[None, :]  # (N, obs_len)
    fut_idx = t[:, None] + np.arange(1, pred_len + 1)[None, :]
    now = track[t]  # (N, H)

    def gather(idx):
        inside = (idx >= 0) & (idx < n)
        c = np.clip(idx, 0, n - 1)
        same = (track[c].transpose(0, 2, 1) == now[:, :, None]) & (now[:, :, None] >= 0)
        return pos[c].transpose(0, 2, 1, 3), same & inside[:, None, :]

    obs_pos, obs_valid = gather(obs_idx)
    fut_pos, fut_valid = gather(fut_idx)
    keep = (obs_valid.sum(-1) >= 2).any(axis=1)
    return {
        "obs_pos": obs_pos[keep].astype(np.float32),
        "obs_valid": obs_valid[keep],
        "fut_pos": fut_pos[keep].astype(np.float32),
        "fut_valid": fut_valid[keep],
    }


class _Windows:
    """Collects every finished episode's scenes (a :class:`~harness.runner.StepObserver`)."""

    def __init__(self, stride: int):
        self.stride = stride
        self.parts: dict[tuple[int, int], dict] = {}

    def setup(self, world) -> None:
        pass

    def start(self, envs, tasks) -> None:
        pass

    def step(self, observation, active) -> None:
        pass

    def finish(self, env, task, trajectory) -> None:
        self.parts[task] = windows(
            trajectory.human_pos, trajectory.human_visible, trajectory.human_id, stride=self.stride
        )


def collect(
    scenario: Scenario,
    episodes: int,
    seed: int,
    method: str = "orca",
    batch_size: int = 64,
    stride: int = 1,
    progress=None,
) -> dict[str, np.ndarray]:
    """Run ``episodes`` episodes and return every scene's windows, in episode order."""
    job = Job(method, scenario, tuple((seed, e) for e in range(episodes)))
    observer = _Windows(stride)
    for _ in run_job(job, Outputs(), batch_size, observer=observer):
        if progress is not None:
            progress(1)
    parts = [observer.parts[key] for key in sorted(observer.parts)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def save_npz(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write arrays and a JSON ``meta`` entry atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)


def main(argv: list[str] | None = None) -> int:
    from rich.progress import Progress

    p = argparse.ArgumentParser(
        prog="gst-data",
        description=plain(__doc__.split("\n\n")[0]),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--version", action="version", version=version())
    p.add_argument("--scenario", default="default", help="scenario to record")
    p.add_argument("--episodes", type=int, default=600, help="episodes to record")
    p.add_argument("--seed", type=int, default=1000, help="base seed (keep train and test seeds apart)")
    p.add_argument("--method", default="orca", help="robot planner driving the episodes")
    p.add_argument("--stride", type=int, default=1, help="keep every stride-th scene")
    p.add_argument("--out", type=Path, required=True, help="the .npz file to write (required)")
    args = p.parse_args(argv)
    try:
        if args.episodes <= 0 or args.stride <= 0:
            raise ValueError("--episodes and --stride must be positive")
        check_method(args.method)
        scenario = get_scenario(args.scenario)
    except (ValueError, ConfigError, UnknownMethodError) as err:
        print(f"gst-data: error: {err}", file=sys.stderr)
        return 2
    with Progress() as progress:
        task = progress.add_task("episodes", total=args.episodes)
        data = collect(
            scenario,
            args.episodes,
            args.seed,
            args.method,
            stride=args.stride,
            progress=lambda n: progress.advance(task, n),
        )
    meta = {
        "scenario": scenario.to_dict(),
        "episodes": args.episodes,
        "seed": args.seed,
        "method": args.method,
        "stride": args.stride,
    }
    save_npz(args.out, data, meta)
    print(f"{len(data['obs_pos'])} scenes -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
