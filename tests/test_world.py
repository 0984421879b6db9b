"""The batched world: determinism, sensing, crowd events, scenarios' behaviours, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.config import GroupConfig, HumanConfig, RobotConfig, WorldConfig
from sim.scenario import get_scenario
from sim.world import COLLISION, RUNNING, SUCCESS, TIMEOUT, CrowdWorld, episode_seed


def run(world, steps, rng=None, actions=None):
    rng = rng or np.random.default_rng(0)
    states = []
    for _ in range(steps):
        a = actions if actions is not None else rng.uniform(-1, 1, (world.num_envs, 2))
        world.step(a)
        states.append(world.human_pos.copy())
    return np.array(states)


def test_same_seed_same_episode_whatever_the_batch():
    cfg = WorldConfig()
    alone = CrowdWorld(cfg, 1)
    alone.reset([episode_seed(3, 7)])
    batch = CrowdWorld(cfg, 5)
    batch.reset([episode_seed(3, e) for e in (0, 1, 7, 2, 9)])
    zero = np.zeros((5, 2))
    for _ in range(60):
        alone.step(zero[:1])
        batch.step(zero)
        np.testing.assert_array_equal(alone.human_pos[0], batch.human_pos[2])
        np.testing.assert_array_equal(alone.human_id[0], batch.human_id[2])


def test_different_episodes_differ():
    w = CrowdWorld(WorldConfig(), 2)
    w.reset([episode_seed(0, 0), episode_seed(0, 1)])
    assert not np.allclose(w.human_pos[0], w.human_pos[1])


def test_reset_draws_start_goal_and_spawn_rules():
    cfg = WorldConfig()
    w = CrowdWorld(cfg, 64)
    w.reset([episode_seed(1, e) for e in range(64)])
    assert np.all(np.abs(w.robot_pos) <= 6) and np.all(np.abs(w.robot_goal) <= 6)
    assert np.all(np.linalg.norm(w.robot_goal - w.robot_pos, axis=1) >= 8)
    assert np.all((w.human_radius >= 0.3) & (w.human_radius <= 0.5))
    assert np.all((w.human_v_max >= 0.5) & (w.human_v_max <= 1.5))
    np.testing.assert_allclose(w.human_goal, -w.human_pos)
    r = np.linalg.norm(w.human_pos, axis=-1)
    slack = 2 * np.sqrt(2) + 1e-9  # one-sided U(0, 2) offset in x and y
    assert np.all(np.abs(r - 6 * np.sqrt(2)) <= slack)
    # no two humans overlap at spawn (radii + 0.25 clearance)
    d = np.linalg.norm(w.human_pos[:, :, None] - w.human_pos[:, None], axis=-1)
    need = w.human_radius[:, :, None] + w.human_radius[:, None] + 0.25
    off_diag = ~np.eye(cfg.humans.num, dtype=bool)
    assert np.all(d[:, off_diag] >= need[:, off_diag] - 1e-9)
    assert np.all(w.human_id == np.arange(cfg.humans.num))


def test_sensing_is_five_metres_boundary_to_boundary():
    w = CrowdWorld(WorldConfig(), 1)
    w.reset([0])
    w.robot_pos[0] = [0.0, 0.0]
    w.human_pos[0, :, :] = 100.0
    w.human_radius[0, :] = 0.4
    w.human_pos[0, 0] = [0.3 + 0.4 + 5.0 - 1e-6, 0.0]  # just inside
    w.human_pos[0, 1] = [0.0, 0.3 + 0.4 + 5.0 + 1e-6]  # just outside
    w._update_observed()
    obs = w.observe()
    assert obs.human_mask[0, 0] and not obs.human_mask[0, 1]
    assert obs.human_id[0, 1] == -1 and np.all(obs.human_pos[0, 1] == 0)
    assert obs.human_mask[0].sum() == 1


def test_actions_are_rescaled_to_v_max_and_integrated():
    w = CrowdWorld(WorldConfig(), 1)
    w.reset([0])
    start = w.robot_pos.copy()
    w.step(np.array([[3.0, 4.0]]))
    np.testing.assert_allclose(w.robot_vel, [[0.6, 0.8]])
    np.testing.assert_allclose(w.robot_pos, start + 0.25 * np.array([[0.6, 0.8]]))


@pytest.mark.parametrize("bad", [np.array([[np.nan, 0.0]]), np.array([[np.inf, 1.0]])])
def test_non_finite_action_is_a_clear_error(bad):
    w = CrowdWorld(WorldConfig(), 1)
    w.reset([0])
    with pytest.raises(ValueError, match="finite"):
        w.step(bad)


def test_wrong_action_shape_and_unreset_world():
    w = CrowdWorld(WorldConfig(), 2)
    with pytest.raises(RuntimeError, match="reset"):
        w.step(np.zeros((2, 2)))
    w.reset([0, 1])
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        w.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="seeds"):
        w.reset([0])
    with pytest.raises(ValueError, match="num_envs"):
        CrowdWorld(WorldConfig(), 0)


def test_success_collision_timeout_outcomes():
    cfg = WorldConfig()
    w = CrowdWorld(cfg, 3)
    w.reset([0, 1, 2])
    # env 0: goal right next to the robot -> success
    w.robot_goal[0] = w.robot_pos[0] + [0.1, 0.0]
    # env 1: a human on top of the robot's next position -> collision
    w.human_pos[1, 0] = w.robot_pos[1] + [0.2, 0.0]
    w.human_goal[1, 0] = w.human_pos[1, 0] + [0.0, 50.0]
    result = w.step(np.array([[0.4, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    assert result.outcome[0] == SUCCESS and result.done[0]
    assert result.outcome[1] == COLLISION and result.done[1]
    assert result.outcome[2] == RUNNING
    # outcome is latched
    again = w.step(np.zeros((3, 2)))
    assert again.outcome[0] == SUCCESS and not again.done[0]


def _lonely_world(time_limit: float) -> CrowdWorld:
    """One env whose single human walks far away from a robot that starts 19.85 m from its goal."""
    cfg = dataclasses.replace(
        WorldConfig(time_limit=time_limit),
        humans=dataclasses.replace(WorldConfig().humans, num=1, replace_at_goal=False, goal_change_prob=0.0),
    )
    w = CrowdWorld(cfg, 1)
    w.reset([0])
    w.robot_pos[0], w.robot_goal[0] = [0.0, 0.0], [19.85, 0.0]
    w.human_pos[0, 0], w.human_goal[0, 0] = [0.0, 40.0], [0.0, 90.0]
    return w


@pytest.mark.parametrize("time_limit, moves, outcome", [(48.75, 195, TIMEOUT), (50.0, 196, SUCCESS)])
def test_time_limit_cuts_success_at_the_authors_195_moves(time_limit, moves, outcome):
    # 0.1 m per move: 0.35 m from the goal after move 195, 0.25 m (inside the 0.3 m radius) after move 196
    w = _lonely_world(time_limit)
    assert w.config.max_steps == int(round(time_limit / 0.25))
    for _ in range(400):
        result = w.step(np.array([[0.4, 0.0]]))
        if result.done[0]:
            break
    assert int(w.step_count[0]) == moves and int(w.outcome[0]) == outcome


def test_default_time_limit_is_the_authors_195_moves():
    assert WorldConfig().max_steps == 195


def test_swept_collision_catches_pass_through():
    cfg = dataclasses.replace(WorldConfig(), collision_check="swept", dt=2.0)
    for check, expected in (("discrete", RUNNING), ("swept", COLLISION)):
        w = CrowdWorld(dataclasses.replace(cfg, collision_check=check), 1)
        w.reset([0])
        w.human_pos[0, :] = 50.0 + np.arange(20)[:, None]
        w.human_goal[0] = w.human_pos[0]
        w.robot_pos[0] = [0.0, 0.0]
        w.robot_goal[0] = [5.0, 5.0]
        w.human_pos[0, 0] = [0.5, -0.1]
        w.human_goal[0, 0] = w.human_pos[0, 0]
        w.human_radius[0, 0] = 0.3
        result = w.step(np.array([[1.0, 0.0]]))  # the robot jumps over the human within one step
        assert result.outcome[0] == expected, check


def test_humans_change_goals_every_interval():
    cfg = WorldConfig()
    w = CrowdWorld(cfg, 16)
    w.reset([episode_seed(5, e) for e in range(16)])
    every = cfg.goal_change_every
    assert every == 20
    w.robot_pos[:] = [100.0, 100.0]  # out of the crowd's way, so no episode ends
    w.robot_goal[:] = [200.0, 200.0]
    goals = w.human_goal.copy()
    for step in range(1, every + 1):
        w.step(np.zeros((16, 2)))
        same_person = w.human_id == np.arange(20)
        if step < every:
            assert np.all(w.human_goal[same_person] == goals[same_person])
    changed = (np.linalg.norm(w.human_goal - goals, axis=-1) > 1e-9) & (w.human_id == np.arange(20))
    frac = changed.sum() / (w.human_id == np.arange(20)).sum()
    assert not w.done.any()
    assert 0.4 < frac < 0.6  # probability 0.5


def test_human_reaching_goal_is_replaced_with_new_identity():
    w = CrowdWorld(WorldConfig(), 1)
    w.reset([0])
    w.human_goal[0, 3] = w.human_pos[0, 3] + [0.05, 0.0]
    old_radius = w.human_radius[0, 3]
    w.step(np.zeros((1, 2)))
    assert w.human_id[0, 3] == 20
    assert w.human_id[0].max() == 20 and len(set(w.human_id[0])) == 20
    np.testing.assert_allclose(w.human_goal[0, 3], -w.human_pos[0, 3])
    assert np.all(w.human_vel[0, 3] == 0)
    assert w.human_radius[0, 3] != old_radius


def test_invisible_robot_is_ignored_and_visible_robot_is_avoided():
    base = WorldConfig()
    paths = {}
    for visible in (False, True):
        cfg = dataclasses.replace(base, robot=dataclasses.replace(base.robot, visible=visible))
        w = CrowdWorld(cfg, 1)
        w.reset([episode_seed(2, 0)])
        # put the robot in the path of human 0
        w.robot_pos[0] = w.human_pos[0, 0] + 2.0 * (w.human_goal[0, 0] - w.human_pos[0, 0]) / np.linalg.norm(
            w.human_goal[0, 0] - w.human_pos[0, 0]
        )
        w.robot_goal[0] = w.robot_pos[0] + [30.0, 30.0]
        traj = run(w, 12, actions=np.zeros((1, 2)))
        paths[visible] = traj[:, 0, 0]
        gap = np.linalg.norm(traj[:, 0, 0] - w.robot_pos[0], axis=-1).min()
        if visible:
            assert gap > 0.3 + w.human_radius[0, 0]
    assert not np.allclose(paths[False], paths[True])


def test_rushing_fraction_and_speed():
    cfg = get_scenario("rushing").config
    w = CrowdWorld(cfg, 200)
    w.reset([episode_seed(0, e) for e in range(200)])
    frac = w.human_rushing.mean()
    assert 0.17 < frac < 0.23
    assert np.all(w.human_v_max[w.human_rushing] == 2.0)
    assert np.all(w.human_pref_speed[w.human_rushing] == 2.0)
    assert np.all(w.human_pref_speed[~w.human_rushing] == 1.0)  # CrowdNav's unit preferred velocity
    run(w, 8)  # before the crossing crowd congests the centre
    speed = np.linalg.norm(w.human_vel, axis=-1)
    assert np.median(speed[w.human_rushing]) > 1.5
    assert speed[~w.human_rushing].max() <= 1.5 + 1e-6


def test_social_force_humans_follow_crowdnav_formula():
    cfg = get_scenario("sf").config
    w = CrowdWorld(cfg, 1)
    w.reset([0])
    pos, vel, radius, goal, vmax = (
        w.human_pos[0].copy(),
        w.human_vel[0].copy(),
        w.human_radius[0].copy(),
        w.human_goal[0].copy(),
        w.human_v_max[0].copy(),
    )
    w.step(np.zeros((1, 2)))
    sf, dt = cfg.social_force, cfg.dt
    for i in range(3):  # written out per human, as CrowdNav's SOCIAL_FORCE.predict does
        delta = goal[i] - pos[i]
        desired = delta / np.linalg.norm(delta) * vmax[i]
        force = sf.KI * (desired - vel[i])
        for j in range(20):
            if j != i:
                d = pos[i] - pos[j]
                dist = np.linalg.norm(d)
                force = force + sf.A * np.exp((radius[i] + radius[j] - dist) / sf.B) * d / dist
        new = vel[i] + force * dt
        if np.linalg.norm(new) > vmax[i]:
            new = new / np.linalg.norm(new) * vmax[i]
        np.testing.assert_allclose(w.human_vel[0, i], new, atol=1e-12)


@pytest.mark.parametrize("name, sizes, people", [("groups", (3, 5), 28), ("groups-loose", (2, 5), 20)])
def test_groups_share_goals_and_stay_together(name, sizes, people):
    cfg = get_scenario(name).config
    w = CrowdWorld(cfg, 8)
    w.reset([episode_seed(4, e) for e in range(8)])
    for b in range(8):
        members = w.group_members[b]
        assert sum(len(m) for m in members) == people
        assert all(sizes[0] <= len(m) <= sizes[1] for m in members)
        for g, m in enumerate(members):
            centre = w.human_pos[b, m].mean(axis=0)
            assert np.all(np.linalg.norm(w.human_pos[b, m] - centre, axis=-1) < 2.5)
            np.testing.assert_allclose(
                w.human_goal[b, m] - w.human_offset[b, m], np.broadcast_to(w.group_goal[b, g], (len(m), 2))
            )
            assert len(set(w.human_v_max[b, m])) == 1
    initial = [
        np.linalg.norm(w.human_pos[b, m] - w.human_pos[b, m].mean(axis=0), axis=-1).max()
        for b in range(8)
        for m in w.group_members[b]
    ]
    run(w, 40, actions=np.zeros((8, 2)))
    spreads = []
    for b in range(8):
        for g, m in enumerate(w.group_members[b]):
            if len(set(w.human_id[b, m])) == len(m):
                centre = w.human_pos[b, m].mean(axis=0)
                spreads.append(np.linalg.norm(w.human_pos[b, m] - centre, axis=-1).max())
    assert np.median(spreads) < np.median(initial) + 0.6  # members keep their formation while walking


def test_abreast_groups_walk_side_by_side_across_their_heading():
    w = CrowdWorld(get_scenario("groups").config, 4)
    w.reset([episode_seed(2, e) for e in range(4)])
    for b in range(4):
        for g, m in enumerate(w.group_members[b]):
            centre = (w.human_pos[b, m] - w.human_offset[b, m])[0]  # the line's centre (offsets are from it)
            heading = w.group_goal[b, g] - centre
            across = w.human_offset[b, m] @ (heading / np.linalg.norm(heading))
            np.testing.assert_allclose(across, 0.0, atol=1e-9)  # all on the line through the centre ...
            order = np.argsort(w.human_offset[b, m] @ np.array([-heading[1], heading[0]]))
            gaps = np.linalg.norm(np.diff(w.human_pos[b, m][order], axis=0), axis=1)
            radii = w.human_radius[b, m][order]
            np.testing.assert_allclose(gaps, radii[:-1] + radii[1:] + 0.1)  # ... shoulder to shoulder


def _spawn_gaps(config, seed, episodes):
    """Each episode's smallest gap at reset between a person's body and the robot's start, and between
    bodies of people from different groups (m; negative: overlapping)."""
    w = CrowdWorld(config, len(episodes))
    w.reset([episode_seed(seed, e) for e in episodes])
    robot = np.linalg.norm(w.human_pos - w.robot_pos[:, None], axis=-1) - w.human_radius - config.robot.radius
    apart = np.linalg.norm(w.human_pos[:, :, None] - w.human_pos[:, None], axis=-1)
    apart -= w.human_radius[:, :, None] + w.human_radius[:, None]
    strangers = w.human_group[:, :, None] != w.human_group[:, None]
    return robot.min(1), np.where(strangers, apart, np.inf).min((1, 2))


def test_abreast_groups_spawn_clear_of_the_robot_and_of_each_other():
    """Lines of 4 or 5 outgrew the old clearance round their centre and could start on the robot; the
    ``formation`` rule, the built-in ``groups``'s since its results were rerun, keeps every member
    ``spawn_margin`` clear: these are the old rule's overlapping episodes."""
    formation = get_scenario("groups").config
    assert formation.humans.groups.spawn_clearance == "formation"
    centre = dataclasses.replace(
        formation,
        humans=dataclasses.replace(
            formation.humans, groups=dataclasses.replace(formation.humans.groups, spawn_clearance="centre")
        ),
    )
    for seed, episode in ((0, 194), (2, 86), (4, 66)):
        robot, _ = _spawn_gaps(centre, seed, [episode])
        assert robot[0] < 0  # the old rule: someone starts on the robot (every method collides in 2 of 3)
        robot, _ = _spawn_gaps(formation, seed, [episode])
        assert robot[0] >= formation.humans.spawn_margin
    robot, strangers = _spawn_gaps(formation, 0, range(64))
    assert (robot >= formation.humans.spawn_margin).all()
    assert (strangers >= 0).mean() > 0.95  # the old rule: strangers overlap at the start of 1 episode in 6
    _, strangers_before = _spawn_gaps(centre, 0, range(64))
    assert (strangers_before < 0).sum() > 5


