"""The learner: tokens, reward and cost against hand computations, PPO-Lagrangian pieces, GRU masking,
truncation bootstrapping, checkpoint/resume equality and a short training run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conformal import ConstantVelocityPredictor, UncertaintyPipeline
from rl.config import PRESETS, PRESETS_TRAIN, TrainConfig
from rl.env import EnvConfig, RLConfigError, SafeCrowdVectorEnv
from rl.features import FAR, human_tokens, robot_token
from rl.network import CrowdNavNet, observation_tensors
from rl.ppo_lag import (
    Trainer,
    combined_advantage,
    gae,
    lagrange_step,
    scale_cost_advantage,
    speed_beyond_bound,
)
from rl.signals import crowdnavpp_reward, intrusion_cost
from sim.world import RUNNING, SUCCESS, StepResult


# ------------------------------------------------------------------ cost and reward
def test_intrusion_cost_against_hand_computed_disks():
    robot = np.array([[0.0, 0.0], [0.0, 0.0]])
    # env 0: one human 1.0 m away, radius 0.4: personal-space disk 0.3 + 0.4 + 0.25 = 0.95 < 1.0 -> no intrusion;
    # its first prediction at 0.8 m with radius 0.3: disk 0.3 + 0.4 + 0.3 = 1.0 -> intrusion 0.2 m
    # env 1: a human 0.8 m away -> personal space 0.95 - 0.8 = 0.15; its step-3 prediction on top of the
    # robot is beyond K' = 2 and does not count; an unobserved human on top of the robot neither
    pos = np.array([[[1.0, 0.0], [0.0, 0.0]], [[0.0, 0.8], [0.0, 0.0]]])
    radius = np.array([[0.4, 0.5], [0.4, 0.5]])
    mask = np.array([[True, False], [True, False]])
    pred = np.full((2, 2, 5, 2), 50.0)
    pred[0, 0, 0] = [0.8, 0.0]
    pred[1, 0, 2] = [0.0, 0.0]
    radii = np.full((2, 2, 5), 0.3)
    cost = intrusion_cost(robot, 0.3, pos, radius, mask, pred, radii)
    np.testing.assert_allclose(cost, [2.5 * 0.2, 2.5 * 0.15])
    # radii above the 1 m clip count as 1 m: a prediction 1.5 m away with radius 5 -> 0.3 + 0.4 + 1 - 1.5 = 0.2
    pred2 = np.full((1, 1, 5, 2), 50.0)
    pred2[0, 0, 1] = [1.5, 0.0]
    cost2 = intrusion_cost(
        robot[:1], 0.3, np.array([[[9.0, 0.0]]]), np.array([[0.4]]), np.array([[True]]), pred2, np.full((1, 1, 5), 5.0)
    )
    np.testing.assert_allclose(cost2, [2.5 * 0.2])


def test_intrusion_cost_with_the_robot_forecast_prices_heading_into_a_disk():
    # a human 9 m off (its personal space is never reached) predicted at 1.0 m, then 1.2 m ahead on x, each
    # disk 0.3 + 0.4 + 0.3 = 1.0: the robot, standing at the origin, touches neither (0 and -0.2 m)
    pos, radius, mask = np.array([[[9.0, 0.0]]]), np.array([[0.4]]), np.array([[True]])
    pred = np.full((1, 1, 5, 2), 50.0)
    pred[0, 0, 0], pred[0, 0, 1] = [1.0, 0.0], [1.2, 0.0]
    radii = np.full((1, 1, 5), 0.3)
    robot = np.zeros((1, 2))
    assert intrusion_cost(robot, 0.3, pos, radius, mask, pred, radii)[0] == 0.0

    def forecast(vel):
        return intrusion_cost(robot, 0.3, pos, radius, mask, pred, radii, robot_vel=np.array([vel]), dt=0.25)[0]

    # at 1 m/s towards them: 0.25 m on at step 1 (distance 0.75: 0.25 in), 0.5 m on at step 2 (0.7: 0.3 in)
    np.testing.assert_allclose(forecast([1.0, 0.0]), 2.5 * 0.3)
    assert forecast([-1.0, 0.0]) == 0.0  # moving away: further from both disks
    assert forecast([0.0, 0.0]) == 0.0  # standing: the authors' cost
    # the disk around where the human is now is compared with where the robot is now, whatever its speed
    near = np.array([[[0.8, 0.0]]])
    np.testing.assert_allclose(
        intrusion_cost(robot, 0.3, near, radius, mask, pred * 0 + 50.0, radii, robot_vel=np.array([[-1.0, 0.0]])),
        [2.5 * 0.15],
    )


def test_crowdnavpp_reward_discomfort_and_prediction_penalty():
    result = StepResult(
        outcome=np.array([RUNNING, RUNNING, SUCCESS]),
        done=np.array([False, False, True]),
        progress=np.array([0.2, 0.2, 0.1]),
    )
    robot = np.zeros((3, 2))
    # env 0: human boundary 0.1 m away (centre 0.8, radii 0.3 + 0.4): 2.5 * (0.1 - 0.25) replaces progress
    # env 1: free, but the step-2 prediction is 0.5 m away (< 0.6): -20 / 2^3 = -2.5 on top of 2 * 0.2
    # env 2: success: +10, no penalty
    pos = np.array([[[0.8, 0.0]], [[3.0, 0.0]], [[0.5, 0.0]]])
    radius = np.full((3, 1), 0.4)
    mask = np.ones((3, 1), bool)
    pred = np.full((3, 1, 5, 2), 40.0)
    pred[1, 0, 1] = [0.5, 0.0]
    pred[2, 0, 0] = [0.0, 0.0]
    reward = crowdnavpp_reward(result, robot, 0.3, pos, radius, mask, pred)
    np.testing.assert_allclose(reward, [2.5 * (0.1 - 0.25), 0.4 - 2.5, 10.0])


# ------------------------------------------------------------------ tokens
def test_human_tokens_sorted_masked_and_filled():
    robot = np.array([[1.0, 1.0]])
    pos = np.array([[[4.0, 1.0], [0.0, 0.0], [1.0, 2.0]]])  # distances 3, unobserved, 1
    mask = np.array([[True, False, True]])
    pred = pos[:, :, None, :] + np.arange(1, 6)[None, None, :, None] * np.array([0.1, 0.0])
    radii = np.array([[[0.1, 0.2, 0.3, 0.4, 2.0]] * 3])
    tokens, attend = human_tokens(robot, pos, mask, pred, radii)
    assert tokens.shape == (1, 3, 17) and tokens.dtype == np.float32
    np.testing.assert_allclose(tokens[0, 0, :2], [0.0, 1.0])  # nearest first, relative to the robot
    np.testing.assert_allclose(tokens[0, 0, 2:4], [0.1, 1.0], atol=1e-6)  # its first prediction
    np.testing.assert_allclose(tokens[0, 1, :2], [3.0, 0.0])
    np.testing.assert_allclose(tokens[0, 0, 12:], [0.1, 0.2, 0.3, 0.4, 1.0], atol=1e-6)  # radii clipped to 1 m
    np.testing.assert_allclose(tokens[0, 2, :12], FAR)
    np.testing.assert_allclose(tokens[0, 2, 12:], 0.0)
    assert attend.tolist() == [[True, True, False]]
    no_radii, _ = human_tokens(robot, pos, mask, pred, radii, use_radii=False)
    assert no_radii.shape == (1, 3, 12)
    # nobody observed: the first slot stays attendable (attention needs one key)
    _, attend_none = human_tokens(robot, pos, np.zeros_like(mask), pred, radii)
    assert attend_none.tolist() == [[True, False, False]]


def test_robot_token_layout():
    token = robot_token(
        np.array([[1.0, 2.0]]), np.array([[0.5, -0.5]]), np.array([[4.0, 6.0]]), 0.3, 1.0, np.array([0.25])
    )
    np.testing.assert_allclose(token[0], [0.5, -0.5, 1.0, 2.0, 0.3, 3.0, 4.0, 1.0, 0.25])


# ------------------------------------------------------------------ env
def test_env_steps_all_envs_and_resets_in_the_same_step():
    env = SafeCrowdVectorEnv(EnvConfig(), num_envs=4)
    obs, _ = env.reset(seed=3)
    assert obs["humans"].shape == (4, 20, 17) and obs["robot"].shape == (4, 9)
    assert env.observation_space.contains({**obs, "human_mask": obs["human_mask"].astype(np.int8)})
    ended_any = False
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(np.tile([1.0, 0.0], (4, 1)))
        assert info["cost"].shape == (4,) and (info["cost"] >= 0).all()
        if (terminated | truncated).any():
            ended_any = True
            b = int(np.flatnonzero(terminated | truncated)[0])
            assert info["_final_obs"][b] and info["episode"]["outcome"][b] != RUNNING
            assert env.world.step_count[b] == 0  # the returned observation starts the next episode
            break
    assert ended_any


def test_env_is_deterministic_for_a_seed():
    def run():
        env = SafeCrowdVectorEnv(EnvConfig(), num_envs=3)
        obs, _ = env.reset(seed=5)
        rng = np.random.default_rng(0)
        total = []
        for _ in range(60):
            obs, reward, *_, info = env.step(rng.uniform(-1, 1, (3, 2)))
            total.append((obs["humans"].copy(), reward.copy(), info["cost"].copy()))
        return total

    for a, b in zip(run(), run()):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_pipeline_update_of_a_subset_equals_separate_pipelines():
    rng = np.random.default_rng(1)
    full = UncertaintyPipeline(3, 4, ConstantVelocityPredictor(), 0.25)
    alone = [UncertaintyPipeline(1, 4, ConstantVelocityPredictor(), 0.25) for _ in range(3)]
    pos = rng.uniform(-3, 3, (3, 4, 2))
    ids = np.tile(np.arange(4), (3, 1))
    for step in range(12):
        pos = pos + rng.normal(0, 0.1, pos.shape)
        mask = rng.random((3, 4)) > 0.2
        envs = np.array([0, 2]) if step % 3 == 1 else np.arange(3)
        est = full.update(pos[envs], ids[envs], mask[envs], envs)
        for row, b in enumerate(envs):
            ref = alone[b].update(pos[b : b + 1], ids[b : b + 1], mask[b : b + 1])
            np.testing.assert_allclose(est.predictions[row], ref.predictions[0])
            np.testing.assert_allclose(est.radii[row], ref.radii[0])


def test_bad_env_config_names_the_value():
    with pytest.raises(RLConfigError, match="env.predictor"):
        EnvConfig(predictor="lstm")
    with pytest.raises(RLConfigError, match="env.radius_clip"):
        EnvConfig(radius_clip=float("inf"))
    with pytest.raises(RLConfigError, match="minibatches"):
        TrainConfig(num_envs=10, minibatches=3)


# ------------------------------------------------------------------ PPO-Lagrangian pieces
def test_combined_advantage():
    a_r, a_c = torch.tensor([1.0, -2.0]), torch.tensor([0.5, 1.0])
    torch.testing.assert_close(combined_advantage(a_r, a_c, 0.0), a_r)
    torch.testing.assert_close(combined_advantage(a_r, a_c, 3.0), torch.tensor([(1 - 1.5) / 4, (-2 - 3) / 4]))


def test_cost_advantage_centred_or_standardised():
    a_c = torch.tensor([0.0, 0.1, 0.2, 0.5])
    centred = scale_cost_advantage(a_c, "centre")
    torch.testing.assert_close(centred, a_c - 0.2)
    standardised = scale_cost_advantage(a_c, "standardise")
    torch.testing.assert_close(standardised, (a_c - 0.2) / a_c.std(), atol=1e-6, rtol=1e-5)
    assert float(standardised.std()) == pytest.approx(1.0, abs=1e-5)
    # a rollout without any cost: no division by zero, the cost term vanishes
    assert torch.equal(scale_cost_advantage(torch.zeros(4), "standardise"), torch.zeros(4))
    assert PRESETS_TRAIN["paper"]["cost_advantage"] == "standardise"  # the authors' code
    assert TrainConfig().cost_advantage == "centre"
    with pytest.raises(RLConfigError, match="cost_advantage must be one of"):
        TrainConfig(cost_advantage="normalise")


def test_lagrange_step_moves_with_the_cost_and_stays_non_negative():
    assert lagrange_step(1.0, 1.4, limit=0.4, lr=0.5) == pytest.approx(1.5)  # over the limit: up
    assert lagrange_step(1.0, 0.2, limit=0.4, lr=0.5) == pytest.approx(0.9)  # under: down
    assert lagrange_step(0.05, 0.0, limit=0.4, lr=0.5) == 0.0  # projected onto lambda >= 0
    assert lagrange_step(0.7, None, limit=0.4, lr=0.5) == 0.7  # no finished episode: unchanged
    assert lagrange_step(0.7, float("nan"), limit=0.4, lr=0.5) == 0.7


def test_gae_against_a_hand_computation():
    # two steps, one env; the episode ends at step 0 (done), so step 0 does not look past it
    rewards = torch.tensor([[1.0], [2.0]])
    values = torch.tensor([[0.5], [1.0]])
    dones = torch.tensor([[True], [False]])
    adv, ret = gae(rewards, values, dones, torch.tensor([3.0]), gamma=0.9, lam=0.8)
    delta1 = 2.0 + 0.9 * 3.0 - 1.0
    delta0 = 1.0 - 0.5
    torch.testing.assert_close(adv, torch.tensor([[delta0], [delta1]]))
    torch.testing.assert_close(ret, adv + values)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_gru_restart_inside_a_sequence_equals_a_fresh_start(preset):
    torch.manual_seed(0)
    net = CrowdNavNet(17, 9, PRESETS[preset])
    T, B, H = 8, 3, 5
    humans, robot = torch.randn(T, B, H, 17), torch.randn(T, B, 9)
    mask = torch.rand(T, B, H) > 0.3
    mask[..., 0] = True
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[5, 1] = True  # env 1 starts a new episode at step 5
    state = torch.randn(B, net.config.gru_hidden)
    mean, value, _ = net(humans, mask, robot, state, starts)
    fresh_mean, fresh_value, _ = net(
        humans[5:, 1:2], mask[5:, 1:2], robot[5:, 1:2], net.initial_state(1), torch.zeros(T - 5, 1, dtype=torch.bool)
    )
    torch.testing.assert_close(mean[5:, 1:2], fresh_mean)
    torch.testing.assert_close(value[5:, 1:2], fresh_value)
    # the other envs did carry their state through (the restart is local)
    carried, *_ = net(
        humans[5:, 0:1], mask[5:, 0:1], robot[5:, 0:1], net.initial_state(1), torch.zeros(T - 5, 1, dtype=torch.bool)
    )
    assert not torch.allclose(mean[5:, 0:1], carried)
    # masked human slots do not change the output
    humans2 = humans.clone()
    humans2[~mask] = 123.0
    mean2, *_ = net(humans2, mask, robot, state, starts)
    torch.testing.assert_close(mean, mean2)


def test_the_wide_preset_doubles_every_width_of_the_cpu_preset():
    cpu, wide = PRESETS["cpu"], PRESETS["wide"]
    for name in ("human_feature", "robot_feature", "hr_attention", "gru_input", "gru_hidden", "head"):
        assert getattr(wide, name) == 2 * getattr(cpu, name), name
    assert wide.human_embed == tuple(2 * w for w in cpu.human_embed)
    assert (wide.attention_heads, wide.qkv_projection, wide.learn_std) == (
        cpu.attention_heads,
        cpu.qkv_projection,
        cpu.learn_std,
    )


def _tiny_config(**changes) -> TrainConfig:
    base = TrainConfig(
        num_envs=8,
        num_steps=16,
        minibatches=2,
        epochs=2,
        total_steps=8 * 16 * 4,
        eval_every=0,
        torch_threads=1,
        checkpoint_minutes=1e6,
        seed=3,
    )
    return dataclasses.replace(base, **changes)


def test_speed_beyond_bound_against_hand_worked_means():
    means = torch.tensor([[0.6, 0.8], [3.0, 4.0], [0.0, -0.5], [-1.2, -1.6]], requires_grad=True)
    # speeds 1, 5, 0.5, 2 against v_max 1: excesses 0, 4, 0, 1
    loss = speed_beyond_bound(torch.linalg.vector_norm(means, dim=-1), 1.0)
    assert float(loss.detach()) == pytest.approx((0 + 16 + 0 + 1) / 4)
    loss.backward()
    # only the means outside the disk are pulled, straight towards its centre: d/dmu = 2 * excess * mu / |mu| / n
    expected = torch.tensor([[0.0, 0.0], [2 * 4 * 0.6 / 4, 2 * 4 * 0.8 / 4], [0.0, 0.0], [-2 * 0.6 / 4, -2 * 0.8 / 4]])
    torch.testing.assert_close(means.grad, expected)
    assert float(speed_beyond_bound(torch.linalg.vector_norm(means.detach(), dim=-1), 5.0)) == 0.0
    with pytest.raises(RLConfigError, match="speed_bound_coef must be a finite number >= 0, got -1"):
        TrainConfig(speed_bound_coef=-1)


def test_the_speed_bound_pulls_means_beyond_the_top_speed_back_into_its_disk(tmp_path):
    """A policy whose means start far outside the disk of commands the world drives (3 m/s, every sample at
    top speed) is pulled back towards it with ``speed_bound_coef``; without it nothing pulls and its means stay
    out there. The log reports the mean speed and the bound's loss either way."""
    final = {}
    for coef in (0.0, 1.0):
        trainer = Trainer(_tiny_config(speed_bound_coef=coef, lr=3e-3, total_steps=8 * 16 * 6), tmp_path / str(coef))
        with torch.no_grad():
            trainer.policy.mean.bias.copy_(torch.tensor([3.0, 0.0]))
        history = trainer.run()
        assert history[0]["mean_speed"] > 2.5 and history[0]["speed_bound_loss"] > 2.0
        final[coef] = history[-1]["mean_speed"]
    assert final[0.0] > 2.5 and final[1.0] < final[0.0] - 0.5, final


