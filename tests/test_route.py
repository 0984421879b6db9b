"""The MPC's route round standing people: shortest, clear of every inflated disk, straight when it can be."""

from __future__ import annotations

import numpy as np
import pytest

from planners.mpc.route import route, segment_clear, walk


def test_clear_line_is_kept_straight():
    wp = route(np.zeros(2), np.array([6.0, 0.0]), np.array([[3.0, 2.0]]), np.array([1.0]))
    np.testing.assert_allclose(wp, [[0.0, 0.0], [6.0, 0.0]])


def test_route_goes_round_a_person_on_the_line_and_keeps_clear():
    centre, radius = np.array([[3.0, 0.05]]), np.array([1.0])
    wp = route(np.zeros(2), np.array([6.0, 0.0]), centre, radius)
    assert len(wp) > 2
    for a, b in zip(wp[:-1], wp[1:]):
        assert segment_clear(a, b, centre, radius - 1e-9)
    length = np.linalg.norm(np.diff(wp, axis=0), axis=1).sum()
    # the shortest way round a disk of radius 1 centred on the line: tangents plus an arc, about 6.6 m
    assert 6.3 < length < 7.2
    assert wp[:, 1].min() < -0.9  # the side away from the person's offset


def test_route_avoids_a_gap_too_narrow_and_takes_one_wide_enough():
    radius = np.array([1.0, 1.0])
    narrow = route(np.zeros(2), np.array([6.0, 0.0]), np.array([[3.0, 0.9], [3.0, -0.9]]), radius)
    x3 = [p for a, b in zip(narrow[:-1], narrow[1:]) for p in (a, b) if abs(p[0] - 3.0) < 0.5]
    assert not any(abs(p[1]) < 1.8 for p in x3)  # round the pair, not between them
    wide = route(np.zeros(2), np.array([6.0, 0.0]), np.array([[3.0, 1.3], [3.0, -1.3]]), radius)
    np.testing.assert_allclose(wide, [[0.0, 0.0], [6.0, 0.0]])  # 0.3 m of room either side: straight through


def test_walk_spaces_points_at_the_speed_and_stops_at_the_end():
    wp = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    pts = walk(wp, speed=1.0, dt=0.25, horizon=10)
    np.testing.assert_allclose(pts[:4], [[0.25, 0], [0.5, 0], [0.75, 0], [1.0, 0]])
    np.testing.assert_allclose(pts[4], [1.0, 0.25])
    np.testing.assert_allclose(pts[-1], [1.0, 1.0])


@pytest.mark.parametrize("route_on", [None, True, False])
def test_mpc_reference_follows_the_route_only_when_enabled(route_on):
    from planners import EpisodeInfo
    from planners.mpc import ConformalMPC, MPCConfig
    from sim.observation import Observation

    mpc = ConformalMPC(config=MPCConfig() if route_on is None else MPCConfig(route=route_on))  # None: default
    mpc.reset(0, EpisodeInfo("static", 0.25, 48.75, 0.3, 1.0))
    H = 20
    pos = np.zeros((H, 2))
    pos[0] = [1.2, 0.0]  # standing right on the line to the goal
    mask = np.arange(H) == 0
    obs = Observation(
        robot_pos=np.zeros(2),
        robot_vel=np.zeros(2),
        robot_goal=np.array([6.0, 0.0]),
        robot_radius=np.float64(0.3),
        robot_v_max=np.float64(1.0),
        human_pos=pos,
        human_vel=np.zeros((H, 2)),
        human_radius=np.where(mask, 0.4, 0.0),
        human_id=np.where(mask, 3, -1),
        human_mask=mask,
        time=np.float64(0.0),
    )
    ref = mpc.reference(obs)
    off_line = np.abs(ref[:, 1]).max()
    assert (off_line > 0.3) if route_on in (None, True) else (off_line == 0.0)