@pytest.mark.parametrize("name", ["default", "rushing", "sf", "static", "groups", "groups-loose"])
def test_nobody_starts_on_the_robot(name):
    """Every built-in scenario starts everyone clear of the robot, and those who walk alone (and, in
    ``groups``, whole lines) ``spawn_margin`` clear; ``groups-loose`` keeps the old rule for its results."""
    config = get_scenario(name).config
    robot, _ = _spawn_gaps(config, 0, range(128))
    loose = config.humans.groups is not None and config.humans.groups.spawn_clearance == "centre"
    assert (robot >= (0.0 if loose else config.humans.spawn_margin)).all()


def test_group_members_keep_apart():
    cfg = get_scenario("groups-loose").config
    w = CrowdWorld(cfg, 4)
    w.reset([episode_seed(9, e) for e in range(4)])
    overlaps = 0
    for _ in range(60):
        w.step(np.zeros((4, 2)))
        d = np.linalg.norm(w.human_pos[:, :, None] - w.human_pos[:, None], axis=-1)
        touch = d < (w.human_radius[:, :, None] + w.human_radius[:, None]) - 0.05
        overlaps += int(touch[:, ~np.eye(20, dtype=bool)].sum())
    assert overlaps < 0.01 * 60 * 4 * 380


def test_config_validation_names_the_value():
    from sim.config import ConfigError

    with pytest.raises(ConfigError, match="humans.num"):
        HumanConfig(num=0)
    with pytest.raises(ConfigError, match="robot.radius"):
        RobotConfig(radius=-1)
    with pytest.raises(ConfigError, match="groups.size_range"):
        GroupConfig(size_range=(3, 2))
    with pytest.raises(ConfigError, match="groups.spawn_clearance must be 'formation' or 'centre', got 'middle'"):
        GroupConfig(spawn_clearance="middle")
    with pytest.raises(ConfigError, match="collision_check"):
        WorldConfig(collision_check="maybe")


