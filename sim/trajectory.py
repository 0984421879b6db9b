"""Recorded episodes: the ground truth a metric or a render needs, and its ``.npz`` file format.

| array          | shape       | meaning                                                       |
|----------------|-------------|---------------------------------------------------------------|
| robot_pos      | (T+1, 2)    | robot centre at every step, the start included (m)            |
| robot_vel      | (T+1, 2)    | robot velocity (m/s); row t is the command that led to row t  |
| human_pos      | (T+1, H, 2) | every human's centre, observed or not (m)                     |
| human_radius   | (T+1, H)    | radii (m)                                                     |
| human_id       | (T+1, H)    | identities; a slot whose id changes holds a new person        |
| human_visible  | (T+1, H)    | True where the robot observed the human                       |
| goal           | (2,)        | robot goal (m)                                                |
| robot_radius   | ()          | (m)                                                           |
| dt             | ()          | time step (s)                                                 |
| outcome        | () str      | "success", "collision", "timeout" (or "running" if cut short) |

T is the number of steps taken. Optional extra arrays (a planner's plans, uncertainty radii) are kept
under their own names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common import atomic_output

from .world import OUTCOMES, CrowdWorld

_CORE = (
    "robot_pos",
    "robot_vel",
    "human_pos",
    "human_radius",
    "human_id",
    "human_visible",
    "goal",
    "robot_radius",
    "dt",
    "outcome",
)


@dataclass
class Trajectory:
    """One recorded episode (see the module docstring for the arrays)."""

    robot_pos: np.ndarray
    robot_vel: np.ndarray
    human_pos: np.ndarray
    human_radius: np.ndarray
    human_id: np.ndarray
    human_visible: np.ndarray
    goal: np.ndarray
    robot_radius: float
    dt: float
    outcome: str
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return self.robot_pos.shape[0] - 1

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` atomically (a temporary file renamed into place)."""
        path = Path(path)
        arrays = {name: np.asarray(getattr(self, name)) for name in _CORE}
        arrays.update({f"extra_{k}": np.asarray(v) for k, v in self.extras.items()})
        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        with np.load(path, allow_pickle=False) as data:
            core = {name: data[name] for name in _CORE}
            extras = {k[len("extra_") :]: data[k] for k in data.files if k.startswith("extra_")}
        return cls(
            robot_pos=core["robot_pos"],
            robot_vel=core["robot_vel"],
            human_pos=core["human_pos"],
            human_radius=core["human_radius"],
            human_id=core["human_id"],
            human_visible=core["human_visible"].astype(bool),
            goal=core["goal"],
            robot_radius=float(core["robot_radius"]),
            dt=float(core["dt"]),
            outcome=str(core["outcome"]),
            extras=extras,
        )


class TrajectoryRecorder:
    """Records every environment of a :class:`CrowdWorld` into preallocated per-step buffers."""

    def __init__(self, world: CrowdWorld):
        B, H, T = world.num_envs, world.num_humans, world.config.max_steps + 1
        self.world = world
        self.t = np.zeros(B, dtype=np.int64)
        self.robot_pos = np.zeros((T, B, 2))
        self.robot_vel = np.zeros((T, B, 2))
        self.human_pos = np.zeros((T, B, H, 2))
        self.human_radius = np.zeros((T, B, H))
        self.human_id = np.zeros((T, B, H), dtype=np.int64)
        self.human_visible = np.zeros((T, B, H), dtype=bool)
        self._envs = np.arange(B)

    def start(self, env_indices: np.ndarray) -> None:
        """Begin recording fresh episodes (call right after ``world.reset``)."""
        self.t[env_indices] = 0
        self._write(np.asarray(env_indices))

    def record(self, env_indices: np.ndarray | None = None) -> None:
        """Append the current state (call after every ``world.step``)."""
        envs = self._envs if env_indices is None else np.asarray(env_indices)
        envs = envs[self.t[envs] < self.robot_pos.shape[0] - 1]
        self.t[envs] += 1
        self._write(envs)

    def _write(self, envs: np.ndarray) -> None:
        w, t = self.world, self.t[envs]
        self.robot_pos[t, envs] = w.robot_pos[envs]
        self.robot_vel[t, envs] = w.robot_vel[envs]
        self.human_pos[t, envs] = w.human_pos[envs]
        self.human_radius[t, envs] = w.human_radius[envs]
        self.human_id[t, envs] = w.human_id[envs]
        self.human_visible[t, envs] = w.observed[envs]

    def trajectory(self, b: int) -> Trajectory:
        """The episode recorded so far in environment ``b``."""
        n = self.t[b] + 1
        w = self.world
        return Trajectory(
            robot_pos=self.robot_pos[:n, b].copy(),
            robot_vel=self.robot_vel[:n, b].copy(),
            human_pos=self.human_pos[:n, b].copy(),
            human_radius=self.human_radius[:n, b].copy(),
            human_id=self.human_id[:n, b].copy(),
            human_visible=self.human_visible[:n, b].copy(),
            goal=w.robot_goal[b].copy(),
            robot_radius=w.config.robot.radius,
            dt=w.config.dt,
            outcome=OUTCOMES[w.outcome[b]],
        )
