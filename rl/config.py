"""Configuration of the learner: network widths, behaviour cloning and training, as frozen dataclasses.

Kept apart from the modules that need torch, so a config can be read, checked and printed without it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from .env import EnvConfig, RLConfigError


@dataclass(frozen=True)
class NetworkConfig:
    """Widths of the network. ``PRESETS["paper"]`` holds the authors' sizes, ``"cpu"`` (default) a
    narrower version that trains several times faster on a CPU, ``"wide"`` the CPU preset twice as wide in
    every layer (about four times its parameters)."""

    human_embed: tuple[int, int] = (32, 32)
    """Widths of the per-human MLP before self-attention (paper: 128, 512)."""
    qkv_projection: bool = False
    """Extra Q, K, V Linear layers before the attention's own projections (the authors' code has them)."""
    attention_heads: int = 2
    """Heads of the human-human self-attention (paper: 8)."""
    human_feature: int = 32
    """Width of each human's feature after self-attention (paper: 256)."""
    robot_feature: int = 64
    """Width of the robot's feature (paper: 256)."""
    hr_attention: int = 32
    """Width of the robot-human attention's query and keys (paper: 64)."""
    gru_input: int = 64
    """Width of the GRU input, half from the robot, half from the attended humans (paper: 128)."""
    gru_hidden: int = 64
    """GRU state size (paper: 128)."""
    head: int = 64
    """Width of the actor and critic MLPs (two tanh layers each; paper: 256)."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy (state independent)."""
    learn_std: bool = True
    """Learn the standard deviation (CrowdNav++); the authors' code keeps it at exp(log_std_init) = 1."""

    def __post_init__(self) -> None:
        for name in (
            "attention_heads",
            "human_feature",
            "robot_feature",
            "hr_attention",
            "gru_input",
            "gru_hidden",
            "head",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"network.{name} must be a positive integer, got {value!r}")
        if len(self.human_embed) != 2 or min(self.human_embed) < 1:
            raise ValueError(f"network.human_embed must be two positive widths, got {self.human_embed!r}")
        if self.human_embed[1] % self.attention_heads:
            raise ValueError(
                f"network.attention_heads ({self.attention_heads}) must divide "
                f"network.human_embed[1] ({self.human_embed[1]})"
            )
        if self.gru_input % 2:
            raise ValueError(f"network.gru_input must be even, got {self.gru_input!r}")


PRESETS = {
    "cpu": NetworkConfig(),
    "paper": NetworkConfig(
        human_embed=(128, 512),
        qkv_projection=True,
        attention_heads=8,
        human_feature=256,
        robot_feature=256,
        hr_attention=64,
        gru_input=128,
        gru_hidden=128,
        head=256,
        learn_std=False,
    ),
    "wide": NetworkConfig(
        human_embed=(64, 64),
        human_feature=64,
        robot_feature=128,
        hr_attention=64,
        gru_input=128,
        gru_hidden=128,
        head=128,
    ),
}


@dataclass(frozen=True)
class CloneConfig:
    """DAgger rounds and the fit."""

    rounds: int = 0
    """Collection rounds (0: no warm start); each is ``num_steps`` steps of every environment."""
    beta_decay: float = 0.9
    """The MPC drives an episode with probability ``beta_decay ** round``."""
    epochs: int = 4
    """Passes over all data collected so far after each round."""
    lr: float = 1e-3
    minibatch: int = 64
    """Sequences per gradient step."""


COST_ADVANTAGE_SCALINGS = ("centre", "standardise")
"""Values of :attr:`TrainConfig.cost_advantage`."""


RESUME_SETTINGS = ("total_steps", "anneal_lr", "anneal_from_step", "lambda_lr")
"""The :class:`TrainConfig` fields ``train --resume`` may change: the budget, the learning-rate schedule and
the multiplier's step size (optimisation settings: the policy, its inputs and the constraint stay the run's)."""