def test_truncated_episodes_are_bootstrapped_with_the_critics(tmp_path, monkeypatch):
    from sim.scenario import get_scenario

    scenario = get_scenario("default")
    short = dataclasses.replace(scenario, config=dataclasses.replace(scenario.config, time_limit=2.0))  # 8 moves
    monkeypatch.setattr("rl.env.get_scenario", lambda name: short)
    trainer = Trainer(_tiny_config(lambda_init=0.0), tmp_path)  # Lagrangian: both critics run
    with torch.no_grad():  # a critic that says 100 everywhere makes the bootstrap visible
        trainer.policy.value.bias.fill_(100.0)
        trainer.policy.value.weight.zero_()
        trainer.cost_critic.value.bias.fill_(7.0)
        trainer.cost_critic.value.weight.zero_()
    buf = trainer.rollout()
    truncated = buf["dones"] & (buf["rewards"] > 50)
    assert truncated.any(), "episodes of 8 moves must be cut inside a 16-step rollout"
    # reward of a truncated step = its own reward (|r| <= 2 here) + gamma * 100; cost + gamma * 7
    assert torch.all((buf["rewards"][truncated] - 99.0).abs() < 2.5)
    assert torch.all((buf["costs"][truncated] - 0.99 * 7.0) > -1e-4)
    assert torch.all(buf["rewards"][~buf["dones"]].abs() < 3.0)


