"""The deploy loop, as plain classes: detections and odometry in, a safe base command out, every stage timed.

    detections --tracker--> tracks --slots--> Observation --planner (predictor + DtACI + solve)--> (vx, vy)
        --VelocityInterface (body frame, limits, smoothing)--> transport (serial frames or a log)

This is what ``deploy --replay`` runs on a recording and what the ROS 2 node (:mod:`robot.ros2`) runs on
live topics; neither needs the other. Goals: a fixed point, or long range: a goal kept ``lookahead`` m ahead
of the robot along a heading, with the lateral coordinate fixed (the paper's real-robot runs).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from planners import EpisodeInfo, Planner
from sim.observation import Observation

from .tracker import Tracker, TrackerConfig, tracks_to_slots
from .x3 import BodyCommand, VelocityInterface, X3Limits

STAGES = ("tracker", "predictor", "dtaci", "planner", "interface")


@dataclass(frozen=True)
class GoalConfig:
    """Where the robot is going."""

    mode: str = "fixed"
    """``"fixed"``: ``goal``; ``"long_range"``: ``lookahead`` m ahead along ``heading``, lateral fixed."""
    goal: tuple[float, float] = (5.0, 0.0)
    lookahead: float = 5.0
    heading: float = 0.0
    """Direction of travel in long-range mode (rad, odometry frame)."""
    lateral: float = 0.0
    """The fixed lateral coordinate (m) of the long-range goal, across ``heading``."""

    def __post_init__(self) -> None:
        if self.mode not in ("fixed", "long_range"):
            raise ValueError(f"goal.mode must be 'fixed' or 'long_range', got {self.mode!r}")
        if not 0 < self.lookahead < float("inf"):
            raise ValueError(f"goal.lookahead must be a finite number > 0, got {self.lookahead!r}")

    def goal_for(self, position: np.ndarray) -> np.ndarray:
        if self.mode == "fixed":
            return np.asarray(self.goal, dtype=float)
        along = np.array([np.cos(self.heading), np.sin(self.heading)])
        across = np.array([-along[1], along[0]])
        return (position @ along + self.lookahead) * along + self.lateral * across


@dataclass(frozen=True)
class DeployConfig:
    """The loop's settings."""

    rate_hz: float = 6.0
    """Control rate (the paper's robot runs at about 6 Hz); the planner is told dt = 1 / rate."""
    num_slots: int = 20
    """Tracked people handed to the planner (nearest kept when more are tracked)."""
    robot_radius: float = 0.3
    v_max: float = 0.6
    """Speed the planner plans for (m/s): the interface's limits apply on top."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    limits: X3Limits = field(default_factory=X3Limits)
    goal: GoalConfig = field(default_factory=GoalConfig)

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz < 1000 or self.num_slots < 1 or not 0 < self.v_max < 10:
            raise ValueError(f"deploy: rate_hz in (0, 1000), num_slots >= 1, v_max in (0, 10); got {self}")


@dataclass
class Odometry:
    """The robot's pose and velocity in the odometry frame."""

    x: float
    y: float
    yaw: float
    vx: float = 0.0
    vy: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y])


class _Stopwatch:
    """Wraps a callable and keeps the duration of its last call."""

    def __init__(self, fn):
        self.fn, self.last = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.last += time.perf_counter() - start


class DeployLoop:
    """One robot: tracker, planner and velocity interface, stepped once per control period."""

    def __init__(self, planner: Planner, config: DeployConfig = DeployConfig(), transport=None, seed: int = 0):
        self.planner, self.config, self.transport = planner, config, transport
        self.tracker = Tracker(config.tracker)
        self.interface = VelocityInterface(config.limits)
        self.slots: dict[int, int] = {}
        self.info = EpisodeInfo(
            scenario="deploy",
            dt=1.0 / config.rate_hz,
            time_limit=1e6,
            robot_radius=config.robot_radius,
            v_max=config.v_max,
        )
        planner.reset(seed, self.info)
        self._timed_pipeline = None
        self.start_time: float | None = None

    def _instrument(self) -> tuple[_Stopwatch | None, _Stopwatch | None]:
        """Stopwatches on the planner's predictor and DtACI (they live in its uncertainty pipeline)."""
        owner = getattr(self.planner, "mpc", self.planner)  # a fallback's pipeline is its MPC's
        pipeline = getattr(owner, "pipeline", None)
        if pipeline is None:
            return None, None
        if self._timed_pipeline is not pipeline:
            if not isinstance(pipeline.predictor, _PredictorTimer):
                pipeline.predictor = _PredictorTimer(pipeline.predictor)
            pipeline.dtaci.update = _Stopwatch(pipeline.dtaci.update)  # on the instance: this pipeline only
            self._timed_pipeline = pipeline
        return pipeline.predictor.watch, pipeline.dtaci.update

    def observation(self, odometry: Odometry, now: float) -> Observation:
        pos, vel, radius, ids, mask = tracks_to_slots(self.tracker.confirmed(), self.config.num_slots, self.slots)
        return Observation(
            robot_pos=odometry.position,
            robot_vel=np.array([odometry.vx, odometry.vy]),
            robot_goal=self.config.goal.goal_for(odometry.position),
            robot_radius=np.float64(self.config.robot_radius),
            robot_v_max=np.float64(self.config.v_max),
            human_pos=pos,
            human_vel=vel,
            human_radius=radius,
            human_id=ids,
            human_mask=mask,
            time=np.float64(now - (self.start_time or now)),
        )

    def step(
        self, detections: np.ndarray, odometry: Odometry, now: float, radii: np.ndarray | None = None
    ) -> tuple[BodyCommand, dict[str, float]]:
        """One control period: returns the command sent and the time (s) of each stage (:data:`STAGES`)."""
        if self.start_time is None:
            self.start_time = now
        timing = {}
        start = time.perf_counter()
        self.tracker.update(detections, time=now, radii=radii)
        observation = self.observation(odometry, now)
        timing["tracker"] = time.perf_counter() - start
        predictor, dtaci = self._instrument()
        for watch in (predictor, dtaci):
            if watch is not None:
                watch.last = 0.0
        start = time.perf_counter()
        vx, vy = np.asarray(self.planner.act(observation), dtype=float)
        total = time.perf_counter() - start
        predictor, dtaci = self._instrument()  # the pipeline may have been built during this first act
        timing["predictor"] = predictor.last if predictor is not None else 0.0
        timing["dtaci"] = dtaci.last if dtaci is not None else 0.0
        timing["planner"] = max(total - timing["predictor"] - timing["dtaci"], 0.0)
        start = time.perf_counter()
        command = self.interface.command(vx, vy, odometry.yaw, now)
        if self.transport is not None:
            self.transport.send(*command.as_tuple())
        timing["interface"] = time.perf_counter() - start
        return command, timing

    def tick(self, now: float) -> BodyCommand:
        """Between control periods (a faster timer): the watchdog and smoothing; sends the result."""
        command = self.interface.tick(now)
        if self.transport is not None:
            self.transport.send(*command.as_tuple())
        return command

    def shutdown(self) -> None:
        self.interface.stop()
        if self.transport is not None:
            self.transport.stop()


class _PredictorTimer:
    """A predictor that times each call of the one it wraps."""

    def __init__(self, predictor):
        self.inner = predictor
        self.name, self.horizon = predictor.name, predictor.horizon
        self.watch = _Stopwatch(predictor.predict)

    def predict(self, history):
        return self.watch(history)
