"""A trained policy as a :class:`~planners.Planner`: what ``evaluate --method ours-cv`` (or ``rl
--checkpoint PATH``) runs, and what a robot runs.

It rebuilds, from the robot's observation alone, exactly what the policy saw in training: its own
uncertainty pipeline (the predictor and DtACI settings the policy was trained with) gives predictions and
radii, :mod:`rl.features` the tokens, and the GRU carries its state from step to step. The action is the
Gaussian's mean (deterministic), as in the paper's evaluation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from conformal import UncertaintyPipeline
from planners import EpisodeInfo
from sim.observation import Observation

from .config import NetworkConfig, TrainConfig, network_config
from .env import EnvConfig, make_predictor
from .features import ROBOT_FEATURES, human_feature_count, human_tokens, robot_token, update_heading
from .network import CrowdNavNet

POLICY_DIR = Path(__file__).with_name("policies")
"""The shipped policies: ``policies/<method>/policy.pt`` with its config, command and training log."""


def shipped_policy(method: str) -> Path:
    """The weights shipped for a learned method (no download)."""
    path = POLICY_DIR / method / "policy.pt"
    if not path.is_file():
        raise FileNotFoundError(f"no shipped policy for {method!r} at {str(path)!r}")
    return path


def policy_file(source: str) -> Path:
    """A policy given on a command line: a ``.pt`` file as it is, any other word as a shipped method's name
    (:func:`shipped_policy`)."""
    return Path(source) if Path(source).suffix == ".pt" else shipped_policy(source)


@dataclass
class LoadedPolicy:
    """Network weights and the training configuration they came with."""

    net: CrowdNavNet
    config: TrainConfig
    steps: int
    seconds: float

    @classmethod
    def load(cls, path: str | Path) -> LoadedPolicy:
        from .ppo_lag import config_from_dict, load_train_file

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"policy file {str(path)!r} not found")
        payload = load_train_file(path)
        if "state_dict" not in payload:  # a training checkpoint: take its policy
            config = config_from_dict(payload["config"])
            payload = {
                "state_dict": payload["policy"],
                "config": payload["config"],
                "network": dataclasses.asdict(network_config(config)),
                "steps": payload["global_step"],
                "seconds": payload["elapsed"],
            }
        config = config_from_dict(payload["config"])
        net_cfg = NetworkConfig(**payload["network"])
        F = human_feature_count(config.env.use_radii)
        net = CrowdNavNet(F, ROBOT_FEATURES, net_cfg, with_actor=True)
        net.load_state_dict(payload["state_dict"])
        net.eval()
        return cls(
            net=net, config=config, steps=int(payload.get("steps", 0)), seconds=float(payload.get("seconds", 0.0))
        )


MIN_CALL_ROWS = 32
"""Fewest scenes in a batched planner's network call (repeats of a scene fill smaller ones): on the CPU a small
call runs other kernels than a larger one, so a scene's action would depend on how many share its call. Where
that stops depends on the processor (``benchmarks/bench_batch_invariance.py``: on one machine calls of 4 or
more scenes agreed, on an AVX-512 one only calls of 16 or more); 32 leaves a margin, for about the time of 8."""


def policy_inputs(env: EnvConfig, view: Observation, estimate, heading: np.ndarray):
    """The network's tokens (humans, mask, robot) for a batched observation ``view`` of n environments, with
    their pipeline's ``estimate`` and the robots' ``heading`` (n,), as training builds them."""
    humans, mask = human_tokens(
        view.robot_pos,
        view.human_pos,
        view.human_mask,
        estimate.predictions,
        estimate.radii,
        env.use_radii,
        env.radius_clip,
    )
    robot = robot_token(
        view.robot_pos, view.robot_vel, view.robot_goal, view.robot_radius[:, None], view.robot_v_max[:, None], heading
    )
    return humans, mask, robot


def _batch_invariant(predictor):
    """The predictor run so that a scene's forecast does not depend on the scenes forecast with it: GST at
    shapes each scene sets alone (constant velocity is that already)."""
    if getattr(predictor, "fixed_shapes", True):
        return predictor
    return dataclasses.replace(predictor, fixed_shapes=True)


@dataclass
class BatchedRLPlanner:
    """A learned policy driving the robots of ``num_envs`` environments, one pipeline update and one network
    call a step for all of them (``evaluate --batch-policies``); each environment keeps its own GRU state,
    DtACI streams and heading, restarted by :meth:`reset_envs`.

    Every call holds at least :data:`MIN_CALL_ROWS` scenes and GST runs each scene at a shape of its own, so an
    environment's actions are the same whichever other environments share the batch (tested): records do not
    depend on ``--workers`` or ``--batch-size``. They are not those of :class:`RLPlanner`, whose one-scene
    calls run other kernels (the same policy, other last bits)."""

    policy: LoadedPolicy
    num_envs: int
    name: str = "rl"
    predictor: object = None
    """Overrides the predictor the policy was trained with (None: the same kind)."""

    def __post_init__(self) -> None:
        if self.policy.config.env.dtaci.summary == "sample":
            raise ValueError(
                f"{self.name}: a policy whose DtACI radii are sampled (summary 'sample') draws from one generator "
                "for the whole batch; evaluate it without --batch-policies"
            )
        self.info: EpisodeInfo | None = None
        self.pipeline: UncertaintyPipeline | None = None
        self.heading = np.full(self.num_envs, np.pi / 2)
        self.starts = np.ones(self.num_envs, dtype=bool)
        self.state = self.policy.net.initial_state(self.num_envs)

    def reset_envs(self, envs, seeds, info: EpisodeInfo) -> None:
        """Environments ``envs`` start new episodes (``seeds``: theirs; the policy acts deterministically)."""
        envs = np.asarray(envs, dtype=np.int64)
        self.info = info
        self.heading[envs] = np.pi / 2
        self.starts[envs] = True
        if self.pipeline is not None:
            self.pipeline.reset(envs)

    def _ensure(self, num_humans: int) -> UncertaintyPipeline:
        if self.info is None:
            raise RuntimeError("call reset_envs(envs, seeds, info) before act_batch")
        if self.pipeline is None:
            env = self.policy.config.env
            predictor = _batch_invariant(self.predictor or make_predictor(env.predictor, self.info.dt))
            self.pipeline = UncertaintyPipeline(self.num_envs, num_humans, predictor, self.info.dt, dtaci=env.dtaci)
        elif self.pipeline.H != num_humans:
            raise ValueError(f"{self.name}: observations hold {num_humans} human slots, earlier ones {self.pipeline.H}")
        return self.pipeline

    def act_batch(self, observation: Observation, active: np.ndarray | None = None) -> np.ndarray:
        """(B, 2) commands for the batched observation; rows where ``active`` is False get zeros and keep
        their state."""
        actions = np.zeros((self.num_envs, 2))
        rows = np.arange(self.num_envs) if active is None else np.flatnonzero(active)
        if not len(rows):
            return actions
        view = observation[rows]
        pipeline = self._ensure(view.human_mask.shape[1])
        estimate = pipeline.update(view.human_pos, view.human_id, view.human_mask, rows)
        self.heading[rows] = update_heading(self.heading[rows], view.robot_vel)
        humans, mask, robot = policy_inputs(self.policy.config.env, view, estimate, self.heading[rows])
        call = np.resize(np.arange(len(rows)), max(len(rows), MIN_CALL_ROWS))
        with torch.inference_mode():
            mean, _, state = self.policy.net(
                torch.from_numpy(humans[call])[None],
                torch.from_numpy(mask[call])[None],
                torch.from_numpy(robot[call])[None],
                self.state[rows][call],
                torch.from_numpy(self.starts[rows][call])[None],
            )
        self.state[rows] = state[: len(rows)]
        self.starts[rows] = False
        actions[rows] = mean[0, : len(rows)].numpy()
        return actions


@dataclass
class RLPlanner:
    """A learned policy driving one robot."""

    policy: LoadedPolicy
    name: str = "rl"
    predictor: object = None
    """Overrides the predictor the policy was trained with (None: the same kind)."""
    _state: torch.Tensor | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.pipeline: UncertaintyPipeline | None = None
        self.heading = np.full(1, np.pi / 2)
        self.start = True
        self.info: EpisodeInfo | None = None

    @classmethod
    def from_file(cls, path: str | Path, name: str = "rl") -> RLPlanner:
        return cls(LoadedPolicy.load(path), name=name)

    def reset(self, seed: int, info: EpisodeInfo) -> None:
        self.info = info
        self.pipeline = None
        self.heading = np.full(1, np.pi / 2)
        self.start = True
        self._state = self.policy.net.initial_state(1)

    def _ensure(self, num_humans: int) -> UncertaintyPipeline:
        if self.info is None:
            raise RuntimeError("call reset(seed, info) before act")
        if self.pipeline is None or self.pipeline.H != num_humans:
            env = self.policy.config.env
            predictor = self.predictor or make_predictor(env.predictor, self.info.dt)
            self.pipeline = UncertaintyPipeline(1, num_humans, predictor, self.info.dt, dtaci=env.dtaci)
        return self.pipeline

    def act(self, observation: Observation) -> np.ndarray:
        env = self.policy.config.env
        view = Observation.stack([observation])  # a batch of one, as the pipeline and the tokens take
        pipeline = self._ensure(view.human_mask.shape[1])
        estimate = pipeline.update(view.human_pos, view.human_id, view.human_mask)
        self.heading = update_heading(self.heading, view.robot_vel)
        humans, mask, robot = policy_inputs(env, view, estimate, self.heading)
        starts = torch.tensor([[self.start]])
        with torch.inference_mode():
            mean, _, self._state = self.policy.net(
                torch.from_numpy(humans)[None],
                torch.from_numpy(mask)[None],
                torch.from_numpy(robot)[None],
                self._state,
                starts,
            )
        self.start = False
        return mean[0, 0].numpy().astype(np.float64)
