"""``deploy``: run a planner from detections to wheels on a recording, and make recordings in the simulator.

    deploy --record runs/deploy/sim.jsonl --scenario default --noise 0.05 --dropout 0.1
    deploy --planner mpc --replay runs/deploy/sim.jsonl --out runs/deploy/mpc
    deploy --planner ours-cv --replay my_bag/ --long-range --heading 0 --out runs/deploy/bag

A replay feeds every frame of the recording (JSONL, or a ROS 2 bag: ``nav_msgs/Odometry`` and
``geometry_msgs/PoseArray`` topics) through tracker -> predictor -> DtACI -> planner -> X3 interface at the
recording's own rate, and writes ``commands.jsonl`` (every command, body frame), ``timing.json`` (per-stage
time per cycle, and the headroom against the control period), ``run.png`` (odometry, tracks and commands)
and ``timing.png`` (per-stage times, the paper's computational-speed figure).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from common import atomic_output, version, write_atomic
from common.cli import plain
from robot.loop import STAGES, DeployConfig, DeployLoop, GoalConfig, Odometry
from robot.recording import Frame, Recording, RecordingError, read_recording, write_jsonl
from robot.transport import MemoryTransport

from .methods import UnknownMethodError, check_method, make_planner

EXIT_USAGE = 2


def record_from_simulator(
    scenario: str = "default",
    seed: int = 0,
    episode: int = 0,
    noise: float = 0.05,
    dropout: float = 0.1,
    method: str = "orca",
) -> Recording:
    """One simulated episode as a robot would record it: detections of the people inside the sensor range
    with Gaussian noise (``noise`` m) and each detection lost with probability ``dropout``; odometry is the
    true pose (yaw = direction of motion). Driven by ``method`` (a harness method name)."""
    from planners import EpisodeInfo
    from sim.scenario import get_scenario
    from sim.world import CrowdWorld, episode_seed

    from .runner import episode_int_seed

    sc = get_scenario(scenario)
    world = CrowdWorld(sc.config, 1)
    world.reset([episode_seed(seed, episode)])
    planner = make_planner(method, {"mpc": {"realtime": False}})
    planner.reset(episode_int_seed(seed, episode), EpisodeInfo.from_scenario(sc))
    rng = np.random.default_rng([seed, episode, 7])
    frames, yaw = [], math.pi / 2
    while not world.done[0]:
        obs = world.observe()[0]
        seen = np.flatnonzero(obs.human_mask & (rng.random(obs.human_mask.shape) >= dropout))
        detections = obs.human_pos[seen] + rng.normal(0.0, noise, (len(seen), 2))
        truth = np.array([[world.human_id[0, h], *world.human_pos[0, h]] for h in np.flatnonzero(obs.human_mask)])
        frames.append(
            Frame(
                float(obs.time),
                Odometry(*obs.robot_pos, yaw, *obs.robot_vel),
                detections,
                obs.human_radius[seen],
                truth.reshape(-1, 3),
            )
        )
        world.step(np.asarray(planner.act(obs))[None])
        v = world.robot_vel[0]
        if np.hypot(*v) > 1e-3:
            yaw = math.atan2(v[1], v[0])
    header = {
        "frame": "odom",
        "dt": sc.config.dt,
        "goal": [float(g) for g in world.robot_goal[0]],
        "source": f"simulator: scenario {scenario}, seed {seed}, episode {episode}, driven by {method}, "
        f"noise {noise} m, dropout {dropout}",
    }
    return Recording(header, frames)


def replay(recording: Recording, planner_name: str, config: DeployConfig, options: dict | None = None):
    """Every frame through the loop: (commands, per-frame stage times, tracks per frame)."""
    planner = make_planner(planner_name, options or {"mpc": {"realtime": False}})
    transport = MemoryTransport()
    loop = DeployLoop(planner, config, transport)
    commands, timings, tracked = [], [], []
    for frame in recording.frames:
        command, timing = loop.step(frame.detections, frame.odom, frame.t, frame.radii)
        commands.append(
            {"t": frame.t, "vx": command.vx, "vy": command.vy, "wz": command.wz, "frame": transport.frames[-1].hex()}
        )
        timings.append(timing)
        tracked.append([(t.id, *t.position) for t in loop.tracker.confirmed()])
    loop.shutdown()
    return commands, timings, tracked


def timing_summary(timings: list[dict], rate_hz: float) -> dict:
    """Per stage and per cycle: mean, median, 95th percentile and max (ms); headroom against 1 / rate."""
    out = {}
    cycle = np.sum([[t[s] for s in STAGES] for t in timings], axis=1) * 1e3
    for name, values in [(s, np.array([t[s] for t in timings]) * 1e3) for s in STAGES] + [("cycle", cycle)]:
        out[name] = {
            "mean_ms": float(values.mean()),
            "median_ms": float(np.median(values)),
            "p95_ms": float(np.percentile(values, 95)),
            "max_ms": float(values.max()),
        }
    period = 1e3 / rate_hz
    out["period_ms"] = period
    out["headroom_p95"] = period / out["cycle"]["p95_ms"] if out["cycle"]["p95_ms"] > 0 else math.inf
    out["max_rate_hz_p95"] = 1e3 / out["cycle"]["p95_ms"] if out["cycle"]["p95_ms"] > 0 else math.inf
    return out


def plot_run(recording: Recording, commands: list[dict], tracked: list, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8))
    odom = np.array([[f.odom.x, f.odom.y] for f in recording.frames])
    for tracks in tracked:
        for _, x, y in tracks:
            ax.plot(x, y, ".", color="#4a90e2", ms=2, alpha=0.5)
    ax.plot(odom[:, 0], odom[:, 1], color="#f5a623", lw=2, label="robot (odometry)")
    if recording.goal is not None:
        ax.plot(*recording.goal, "*", color="#d0021b", ms=14, label="goal")
    ax.plot([], [], ".", color="#4a90e2", label="tracked people")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7)
    t = [c["t"] for c in commands]
    for key, label in (("vx", "vx body (m/s)"), ("vy", "vy body (m/s)"), ("wz", "wz (rad/s)")):
        bx.plot(t, [c[key] for c in commands], label=label)
    bx.set_xlabel("time (s)")
    bx.set_title("commands sent to the base", fontsize=9)
    bx.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def plot_timing(per_planner: dict[str, list[dict]], path: Path, rate_hz: float) -> None:
    """Violins of each stage's time per cycle, one colour per planner."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    names = list(per_planner)
    width = 0.8 / max(len(names), 1)
    for i, name in enumerate(names):
        data = [np.array([t[s] for t in per_planner[name]]) * 1e3 + 1e-3 for s in (*STAGES, "cycle") if s != "cycle"]
        cycle = np.sum([[t[s] for s in STAGES] for t in per_planner[name]], axis=1) * 1e3 + 1e-3
        data.append(cycle)
        positions = np.arange(len(data)) + (i - (len(names) - 1) / 2) * width
        parts = ax.violinplot(data, positions=positions, widths=width * 0.9, showmedians=True)
        for body in parts["bodies"]:
            body.set_alpha(0.5)
        ax.plot([], [], color=parts["bodies"][0].get_facecolor()[0], lw=6, label=name)
    ax.axhline(1e3 / rate_hz, color="#d0021b", ls=":", label=f"control period at {rate_hz:g} Hz")
    if abs(rate_hz - 6.0) > 1e-6:
        ax.axhline(1e3 / 6.0, color="#7b7b7b", ls="--", lw=1, label="6 Hz (the paper's robot)")
    ax.set_yscale("log")
    ax.set_xticks(range(len(STAGES) + 1), [*STAGES, "whole cycle"])
    ax.set_ylabel("time per cycle (ms)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="deploy",
        description=plain(__doc__.split("\n\n")[0]),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--version", action="version", version=version())
    p.add_argument(
        "--planner",
        nargs="+",
        default=["mpc"],
        metavar="NAME",
        help="evaluate's method names (mpc, orca, ours-cv, NAME+fallback, ...); several: one replay each",
    )
    p.add_argument("--replay", type=Path, default=None, help="a .jsonl recording or a ROS 2 bag")
    p.add_argument("--checkpoint", type=Path, default=None, help="policy.pt for --planner rl")
    p.add_argument("--record", type=Path, default=None, metavar="FILE", help="write a simulated recording here")
    p.add_argument("--scenario", default="default", help="--record: the scenario")
    p.add_argument("--seed", type=int, default=0, help="--record: base seed")
    p.add_argument("--episode", type=int, default=0, help="--record: episode index")
    p.add_argument("--noise", type=float, default=0.05, help="--record: detection noise (m)")
    p.add_argument("--dropout", type=float, default=0.1, help="--record: chance a detection is lost")
    p.add_argument("--driver", default="orca", help="--record: the planner driving the simulated robot")
    p.add_argument(
        "--goal", type=float, nargs=2, default=None, metavar=("X", "Y"), help="fixed goal (default: the recording's)"
    )
    p.add_argument("--long-range", action="store_true", help="goal kept --lookahead m ahead along --heading")
    p.add_argument("--lookahead", type=float, default=5.0, help="long-range goal distance ahead (m)")
    p.add_argument("--heading", type=float, default=0.0, help="long-range heading (rad)")
    p.add_argument("--lateral", type=float, default=0.0, help="long-range fixed lateral coordinate (m)")
    p.add_argument("--v-max", type=float, default=0.6, help="speed the planner plans for (m/s)")
    p.add_argument("--odom-topic", default="/odom", help="bag replay: nav_msgs/Odometry topic")
    p.add_argument(
        "--detections-topic", default="/detections", help="bag replay: geometry_msgs/PoseArray topic of detected people"
    )
    p.add_argument("--out", type=Path, default=Path("runs/deploy"), help="directory for the outputs")
    args = p.parse_args(argv)
    try:
        if (args.replay is None) == (args.record is None):
            raise ValueError("give exactly one of --replay FILE and --record FILE")
        if args.record is not None:
            if not 0 <= args.dropout < 1 or not 0 <= args.noise < math.inf:
                raise ValueError(f"--dropout must lie in [0, 1) and --noise be >= 0, got {args.dropout}, {args.noise}")
            check_method(args.driver)
            args.record.parent.mkdir(parents=True, exist_ok=True)
            recording = record_from_simulator(
                args.scenario, args.seed, args.episode, args.noise, args.dropout, args.driver
            )
            write_jsonl(recording, args.record)
            print(f"{len(recording.frames)} frames -> {args.record}")
            return 0
        for name in args.planner:
            check_method(name)
        options = {"mpc": {"realtime": False}}
        if any(name.removesuffix("+fallback") == "rl" for name in args.planner):
            if args.checkpoint is None or not args.checkpoint.is_file():
                raise ValueError("--planner rl needs --checkpoint PATH (a policy.pt written by train)")
            options["checkpoint"] = str(args.checkpoint)
        recording = read_recording(args.replay, odom_topic=args.odom_topic, detections_topic=args.detections_topic)
        dt = float(recording.header.get("dt") or np.median(np.diff([f.t for f in recording.frames])))
        if args.long_range:
            goal = GoalConfig(mode="long_range", lookahead=args.lookahead, heading=args.heading, lateral=args.lateral)
        else:
            target = args.goal or recording.goal
            if target is None:
                raise ValueError("the recording has no goal: give --goal X Y or --long-range")
            goal = GoalConfig(mode="fixed", goal=tuple(target))
        config = DeployConfig(rate_hz=1.0 / dt, v_max=args.v_max, goal=goal)
        args.out.mkdir(parents=True, exist_ok=True)
    except (ValueError, RecordingError, UnknownMethodError, OSError) as err:
        print(f"deploy: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    per_planner, summary = {}, {}
    for name in args.planner:
        commands, timings, tracked = replay(recording, name, config, options)
        safe = name.replace("+", "_")
        write_atomic(args.out / f"commands_{safe}.jsonl", "".join(json.dumps(c) + "\n" for c in commands))
        summary[name] = timing_summary(timings[1:] or timings, config.rate_hz)  # the first cycle builds solvers
        per_planner[name] = timings[1:] or timings
        plot_run(
            recording,
            commands,
            tracked,
            args.out / f"run_{safe}.png",
            f"{name} on {args.replay.name} ({len(recording.frames)} frames at {config.rate_hz:.1f} Hz)",
        )
        cycle = summary[name]["cycle"]
        print(
            f"{name:16s} cycle median {cycle['median_ms']:7.2f} ms, p95 {cycle['p95_ms']:7.2f} ms; headroom "
            f"{summary[name]['headroom_p95']:.0f}x against {1e3 / config.rate_hz:.0f} ms "
            f"(p95 rate {summary[name]['max_rate_hz_p95']:.0f} Hz)"
        )
    write_atomic(args.out / "timing.json", json.dumps(summary, indent=2) + "\n")
    plot_timing(per_planner, args.out / "timing.png", config.rate_hz)
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
