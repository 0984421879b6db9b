"""Metrics on small hand-worked episodes (DESIGN section 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.metrics import aggregate, danger_steps, episode_metrics
from sim.trajectory import Trajectory


def make_traj(robot_xy, humans_xy, ids=None, visible=None, radius=0.3, outcome="running", goal=(10.0, 0.0)):
    robot_xy = np.asarray(robot_xy, float)
    humans_xy = np.asarray(humans_xy, float)
    T1, H = humans_xy.shape[:2]
    ids = np.tile(np.arange(H), (T1, 1)) if ids is None else np.asarray(ids)
    visible = np.ones((T1, H), bool) if visible is None else np.asarray(visible, bool)
    vel = np.vstack([np.zeros((1, 2)), np.diff(robot_xy, axis=0) / 0.25])
    return Trajectory(
        robot_pos=robot_xy,
        robot_vel=vel,
        human_pos=humans_xy,
        human_radius=np.full((T1, H), radius),
        human_id=ids,
        human_visible=visible,
        goal=np.asarray(goal),
        robot_radius=0.3,
        dt=0.25,
        outcome=outcome,
    )


def test_straight_run_past_a_standing_human():
    # robot walks along x at 1 m/s (0.25 m per step) past a human standing at (2, 0)
    T = 16
    robot = np.stack([0.25 * np.arange(T + 1), np.zeros(T + 1)], axis=1)
    human = np.tile([[[2.0, 0.0]]], (T + 1, 1, 1))
    traj = make_traj(robot, human, outcome="timeout")
    is_danger, closest = danger_steps(traj)
    # |2 - 0.25 t| < 0.3 + 0.3 for t = 6..10
    np.testing.assert_array_equal(np.flatnonzero(is_danger), [6, 7, 8, 9, 10])
    np.testing.assert_allclose(closest[is_danger], [0.5, 0.25, 0.0, 0.25, 0.5])
    m = episode_metrics(traj)
    assert m.steps == 16 and m.time == 4.0 and m.outcome == "timeout"
    assert m.path_length == pytest.approx(4.0)
    assert m.danger_steps == 5 and m.itr == pytest.approx(5 / 16)


def test_future_window_is_five_steps_and_stops_at_the_record_end():
    # the human walks towards the robot's (fixed) position: at t it is 5 - 0.5 t metres away
    T = 10
    robot = np.zeros((T + 1, 2))
    human = np.stack([5.0 - 0.5 * np.arange(T + 1), np.zeros(T + 1)], axis=1)[:, None, :]
    traj = make_traj(robot, human, outcome="collision")
    is_danger, closest = danger_steps(traj)
    # within 0.6 from step 9 on (0.5 m); step t sees steps t+1..t+5, so t = 4..9 are danger steps
    np.testing.assert_array_equal(np.flatnonzero(is_danger), [4, 5, 6, 7, 8, 9])
    # step 4 reaches only step 9 (0.5 m); steps 5..9 reach step 10 (0 m)
    np.testing.assert_allclose(closest[is_danger], [0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    shorter = danger_steps(traj, horizon=2)[0]
    np.testing.assert_array_equal(np.flatnonzero(shorter), [7, 8, 9])


def test_only_observed_humans_and_the_same_identity_count():
    T = 6
    robot = np.zeros((T + 1, 2))
    human = np.zeros((T + 1, 2, 2))
    human[:, 0] = [0.4, 0.0]  # close, but never observed
    human[:, 1] = [8.0, 0.0]  # far away ...
    human[3:, 1] = [0.2, 0.0]  # ... until a new person takes the slot at step 3
    ids = np.array([[0, 1]] * 3 + [[0, 2]] * 4)
    visible = np.array([[False, True]] * (T + 1))
    traj = make_traj(robot, human, ids=ids, visible=visible)
    is_danger, closest = danger_steps(traj)
    # steps 0..2 watch person 1, who stays far; from step 3 the robot watches person 2 (close)
    np.testing.assert_array_equal(np.flatnonzero(is_danger), [3, 4, 5])
    np.testing.assert_allclose(closest[is_danger], 0.2)


def test_true_radius_option():
    robot = np.zeros((3, 2))
    human = np.tile([[[0.75, 0.0]]], (3, 1, 1))
    nominal = make_traj(robot, human, radius=0.5)
    assert not danger_steps(nominal)[0].any()  # 0.75 >= 0.3 + 0.3 nominal
    assert danger_steps(nominal, true_radius=True)[0].all()  # 0.75 < 0.3 + 0.5


def test_aggregate_hand_worked_episodes():
    T = 8
    still = np.zeros((T + 1, 1, 2)) + 50.0
    success = make_traj(np.stack([np.arange(T + 1) * 0.25, np.zeros(T + 1)], 1), still, outcome="success")
    collision_robot = np.stack([np.arange(5) * 0.25, np.zeros(5)], 1)
    collision_human = np.tile([[[1.0, 0.0]]], (5, 1, 1))
    collision = make_traj(collision_robot, collision_human, outcome="collision")
    timeout = make_traj(np.zeros((T + 1, 2)), still, outcome="timeout")
    episodes = [episode_metrics(t) for t in (success, collision, timeout)]
    # the collision episode: robot at 0, .25, .5, .75 (t=0..3), human at 1.0: distances 1, .75, .5, .25
    assert episodes[1].danger_steps == 2 and episodes[1].danger_distances == pytest.approx((0.5, 0.25))
    summary = aggregate(episodes)
    assert summary["sr"] == pytest.approx(1 / 3)
    assert summary["cr"] == pytest.approx(1 / 3)
    assert summary["tr"] == pytest.approx(1 / 3)
    assert summary["nt"] == pytest.approx(2.0)  # only the success: 8 steps of 0.25 s
    assert summary["pl"] == pytest.approx((2.0 + 1.0 + 0.0) / 3)
    assert summary["itr"] == pytest.approx((0 + 2 / 4 + 0) / 3)
    assert summary["sd"] == pytest.approx((0.5 + 0.25) / 2)


def test_aggregate_undefined_values_are_nan():
    still = np.zeros((3, 1, 2)) + 50.0
    timeout = episode_metrics(make_traj(np.zeros((3, 2)), still, outcome="timeout"))
    summary = aggregate([timeout])
    assert math.isnan(summary["nt"]) and math.isnan(summary["sd"])
    assert all(math.isnan(v) for v in aggregate([]).values())


def test_trajectory_file_round_trip(tmp_path):
    traj = make_traj(np.zeros((3, 2)), np.ones((3, 2, 2)), outcome="success")
    traj.extras["plan"] = np.arange(6.0).reshape(3, 2)
    path = tmp_path / "ep.npz"
    traj.save(path)
    back = Trajectory.load(path)
    assert back.outcome == "success" and back.dt == 0.25 and back.robot_radius == 0.3
    np.testing.assert_array_equal(back.human_pos, traj.human_pos)
    np.testing.assert_array_equal(back.extras["plan"], traj.extras["plan"])
    with np.load(path) as data:
        for key in (
            "robot_pos",
            "robot_vel",
            "human_pos",
            "human_radius",
            "human_id",
            "human_visible",
            "goal",
            "robot_radius",
            "dt",
            "outcome",
        ):
            assert key in data.files
    assert [p.name for p in tmp_path.iterdir()] == ["ep.npz"]  # no temporary left behind
