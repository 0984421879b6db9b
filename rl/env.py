"""The learner's vector environment: the batched world, seen through the uncertainty pipeline.

It composes parts that live elsewhere: :class:`~sim.world.CrowdWorld` simulates and scores,
:class:`~conformal.UncertaintyPipeline` predicts and sizes the conformal disks, :mod:`rl.features` builds
the tokens and :mod:`rl.signals` the reward and cost. All environments step in one batched call, and the
predictor runs once for all of them.

## Action Space
``Box(-v_max, v_max, (2,))`` per environment: the robot's velocity (vx, vy), world frame; a command longer
than ``v_max`` is scaled down to ``v_max`` keeping its direction.

## Observation Space
``Dict`` per environment (float32):

| key        | shape  | meaning                                                           |
|------------|--------|-------------------------------------------------------------------|
| humans     | (H, F) | human tokens, nearest first (F = 17 with radii, 12 without)       |
| human_mask | (H,)   | 1 where the slot holds an observed human (slot 0 always 1)        |
| robot      | (9,)   | robot token                                                       |

(:mod:`rl.features` tabulates the tokens.)

## Rewards and cost
:mod:`rl.signals`: the reward (``"paper"``: +10 / -20 / 2 x progress; or ``"crowdnavpp"``) and, in
``info["cost"]``, the conformal intrusion cost (Safety-Gymnasium's convention for gymnasium's 5-tuple).

## Episode End
Terminated on success or collision, truncated at the time limit (195 moves by default). Environments
reset in the step that ended them (gymnasium's ``SAME_STEP`` autoreset): the returned observation starts
the next episode and ``info["final_obs"]`` holds the last one (for bootstrapping a truncated episode).

## Information
``cost`` (B,), ``outcome`` (B,) outcome codes of the step (``sim.world.OUTCOMES``), ``progress`` (B,),
``final_obs`` (dict of (B, ...) arrays; rows of environments that did not end are stale) and
``_final_obs`` (B,) bool, and ``episode``: a dict of (B,) arrays ``return``, ``cost``, ``length``,
``outcome`` valid where ``_final_obs`` is True.

## Arguments
:class:`EnvConfig`; ``predictor``: a :class:`~conformal.Predictor` to use instead of the one the config
names (GST weights loaded elsewhere, say).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from conformal import ConstantVelocityPredictor, DtACIConfig, Predictor, UncertaintyEstimate, UncertaintyPipeline
from sim.env import rewards
from sim.scenario import Scenario, get_scenario
from sim.world import OUTCOMES, RUNNING, TIMEOUT, CrowdWorld

from .features import ROBOT_FEATURES, human_feature_count, human_tokens, robot_token, update_heading
from .signals import REWARDS, crowdnavpp_reward, intrusion_cost

PREDICTORS = ("cv", "gst")


class RLConfigError(ValueError):
    """A learner configuration value is invalid; the message names it."""


@dataclass(frozen=True)
class EnvConfig:
    """What the learner sees and is scored by."""

    scenario: str = "default"
    """Scenario name (``default``, ``rushing``, ``+visible`` ...) or scenario file."""
    predictor: str = "cv"
    """Trajectory predictor: ``"cv"`` (constant velocity) or ``"gst"`` (the shipped GST weights)."""
    use_radii: bool = True
    """Put the DtACI radii in the human tokens (17 numbers; 12 without)."""
    reward: str = "paper"
    """``"paper"`` or ``"crowdnavpp"`` (:mod:`rl.signals`)."""
    personal_space: float = 0.25
    """Cost buffer (m) around each human's current position."""
    cost_prediction_steps: int = 2
    """Predicted steps K' whose conformal disks the cost counts."""
    cost_factor: float = 2.5
    """Cost per metre of intrusion (the authors' 10 x dt)."""
    radius_clip: float = 1.0
    """DtACI radii are clipped to this (m) in the tokens and the cost, as in the authors' code."""
    cost_robot_forecast: bool = False
    """Compare each predicted disk with where the robot will be at that step if it holds its velocity,
    not where it is now (the authors' cost, False): the cost then prices heading into a disk at speed."""
    dtaci: DtACIConfig = field(default_factory=DtACIConfig)

    def __post_init__(self) -> None:
        if self.predictor not in PREDICTORS:
            raise RLConfigError(f"env.predictor must be one of {PREDICTORS}, got {self.predictor!r}")
        if self.reward not in REWARDS:
            raise RLConfigError(f"env.reward must be one of {REWARDS}, got {self.reward!r}")
        for name in ("personal_space", "cost_factor", "radius_clip"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value < float("inf")):
                raise RLConfigError(f"env.{name} must be a finite number >= 0, got {value!r}")
        if not isinstance(self.cost_robot_forecast, bool):
            raise RLConfigError(f"env.cost_robot_forecast must be true or false, got {self.cost_robot_forecast!r}")
        if not isinstance(self.cost_prediction_steps, int) or not 0 <= self.cost_prediction_steps <= 5:
            raise RLConfigError(
                f"env.cost_prediction_steps must be an integer in [0, 5], got {self.cost_prediction_steps!r}"
            )