def test_static_scenario_people_stand_still_and_leave_room():
    from sim.scenario import get_scenario

    cfg = get_scenario("static").config
    w = CrowdWorld(cfg, 8)
    w.reset([episode_seed(1, e) for e in range(8)])
    standing = w.human_standing.copy()
    assert standing.sum(axis=1).tolist() == [round(cfg.humans.standing.fraction * 20)] * 8
    start = w.human_pos.copy()
    ids = w.human_id.copy()
    for _ in range(120):
        w.step(np.zeros((8, 2)))
    np.testing.assert_array_equal(w.human_pos[standing], start[standing])  # never moved
    np.testing.assert_array_equal(w.human_id[standing], ids[standing])  # never replaced
    assert (w.human_standing == standing).all()
    assert (np.linalg.norm(w.human_pos - start, axis=-1)[~standing] > 1.0).all()  # the others walk
    # every standing person keeps the gap (beyond both radii) from the robot's start and goal
    w.reset([episode_seed(2, e) for e in range(8)])
    for b in range(8):
        s = np.flatnonzero(w.human_standing[b])
        for point in (w.robot_pos[b], w.robot_goal[b]):
            gap = np.linalg.norm(w.human_pos[b, s] - point, axis=1) - w.human_radius[b, s] - cfg.robot.radius
            assert gap.min() >= cfg.humans.standing.gap - 1e-9


