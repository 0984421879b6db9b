"""Social force as a robot planner (CrowdNav's SF baseline), on the simulator's kernel."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.config import SocialForceConfig
from sim.observation import Observation
from sim.social_force import desired_velocity, social_force_velocities

from .base import CrowdFuturePlanner


@dataclass
class SocialForcePlanner(CrowdFuturePlanner):
    """The robot is pushed by the humans it observes and pulled towards its goal at full speed.

    It sees only the robot's observation: current positions and radii of the humans inside the sensor
    range, and its own last velocity (the model integrates velocity, so commands change smoothly).
    """

    social_force: SocialForceConfig = field(default_factory=SocialForceConfig)
    name: str = field(default="sf", kw_only=True)

    def plan(self, observation: Observation) -> np.ndarray:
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
