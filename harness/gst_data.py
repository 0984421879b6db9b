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
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from planners import EpisodeInfo
from sim.config import ConfigError
from sim.scenario import Scenario, get_scenario
from sim.world import CrowdWorld, episode_seed

from .methods import UnknownMethodError, act_all, check_method, make_planners
from .runner import episode_int_seed


def track_numbers(visible: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(T, H) track number per slot: increments whenever a person comes into view or the slot's
    identity changes; -1 where unobserved."""
    T = visible.shape[0]
    starts = visible.copy()
    starts[1:] &= ~(visible[:-1] & (ids[1:] == ids[:-1]))
    counter = np.cumsum(starts, axis=0)
    return np.where(visible, counter, -1) if T else counter


def windows(pos: np.ndarray, visible: np.ndarray, ids: np.ndarray, obs_len: int = 5, pred_len: int = 5,
            stride: int = 1) -> dict[str, np.ndarray]:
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
    return {"obs_pos": obs_pos[keep].astype(np.float32), "obs_valid": obs_valid[keep],
            "fut_pos": fut_pos[keep].astype(np.float32), "fut_valid": fut_valid[keep]}


def collect(scenario: Scenario, episodes: int, seed: int, method: str = "orca", batch_size: int = 64,
            stride: int = 1, progress=None) -> dict[str, np.ndarray]:
    """Run ``episodes`` episodes and return every scene's windows, concatenated."""
    config = scenario.config
    info = EpisodeInfo(scenario.name, config.dt, config.time_limit, config.robot.radius, config.robot.v_max)
    parts: list[dict] = []
    for start in range(0, episodes, batch_size):
        n = min(batch_size, episodes - start)
        world = CrowdWorld(config, n)
        world.reset([episode_seed(seed, e) for e in range(start, start + n)])
        planners, batched = make_planners(method, n)
        for b, p in enumerate(planners):
            p.reset(episode_int_seed(seed, start + b), info)
        record_pos, record_vis, record_ids, length = [], [], [], np.zeros(n, dtype=np.int64)
        while True:
            running = ~world.done
            record_pos.append(world.human_pos.copy())
            record_vis.append(world.observed & running[:, None])
            record_ids.append(world.human_id.copy())
            length += running
            if not running.any():
                break
            obs = world.observe()
            actions = act_all(planners, batched, obs)
            world.step(np.where(running[:, None], actions, 0.0))
        pos, vis, ids = np.stack(record_pos), np.stack(record_vis), np.stack(record_ids)
        for b in range(n):
            L = length[b]
            parts.append(windows(pos[:L, b], vis[:L, b], ids[:L, b], stride=stride))
        if progress is not None:
            progress(n)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def save_npz(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write arrays and a JSON ``meta`` entry atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    from rich.progress import Progress

    p = argparse.ArgumentParser(prog="gst-data", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="default")
    p.add_argument("--episodes", type=int, default=600)
    p.add_argument("--seed", type=int, default=1000, help="base seed (keep train and test seeds apart)")
    p.add_argument("--method", default="orca", help="robot planner driving the episodes")
    p.add_argument("--stride", type=int, default=1, help="keep every stride-th scene")
    p.add_argument("--out", type=Path, required=True)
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
        data = collect(scenario, args.episodes, args.seed, args.method, stride=args.stride,
                       progress=lambda n: progress.advance(task, n))
    meta = {"scenario": scenario.to_dict(), "episodes": args.episodes, "seed": args.seed, "method": args.method,
            "stride": args.stride}
    save_npz(args.out, data, meta)
    print(f"{len(data['obs_pos'])} scenes -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
