"""Social force as a robot planner (CrowdNav's SF baseline), on the simulator's kernel."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.config import SocialForceConfig
from sim.observation import Observation
from sim.social_force import desired_velocity, social_force_velocities

from .base import EpisodeInfo, with_extrapolated_humans, with_future_humans


@dataclass
class SocialForcePlanner:
    """The robot is pushed by the humans it observes and pulled towards its goal at full speed.

    It sees only the robot's observation: current positions and radii of the humans inside the sensor
    range, and its own last velocity (the model integrates velocity, so commands change smoothly).
    """

    social_force: SocialForceConfig = field(default_factory=SocialForceConfig)
    dt: float = 0.25
    """Integration step (s); set from the episode at ``reset``."""
    future: str = "none"
    """What the planner knows of the crowd's next ``future_steps`` steps, each future position an extra
    agent: ``"none"`` (the current observation only), ``"truth"`` (the true positions, rolled out by the
    simulator: privileged, as the authors' baselines run) or ``"cv"`` (constant-velocity extrapolation of
    the observation, what a real robot could do instead)."""
    future_steps: int = 0
    """Steps of the future the planner is given (the authors' baselines: 5)."""
    name: str = "sf"

    def reset(self, seed: int, info: EpisodeInfo) -> None:
        self.dt = info.dt

    def act(self, observation: Observation) -> np.ndarray:
        return self.act_batch(Observation.stack([observation]))[0]

    def __post_init__(self) -> None:
        if self.future not in ("none", "truth", "cv"):
            raise ValueError(f"future must be 'none', 'truth' or 'cv', got {self.future!r}")
        if self.future != "none" and self.future_steps < 1:
            raise ValueError(f"future={self.future!r} needs future_steps >= 1, got {self.future_steps!r}")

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
        sf = self.social_force
        pos = observation.robot_pos[:, None]
        desired = desired_velocity(pos, observation.robot_goal[:, None], observation.robot_v_max[:, None])
        new_vel = social_force_velocities(
            pos,
            observation.robot_vel[:, None],
            observation.robot_radius[:, None],
            desired,
            observation.robot_v_max[:, None],
            observation.human_pos,
            observation.human_radius,
            observation.human_mask,
            self.dt,
            sf.A,
            sf.B,
            sf.KI,
            exclude_self=False,
        )
        return new_vel[:, 0]