def test_plain_ppo_skips_the_cost_critic_and_trains_the_same_policy(tmp_path):
    """Without the Lagrangian (λ = 0) the cost critic is never read: skipping it (its rollout forwards and
    its update) leaves the policy's training bit for bit what it is with the cost critic run beside it."""
    config = _tiny_config(lagrangian=False, total_steps=8 * 16 * 2)
    skipping = Trainer(config, tmp_path / "a")  # one after the other: each seeds torch's generator
    assert not skipping.trains_cost_critic
    untouched = {k: v.clone() for k, v in skipping.cost_critic.state_dict().items()}
    skipping.run()
    training = Trainer(config, tmp_path / "b")
    training.trains_cost_critic = True
    training.run()
    for (name, p), q in zip(skipping.policy.state_dict().items(), training.policy.state_dict().values()):
        assert torch.equal(p, q), name
    assert all(torch.equal(v, skipping.cost_critic.state_dict()[k]) for k, v in untouched.items())
    assert not all(torch.equal(v, training.cost_critic.state_dict()[k]) for k, v in untouched.items())
    assert Trainer(_tiny_config(), tmp_path / "c").trains_cost_critic  # the Lagrangian needs it


@pytest.mark.parametrize("learn_std", [None, False])
def test_the_policy_std_is_learned_or_kept_fixed_as_configured(tmp_path, learn_std):
    """The CPU preset learns its standard deviation; ``learn_std=False`` keeps it at exp(log_std_init) all
    through training, as the authors' code does, while the rest of the policy trains."""
    trainer = Trainer(_tiny_config(learn_std=learn_std, log_std_init=-0.5), tmp_path)
    before = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
    trainer.run()
    after = trainer.policy.state_dict()
    assert torch.equal(before["log_std"], torch.full((2,), -0.5))
    assert torch.equal(after["log_std"], before["log_std"]) == (learn_std is False)
    assert not torch.equal(after["mean.weight"], before["mean.weight"])
    with pytest.raises(RLConfigError, match="learn_std"):
        TrainConfig(learn_std="no")


def test_critic_warmup_trains_the_value_head_alone_and_leaves_every_action_as_it_was(tmp_path):
    """In the ``critic_warmup`` iterations only the value's own head and the cost critic learn: every other
    parameter of the policy, the trunk the value shares with the actor included, keeps its value to the bit
    (a warm start survives them); after them the whole policy trains."""
    trainer = Trainer(_tiny_config(critic_warmup=2, total_steps=8 * 16 * 2), tmp_path)
    head = {id(p) for p in trainer.policy.critic_head_parameters()}
    head_names = {n for n, p in trainer.policy.named_parameters() if id(p) in head}
    assert head_names and all(n.startswith(("critic.", "value.")) for n in head_names)
    before = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
    cost_before = {k: v.clone() for k, v in trainer.cost_critic.state_dict().items()}
    trainer.run()
    after = trainer.policy.state_dict()
    for name, value in before.items():
        assert torch.equal(after[name], value) == (name not in head_names), name
    assert not all(torch.equal(v, trainer.cost_critic.state_dict()[k]) for k, v in cost_before.items())
    resumed = Trainer.resume(tmp_path, changes={"total_steps": 8 * 16 * 3})  # one iteration past the warmup
    resumed.run()
    assert not torch.equal(resumed.policy.state_dict()["mean.weight"], before["mean.weight"])
    assert not torch.equal(resumed.policy.state_dict()["gru.weight_ih"], before["gru.weight_ih"])


