"""ORCA and social-force robot planners: against RVO2 / the formula, and only on what is observed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners import BatchedPlanner, EpisodeInfo, ORCAPlanner, Planner, SocialForcePlanner
from planners.base import with_extrapolated_humans
from sim.config import WorldConfig
from sim.world import CrowdWorld, episode_seed

INFO = EpisodeInfo(scenario="default", dt=0.25, time_limit=50.0, robot_radius=0.3, v_max=1.0)


def observations(n_envs=6, steps=25, seed=0):
    world = CrowdWorld(WorldConfig(), n_envs)
    world.reset([episode_seed(seed, e) for e in range(n_envs)])
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        world.step(rng.uniform(-1, 1, (n_envs, 2)))
    return world.observe()


@pytest.mark.parametrize("planner", [ORCAPlanner(), SocialForcePlanner()])
def test_protocols_and_single_matches_batch(planner):
    assert isinstance(planner, Planner) and isinstance(planner, BatchedPlanner)
    planner.reset(0, INFO)
    obs = observations()
    batch = planner.act_batch(obs)
    assert batch.shape == (obs.num_envs, 2)
    for b in range(obs.num_envs):
        np.testing.assert_allclose(planner.act(obs[b]), batch[b])


def test_orca_planner_matches_rvo2_robot_query():
    import pyrvo

    obs = observations(n_envs=8, steps=30, seed=3)
    planner = ORCAPlanner()
    planner.reset(0, INFO)
    ours = planner.act_batch(obs)
    pad = planner.orca.padding
    f32 = lambda x: float(np.float32(x))  # noqa: E731
    for b in range(obs.num_envs):
        seen = np.flatnonzero(obs.human_mask[b])
        sim = pyrvo.RVOSimulator(0.25, 10.0, len(seen), 5.0, 5.0, 0.3, 1.0)
        sim.add_agent(tuple(obs.robot_pos[b]), 10.0, len(seen), 5.0, 5.0, f32(0.3 + pad), 1.0, tuple(obs.robot_vel[b]))
        for h in seen:
            sim.add_agent(
                tuple(obs.human_pos[b, h]),
                10.0,
                len(seen),
                5.0,
                5.0,
                f32(obs.human_radius[b, h] + pad),
                1.0,
                tuple(obs.human_vel[b, h]),
            )
        offset = obs.robot_goal[b] - obs.robot_pos[b]
        dist = np.linalg.norm(offset)
        sim.set_agent_pref_velocity(0, tuple(offset / dist if dist > 1 else offset))  # CrowdNav's rule
        sim.do_step()
        np.testing.assert_allclose(ours[b], sim.get_agent_velocity(0).to_tuple(), atol=1e-5)


def test_planners_ignore_unobserved_humans():
    obs = observations(steps=10)
    unseen = ~obs.human_mask
    assert unseen.any()
    moved = dataclasses.replace(obs, human_pos=np.where(unseen[..., None], obs.robot_pos[:, None] + 0.1, obs.human_pos))
    for planner in (ORCAPlanner(), SocialForcePlanner()):
        planner.reset(0, INFO)
        np.testing.assert_array_equal(planner.act_batch(obs), planner.act_batch(moved))


def test_social_force_planner_formula():
    obs = observations(n_envs=1, steps=15, seed=2)[0]
    planner = SocialForcePlanner()
    planner.reset(0, INFO)
    action = planner.act(obs)
    offset = obs.robot_goal - obs.robot_pos
    desired = offset / np.linalg.norm(offset) * 1.0
    force = 1.0 * (desired - obs.robot_vel)
    for h in np.flatnonzero(obs.human_mask):
        d = obs.robot_pos - obs.human_pos[h]
        dist = np.linalg.norm(d)
        force += 2.0 * np.exp((0.3 + obs.human_radius[h] - dist) / 1.0) * d / dist
    new = obs.robot_vel + 0.25 * force
    if np.linalg.norm(new) > 1.0:
        new = new / np.linalg.norm(new)
    np.testing.assert_allclose(action, new, atol=1e-12)


def test_free_robot_heads_for_the_goal():
    obs = observations(n_envs=1, steps=0)
    empty = dataclasses.replace(obs, human_mask=np.zeros_like(obs.human_mask))
    planner = ORCAPlanner()
    planner.reset(0, INFO)
    action = planner.act_batch(empty)[0]
    direction = (obs.robot_goal[0] - obs.robot_pos[0]) / np.linalg.norm(obs.robot_goal[0] - obs.robot_pos[0])
    np.testing.assert_allclose(action, direction, atol=1e-6)


def test_extrapolated_humans():
    obs = observations(n_envs=2, steps=8)
    wide = with_extrapolated_humans(obs, steps=5, dt=0.25)
    H = obs.human_mask.shape[1]
    assert wide.human_pos.shape == (2, 6 * H, 2)
    np.testing.assert_allclose(wide.human_pos[:, 3 * H : 4 * H], obs.human_pos + 0.75 * obs.human_vel)
    np.testing.assert_array_equal(wide.human_mask[:, 5 * H :], obs.human_mask)
    assert with_extrapolated_humans(obs, 0, 0.25) is obs


def test_the_baselines_take_their_configuration_first_and_the_rest_by_keyword():
    from sim.config import ORCAConfig, SocialForceConfig

    assert ORCAPlanner(ORCAConfig(neighbor_dist=7.0)).orca.neighbor_dist == 7.0
    assert SocialForcePlanner(SocialForceConfig(), future="cv", future_steps=5).future_steps == 5
    with pytest.raises(TypeError):
        ORCAPlanner(ORCAConfig(), 0.25)  # dt, future, ... and name are keyword-only
    with pytest.raises(ValueError, match="future must be"):
        SocialForcePlanner(future="bad")
