"""Gymnasium environments over the batched world: ``CrowdNav-v0`` and its native vector form.

Both wrap :class:`~sim.world.CrowdWorld` (the vector env steps all its copies in one batched call).

## Action Space
``Box(-v_max, v_max, (2,), float32)``: the robot's velocity (vx, vy) in m/s, world frame. A command
longer than ``v_max`` is scaled down to ``v_max`` keeping its direction (holonomic robot).

## Observation Space
``Dict`` of float32 arrays (int32 ids, int8 mask); humans outside the sensor range are zero with id -1:

| key          | shape  | meaning                                             |
|--------------|--------|-----------------------------------------------------|
| robot_pos    | (2,)   | robot centre (m)                                    |
| robot_vel    | (2,)   | robot velocity (m/s)                                |
| robot_goal   | (2,)   | goal (m)                                            |
| human_pos    | (H, 2) | observed human centres (m)                          |
| human_vel    | (H, 2) | observed human velocities (m/s)                     |
| human_radius | (H,)   | observed human radii (m)                            |
| human_id     | (H,)   | identities (new person, new id); -1 if unobserved   |
| human_mask   | (H,)   | 1 where the human is observed (5 m, 360 degrees)    |

## Rewards
+10 on reaching the goal, -20 on a collision, otherwise 2 x the metres gained towards the goal.

## Episode End
Terminated on success (centre within the robot radius of the goal) or collision (centre distance
below the sum of radii); truncated at the time limit (195 moves, 48.75 s, by default: the authors'
cut-off; the paper's text says 50 s).

## Information
``info["outcome"]`` ("running", "success", "collision", "timeout"), ``info["progress"]`` and the full
ground truth ``info["human_pos"]``, ``human_vel``, ``human_radius``, ``human_id``, ``human_goal``
(every human, observed or not) for evaluation code.

## Arguments
``scenario``: a built-in name (``default``, ``rushing``, ``sf``, ``groups``, with ``+visible``), a
scenario file path, or a :class:`~sim.scenario.Scenario`; ``render_mode``: ``None`` or ``"rgb_array"``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .scenario import Scenario, get_scenario
from .step_kernels import gym_observation
from .world import COLLISION, OUTCOMES, SUCCESS, TIMEOUT, CrowdWorld, StepResult

SUCCESS_REWARD = 10.0
COLLISION_PENALTY = -20.0
PROGRESS_FACTOR = 2.0


def _resolve(scenario: str | Scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else get_scenario(scenario)


def observation_space(scenario: Scenario) -> spaces.Dict:
    """The single-environment observation space of a scenario."""
    H = scenario.config.humans.num
    v = float(
        max(scenario.config.robot.v_max, scenario.config.humans.v_pref_range[1], scenario.config.humans.rushing_speed)
    )
    inf = np.float32(np.inf)
    return spaces.Dict(
        {
            "robot_pos": spaces.Box(-inf, inf, (2,), np.float32),
            "robot_vel": spaces.Box(-v, v, (2,), np.float32),
            "robot_goal": spaces.Box(-inf, inf, (2,), np.float32),
            "human_pos": spaces.Box(-inf, inf, (H, 2), np.float32),
            "human_vel": spaces.Box(-inf, inf, (H, 2), np.float32),
            "human_radius": spaces.Box(0.0, inf, (H,), np.float32),
            "human_id": spaces.Box(-1, np.iinfo(np.int32).max, (H,), np.int32),
            "human_mask": spaces.MultiBinary(H),
        }
    )


OBSERVATION_KEYS = (
    "robot_pos",
    "robot_vel",
    "robot_goal",
    "human_pos",
    "human_vel",
    "human_radius",
    "human_id",
    "human_mask",
)


def gym_observations(world: CrowdWorld) -> dict[str, np.ndarray]:
    """The batched gym observation dictionary of every environment of ``world``."""
    arrays = gym_observation(
        world.robot_pos,
        world.robot_vel,
        world.robot_goal,
        world.human_pos,
        world.human_vel,
        world.human_radius,
        world.human_id,
        world.observed,
    )
    return dict(zip(OBSERVATION_KEYS, arrays))


def rewards(result: StepResult) -> np.ndarray:
    """Reward of every environment for one step (see the module docstring)."""
    r = PROGRESS_FACTOR * result.progress
    r = np.where(result.done & (result.outcome == SUCCESS), SUCCESS_REWARD, r)
    return np.where(result.done & (result.outcome == COLLISION), COLLISION_PENALTY, r)


def _ground_truth(world: CrowdWorld) -> dict[str, np.ndarray]:
    return {
        "human_pos": world.human_pos.copy(),
        "human_vel": world.human_vel.copy(),
        "human_radius": world.human_radius.copy(),
        "human_id": world.human_id.copy(),
        "human_goal": world.human_goal.copy(),
    }


class CrowdNavEnv(gym.Env):
    __doc__ = __doc__
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, scenario: str | Scenario = "default", render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scenario = _resolve(scenario)
        self.config = self.scenario.config
        self.render_mode = render_mode
        self.world = CrowdWorld(self.config, num_envs=1)
        v = np.float32(self.config.robot.v_max)
        self.action_space = spaces.Box(-v, v, (2,), np.float32)
        self.observation_space = observation_space(self.scenario)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.config.dt))}

    def _info(self) -> dict[str, Any]:
        truth = {k: v[0] for k, v in _ground_truth(self.world).items()}
        return {"outcome": OUTCOMES[self.world.outcome[0]], **truth}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode = np.random.SeedSequence(int(self.np_random.integers(0, 2**63 - 1)))
        self.world.reset([episode])
        return {k: v[0] for k, v in gym_observations(self.world).items()}, self._info()

    def step(self, action):
        result = self.world.step(np.asarray(action, dtype=np.float64).reshape(1, 2))
        obs = {k: v[0] for k, v in gym_observations(self.world).items()}
        outcome, done = int(result.outcome[0]), bool(result.done[0])
        info = self._info()
        info["progress"] = float(result.progress[0])
        reward = float(rewards(result)[0])
        return obs, reward, done and outcome in (SUCCESS, COLLISION), done and outcome == TIMEOUT, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_frames
        from .trajectory import Trajectory

        w = self.world
        snapshot = Trajectory(
            robot_pos=w.robot_pos[:1].copy(),
            robot_vel=w.robot_vel[:1].copy(),
            human_pos=w.human_pos[:1].copy(),
            human_radius=w.human_radius[:1].copy(),
            human_id=w.human_id[:1].copy(),
            human_visible=w.observed[:1].copy(),
            goal=w.robot_goal[0].copy(),
            robot_radius=self.config.robot.radius,
            dt=self.config.dt,
            outcome=OUTCOMES[w.outcome[0]],
        )
        return next(render_frames(snapshot, sensor_range=self.config.robot.sensor_range))


class CrowdNavVectorEnv(VectorEnv):
    """``num_envs`` copies of ``CrowdNav-v0`` stepped in one batched world call, with autoreset.

    ``autoreset_mode`` is gymnasium's ``NEXT_STEP`` (default: the step after an episode ends resets
    that copy and returns its first observation with reward 0) or ``SAME_STEP`` (the copy resets in the
    step that ended it; the last observation is in ``info["final_obs"]``). Episode seeds of copy i come
    from ``SeedSequence(seed, spawn_key=(i,))``, so results do not depend on ``num_envs``.
    """

    def __init__(
        self,
        num_envs: int,
        scenario: str | Scenario = "default",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ):
        self.scenario = _resolve(scenario)
        self.config = self.scenario.config
        self.num_envs = int(num_envs)
        self.world = CrowdWorld(self.config, self.num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        if self.autoreset_mode == AutoresetMode.DISABLED:
            raise ValueError("CrowdNavVectorEnv supports NEXT_STEP and SAME_STEP autoreset")
        self.metadata = {
            "autoreset_mode": self.autoreset_mode,
            "render_modes": [],
            "render_fps": int(round(1.0 / self.config.dt)),
        }
        self.render_mode = render_mode
        v = np.float32(self.config.robot.v_max)
        self.single_action_space = spaces.Box(-v, v, (2,), np.float32)
        self.single_observation_space = observation_space(self.scenario)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._roots = [np.random.SeedSequence(i) for i in range(self.num_envs)]
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    def _next_seeds(self, envs: np.ndarray) -> list[np.random.SeedSequence]:
        return [self._roots[b].spawn(1)[0] for b in envs]

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**63))
        seeds = [seed] * self.num_envs if isinstance(seed, (int, np.integer)) else list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset got {len(seeds)} seeds for {self.num_envs} environments")
        if isinstance(seed, (int, np.integer)):
            self._roots = [np.random.SeedSequence(int(seed), spawn_key=(i,)) for i in range(self.num_envs)]
        else:
            self._roots = [np.random.SeedSequence(int(s)) for s in seeds]
        envs = np.arange(self.num_envs)
        self.world.reset(self._next_seeds(envs))
        self._needs_reset[:] = False
        return gym_observations(self.world), self._infos()

    def _infos(self) -> dict[str, Any]:
        return {"outcome": np.array([OUTCOMES[o] for o in self.world.outcome]), **_ground_truth(self.world)}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        resetting = self._needs_reset.copy()
        result = self.world.step(np.where(resetting[:, None], 0.0, actions))
        reward = rewards(result)
        terminated = result.done & np.isin(result.outcome, (SUCCESS, COLLISION))
        truncated = result.done & (result.outcome == TIMEOUT)
        progress = result.progress.copy()
        if resetting.any():
            # NEXT_STEP: copies that ended last step restart now; this step's data for them is the reset.
            envs = np.flatnonzero(resetting)
            self.world.reset(self._next_seeds(envs), envs)
            reward[envs], terminated[envs], truncated[envs], progress[envs] = 0.0, False, False, 0.0
        obs = gym_observations(self.world)
        infos = {**self._infos(), "progress": progress}
        ended = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            envs = np.flatnonzero(ended)
            infos["final_obs"] = {k: v.copy() for k, v in obs.items()}
            infos["_final_obs"] = ended.copy()
            infos["final_outcome"] = infos["outcome"].copy()
            self.world.reset(self._next_seeds(envs), envs)
            obs = gym_observations(self.world)
            infos.update(self._infos())
            self._needs_reset[:] = False
        else:
            self._needs_reset = ended if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros_like(ended)
        return obs, reward, terminated, truncated, infos


def register_envs() -> None:
    """Register ``CrowdNav-v0`` (idempotent); importing ``sim`` does this."""
    if "CrowdNav-v0" not in gym.registry:
        gym.register(
            id="CrowdNav-v0", entry_point="sim.env:CrowdNavEnv", vector_entry_point="sim.env:CrowdNavVectorEnv"
        )