def make_predictor(name: str, dt: float) -> Predictor:
    """The predictor an :class:`EnvConfig` names."""
    if name == "cv":
        return ConstantVelocityPredictor()
    from conformal.gst import GSTPredictor

    return GSTPredictor.pretrained(dt)


def observation_space(num_humans: int, use_radii: bool, horizon: int = 5) -> spaces.Dict:
    F = human_feature_count(use_radii, horizon)
    inf = np.float32(np.inf)
    return spaces.Dict(
        {
            "humans": spaces.Box(-inf, inf, (num_humans, F), np.float32),
            "human_mask": spaces.MultiBinary(num_humans),
            "robot": spaces.Box(-inf, inf, (ROBOT_FEATURES,), np.float32),
        }
    )


class SafeCrowdVectorEnv(VectorEnv):
    """``num_envs`` crowd-navigation episodes for a learner, with conformal tokens, reward and cost."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        config: EnvConfig = EnvConfig(),
        num_envs: int = 128,
        predictor: Predictor | None = None,
        scenario: Scenario | None = None,
    ):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise RLConfigError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config = config
        self.scenario = scenario or get_scenario(config.scenario)
        world_config = self.scenario.config
        self.num_envs = int(num_envs)
        self.world = CrowdWorld(world_config, self.num_envs)
        self.predictor = predictor or make_predictor(config.predictor, world_config.dt)
        self.pipeline = UncertaintyPipeline(
            self.num_envs, world_config.humans.num, self.predictor, world_config.dt, dtaci=config.dtaci
        )
        H, K = world_config.humans.num, self.predictor.horizon
        v = np.float32(world_config.robot.v_max)
        self.single_action_space = spaces.Box(-v, v, (2,), np.float32)
        self.single_observation_space = observation_space(H, config.use_radii, K)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.heading = np.full(self.num_envs, np.pi / 2)
        self.episode_return = np.zeros(self.num_envs)
        self.episode_cost = np.zeros(self.num_envs)
        self.episode_count = np.zeros(self.num_envs, dtype=np.int64)
        self.seed_root = 0
        self.estimate: UncertaintyEstimate | None = None

    # ------------------------------------------------------------------ episodes
    def _episode_seeds(self, envs: np.ndarray) -> list[np.random.SeedSequence]:
        """Episode k of environment b is fixed by (seed, b, k): the same whatever the batch does."""
        seeds = [np.random.SeedSequence(self.seed_root, spawn_key=(int(b), int(self.episode_count[b]))) for b in envs]
        self.episode_count[envs] += 1
        return seeds

    def _start(self, envs: np.ndarray) -> None:
        self.world.reset(self._episode_seeds(envs), envs)
        self.pipeline.reset(envs)
        self.heading[envs] = np.pi / 2
        self.episode_return[envs] = 0.0
        self.episode_cost[envs] = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.seed_root = int(seed)
        self.episode_count[:] = 0
        envs = np.arange(self.num_envs)
        self._start(envs)
        obs = self._observe(envs)
        return obs, {}

    def _observe(self, envs: np.ndarray) -> dict[str, np.ndarray]:
        """Feed the pipeline the current observation of ``envs`` and build their tokens."""
        w, rc = self.world, self.world.config.robot
        view = w.observe()[envs] if len(envs) < self.num_envs else w.observe()
        self.estimate = self.pipeline.update(
            view.human_pos, view.human_id, view.human_mask, None if len(envs) == self.num_envs else envs
        )
        humans, mask = human_tokens(
            view.robot_pos,
            view.human_pos,
            view.human_mask,
            self.estimate.predictions,
            self.estimate.radii,
            self.config.use_radii,
            self.config.radius_clip,
        )
        robot = robot_token(view.robot_pos, view.robot_vel, view.robot_goal, rc.radius, rc.v_max, self.heading[envs])
        self._view = view
        return {"humans": humans, "human_mask": mask, "robot": robot}

    # ------------------------------------------------------------------ step
    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        if not np.isfinite(actions).all():
            bad = np.flatnonzero(~np.isfinite(actions).all(axis=1))
            raise ValueError(f"actions must be finite; environment(s) {bad.tolist()} got {actions[bad].tolist()}")
        w, cfg = self.world, self.config
        result = w.step(actions)
        self.heading = update_heading(self.heading, w.robot_vel)
        everyone = np.arange(self.num_envs)
        obs = self._observe(everyone)
        view, est = self._view, self.estimate
        rc = w.config.robot
        if cfg.reward == "paper":
            reward = rewards(result)
        else:
            reward = crowdnavpp_reward(
                result, view.robot_pos, rc.radius, view.human_pos, view.human_radius, view.human_mask, est.predictions
            )
        cost = intrusion_cost(
            view.robot_pos,
            rc.radius,
            view.human_pos,
            view.human_radius,
            view.human_mask,
            est.predictions,
            est.radii,
            cfg.personal_space,
            cfg.cost_prediction_steps,
            cfg.cost_factor,
            cfg.radius_clip,
            view.robot_vel if cfg.cost_robot_forecast else None,
            w.config.dt,
        )
        self.episode_return += reward
        self.episode_cost += cost
        ended = result.done
        terminated = ended & (result.outcome != TIMEOUT)
        truncated = ended & (result.outcome == TIMEOUT)
        outcome = np.where(ended, result.outcome, RUNNING)
        info = {"cost": cost, "outcome": outcome, "progress": result.progress, "_final_obs": ended.copy()}
        if ended.any():
            envs = np.flatnonzero(ended)
            info["final_obs"] = {k: v.copy() for k, v in obs.items()}
            info["episode"] = {
                "return": self.episode_return.copy(),
                "cost": self.episode_cost.copy(),
                "length": w.step_count.copy(),
                "outcome": outcome.copy(),
            }
            self._start(envs)
            fresh = self._observe(envs)
            for key, value in fresh.items():
                obs[key][envs] = value
        return obs, reward.astype(np.float32), terminated, truncated, info

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything that decides the following steps, as plain data (the predictor's weights excluded)."""
        return {
            "world": self.world.state_dict(),
            "pipeline": self.pipeline.state_dict(),
            "heading": self.heading.copy(),
            "episode_return": self.episode_return.copy(),
            "episode_cost": self.episode_cost.copy(),
            "episode_count": self.episode_count.copy(),
            "seed_root": self.seed_root,
        }

    def load_state_dict(self, state: dict) -> None:
        world, pipeline = state["world"], state["pipeline"]
        if not isinstance(world, dict):  # checkpoints of the first version pickled the objects themselves
            world = {
                "arrays": {k: v for k, v in vars(world).items() if isinstance(v, np.ndarray)},
                "rngs": [r.bit_generator.state for r in world.rngs],
                "group_members": world.group_members,
                "relaxed_spawns": world.relaxed_spawns,
            }
            pipeline = pipeline_state_of(pipeline)
        self.world.load_state_dict(world)
        self.pipeline.load_state_dict(pipeline)
        self.heading, self.episode_return = state["heading"].copy(), state["episode_return"].copy()
        self.episode_cost, self.episode_count = state["episode_cost"].copy(), state["episode_count"].copy()
        self.seed_root = state["seed_root"]


def pipeline_state_of(pipeline) -> dict:
    """:meth:`UncertaintyPipeline.state_dict` of a pipeline object from an old checkpoint."""
    d = vars(pipeline)
    return {
        "arrays": {k: v for k, v in d.items() if isinstance(v, np.ndarray)},
        "dtaci": {"experts": d["dtaci"]._experts, "weights": d["dtaci"]._weights},
        "rng": d["rng"].bit_generator.state,
    }


def outcome_names(codes: np.ndarray) -> list[str]:
    return [OUTCOMES[int(c)] for c in codes]
