"""ORCA as a robot planner (CrowdNav's ORCA baseline), on the simulator's RVO2-exact kernel."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.config import ORCAConfig
from sim.observation import Observation
from sim.orca import goal_directed_velocity, run_orca

from .base import CrowdFuturePlanner


@dataclass
class ORCAPlanner(CrowdFuturePlanner):
    """The robot solves ORCA against the humans it observes.

    It sees only the robot's observation: current positions, velocities and radii of the humans
    inside the sensor range (no predictions, no hidden state). Like CrowdNav's baseline it pads every
    radius by ``radius_padding + safety_space`` and assumes reciprocity (each human takes half the
    avoidance), which humans that cannot see the robot do not honour: the baseline's known weakness.
    """

    orca: ORCAConfig = field(default_factory=lambda: ORCAConfig(neighbor_dist=10.0))
    """The robot's ORCA parameters (a fixed neighbour distance, CrowdNav's 10 m; a range means its upper end)."""
    name: str = field(default="orca", kw_only=True)

    def plan(self, observation: Observation) -> np.ndarray:
        B, H = observation.human_mask.shape
        robot = H  # the robot is appended after the human slots
        pos = np.concatenate([observation.human_pos, observation.robot_pos[:, None]], axis=1)
        vel = np.concatenate([observation.human_vel, observation.robot_vel[:, None]], axis=1)
        radius = np.concatenate([observation.human_radius, observation.robot_radius[:, None]], axis=1)
        present = np.concatenate([observation.human_mask, np.ones((B, 1), dtype=bool)], axis=1)
        compute = np.zeros((B, H + 1), dtype=bool)
        compute[:, robot] = True
        pref = np.zeros((B, H + 1, 2))
        pref[:, robot] = goal_directed_velocity(observation.robot_pos, observation.robot_goal, observation.robot_v_max)
        max_speed = np.zeros((B, H + 1))
        max_speed[:, robot] = observation.robot_v_max
        out = run_orca(
            pos,
            vel,
            radius + self.orca.padding,
            pref,
            max_speed,
            present,
            compute,
            self.orca.neighbor_dist_range[1],
            self.orca.max_neighbors,
            self.orca.time_horizon,
            self.dt,
            self.orca.precision,
        )
        return out[:, robot]
