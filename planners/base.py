"""The planner protocol every method in ``evaluate`` implements."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from sim.observation import Observation


@dataclass(frozen=True)
class EpisodeInfo:
    """What a planner may know about the episode before it starts."""

    scenario: str
    """Scenario name."""
    dt: float
    """Control period (s)."""
    time_limit: float
    """Episode time limit (s)."""
    robot_radius: float
    """Robot radius (m)."""
    v_max: float
    """Robot maximum speed (m/s)."""

    def __post_init__(self) -> None:
        for name in ("dt", "time_limit", "robot_radius", "v_max"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value < float("inf")):
                raise ValueError(f"EpisodeInfo.{name} must be a finite number > 0, got {value!r}")

    @classmethod
    def from_scenario(cls, scenario) -> EpisodeInfo:
        """What a planner may know of a :class:`~sim.scenario.Scenario`'s episodes."""
        c = scenario.config
        return cls(
            scenario=scenario.name, dt=c.dt, time_limit=c.time_limit, robot_radius=c.robot.radius, v_max=c.robot.v_max
        )


@runtime_checkable
class Planner(Protocol):
    """Maps the robot's observation of one environment to a velocity command.

    ``reset`` is called before every episode with that episode's seed; ``act`` once per step and
    returns ``(vx, vy)`` in m/s (the simulator rescales it to ``v_max``). A planner may expose
    ``diagnostics`` (a dict) describing its last decision.
    """

    name: str

    def reset(self, seed: int, info: EpisodeInfo) -> None: ...

    def act(self, observation: Observation) -> np.ndarray: ...


@runtime_checkable
class BatchedPlanner(Protocol):
    """A planner without per-episode state that acts for B environments in one call."""

    name: str

    def act_batch(self, observation: Observation) -> np.ndarray:
        """(B, 2) velocity commands for a batched observation."""
        ...


def with_future_humans(observation: Observation, futures) -> Observation:
    """A batched observation where every observed human also appears at its true positions 1..S steps
    ahead (``futures``: :class:`~sim.world.HumanFutures`), as extra humans with the roll-out's velocities
    and the human's current radius: the authors' baseline input. A slot whose person is replaced within
    the S steps shows only the steps before (someone new is not the person observed)."""
    B, H = observation.human_mask.shape
    S = futures.pos.shape[1]
    same = observation.human_mask[:, None, :] & (futures.id == observation.human_id[:, None, :])  # (B, S, H)
    same = np.cumprod(same, axis=1).astype(bool)
    pos = np.concatenate([observation.human_pos[:, None], futures.pos], axis=1)  # (B, 1 + S, H, 2)
    vel = np.concatenate([observation.human_vel[:, None], futures.vel], axis=1)
    mask = np.concatenate([observation.human_mask[:, None], same], axis=1)
    tile = lambda a: np.repeat(a[:, None], S + 1, axis=1).reshape(B, (S + 1) * H, *a.shape[2:])  # noqa: E731
    return dataclasses.replace(
        observation,
        human_pos=np.where(mask[..., None], pos, 0.0).reshape(B, (S + 1) * H, 2),
        human_vel=np.where(mask[..., None], vel, 0.0).reshape(B, (S + 1) * H, 2),
        human_radius=tile(observation.human_radius),
        human_id=tile(observation.human_id),
        human_mask=mask.reshape(B, (S + 1) * H),
    )


def with_extrapolated_humans(observation: Observation, steps: int, dt: float) -> Observation:
    """A batched observation where every observed human also appears at its constant-velocity
    positions 1..``steps`` steps ahead, as extra humans with the same velocity and radius.

    This is how the authors' ORCA and social-force baselines see the crowd (they use ground-truth
    futures; a planner only has its observation, hence constant velocity).
    """
    if steps <= 0:
        return observation
    B, H = observation.human_mask.shape
    ahead = (np.arange(steps + 1) * dt)[None, :, None, None]
    pos = observation.human_pos[:, None] + ahead * observation.human_vel[:, None]

    def repeat(a: np.ndarray) -> np.ndarray:
        return np.repeat(a[:, None], steps + 1, axis=1).reshape(B, (steps + 1) * H, *a.shape[2:])

    return dataclasses.replace(
        observation,
        human_pos=pos.reshape(B, (steps + 1) * H, 2),
        human_vel=repeat(observation.human_vel),
        human_radius=repeat(observation.human_radius),
        human_id=repeat(observation.human_id),
        human_mask=repeat(observation.human_mask),
    )


@dataclass(kw_only=True)
class CrowdFuturePlanner:
    """What the reactive baselines (ORCA, social force) share: they act on the humans they observe, and
    optionally also on the crowd's next ``future_steps`` positions, each future position an extra human.
    A subclass implements :meth:`plan` on the (possibly widened) observation; its own configuration
    stays its first positional field (these are keyword-only)."""

    dt: float = 0.25
    """Time step (s); set from the episode at ``reset``."""
    future: str = "none"
    """What the planner knows of the crowd's next ``future_steps`` steps: ``"none"`` (the current
    observation only), ``"truth"`` (the true positions, rolled out by the simulator: privileged, as the
    authors' baselines run) or ``"cv"`` (constant-velocity extrapolation of the observation, what a real
    robot could do instead)."""
    future_steps: int = 0
    """Steps of the future the planner is given (the authors' baselines: 5)."""
    name: str = "baseline"

    def __post_init__(self) -> None:
        if self.future not in ("none", "truth", "cv"):
            raise ValueError(f"future must be 'none', 'truth' or 'cv', got {self.future!r}")
        if self.future != "none" and self.future_steps < 1:
            raise ValueError(f"future={self.future!r} needs future_steps >= 1, got {self.future_steps!r}")
        self._future = None  # the true future shown for the next act (under the safety fallback)

    def reset(self, seed: int, info: EpisodeInfo) -> None:
        self.dt = info.dt
        self._future = None

    def show_future(self, futures) -> None:
        """The true future (a one-environment :class:`~sim.world.HumanFutures`) for the next :meth:`act`
        of a planner with ``future="truth"`` run one environment at a time (under the safety fallback)."""
        steps = self.future_steps
        self._future = type(futures)(pos=futures.pos[:, :steps], vel=futures.vel[:, :steps], id=futures.id[:, :steps])

    def act(self, observation: Observation) -> np.ndarray:
        futures, self._future = self._future, None
        return self.act_batch(Observation.stack([observation]), futures)[0]

    @property
    def privileged(self) -> bool:
        """Whether it must be shown the true future (``act_batch(observation, futures)``)."""
        return self.future == "truth"

    def act_batch(self, observation: Observation, futures=None) -> np.ndarray:
        if self.future == "truth":
            if futures is None:
                raise ValueError(f"{self.name} plans on the crowd's true future: pass futures (the harness does)")
            observation = with_future_humans(observation, futures)
        elif self.future == "cv":
            observation = with_extrapolated_humans(observation, self.future_steps, self.dt)
        return self.plan(observation)

    def plan(self, observation: Observation) -> np.ndarray:
        """(B, 2) velocity commands for the observation, future humans included."""
        raise NotImplementedError
