"""Gymnasium environments: check_env, spaces, rewards, native vector env with autoreset."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import sim  # noqa: F401  (registers CrowdNav-v0)
from sim.env import COLLISION_PENALTY, SUCCESS_REWARD, CrowdNavEnv, CrowdNavVectorEnv


@pytest.mark.parametrize("scenario", ["default", "groups", "sf+visible"])
def test_check_env(scenario):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded position boxes are intended
        check_env(gym.make("CrowdNav-v0", scenario=scenario).unwrapped, skip_render_check=True)


def test_render_rgb_array():
    env = CrowdNavEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_episode_rewards_and_termination():
    env = CrowdNavEnv()
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    total, steps = 0.0, 0
    while True:
        direction = obs["robot_goal"] - obs["robot_pos"]
        obs, reward, terminated, truncated, info = env.step(direction)
        steps += 1
        if terminated or truncated:
            break
        assert reward == pytest.approx(2 * info["progress"], abs=1e-9)
        total += reward
    assert info["outcome"] in ("success", "collision")
    assert reward == (SUCCESS_REWARD if info["outcome"] == "success" else COLLISION_PENALTY)
    assert info["human_pos"].shape == (20, 2)  # ground truth, observed or not
    assert total > 0


def test_same_seed_same_episode():
    a, b = CrowdNavEnv(), CrowdNavEnv()
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    for _ in range(20):
        act = np.array([0.3, -0.2], dtype=np.float32)
        oa = a.step(act)[0]
        ob = b.step(act)[0]
    for key in oa:
        np.testing.assert_array_equal(oa[key], ob[key])


def _rollout(env, steps, seed):
    obs, _ = env.reset(seed=seed)
    log = []
    for _ in range(steps):
        action = obs["robot_goal"] - obs["robot_pos"]
        obs, reward, term, trunc, info = env.step(action)
        log.append((obs["robot_pos"].copy(), reward.copy(), term.copy(), trunc.copy()))
    return log


def test_vector_env_copies_do_not_depend_on_num_envs():
    small = _rollout(CrowdNavVectorEnv(2, "default"), 150, seed=3)
    large = _rollout(CrowdNavVectorEnv(5, "default"), 150, seed=3)
    for (pos_s, rew_s, term_s, _), (pos_l, rew_l, term_l, _) in zip(small, large):
        np.testing.assert_array_equal(pos_s, pos_l[:2])
        np.testing.assert_array_equal(rew_s, rew_l[:2])
        np.testing.assert_array_equal(term_s, term_l[:2])


def test_vector_env_spaces_and_next_step_autoreset():
    env = CrowdNavVectorEnv(4, "default")
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.observation_space.shape is None and env.single_observation_space["human_pos"].shape == (20, 2)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    ended_at = None
    for t in range(200):
        obs, reward, term, trunc, info = env.step(obs["robot_goal"] - obs["robot_pos"])
        assert env.observation_space.contains(obs)
        if ended_at is not None:
            # the step after an episode ends is the reset step of that copy
            assert reward[ended_at] == 0.0 and not term[ended_at] and not trunc[ended_at]
            assert info["outcome"][ended_at] == "running"
            assert np.all(np.abs(obs["robot_pos"][ended_at]) <= 6)
            break
        if (term | trunc).any():
            ended_at = int(np.flatnonzero(term | trunc)[0])
    assert ended_at is not None


def test_vector_env_same_step_autoreset():
    env = CrowdNavVectorEnv(3, "default", autoreset_mode="SameStep")
    obs, _ = env.reset(seed=0)
    for _ in range(200):
        obs, reward, term, trunc, info = env.step(obs["robot_goal"] - obs["robot_pos"])
        ended = term | trunc
        if ended.any():
            b = int(np.flatnonzero(ended)[0])
            assert info["_final_obs"][b]
            assert info["final_outcome"][b] in ("success", "collision", "timeout")
            assert info["outcome"][b] == "running"  # already reset
            assert not np.array_equal(info["final_obs"]["robot_pos"][b], obs["robot_pos"][b])
            return
    pytest.fail("no episode ended")


def test_make_vec_uses_the_native_vector_env():
    env = gym.make_vec("CrowdNav-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(env, CrowdNavVectorEnv) and env.num_envs == 3


def test_a_planner_acts_on_what_the_gym_env_returns():
    import gymnasium as gym

    from planners import EpisodeInfo
    from planners.mpc import ConformalMPC, MPCConfig
    from sim import Observation, get_scenario

    env = gym.make("CrowdNav-v0", scenario="default")
    obs, _ = env.reset(seed=3)
    mpc = ConformalMPC(config=MPCConfig(time_limit=30.0))
    mpc.reset(0, EpisodeInfo.from_scenario(get_scenario("default")))
    for _ in range(5):
        view = Observation.from_gym(obs)
        assert view.human_mask.dtype == bool and view.robot_radius.shape == ()
        np.testing.assert_allclose(view.robot_pos, env.unwrapped.world.robot_pos[0], atol=1e-6)
        obs, *_ = env.step(mpc.act(view).astype(np.float32))
    batched = Observation.from_gym({k: v[None] for k, v in obs.items()})
    assert batched.batched and batched.num_envs == 1
