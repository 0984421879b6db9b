"""``collision-hindsight RUN``: could the robot have avoided its collisions, knowing where everyone went?

For every collision episode of an ``evaluate`` run saved with ``--save-trajectories``, and each k = 1..K
steps before the contact, it asks whether some velocity within the robot's speed limit (standing still,
or 48 headings at 1/4, 1/2, 3/4 and all of v_max), held from k steps before, keeps the robot apart from
every person at every step up to and including the contact step, along the people's recorded paths.
People who cannot see the robot walk the same paths whatever it does, so a "yes" is exact: that
contact was avoidable from then on by a robot that knew where people would go, and what lost it was the
planner's foresight (its predictions, or its choice), not the robot's speed limit. A "no" does not prove
the contact unavoidable (a turning path might still miss), and nothing after the contact step is recorded.
The widest margin a held velocity keeps tells a squeeze (centimetres) from a clear miss. The checks are at
the steps, as the simulator's ``discrete`` collision check; runs of scenarios where people see the robot,
or with the ``swept`` check, are refused (their answer would not mean this).

    evaluate --method ours-cv+fallback --scenario rushing --episodes 250 --save-trajectories --out runs/r
    collision-hindsight runs/r

prints one row per collision (steps back at which an escape existed: ``y``, or not: ``.``; the widest
margin a held velocity keeps; the speeds of the person hit and of the robot at the contact; who closed the
gap, the robot or the person; how many people were within 0.3 m) and a summary per method and scenario, and
writes ``RUN/hindsight.json``. A robot that closed the gap itself, at speed, drove into someone it could have
missed; a robot closed in on by several people was squeezed.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

from common.files import write_atomic
from planners.mpc.problem import candidate_velocities
from sim.trajectory import Trajectory

from .records import EPISODES_FILE, RUN_FILE, EpisodeLog
from .runner import file_stem

HEADINGS = 48


def escape_margins(trajectory: Trajectory, v_max: float, steps_back: int) -> np.ndarray:
    """(steps_back,) entry k - 1: the largest, over the held velocities, of the smallest gap (m) between the
    bodies at the steps from k steps before the last recorded step through the last: >= 0 means one of them
    keeps every body apart (centre distance >= the two radii) until then (what follows the last step is not
    recorded); NaN where the episode is shorter than k steps."""
    last = trajectory.steps
    velocities = candidate_velocities(HEADINGS, v_max)  # (V, 2)
    margins = np.full(steps_back, np.nan)
    for k in range(1, min(steps_back, last) + 1):
        ahead = np.arange(1, k + 1)
        robot = trajectory.robot_pos[last - k] + ahead[None, :, None] * trajectory.dt * velocities[:, None]
        people = trajectory.human_pos[last - k + ahead]  # (k, H, 2): whoever holds each slot at each step
        reach = trajectory.human_radius[last - k + ahead] + trajectory.robot_radius
        gaps = np.linalg.norm(robot[:, :, None] - people[None], axis=-1) - reach[None]  # (V, k, H)
        margins[k - 1] = gaps.min(axis=(1, 2)).max()
    return margins


def contact(trajectory: Trajectory, crowd_gap: float = 0.3) -> dict:
    """How the last step came about, for the person nearest the robot (the one hit): their speed and the
    robot's (m/s); who closed the gap, as each one's velocity over the last step along the line between them
    the step before (m/s, > 0 towards the other: a robot driving into someone, or someone walking into it);
    and ``crowd``, how many people's bodies are within ``crowd_gap`` m of the robot's at the contact (more
    than one: a squeeze)."""
    last = trajectory.steps
    robot, people, reach = trajectory.robot_pos, trajectory.human_pos, trajectory.human_radius + trajectory.robot_radius
    gaps = np.linalg.norm(people[last] - robot[last], axis=-1) - reach[last]
    hit = int(np.argmin(gaps))
    person_velocity = (people[last, hit] - people[last - 1, hit]) / trajectory.dt
    robot_velocity = trajectory.robot_vel[last]
    towards_person = people[last - 1, hit] - robot[last - 1]
    towards_person = towards_person / max(float(np.linalg.norm(towards_person)), 1e-12)
    return {
        "person_speed": float(np.linalg.norm(person_velocity)),
        "robot_speed": float(np.linalg.norm(robot_velocity)),
        "robot_closing": float(robot_velocity @ towards_person),
        "person_closing": float(-person_velocity @ towards_person),
        "crowd": int((gaps < crowd_gap).sum()),
    }


def scenario_configs(run: Path) -> dict[str, dict]:
    """Scenario name -> its world config, from the run's run.json."""
    described = json.loads((run / RUN_FILE).read_text())
    cells = [*described["scenarios"], *(s for _, s in described.get("cross_cells", []))]
    return {s["name"]: s["config"] for s in cells}