def _mpc_imitation_error(policies: list, config: TrainConfig, seed: int, steps: int) -> list[float]:
    """Mean squared distance (m/s)^2 between each policy's mean action and the MPC's, over the states of
    ``steps`` steps of fresh episodes driven by the MPC."""
    from rl.bc import MPCTeacher

    env = SafeCrowdVectorEnv(config.env, config.num_envs)
    teacher = MPCTeacher(env, seed)
    obs, _ = env.reset(seed=seed)
    states = [p.initial_state(config.num_envs) for p in policies]
    starts = np.ones(config.num_envs, dtype=bool)
    errors = np.zeros(len(policies))
    for _ in range(steps):
        target = teacher.actions(env)
        tensors = [x[None] for x in observation_tensors(obs)]
        for i, policy in enumerate(policies):
            with torch.no_grad():
                mean, _, states[i] = policy(*tensors, states[i], torch.from_numpy(starts)[None])
            errors[i] += float(((mean[0].numpy() - target) ** 2).sum(-1).mean())
        obs, _, terminated, truncated, _ = env.step(target)
        starts = terminated | truncated
        teacher.restart(np.flatnonzero(starts))
    return list(errors / steps)


def test_the_dagger_warm_start_imitates_the_mpc_and_is_not_repeated_on_resume(tmp_path, monkeypatch):
    from rl.config import CloneConfig

    config = _tiny_config(env=EnvConfig(scenario=TINY), bc=CloneConfig(rounds=3, epochs=8), total_steps=8 * 16)
    # the same seed: the same initial weights, left untrained
    untrained = Trainer(dataclasses.replace(config, bc=CloneConfig()), tmp_path / "untrained")
    cloned = Trainer(config, tmp_path / "cloned")
    cloned.warm_start()
    assert [r["round"] for r in cloned.bc_history] == [1, 2, 3]
    np.testing.assert_allclose([r["beta"] for r in cloned.bc_history], [1.0, 0.9, 0.81])
    before, after = _mpc_imitation_error([untrained.policy, cloned.policy], config, seed=99, steps=16)
    assert after < 0.7 * before, (before, after)  # on states of episodes it never trained on; measured: 0.83 -> 0.38
    # the warm start was checkpointed: a resumed run goes on to PPO without cloning again
    monkeypatch.setattr("rl.ppo_lag.clone", lambda *a, **k: pytest.fail("cloned again on resume"))
    resumed = Trainer.resume(tmp_path / "cloned")
    for (name, p), q in zip(cloned.policy.state_dict().items(), resumed.policy.state_dict().values()):
        assert torch.equal(p, q), name
    assert [r["bc_loss"] for r in resumed.bc_history] == [r["bc_loss"] for r in cloned.bc_history]
    resumed.run()
    assert resumed.iteration == 1


def test_two_gst_runs_of_one_seed_in_one_process_start_from_the_same_networks(tmp_path):
    """The first GST run in a process loads GST's weights after seeding torch; the networks it then builds
    must be those of a later run of the same seed (a sweep's second run, a rerun in a notebook)."""
    from conformal.gst.predictor import _shipped_model

    _shipped_model.cache_clear()  # as in a fresh process: the first run loads the weights
    config = _tiny_config(env=dataclasses.replace(_tiny_config().env, predictor="gst", scenario=TINY))
    first, second = Trainer(config, tmp_path / "first"), Trainer(config, tmp_path / "second")
    for (name, p), q in zip(first.policy.state_dict().items(), second.policy.state_dict().values()):
        assert torch.equal(p, q), name


def test_the_cost_critic_beside_the_policy_trains_the_same_run_to_the_bit(tmp_path):
    """With torch on one thread each epoch of the cost critic runs on a thread of its own while the policy
    trains; every weight and every logged number must be those of the two trained in turn."""
    config = _tiny_config(epochs=3)
    side = Trainer(config, tmp_path / "side")
    side.run()
    turn = Trainer(config, tmp_path / "turn")  # after the first has run: both draw from torch's generator
    turn.cost_critic_side_by_side = False
    turn.run()
    assert side._side_thread is not None and turn._side_thread is None
    for net in ("policy", "cost_critic"):
        for (name, p), q in zip(getattr(side, net).state_dict().items(), getattr(turn, net).state_dict().values()):
            assert torch.equal(p, q), f"{net}.{name}"
    timing = ("sps", "rollout_sps")
    assert [{k: v for k, v in r.items() if k not in timing} for r in side.history] == [
        {k: v for k, v in r.items() if k not in timing} for r in turn.history
    ]
    assert all(r["cost_value_loss"] > 0 for r in side.history)


def test_checkpoint_and_resume_continue_the_same_run(tmp_path):
    config = _tiny_config(total_steps=8 * 16 * 4)
    straight = Trainer(config, tmp_path / "a")
    straight.run()
    half = Trainer(dataclasses.replace(config, total_steps=8 * 16 * 2), tmp_path / "b")
    half.run()
    # the finished half, trained further
    resumed = Trainer.resume(tmp_path / "b", changes={"total_steps": config.total_steps})
    resumed.run()
    for (name, p), q in zip(straight.policy.state_dict().items(), resumed.policy.state_dict().values()):
        torch.testing.assert_close(p, q, msg=name)
    assert resumed.multiplier == straight.multiplier
    assert [r["episode_cost"] for r in resumed.history if "episode_cost" in r] == [
        r["episode_cost"] for r in straight.history if "episode_cost" in r
    ]


def test_init_from_starts_a_run_from_a_policy_file_and_its_resume_no_longer_needs_it(tmp_path, capsys):
    from rl.cli import main

    first = Trainer(_tiny_config(), tmp_path / "first")
    first.run()
    source = tmp_path / "start.pt"
    source.write_bytes((tmp_path / "first" / "policy.pt").read_bytes())
    config = _tiny_config(init_from=str(source), seed=4, total_steps=8 * 16 * 2)
    tuned = Trainer(config, tmp_path / "tuned")
    for (name, p), q in zip(first.policy.state_dict().items(), tuned.policy.state_dict().values()):
        torch.testing.assert_close(p, q, msg=name)  # every policy weight, the learned std included
    fresh = Trainer(_tiny_config(seed=4), tmp_path / "fresh")
    assert not torch.equal(fresh.policy.mean.weight, tuned.policy.mean.weight)
    tuned.run()
    moved = {k: v.clone() for k, v in tuned.policy.state_dict().items()}
    source.unlink()  # a resume takes the weights from its checkpoint, not from the file it started from
    resumed = Trainer.resume(tmp_path / "tuned")
    for (name, p), q in zip(moved.items(), resumed.policy.state_dict().values()):
        torch.testing.assert_close(p, q, msg=name)
    # a policy whose tokens differ from the run's (no radii: 12 numbers a person, not 17) is one line, exit 2
    capsys.readouterr()
    args = ["--method", "ours-cv", "--out", str(tmp_path / "bad"), "--set", "init_from=rl-noaci", "total_steps=128"]
    assert main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "does not fit this run's observation" in lines[0], lines
    with pytest.raises(RLConfigError, match="two warm starts"):
        _tiny_config(init_from="ours-cv", bc=dataclasses.replace(config.bc, rounds=1))


