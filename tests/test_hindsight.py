"""`collision-hindsight`: whether a collision was avoidable along the people's recorded paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.hindsight import escape_margins, main
from harness.runner import file_stem
from sim.trajectory import Trajectory

DT = 0.25


def trajectory(robot: np.ndarray, people: np.ndarray, outcome: str = "collision") -> Trajectory:
    """Robot positions (T+1, 2), people's (T+1, H, 2), all radii 0.3 m; row t of the robot's velocity is the
    move that led to row t, as the simulator records it."""
    steps, count = people.shape[:2]
    return Trajectory(
        robot_pos=robot,
        robot_vel=np.concatenate([np.zeros((1, 2)), np.diff(robot, axis=0) / DT]),
        human_pos=people,
        human_radius=np.full((steps, count), 0.3),
        human_id=np.tile(np.arange(count), (steps, 1)),
        human_visible=np.ones((steps, count), dtype=bool),
        goal=np.array([8.0, 0.0]),
        robot_radius=0.3,
        dt=DT,
        outcome=outcome,
    )


def walked_into() -> Trajectory:
    """A standing robot at the origin; one person walks along x at 1 m/s into it (0.5 m apart at the end)."""
    t = np.arange(11)
    people = np.stack([3.0 - DT * t, np.zeros(11)], axis=1)[:, None]
    return trajectory(np.zeros((11, 2)), people)


def drove_into() -> Trajectory:
    """The mirror of :func:`walked_into`: a person stands at (3, 0); the robot drives at them at 1 m/s. Two
    bystanders stand beside its last position, 0.2 and 0.4 m clear of it."""
    t = np.arange(11)
    robot = np.stack([DT * t, np.zeros(11)], axis=1)
    return trajectory(robot, np.tile([[[3.0, 0.0], [2.5, 0.8], [2.5, -1.0]]], (11, 1, 1)))


def closed_in() -> Trajectory:
    """Four people close in on the robot from four sides at 2 m/s, 0.5 m away (0.1 m deep) at the end."""
    sides = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    distance = 0.5 + 2.0 * DT * np.arange(10)[::-1]  # ..., 1.0, 0.5
    return trajectory(np.zeros((10, 2)), distance[:, None, None] * sides[None])


def test_escape_margins_by_hand():
    margins = escape_margins(walked_into(), v_max=1.0, steps_back=3)
    # one step back, backing away at 1 m/s leaves 0.5 + 0.25 m between centres, less 0.6 of radii
    assert margins[0] == pytest.approx(0.15)
    assert np.all(margins >= 0)
    # closed in at twice its speed: within 2 steps standing still is the best, 0.1 m deep at the end;
    # 3 steps back no held velocity gets out either; 4 steps back, slipping out between two people does
    margins = escape_margins(closed_in(), v_max=1.0, steps_back=4)
    np.testing.assert_allclose(margins[:2], -0.1)
    assert margins[2] < 0 < margins[3]
    # an episode shorter than the look-back has nothing to say there
    short = escape_margins(walked_into(), v_max=1.0, steps_back=12)
    assert np.isnan(short[10:]).all() and not np.isnan(short[:10]).any()


def write_run(path, visible=False, trajectories=True):
    """An evaluate run directory: one collision of each kind above and a success."""
    config = {"robot": {"visible": visible, "v_max": 1.0}, "collision_check": "discrete"}
    (path / "run.json").write_text(json.dumps({"scenarios": [{"name": "default", "config": config}]}))
    episodes = [
        (0, "collision", walked_into()),
        (1, "collision", closed_in()),
        (2, "success", None),
        (3, "collision", drove_into()),
    ]
    (path / "trajectories").mkdir()
    with open(path / "episodes.jsonl", "w") as log:
        for episode, outcome, recorded in episodes:
            record = {"method": "mpc", "scenario": "default", "seed": 0, "episode": episode, "outcome": outcome}
            log.write(json.dumps(record) + "\n")
            if recorded is not None and trajectories:
                recorded.save(path / "trajectories" / f"{file_stem('mpc', 'default', 0, episode)}.npz")


def test_the_command_tells_an_avoidable_collision_from_a_trapped_robot(tmp_path, capsys):
    write_run(tmp_path)
    assert main([str(tmp_path), "--steps-back", "3"]) == 0
    out = capsys.readouterr().out
    # widest: backing away from 3 steps back; the person walked into a standing robot, alone
    assert "mpc | default | 0 | 0 | yyy | 0.650 | 1.00 | 0.00 | 0.00, 1.00 | 1" in out
    # four people closed in at 2 m/s: a squeeze
    assert "mpc | default | 0 | 1 | ... |" in out and "| 2.00 | 0.00 | 0.00, 2.00 | 4" in out
    # the robot drove at 1 m/s into someone standing still, one bystander within 0.3 m, one beyond
    assert "mpc | default | 0 | 3 | yyy |" in out and "| 0.00 | 1.00 | 1.00, 0.00 | 2" in out
    assert "3 collisions; avoidable from k steps back: 1: 2, 2: 2, 3: 2" in out
    assert "robot speed median 0.00 m/s, closing robot 0.33 / person 1.00 m/s" in out
    assert "the robot closing faster in 1, squeezes 2" in out
    written = json.loads((tmp_path / "hindsight.json").read_text())
    assert [row["escapes"] for row in written["collisions"]] == ["yyy", "...", "yyy"]
    assert [row["crowd"] for row in written["collisions"]] == [1, 4, 2]


@pytest.mark.parametrize(
    ("visible", "trajectories", "message"),
    [(True, True, "people see the robot"), (False, False, "run evaluate with --save-trajectories")],
)
def test_runs_it_cannot_judge_are_one_clear_line(tmp_path, capsys, visible, trajectories, message):
    write_run(tmp_path, visible=visible, trajectories=trajectories)
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("collision-hindsight: ") and message in err and err.count("\n") == 1
    assert main([str(tmp_path / "nowhere")]) == 2
    assert "holds no run.json" in capsys.readouterr().err
