"""What the robot observes: its own state and the humans inside its sensor range."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class Observation:
    """The robot's view of one environment, or of B environments stacked on a leading axis.

    Humans outside the sensor range have ``human_mask`` False, zero position and velocity and id -1;
    slot order is the world's (use ``human_id`` to follow a person over time).

    | field          | shape (batched)  | meaning                                         |
    |----------------|------------------|-------------------------------------------------|
    | robot_pos      | (B, 2)           | robot centre (m)                                |
    | robot_vel      | (B, 2)           | robot velocity of the last step (m/s)           |
    | robot_goal     | (B, 2)           | goal (m)                                        |
    | robot_radius   | (B,)             | robot radius (m)                                |
    | robot_v_max    | (B,)             | robot maximum speed (m/s)                       |
    | human_pos      | (B, H, 2)        | observed human centres (m)                      |
    | human_vel      | (B, H, 2)        | observed human velocities (m/s)                 |
    | human_radius   | (B, H)           | observed human radii (m)                        |
    | human_id       | (B, H)           | identity, unique within an episode; -1 unseen   |
    | human_mask     | (B, H)           | True where the human is observed                |
    | time           | (B,)             | time since the episode started (s)              |
    """

    robot_pos: np.ndarray
    robot_vel: np.ndarray
    robot_goal: np.ndarray
    robot_radius: np.ndarray
    robot_v_max: np.ndarray
    human_pos: np.ndarray
    human_vel: np.ndarray
    human_radius: np.ndarray
    human_id: np.ndarray
    human_mask: np.ndarray
    time: np.ndarray

    @property
    def batched(self) -> bool:
        return self.robot_pos.ndim == 2

    @property
    def num_envs(self) -> int:
        if not self.batched:
            raise ValueError("this observation is of a single environment")
        return self.robot_pos.shape[0]

    def __getitem__(self, index: int | slice | np.ndarray) -> Observation:
        """The observation of environment(s) ``index`` of a batched observation."""
        if not self.batched:
            raise ValueError("cannot index an unbatched observation")
        return Observation(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @staticmethod
    def stack(observations: list[Observation]) -> Observation:
        """Batch single-environment observations."""
        return Observation(**{f.name: np.stack([getattr(o, f.name) for o in observations])
                              for f in fields(Observation)})