def test_privileged_rollout_is_the_worlds_own_future_random_events_included():
    w = CrowdWorld(WorldConfig(), 8)
    w.reset([episode_seed(4, e) for e in range(8)])
    still = np.zeros((8, 2))
    futures, actual, running = [], [], []
    for t in range(70):  # spans goal changes (every 20 steps) and replacements at goals
        futures.append(w.human_futures(5))
        w.step(still)
        actual.append((w.human_pos.copy(), w.human_id.copy()))
        running.append(~w.done)
    events = 0
    for t in range(65):
        alive = np.all([running[t + k] for k in range(5)], axis=0)  # the real episode went on throughout
        for k in range(5):
            pos, ids = actual[t + k]
            np.testing.assert_array_equal(futures[t].pos[alive, k], pos[alive])
            np.testing.assert_array_equal(futures[t].id[alive, k], ids[alive])
        events += int((futures[t].id[alive, -1] != actual[t][1][alive]).sum())
    assert events > 0, "the window must include replacements (new identities)"
    assert np.mean(running[64]) > 0.2


def test_future_humans_as_extra_agents_drop_replaced_people():
    from planners.base import with_future_humans
    from sim.world import HumanFutures

    w = CrowdWorld(WorldConfig(), 2)
    w.reset([episode_seed(1, 0), episode_seed(1, 1)])
    for _ in range(12):  # the crowd walks into the sensor range
        w.step(np.zeros((2, 2)))
    obs = w.observe()
    assert obs.human_mask.any(axis=1).all()
    fut = w.human_futures(5)
    ids = fut.id.copy()
    b, h = 0, int(np.flatnonzero(obs.human_mask[0])[0])
    ids[b, 3:, h] = 999  # replaced at step 4
    wide = with_future_humans(obs, HumanFutures(fut.pos, fut.vel, ids))
    H = obs.human_mask.shape[1]
    assert wide.human_pos.shape == (2, 6 * H, 2)
    seen = wide.human_mask.reshape(2, 6, H)
    assert seen[b, :4, h].all() and not seen[b, 4:, h].any()
    np.testing.assert_array_equal(seen[:, 0], obs.human_mask)
    np.testing.assert_allclose(wide.human_pos.reshape(2, 6, H, 2)[b, 2, h], fut.pos[b, 1, h])