@dataclass(frozen=True)
class TrainConfig:
    """Every hyperparameter of a training run. ``PRESETS_TRAIN["paper"]`` holds the authors' values."""

    method: str = "ours-cv"
    """Name of the policy (recorded with the run)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    network: str = "cpu"
    """Network preset (``rl.config.PRESETS``): ``"cpu"``, ``"wide"`` or ``"paper"``."""
    log_std_init: float | None = None
    """Initial log standard deviation of the policy (None: the preset's, 0)."""
    learn_std: bool | None = None
    """Learn the policy's standard deviation (None: the preset's; the authors' code keeps it fixed)."""
    bc: CloneConfig = field(default_factory=CloneConfig)
    """Behaviour-cloning warm start from the conformal MPC (``bc.rounds`` 0: train from scratch)."""
    init_from: str | None = None
    """Start from a trained policy instead of fresh weights: a shipped method's name or a policy.pt /
    checkpoint.pt path (its network and observation must be this run's). Its actor and reward critic come
    along; the cost critic, the optimisers and λ (``lambda_init``) start afresh, so pair it with
    ``critic_warmup``. The run's budget counts only its own steps."""
    critic_warmup: int = 0
    """First PPO iterations that train only the critics: the cost critic and the value's own head (its MLP
    and output layer), not the trunk the value shares with the actor, so the actor keeps its warm start
    meanwhile, to the bit."""
    seed: int = 0
    total_steps: int = 10_000_000
    """Environment steps (all environments together) to train for."""
    num_envs: int = 128
    num_steps: int = 30
    """Steps per environment in one rollout (also the recurrent sequence length)."""
    epochs: int = 5
    minibatches: int = 4
    """Minibatches per epoch; each is ``num_envs / minibatches`` whole sequences (paper: 32)."""
    lr: float = 3e-4
    """Adam learning rate of the actor-critic (paper: 3e-5)."""
    cost_lr: float = 1.5e-4
    """Adam learning rate of the cost critic (paper: 1.5e-5)."""
    anneal_lr: bool = False
    """Decay both learning rates linearly to 0 at ``total_steps`` (from ``anneal_from_step``)."""
    anneal_from_step: int = 0
    """With ``anneal_lr``: the step the decay starts from (the rates hold until then). 0 anneals over the
    whole run; a later step fine-tunes a run that has plateaued, set when it is resumed
    (``train --resume DIR --set anneal_lr=true anneal_from_step=N total_steps=M``)."""
    clip: float = 0.2
    """PPO ratio clip, also used to clip the value updates (paper: 0.08)."""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    cost_gamma: float = 0.99
    cost_gae_lambda: float = 0.95
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    speed_bound_coef: float = 0.0
    """Weight of a penalty on the Gaussian mean's speed beyond the robot's top speed, mean(max(0, |mu| -
    v_max)^2) (rl_games' bounds loss, on the disk the world clips commands to). Every sample of a mean far
    outside that disk is driven at top speed, so its samples carry no signal on speed and braking is never
    tried (the shipped policies' means sit at a median 2.6 m/s against a std of 0.5). 0: off, as every
    policy shipped before it was trained."""
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    """Stop an update's epochs early once the approximate KL exceeds this (None: never)."""
    lagrangian: bool = True
    """Constrain the episode cost with the Lagrange multiplier; False is plain PPO on the reward."""
    cost_limit: float = 0.4
    """Target mean episode cost."""
    lambda_init: float = 0.0
    lambda_lr: float = 0.001
    """Step size of the multiplier per unit of cost above the limit (projected gradient ascent). Small, so
    the policy first learns to reach the goal at all: at an episode cost of 3 against the limit 0.4 lambda
    rises by 0.0026 per iteration (the authors' Adam moves it by at most 0.0016 per update)."""
    lambda_window: int = 100
    """Finished episodes whose mean cost drives the multiplier."""
    cost_advantage: str = "centre"
    """How the cost advantage is scaled before it meets lambda: ``"centre"`` subtracts its mean (OmniSafe,
    safety-starter-agents), ``"standardise"`` also divides by its standard deviation (the authors' code), so
    that lambda = 1 weighs cost and reward alike whatever the cost's units."""
    torch_threads: int = 1
    """Torch's threads. On one, training still uses two cores with one thread's numbers (the cost critic's
    update beside the policy's, GST's scene groups side by side), faster on two cores than torch's own
    threads (``benchmarks/bench_train.py``); every shipped run trained on one."""
    checkpoint_minutes: float = 5.0
    eval_every: int = 50
    """Iterations between deterministic evaluations (0: never)."""
    eval_episodes: int = 64
    log_every: int = 1

    def __post_init__(self) -> None:
        if self.network not in PRESETS:
            raise RLConfigError(f"network must be one of {sorted(PRESETS)}, got {self.network!r}")
        if self.init_from is not None and (not isinstance(self.init_from, str) or not self.init_from):
            raise RLConfigError(f"init_from must be a policy name or file, or null, got {self.init_from!r}")
        if self.init_from is not None and self.bc.rounds:
            raise RLConfigError(
                f"init_from ({self.init_from!r}) and bc.rounds ({self.bc.rounds}) are two warm starts; choose one"
            )
        if not isinstance(self.critic_warmup, int) or self.critic_warmup < 0:
            raise RLConfigError(f"critic_warmup must be an integer >= 0, got {self.critic_warmup!r}")
        if self.learn_std is not None and not isinstance(self.learn_std, bool):
            raise RLConfigError(f"learn_std must be true, false or null, got {self.learn_std!r}")
        if self.log_std_init is not None and not -10 < self.log_std_init < 10:
            raise RLConfigError(f"log_std_init must lie in (-10, 10) or be null, got {self.log_std_init!r}")
        for name in (
            "total_steps",
            "num_envs",
            "num_steps",
            "epochs",
            "minibatches",
            "torch_threads",
            "lambda_window",
            "log_every",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise RLConfigError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.anneal_from_step, int) or isinstance(self.anneal_from_step, bool):
            raise RLConfigError(f"anneal_from_step must be an integer, got {self.anneal_from_step!r}")
        if not 0 <= self.anneal_from_step < self.total_steps:
            raise RLConfigError(
                f"anneal_from_step must lie in [0, total_steps = {self.total_steps}), got {self.anneal_from_step!r}"
            )
        if self.num_envs % self.minibatches:
            raise RLConfigError(f"minibatches ({self.minibatches}) must divide num_envs ({self.num_envs})")
        for name in ("lr", "cost_lr", "clip", "max_grad_norm", "checkpoint_minutes"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value < math.inf):
                raise RLConfigError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("gamma", "gae_lambda", "cost_gamma", "cost_gae_lambda"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= 1):
                raise RLConfigError(f"{name} must lie in [0, 1], got {value!r}")
        for name in ("value_coef", "entropy_coef", "speed_bound_coef", "cost_limit", "lambda_init", "lambda_lr"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value < math.inf):
                raise RLConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.cost_advantage not in COST_ADVANTAGE_SCALINGS:
            raise RLConfigError(
                f"cost_advantage must be one of {list(COST_ADVANTAGE_SCALINGS)}, got {self.cost_advantage!r}"
            )
        if self.target_kl is not None and not 0 < self.target_kl < math.inf:
            raise RLConfigError(f"target_kl must be a finite number > 0 or null, got {self.target_kl!r}")
        if not isinstance(self.eval_every, int) or self.eval_every < 0 or self.eval_episodes < 1:
            raise RLConfigError(
                f"eval_every must be >= 0 and eval_episodes >= 1, got {self.eval_every!r}, {self.eval_episodes!r}"
            )

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def iterations(self) -> int:
        return max(1, self.total_steps // self.batch_size)

    def lr_fraction(self, iteration: int) -> float:
        """The share of ``lr`` and ``cost_lr`` used by the update of ``iteration`` (0-based)."""
        if not self.anneal_lr:
            return 1.0
        start = min(self.anneal_from_step // self.batch_size, self.iterations - 1)
        return 1.0 - max(0, iteration - start) / (self.iterations - start)


PRESETS_TRAIN = {
    "cpu": {},
    "paper": {
        "network": "paper",
        "num_envs": 128,
        "num_steps": 30,
        "epochs": 5,
        "minibatches": 32,
        "clip": 0.08,
        "lr": 3e-5,
        "cost_lr": 1.5e-5,
        "total_steps": 20_000_000,
        "cost_advantage": "standardise",
    },
}
"""Overrides of :class:`TrainConfig` per preset."""


def network_config(config: TrainConfig) -> NetworkConfig:
    """The network a training configuration builds: its preset, with ``log_std_init`` and ``learn_std``
    applied where set."""
    net = PRESETS[config.network]
    if config.log_std_init is not None:
        net = dataclasses.replace(net, log_std_init=config.log_std_init)
    if config.learn_std is not None:
        net = dataclasses.replace(net, learn_std=config.learn_std)
    return net
