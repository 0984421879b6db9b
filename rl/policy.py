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
from .env import make_predictor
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
        pipeline = self._ensure(observation.human_mask.shape[0])
        estimate = pipeline.update(
            observation.human_pos[None], observation.human_id[None], observation.human_mask[None]
        )
        self.heading = update_heading(self.heading, observation.robot_vel[None])
        humans, mask = human_tokens(
            observation.robot_pos[None],
            observation.human_pos[None],
            observation.human_mask[None],
            estimate.predictions,
            estimate.radii,
            env.use_radii,
            env.radius_clip,
        )
        robot = robot_token(
            observation.robot_pos[None],
            observation.robot_vel[None],
            observation.robot_goal[None],
            float(observation.robot_radius),
            float(observation.robot_v_max),
            self.heading,
        )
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