@pytest.mark.parametrize("network", ["cpu", "wide"])
def test_rl_planner_sees_what_the_policy_saw_in_training(tmp_path, network):
    """Evaluating a policy through the Planner protocol reproduces its training environment's actions (the
    policy file carries its network's widths)."""
    from planners import EpisodeInfo
    from rl.policy import RLPlanner
    from rl.ppo_lag import export_policy, make_networks
    from sim.world import CrowdWorld

    config = _tiny_config(num_envs=1, minibatches=1, network=network)
    env = SafeCrowdVectorEnv(config.env, num_envs=1)
    torch.manual_seed(1)
    policy, _ = make_networks(config, env)
    export_policy(policy, config, tmp_path / "policy.pt", 0, 0.0)
    obs, _ = env.reset(seed=4)
    state, start = policy.initial_state(1), torch.ones(1, 1, dtype=torch.bool)
    trained_actions = []
    for _ in range(40):
        with torch.no_grad():
            mean, _, state = policy(
                torch.from_numpy(obs["humans"])[None],
                torch.from_numpy(obs["human_mask"])[None],
                torch.from_numpy(obs["robot"])[None],
                state,
                start,
            )
        start = torch.zeros(1, 1, dtype=torch.bool)
        trained_actions.append(mean[0, 0].numpy().astype(np.float64))
        obs, _, terminated, truncated, _ = env.step(mean[0].numpy())
        if terminated[0] or truncated[0]:
            break
    cfg = env.world.config
    world = CrowdWorld(cfg, 1)
    world.reset([np.random.SeedSequence(4, spawn_key=(0, 0))])  # the env's first episode of slot 0
    planner = RLPlanner.from_file(tmp_path / "policy.pt")
    planner.reset(0, EpisodeInfo("default", cfg.dt, cfg.time_limit, cfg.robot.radius, cfg.robot.v_max))
    for expected in trained_actions:
        action = planner.act(world.observe()[0])
        np.testing.assert_allclose(action, expected, rtol=1e-6, atol=1e-7)
        world.step(action[None])
    assert len(trained_actions) >= 10


def _shipped_policy_in_default_worlds(method: str, num_envs: int, seed: int):
    """(the shipped policy of ``method``, the default scenario's EpisodeInfo, ``num_envs`` default worlds reset
    from ``seed``): what the batched planner's tests drive."""
    from planners import EpisodeInfo
    from rl.policy import LoadedPolicy, shipped_policy
    from sim.scenario import get_scenario
    from sim.world import CrowdWorld

    scenario = get_scenario("default")
    world = CrowdWorld(scenario.config, num_envs)
    world.reset([np.random.SeedSequence(seed, spawn_key=(b,)) for b in range(num_envs)])
    return LoadedPolicy.load(shipped_policy(method)), EpisodeInfo.from_scenario(scenario), world


@pytest.mark.parametrize("method", ["ours-gst-bc", "ours-cv-bc"])
def test_the_batched_planner_gives_each_environment_the_actions_of_its_own_planner(method):
    """Fed the same observations, the batched planner (one call for 5 environments, two of them starting new
    episodes midway) and one RLPlanner per environment give the same actions, but for the last bits of
    their different kernels."""
    from rl.policy import BatchedRLPlanner, RLPlanner

    B = 5
    policy, info, world = _shipped_policy_in_default_worlds(method, B, seed=3)
    batched = BatchedRLPlanner(policy, B, name=method)
    batched.reset_envs(np.arange(B), list(range(B)), info)
    alone = [RLPlanner(policy, name=method) for _ in range(B)]
    for b, planner in enumerate(alone):
        planner.reset(b, info)
    active = np.array([True, True, True, False, True])  # slot 3 idle for a while
    for step in range(30):
        if step == 12:  # slots 1 and 3 start new episodes
            restarted = [1, 3]
            world.reset([np.random.SeedSequence(4, spawn_key=(b,)) for b in restarted], restarted)
            batched.reset_envs(restarted, restarted, info)
            for b in restarted:
                alone[b].reset(b, info)
            active[:] = True
        obs = world.observe()
        actions = batched.act_batch(obs, active)
        assert not actions[~active].any()
        for b in np.flatnonzero(active):
            np.testing.assert_allclose(actions[b], alone[b].act(obs[b]), atol=1e-5, err_msg=f"step {step} env {b}")
        world.step(actions)


@pytest.mark.parametrize(
    "method", ["ours-gst-bc", "ours-cv-bc", "ours-cv-bc-wide", "ours-gst-bc-wide", "ours-cv-bc-wide-fixedstd"]
)
def test_the_batched_planner_gives_an_environment_the_same_bits_whatever_shares_its_call(method):
    """Where a call's kernels stop depending on its size varies with the processor; the batched planner's
    floors (its network's rows, GST's scenes) must cover it: 32 environments acted on in one call give, to the
    bit, the actions they get acted on in chunks of 1, 5, 9 or 13 (each once a step, in a shuffled order)."""
    from rl.policy import BatchedRLPlanner

    B = 32
    policy, info, world = _shipped_policy_in_default_worlds(method, B, seed=5)
    together, chunked = (BatchedRLPlanner(policy, B, name=method) for _ in range(2))
    for planner in (together, chunked):
        planner.reset_envs(np.arange(B), list(range(B)), info)
    rng = np.random.default_rng(0)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)  # as evaluate runs it
        for step, chunk in enumerate((1, 5, 9, 13)):
            obs = world.observe()
            actions = together.act_batch(obs)
            pieces = np.zeros_like(actions)
            order = rng.permutation(B)
            for start in range(0, B, chunk):
                active = np.zeros(B, bool)
                active[order[start : start + chunk]] = True
                pieces[active] = chunked.act_batch(obs, active)[active]
            np.testing.assert_array_equal(pieces, actions, err_msg=f"step {step}, chunks of {chunk}")
            world.step(actions)
    finally:
        torch.set_num_threads(before)


def test_a_policy_with_sampled_radii_is_refused_by_the_batched_planner_in_one_line():
    """Sampled DtACI radii draw from one generator for the whole batch, so a batch would decide an episode's
    radii: refused, naming the setting."""
    from conformal import DtACIConfig
    from rl.policy import BatchedRLPlanner, LoadedPolicy, shipped_policy

    policy = LoadedPolicy.load(shipped_policy("ours-cv-bc"))
    env = dataclasses.replace(policy.config.env, dtaci=DtACIConfig(summary="sample"))
    sampled = dataclasses.replace(policy, config=dataclasses.replace(policy.config, env=env))
    with pytest.raises(ValueError, match="summary 'sample'"):
        BatchedRLPlanner(sampled, 4)


TINY = str(Path(__file__).with_name("data") / "tiny.yaml")  # 6 people in a small arena, 10 s episodes


