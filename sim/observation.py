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

    @classmethod
    def from_gym(cls, obs: dict, robot_radius: float = 0.3, v_max: float = 1.0, time: float = 0.0) -> Observation:
        """The observation a planner takes, from what ``CrowdNav-v0`` returns (a single env's dict, or the
        vector env's batched one): ``planner.act(Observation.from_gym(obs))``. The gym dict has no radius,
        speed limit or clock: give the scenario's (``robot_radius``, ``v_max``) and the time if needed."""
        pos = np.asarray(obs["robot_pos"], dtype=np.float64)
        batched = pos.ndim == 2
        shape = pos.shape[:1] if batched else ()
        return cls(
            robot_pos=pos,
            robot_vel=np.asarray(obs["robot_vel"], dtype=np.float64),
            robot_goal=np.asarray(obs["robot_goal"], dtype=np.float64),
            robot_radius=np.full(shape, float(robot_radius)),
            robot_v_max=np.full(shape, float(v_max)),
            human_pos=np.asarray(obs["human_pos"], dtype=np.float64),
            human_vel=np.asarray(obs["human_vel"], dtype=np.float64),
            human_radius=np.asarray(obs["human_radius"], dtype=np.float64),
            human_id=np.asarray(obs["human_id"], dtype=np.int64),
            human_mask=np.asarray(obs["human_mask"]).astype(bool),
            time=np.full(shape, float(time)),
        )

    @staticmethod
    def stack(observations: list[Observation]) -> Observation:
        """Batch single-environment observations."""
        return Observation(
            **{f.name: np.stack([getattr(o, f.name) for o in observations]) for f in fields(Observation)}
        )