def analyse(run: Path, steps_back: int) -> list[dict]:
    """One row per collision episode of ``run``: its key, :func:`escape_margins` (and as a string, ``y``
    where one is >= 0, else ``.``) and :func:`contact`. Raises ValueError naming what is missing or refused."""
    for name in (RUN_FILE, EPISODES_FILE):
        if not (run / name).is_file():
            raise ValueError(f"{run} holds no {name}: give the --out directory of an evaluate run")
    configs = scenario_configs(run)
    rows = []
    for record in (r for r in EpisodeLog.read(run / EPISODES_FILE) if r["outcome"] == "collision"):
        config = configs[record["scenario"]]
        if config["robot"]["visible"]:
            raise ValueError(f"scenario {record['scenario']!r}: people see the robot, so their paths depend on it")
        if config["collision_check"] != "discrete":
            raise ValueError(f"scenario {record['scenario']!r}: collision_check {config['collision_check']!r}")
        stem = file_stem(record["method"], record["scenario"], record["seed"], record["episode"])
        path = run / "trajectories" / f"{stem}.npz"
        if not path.is_file():
            raise ValueError(f"{path} is missing: run evaluate with --save-trajectories")
        trajectory = Trajectory.load(path)
        margins = escape_margins(trajectory, float(config["robot"]["v_max"]), steps_back)
        rows.append(
            {
                **{key: record[key] for key in ("method", "scenario", "seed", "episode")},
                "escapes": "".join("y" if m >= 0 else "." for m in margins),
                "margins": [None if np.isnan(m) else round(float(m), 4) for m in margins],
                **contact(trajectory),
            }
        )
    return rows


def summary(rows: list[dict], steps_back: int) -> list[dict]:
    """Per (method, scenario): collisions, how many had an escape 1, 2, ... steps back, and who closed the
    gap (:func:`contact`): the median robot speed, the mean closing speeds, and the contacts in which the
    robot closed faster than the person and those in a squeeze."""
    cells = collections.defaultdict(list)
    for row in rows:
        cells[(row["method"], row["scenario"])].append(row)
    return [
        {
            "method": method,
            "scenario": scenario,
            "collisions": len(found),
            "escape_steps_back": {k + 1: sum(r["escapes"][k] == "y" for r in found) for k in range(steps_back)},
            "robot_speed_median": round(float(np.median([r["robot_speed"] for r in found])), 4),
            "robot_closing_mean": round(float(np.mean([r["robot_closing"] for r in found])), 4),
            "person_closing_mean": round(float(np.mean([r["person_closing"] for r in found])), 4),
            "robot_closed_faster": sum(r["robot_closing"] > r["person_closing"] for r in found),
            "squeezes": sum(r["crowd"] > 1 for r in found),
        }
        for (method, scenario), found in cells.items()
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="collision-hindsight",
        description="Whether each collision of an evaluate run was avoidable, given the people's true paths.",
    )
    parser.add_argument("run", type=Path, help="the --out directory of an evaluate run with --save-trajectories")
    parser.add_argument("--steps-back", type=int, default=8, help="look back 1..N steps before each contact (8)")
    args = parser.parse_args(argv)
    if args.steps_back < 1:
        print(f"collision-hindsight: --steps-back must be >= 1, got {args.steps_back}", file=sys.stderr)
        return 2
    try:
        rows = analyse(args.run, args.steps_back)
    except ValueError as err:
        print(f"collision-hindsight: {err}", file=sys.stderr)
        return 2
    print(
        "method | scenario | seed | episode | escape 1..N steps back | best margin m | person m/s | robot m/s | "
        "closing m/s: robot, person | people within 0.3 m"
    )
    for r in rows:
        best = max((m for m in r["margins"] if m is not None), default=float("nan"))
        print(
            f"{r['method']} | {r['scenario']} | {r['seed']} | {r['episode']} | {r['escapes']} | {best:.3f} | "
            f"{r['person_speed']:.2f} | {r['robot_speed']:.2f} | {r['robot_closing']:.2f}, {r['person_closing']:.2f} | "
            f"{r['crowd']}"
        )
    cells = summary(rows, args.steps_back)
    print()
    for cell in cells:
        counts = ", ".join(f"{k}: {n}" for k, n in cell["escape_steps_back"].items())
        print(
            f"{cell['method']} on {cell['scenario']}: {cell['collisions']} collisions; "
            f"avoidable from k steps back: {counts}; robot speed median {cell['robot_speed_median']:.2f} m/s, "
            f"closing robot {cell['robot_closing_mean']:.2f} / person {cell['person_closing_mean']:.2f} m/s, "
            f"the robot closing faster in {cell['robot_closed_faster']}, squeezes {cell['squeezes']}"
        )
    write_atomic(args.run / "hindsight.json", json.dumps({"collisions": rows, "summary": cells}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