def test_a_short_training_run_on_a_tiny_scenario_lowers_the_episode_cost(tmp_path):
    config = TrainConfig(
        env=EnvConfig(scenario=TINY),
        num_envs=16,
        num_steps=16,
        minibatches=2,
        epochs=4,
        lr=1e-3,
        total_steps=16 * 16 * 60,
        eval_every=0,
        torch_threads=1,
        checkpoint_minutes=1e9,
        seed=0,
        cost_limit=0.0,
        lambda_init=1.0,
        lambda_lr=0.2,
    )
    history = Trainer(config, tmp_path).run()
    costs = [r["episode_cost"] for r in history if r.get("episode_cost") is not None]
    first, last = np.mean(costs[:10]), np.mean(costs[-10:])
    assert last < 0.75 * first, (first, last)  # measured: 2.16 -> 1.20
    assert history[-1]["lambda"] > 1.0  # the cost stayed above the limit 0: lambda kept rising


@pytest.mark.parametrize("backend", ["local", pytest.param("ray", marks=pytest.mark.slow)])
def test_train_sweep_makes_one_resumable_run_per_combination(tmp_path, backend):
    from rl.cli import main

    base = [
        "--method",
        "rl-noaci",
        "--threads",
        "1",
        "--set",
        f"env.scenario={TINY}",
        "num_envs=4",
        "num_steps=8",
        "minibatches=2",
        "epochs=1",
        "total_steps=64",
        "eval_every=0",
        "--sweep",
        "seed=0,1",
        "--out",
        str(tmp_path / "sweep"),
        "--backend",
        backend,
    ]
    assert main(base) == 0
    runs = sorted(p.name for p in (tmp_path / "sweep").iterdir())
    assert runs == ["rl-noaci__seed=0", "rl-noaci__seed=1"]
    for run in runs:
        assert (tmp_path / "sweep" / run / "policy.pt").is_file()
    assert main(base) == 0  # everything finished: the rerun resumes each run and stops at once


def test_a_stop_request_stops_a_local_sweep_not_only_its_current_run(tmp_path, monkeypatch):
    from rl import cli

    calls = []
    monkeypatch.setattr(cli, "_train", lambda config, out, *a, **k: calls.append(out.name) or cli.EXIT_STOPPED)
    args = ["--method", "rl-noaci", "--sweep", "seed=0,1,2", "--out", str(tmp_path / "sweep")]
    assert cli.main(args) == cli.EXIT_STOPPED
    assert calls == ["rl-noaci__seed=0"]


