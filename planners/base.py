"""The planner protocol every method in ``evaluate`` implements."""

from __future__ import annotations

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