@pytest.mark.slow
def test_sigterm_to_a_ray_sweep_checkpoints_every_run_after_its_iteration(tmp_path):
    """The driver cancels its tasks; each run's SIGINT handler (Ray's cancel calls it) stops it after the
    current iteration with a checkpoint, and the driver exits 130."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "sweep"
    small = ["num_envs=4", "num_steps=8", "minibatches=2", "epochs=1", "total_steps=100000000", "eval_every=0"]
    command = [sys.executable, "-m", "rl.cli", "--method", "rl-noaci", "--threads", "1", "--set"]
    command += [f"env.scenario={TINY}", *small, "--sweep", "seed=0,1", "--out", str(out), "--backend", "ray"]
    runs = [out / "rl-noaci__seed=0", out / "rl-noaci__seed=1"]
    driver = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 240
        while not all((r / "train.log").is_file() and '"iteration"' in (r / "train.log").read_text() for r in runs):
            assert driver.poll() is None and time.monotonic() < deadline, driver.communicate()[0]
            time.sleep(0.5)
        driver.send_signal(signal.SIGTERM)
        output = driver.communicate(timeout=120)[0]
    finally:
        driver.kill()
    assert driver.returncode == 130, output
    for run in runs:
        stopped = [line for line in (run / "train.log").read_text().splitlines() if line.startswith("stopped at")]
        step = torch.load(run / "checkpoint.pt", weights_only=False)["global_step"]
        assert stopped == [f"stopped at step {step}; resume with: train --resume {run}"] and step > 0, output


def test_resuming_from_a_damaged_checkpoint_is_one_line_and_exit_2(tmp_path, capsys):
    from rl.cli import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(b"PK\x03\x04" + bytes(64))  # a copy cut short
    assert main(["--resume", str(run)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--resume:" in lines[0] and "is not a file written by train" in lines[0], lines


def test_a_run_stopped_in_its_warm_start_says_nothing_was_saved_and_names_the_command_that_starts_it(
    tmp_path, capsys, monkeypatch
):
    """DAgger's teachers (an MPC per environment, solver state and all) are not checkpointed, so a stop
    between its rounds leaves no checkpoint: train must say so and name the command that starts the run
    again, not a ``--resume`` that then fails; that command starts it, with its own settings."""
    import contextlib
    import shlex

    from rl import cli

    run = tmp_path / "run"
    first = ["--method", "ours-cv", "--threads", "1", "--out", str(run), "--set", f"env.scenario={TINY}"]
    small = ["num_envs=4", "num_steps=8", "minibatches=2", "epochs=1", "total_steps=32", "eval_every=0"]
    polls = []

    @contextlib.contextmanager
    def stop_after_one_round():
        yield lambda: polls.append(1) or len(polls) > 1

    monkeypatch.setattr(cli, "stop_requests", stop_after_one_round)
    assert cli.main([*first, *small, "bc.rounds=2", "bc.epochs=1"]) == cli.EXIT_STOPPED
    err = capsys.readouterr().err
    assert "stopped during the behaviour-cloning warm start (1 of 2 rounds done)" in err, err
    assert "nothing to resume; start it again with " + shlex.join(["train", *first, *small, "bc.rounds=2"]) in err
    assert not (run / "checkpoint.pt").exists()
    assert cli.main(["--resume", str(run)]) == 2
    assert "no checkpoint.pt there; the run there stopped before its first checkpoint" in capsys.readouterr().err
    monkeypatch.undo()
    assert cli.main([*first, *small, "bc.rounds=1", "bc.epochs=1"]) == 0
    assert json.loads((run / "config.json").read_text())["bc"]["rounds"] == 1  # not the stopped run's 2
    assert (run / "checkpoint.pt").is_file()


def test_resume_may_change_the_budget_and_the_optimisation_settings_and_nothing_else(tmp_path, capsys):
    from rl.cli import main

    run = tmp_path / "run"
    first = ["--method", "rl-noaci", "--threads", "1", "--out", str(run), "--set", f"env.scenario={TINY}"]
    small = ["num_envs=4", "num_steps=8", "minibatches=2", "epochs=1", "total_steps=32", "eval_every=0"]
    assert main([*first, *small]) == 0
    assert main(["--resume", str(run), "--set", "lr=0.1"]) == 2
    assert "only total_steps, anneal_lr, anneal_from_step, lambda_lr may change, got 'lr'" in capsys.readouterr().err
    assert main(["--resume", str(run), "--threads", "1", "--set", "total_steps=64"]) == 0
    history = [json.loads(line) for line in (run / "history.jsonl").read_text().splitlines()]
    assert history[-1]["step"] == 64 and json.loads((run / "config.json").read_text())["total_steps"] == 64


def test_a_resume_with_a_new_lambda_lr_moves_the_multiplier_at_that_rate_from_the_checkpoint(tmp_path):
    """A fork of a Lagrangian run with ``--set lambda_lr=0`` keeps λ where the checkpoint left it (it rose
    before: every finished episode costs more than the limit 0), and records the new step size."""
    from rl.cli import main

    run = tmp_path / "run"
    first = ["--method", "ours-cv", "--threads", "1", "--out", str(run), "--set", f"env.scenario={TINY}"]
    small = ["num_envs=16", "num_steps=16", "minibatches=2", "epochs=1", "eval_every=0", "cost_limit=0"]
    assert main([*first, *small, "lambda_lr=0.2", "total_steps=1536"]) == 0  # 6 iterations
    before = [json.loads(line)["lambda"] for line in (run / "history.jsonl").read_text().splitlines()]
    assert before[-1] > before[0] > 0, before
    assert main(["--resume", str(run), "--threads", "1", "--set", "total_steps=2560", "lambda_lr=0"]) == 0
    after = [json.loads(line)["lambda"] for line in (run / "history.jsonl").read_text().splitlines()][6:]
    assert after == [before[-1]] * 4 and json.loads((run / "config.json").read_text())["lambda_lr"] == 0


def test_the_learning_rate_holds_then_decays_linearly_to_zero_from_anneal_from_step():
    from rl.config import TrainConfig

    steps = dict(num_envs=4, num_steps=8, minibatches=2)  # 32 steps per iteration
    assert [TrainConfig(**steps, total_steps=320).lr_fraction(i) for i in (0, 5, 9)] == [1.0, 1.0, 1.0]
    whole = TrainConfig(**steps, total_steps=320, anneal_lr=True)
    assert [whole.lr_fraction(i) for i in (0, 5, 9)] == pytest.approx([1.0, 0.5, 0.1])  # 1 - i / iterations, as before
    late = TrainConfig(**steps, total_steps=320, anneal_lr=True, anneal_from_step=192)  # iteration 6 on
    assert [late.lr_fraction(i) for i in (0, 5, 6, 7, 9)] == pytest.approx([1.0, 1.0, 1.0, 0.75, 0.25])
    with pytest.raises(RLConfigError, match="anneal_from_step must lie in \\[0, total_steps = 320\\), got 320"):
        TrainConfig(**steps, total_steps=320, anneal_from_step=320)


def test_a_resumed_run_may_anneal_its_learning_rate_from_where_it_stopped(tmp_path, capsys):
    from rl.cli import main
    from rl.ppo_lag import Trainer

    run = tmp_path / "run"
    first = ["--method", "rl-noaci", "--threads", "1", "--out", str(run), "--set", f"env.scenario={TINY}"]
    small = ["num_envs=4", "num_steps=8", "minibatches=2", "epochs=1", "total_steps=32", "eval_every=0", "lr=0.001"]
    assert main([*first, *small]) == 0
    bad = ["--resume", str(run), "--set", "anneal_lr=true", "anneal_from_step=96", "total_steps=96"]
    assert main(bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "anneal_from_step must lie in [0, total_steps = 96), got 96" in err[0], err
    assert json.loads((run / "config.json").read_text())["total_steps"] == 32  # nothing changed
    fine_tune = ["--resume", str(run), "--threads", "1", "--set", "anneal_lr=true", "anneal_from_step=32"]
    assert main([*fine_tune, "total_steps=96"]) == 0  # iterations 1 and 2 at the full rate and half of it
    trainer = Trainer.resume(run)
    saved = json.loads((run / "config.json").read_text())
    assert (saved["anneal_lr"], saved["anneal_from_step"], saved["total_steps"]) == (True, 32, 96)
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(0.001 / 2)  # the last update's rate
    history = [json.loads(line) for line in (run / "history.jsonl").read_text().splitlines()]
    assert [row["lr"] for row in history] == pytest.approx([0.001, 0.001, 0.0005])
    assert trainer.cost_optimizer.param_groups[0]["lr"] == pytest.approx(trainer.config.cost_lr / 2)


def test_curves_read_a_run_from_its_train_log_where_it_has_no_history(tmp_path, capsys):
    from rl.cli import main
    from rl.curves import main as curves_main
    from rl.curves import read_history

    run = tmp_path / "run"
    first = ["--method", "rl-noaci", "--threads", "1", "--out", str(run), "--set", f"env.scenario={TINY}"]
    small = ["num_envs=4", "num_steps=8", "minibatches=2", "epochs=1", "total_steps=64", "eval_every=0"]
    assert main([*first, *small]) == 0
    history = read_history(run)
    (run / "history.jsonl").unlink()  # a probe committed with its log only
    from_log = read_history(run)
    assert [r["iteration"] for r in from_log] == [r["iteration"] for r in history] == [1, 2]
    for row, logged in zip(history, from_log):
        assert logged.keys() == row.keys()  # a key the log dropped would be a curve the log cannot draw
        assert logged == pytest.approx(row, abs=1e-5, nan_ok=True)
    # a resume logs again the iterations after its checkpoint: the later line is the curve; a cut line is skipped
    lines = (run / "train.log").read_text().splitlines()
    rows = [json.loads(line) for line in lines if line.startswith("{")]
    again = {**rows[1], "value_loss": 123.0}
    log = [lines[0], *map(json.dumps, rows), "resumed rl-noaci at step 32", json.dumps(again), '{"iteration": 3, "st']
    (run / "train.log").write_text("\n".join(log) + "\n")
    assert [(r["iteration"], r["value_loss"]) for r in read_history(run)] == [
        (1, rows[0]["value_loss"]),
        (2, 123.0),
    ]
    (run / "train.log").write_text("started rl-noaci at step 0\n")
    assert curves_main([str(run), "--out", str(tmp_path / "c.png")]) == 2
    assert "holds no iteration lines" in capsys.readouterr().err
    (run / "train.log").unlink()
    assert curves_main([str(run), "--out", str(tmp_path / "c.png")]) == 2
    assert "neither" in capsys.readouterr().err and not (tmp_path / "c.png").exists()


def test_numbers_in_exponent_form_are_numbers_in_set_and_in_config_files(tmp_path):
    """PyYAML reads ``3e-5`` as a string (YAML 1.1 floats need a dot); a learning rate is written that way."""
    from rl.cli import build_config

    config = build_config("ours-cv", "cpu", None, ["lr=2e-4", "cost_lr=1E-4", "lambda_lr=1.5e-3", "seed=7"])
    assert (config.lr, config.cost_lr, config.lambda_lr, config.seed) == (2e-4, 1e-4, 1.5e-3, 7)
    config = build_config("ours-cv", "cpu", None, ["total_steps=1e7", "anneal_from_step=6.9e6"])
    assert (config.total_steps, config.anneal_from_step) == (10_000_000, 6_900_000)
    assert type(config.total_steps) is int
    with pytest.raises(RLConfigError, match="total_steps must be an integer, got 1000.5"):
        build_config("ours-cv", "cpu", None, ["total_steps=1.0005e3"])
    path = tmp_path / "run.yaml"
    path.write_text("lr: 3e-5\ncost_lr: 1.5e-5\nenv: {predictor: gst}\n")
    config = build_config(None, "cpu", str(path), [])
    assert (config.lr, config.cost_lr, config.env.predictor) == (3e-5, 1.5e-5, "gst")


def test_an_unknown_training_scenario_is_one_line_before_anything_is_written(tmp_path, capsys):
    from rl.cli import main

    out = tmp_path / "run"
    assert main(["--method", "ours-cv", "--out", str(out), "--set", "env.scenario=nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "env.scenario: unknown scenario 'nope'" in err[0], err
    assert not out.exists()


def test_ship_writes_the_policy_and_its_provenance_from_the_run(tmp_path, capsys):
    from rl.cli import main
    from rl.policy import LoadedPolicy
    from rl.ship import main as ship_main

    run = tmp_path / "run"
    first = ["--method", "rl-noaci", "--threads", "1", "--out", str(run), "--set", f"env.scenario={TINY}"]
    small = ["num_envs=4", "num_steps=8", "minibatches=2", "epochs=1", "total_steps=32", "eval_every=2"]
    assert main([*first, *small]) == 0
    assert main(["--resume", str(run), "--threads", "1", "--set", "total_steps=64"]) == 0
    dest = tmp_path / "policies"
    assert ship_main([str(run), "tiny-noaci", "--title", "a tiny test", "--dest", str(dest)]) == 0
    folder = dest / "tiny-noaci"
    assert sorted(p.name for p in folder.iterdir()) == ["COMMAND.md", "config.json", "history.jsonl", "policy.pt"]
    text = (folder / "COMMAND.md").read_text()
    started = " ".join(["train", *first, *small])
    assert text.startswith("# tiny-noaci: a tiny test\n") and f"`{started}`" in text, text
    assert "Budget: 64 environment steps (2 iterations of 4 envs x 8 steps)" in text, text
    assert "resumed once (at step 32)" in text and "no Lagrangian" in text, text
    resumed = f"train --resume {run} --threads 1 --set total_steps=64"
    assert f"- Resumed at step 32 with new settings: `{resumed}`." in text, text
    assert "Last periodic evaluation" in text, text
    assert LoadedPolicy.load(folder / "policy.pt").steps == 64

    assert main(["--resume", str(run), "--threads", "1", "--set", "total_steps=96"]) == 0
    (run / "train.log").write_text((run / "train.log").read_text().rsplit("finished", 1)[0])  # killed mid-run
    capsys.readouterr()
    assert ship_main([str(run), "tiny-noaci", "--title", "again", "--dest", str(dest)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has not finished" in err[0], err
    assert (folder / "COMMAND.md").read_text() == text  # the shipped policy is untouched
    (run / "policy.pt").write_bytes((run / "policy.pt").read_bytes()[:100])  # a copy cut short
    assert ship_main([str(run), "tiny-noaci", "--title", "again", "--dest", str(dest)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a file written by train" in err[0], err


def test_average_writes_the_mean_of_one_runs_policies_and_refuses_policies_of_different_runs(tmp_path, capsys):
    from rl.average import main as average_main
    from rl.policy import POLICY_DIR, LoadedPolicy

    members = ["ours-gst-bc-28m-anneal", "ours-gst-bc-30m-anneal"]  # the same run, 2 M steps apart
    dest = tmp_path / "policies"
    assert average_main(["mean", *members, "--dest", str(dest)]) == 0
    folder = dest / "mean"
    assert sorted(p.name for p in folder.iterdir()) == ["COMMAND.md", "config.json", "policy.pt"]
    mean = torch.load(folder / "policy.pt", map_location="cpu", weights_only=False)
    a, b = (torch.load(POLICY_DIR / m / "policy.pt", map_location="cpu", weights_only=False) for m in members)
    for key, value in mean["state_dict"].items():
        assert value.dtype == a["state_dict"][key].dtype, key
        torch.testing.assert_close(value, (a["state_dict"][key] + b["state_dict"][key]) / 2, rtol=0, atol=1e-7)
    assert not torch.equal(mean["state_dict"]["mean.weight"], b["state_dict"]["mean.weight"])
    assert mean["config"] == b["config"] and mean["steps"] == b["steps"] and mean["averaged_from"] == members
    assert json.loads((folder / "config.json").read_text()) == json.loads(
        (POLICY_DIR / members[-1] / "config.json").read_text()
    )
    text = (folder / "COMMAND.md").read_text()
    assert f"`python -m rl.average mean {' '.join(members)}`" in text and "29,998,080 environment steps" in text
    assert LoadedPolicy.load(folder / "policy.pt").steps == b["steps"]

    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / "policy.pt").write_text("version https://git-lfs.github.com/spec/v1\n")  # an LFS pointer
    for args, message in (
        (["other", "ours-gst-bc-30m-anneal", str(damaged)], "is not a file written by train"),
        (["other", "ours-gst-bc-30m-anneal", "ours-cv-bc"], "differ in env"),  # CV predictions, not GST
        (["other", "ours-gst-bc-30m-anneal"], "at least two policies"),
        (["other", "ours-gst-bc-30m-anneal", str(tmp_path / "nowhere")], "neither a folder with a policy.pt"),
        (["Bad Name", *members], "policy name 'Bad Name'"),
    ):
        capsys.readouterr()
        assert average_main([*args, "--dest", str(dest)]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
        assert not (dest / "other").exists()


def test_a_resume_before_the_first_iteration_is_read_as_a_resume_not_as_the_start(tmp_path):
    """A run stopped right after its warm start resumes at step 0; train logs that "resumed", and logs
    written before it did ("started ... (command: train --resume ...)") are read the same way."""
    from rl.ship import read_run_log

    start = "train --method ours-cv --out runs/x --set bc.rounds=24"
    log = tmp_path / "train.log"
    log.write_text(
        f"started ours-cv at step 0 (command: {start}): {{}}\n"
        "started ours-cv at step 0 (command: train --resume runs/x --threads 1): {}\n"
        "stopped at step 3840; resume with: train --resume runs/x\n"
        "resumed ours-cv at step 3840 (command: train --resume runs/x --set anneal_lr=true): {}\n"
        "finished at step 7680 in 0.01 h of training\n"
    )
    read = read_run_log(log)
    assert read.command == start
    assert read.resumed_at == [0, 3840] and read.finished_step == 7680
    assert read.resumes == [
        (0, "train --resume runs/x --threads 1"),
        (3840, "train --resume runs/x --set anneal_lr=true"),
    ]


def test_episodes_run_torch_on_one_thread_and_leave_it_as_found():
    """Evaluation infers for one scene per call, where torch's second thread only waits on the first (and
    stalls on a busy machine); the caller's thread count comes back when the job ends."""
    from harness.runner import Job, Outputs, run_job
    from sim.scenario import get_scenario

    seen = []

    class CountThreads:
        def setup(self, world): ...
        def start(self, envs, tasks): ...
        def step(self, observation, active):
            seen.append(torch.get_num_threads())

        def finish(self, env, task, trajectory): ...

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        job = Job("ours-cv", get_scenario("default"), ((0, 0),))
        assert len(list(run_job(job, Outputs(), observer=CountThreads()))) == 1
        assert seen and set(seen) == {1}
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_the_cost_breakdown_of_hand_made_episodes():
    from rl.costs import cost_breakdown

    # two successes (0.2, 0.6), one collision (3.0), one timeout (0.2): 4.0 of cost in all
    split = cost_breakdown([(1, 0.2), (2, 3.0), (1, 0.6), (3, 0.2)], limit=0.4)
    assert split["episodes"] == 4 and split["mean_cost"] == pytest.approx(1.0)
    assert split["success"] == pytest.approx(
        {"episodes": 2, "rate": 0.5, "mean_cost": 0.4, "share_of_cost": 0.2, "above_limit": 0.5}
    )
    assert split["collision"] == pytest.approx(
        {"episodes": 1, "rate": 0.25, "mean_cost": 3.0, "share_of_cost": 0.75, "above_limit": 1.0}
    )
    assert split["timeout"]["share_of_cost"] == pytest.approx(0.05) and split["timeout"]["above_limit"] == 0.0


def test_rl_costs_runs_a_shipped_policy_and_refuses_an_unknown_one_in_one_line(capsys):
    from rl.costs import main

    assert main(["ours-cv", "--episodes", "4"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[2].startswith("| ours-cv | 4 | ") and len(table) == 3, table
    assert main(["ours-cv", "no-such-policy"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and "no-such-policy" in captured.err
