"""The conformal MPC as a :class:`~planners.Planner`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from conformal import (
    ConstantVelocityPredictor,
    DtACIConfig,
    Predictor,
    TruthPredictor,
    UncertaintyEstimate,
    UncertaintyPipeline,
)
from sim.observation import Observation

from ..base import EpisodeInfo
from .problem import (
    BACKENDS,
    INSIDE_TOLERANCE,
    MPCConfig,
    MPCResult,
    StepData,
    candidate_velocities,
    clip_speed,
    disk_steps,
    evasion_choices,
    extend_predictions,
    held_velocity_step_gaps,
    reference_path,
    switched_velocity_step_gaps,
)
from .route import route, walk


def make_solver(backend: str, config: MPCConfig, num_humans: int, dt: float, v_max: float):
    """The back end named ``backend``, set up (or built) once."""
    if backend == "osqp":
        from .osqp_backend import OSQPMPC

        return OSQPMPC(config, num_humans, dt, v_max)
    if backend == "casadi":
        from .casadi_backend import CasadiMPC

        return CasadiMPC(config, num_humans, dt, v_max)
    raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")


def _fresh_stats() -> dict:
    return {
        "steps": 0,
        "failures": 0,
        "solve_time": 0.0,
        "max_solve_time": 0.0,
        "slack_steps": 0,
        "late_steps": 0,
        "evasions": 0,
    }


@dataclass
class ConformalMPC:
    """Model predictive control around the predicted humans, each inside its DtACI disk.

    Every step it feeds the observation to its :class:`~conformal.UncertaintyPipeline` (predictions and
    radii for the observed humans), builds the problem of :mod:`planners.mpc.problem` and solves it with
    the chosen back end, warm-started from the shifted previous plan. A solve the solver itself fails
    (no convergence, numerical error, late) never raises: the rest of the previous plan is followed while
    it is still within its horizon, otherwise the robot brakes, and :attr:`diagnostics` says so. An error
    of any other kind (a bug, bad input) raises. It sees only the robot's observation.
    """

    backend: str = "osqp"
    predictor: Predictor = field(default_factory=ConstantVelocityPredictor)
    config: MPCConfig = field(default_factory=MPCConfig)
    dtaci: DtACIConfig = field(default_factory=DtACIConfig)
    name: str = "mpc"

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; expected one of {BACKENDS}")
        self._solver = None
        self._key = None
        self.pipeline: UncertaintyPipeline | None = None
        self.estimate: UncertaintyEstimate | None = None
        self.last: MPCResult | None = None
        self._plan: np.ndarray | None = None  # positions of the last good plan
        self._plan_controls: np.ndarray | None = None
        self._plan_step = 0  # the step it was made at
        self._step = 0  # steps observed this episode
        self._stats = _fresh_stats()
        self._seed = 0
        self._future = None  # the true future shown for the next step (a TruthPredictor's)
        self.info: EpisodeInfo | None = None

    # ------------------------------------------------------------------ Planner
    def reset(self, seed: int, info: EpisodeInfo) -> None:
        self.info = info
        self.forget_plan()
        self._step = 0
        self.last = None
        self.estimate = None
        self._stats = _fresh_stats()
        self._top_speed = np.zeros(0)  # by person id: the highest speed seen this episode
        self._seed = seed
        if self.pipeline is not None:
            self.pipeline.reset(seed=seed)
        if self._solver is not None:
            self._solver.reset()

    def _ensure(self, num_humans: int) -> None:
        info = self.info
        if info is None:
            raise RuntimeError("call reset(seed, info) before act")
        key = (num_humans, info.dt, info.v_max)
        if self._key != key:
            self._solver = make_solver(self.backend, self.config, num_humans, info.dt, info.v_max)
            self.pipeline = UncertaintyPipeline(
                1, num_humans, self.predictor, info.dt, dtaci=self.dtaci, seed=self._seed
            )
            self._key = key

    @property
    def privileged(self) -> bool:
        """Whether it predicts with the crowd's true future (a :class:`~conformal.TruthPredictor`), which
        the caller must then show it before each step (:meth:`show_future`)."""
        return isinstance(self.predictor, TruthPredictor)

    @property
    def future_steps(self) -> int:
        """Steps of the true future it must be shown (0 for a planner that predicts for itself)."""
        return self.predictor.horizon if self.privileged else 0

    def show_future(self, futures) -> None:
        """This environment's true future for the next :meth:`observe`: a one-environment
        :class:`~sim.world.HumanFutures` (leading dimension 1) of at least :attr:`future_steps` steps."""
        if not self.privileged:
            raise RuntimeError(f"{self.name} predicts with {self.predictor.name}, not the truth: nothing to show")
        self._future = futures

    def forget_plan(self) -> None:
        """Drop the last plan (the safety fallback calls this while the wrapped policy drives: a plan made
        where the robot no longer is must not be replayed)."""
        self._plan = self._plan_controls = None
        self._plan_step = 0

    def observe(self, observation: Observation) -> UncertaintyEstimate:
        """Update the uncertainty pipeline with this step's observation (done by :meth:`act`); this is
        what advances the planner's step count."""
        self._ensure(observation.human_mask.shape[0])
        if self.privileged and self._future is not None:
            futures, self._future = self._future, None
            self.predictor.show(futures.pos, futures.id == observation.human_id[None, None, :])
        self._step += 1
        if self.config.evasion_top_speed > 0:
            self._remember_top_speeds(observation)
        self.estimate = self.pipeline.update(
            observation.human_pos[None], observation.human_id[None], observation.human_mask[None]
        )
        return self.estimate

    def _remember_top_speeds(self, observation: Observation) -> None:
        ids = observation.human_id[observation.human_mask]
        if ids.size == 0:
            return
        if ids.max() >= self._top_speed.size:
            self._top_speed = np.concatenate([self._top_speed, np.zeros(int(ids.max()) + 1 - self._top_speed.size)])
        speed = np.linalg.norm(observation.human_vel[observation.human_mask], axis=1)
        np.maximum.at(self._top_speed, ids, speed)

    def top_speed_hypothesis(self, data: StepData, observation: Observation) -> tuple[np.ndarray, np.ndarray]:
        """(H, D, 2) disk centres of each observed person going on along their heading at the highest speed
        seen this episode, and (H,) whether that hypothesis applies: they were once faster than
        ``evasion_top_speed`` and are slower than that top speed now (and moving, so a heading exists)."""
        mask = observation.human_mask
        top = np.zeros(mask.shape[0])
        top[mask] = self._top_speed[observation.human_id[mask]]
        velocity = observation.human_vel
        speed = np.linalg.norm(velocity, axis=1)
        applies = (
            mask & (top > self.config.evasion_top_speed) & (speed < top - 1e-6) & (speed > self.config.standing_speed)
        )
        heading = velocity / np.maximum(speed, 1e-9)[:, None]
        k = np.arange(data.centers.shape[1]) * data.dt  # disk 0 is now
        centers = observation.human_pos[:, None] + k[None, :, None] * (top[:, None] * heading)[:, None]
        return centers, applies

    def standing(self, observation: Observation) -> np.ndarray:
        """(H,) observed people standing still (slower than ``standing_speed``)."""
        speed = np.linalg.norm(observation.human_vel, axis=1)
        return observation.human_mask & (speed < self.config.standing_speed)

    def personal_space(self, observation: Observation) -> np.ndarray:
        """(H,) the buffer kept from each person's current position: smaller for people standing still."""
        c = self.config
        return np.where(self.standing(observation), c.standing_personal_space, c.personal_space)

    def reference(self, observation: Observation) -> np.ndarray:
        """(N, 2) the points to track: along the straight line to the goal, or round the people standing
        on it (``MPCConfig.route``), each kept at the clearance the MPC itself keeps from them."""
        info, c = self.info, self.config
        straight = reference_path(observation.robot_pos, observation.robot_goal, info.v_max, info.dt, c.horizon)
        standing = self.standing(observation)
        if not c.route or not standing.any():
            return straight
        clearance = info.robot_radius + observation.human_radius[standing] + c.standing_personal_space + c.margin
        waypoints = route(
            observation.robot_pos, observation.robot_goal, observation.human_pos[standing], clearance, cell=c.route_cell
        )
        return straight if len(waypoints) == 2 else walk(waypoints, info.v_max, info.dt, c.horizon)

    def step_data(self, observation: Observation, estimate: UncertaintyEstimate) -> StepData:
        info = self.info
        N = self.config.horizon
        centers, radii = extend_predictions(estimate.predictions[0], estimate.radii[0], N)
        reach = info.robot_radius + observation.human_radius[:, None]
        return StepData(
            position=observation.robot_pos,
            velocity=observation.robot_vel,
            reference=self.reference(observation),
            centers=np.concatenate([observation.human_pos[:, None], centers], axis=1),
            clearance=np.concatenate(
                [reach + self.personal_space(observation)[:, None], reach + radii + self.config.margin], axis=1
            ),
            steps=disk_steps(self.config),
            active=estimate.mask[0].copy(),
            dt=info.dt,
            v_max=info.v_max,
        )

    def act(self, observation: Observation) -> np.ndarray:
        estimate = self.observe(observation)
        return self.plan(observation, estimate).action

    def plan(self, observation: Observation, estimate: UncertaintyEstimate, data: StepData | None = None) -> MPCResult:
        """Solve for this step (the pipeline must already have seen ``observation``); ``data``, when a
        caller has already built this step's :meth:`step_data`, saves building it again."""
        if data is None:
            data = self.step_data(observation, estimate)
        guess = None
        age = self._step - self._plan_step
        if self._plan is not None and age < self.config.horizon:
            # the plan made `age` steps ago, shifted to start now and extended at its last velocity
            tail = self._plan[-1] + np.arange(1, age + 1)[:, None] * (self._plan[-1] - self._plan[-2])
            guess = np.vstack([self._plan[age:], tail])
        result = self._solver.solve(data, guess)  # the back ends turn their solvers' failures into results
        if result.ok:
            self._plan, self._plan_controls, self._plan_step = result.positions, result.controls, self._step
        else:
            result = self._safe(result)
        if self.config.evasion:
            result = self._evade(result, data, observation)
        self._record(result)
        self.last = result
        return result

    def _safe(self, result: MPCResult) -> MPCResult:
        """The control the last good plan has for now, if it was made within the horizon; else brake."""
        age = self._step - self._plan_step
        if self._plan_controls is not None and 0 < age < self.config.horizon:
            unknown = np.full((age, 2), np.nan)  # the rest of the old plan, padded to N rows
            return MPCResult(
                action=self._plan_controls[age],
                controls=np.vstack([self._plan_controls[age:], unknown]),
                positions=np.vstack([self._plan[age:], unknown]),
                slacks=result.slacks,
                violation=result.violation,
                status=result.status,
                ok=False,
                iterations=result.iterations,
                solve_time=result.solve_time,
                safe_action="previous plan",
            )
        return result

    def _evade(self, result: MPCResult, data: StepData, observation: Observation) -> MPCResult:
        """``result``, or, when its command held for ``evasion_steps`` would bring the bodies within
        ``evasion_gap`` and some candidate motion does better (a velocity held, or with
        ``evasion_switch_step`` a velocity held that long and then another), that motion's first velocity:
        of the motions that keep the gap (or come closest to it), the one that gains most towards the goal
        over the checked steps. The plan is kept for warm starts. With ``evasion_top_speed``, people once
        seen running count twice when slower now: as predicted and at their top speed."""
        if not data.active.any():
            return result
        c = self.config
        reach = self.info.robot_radius + observation.human_radius
        if c.evasion_top_speed > 0:
            centers, applies = self.top_speed_hypothesis(data, observation)
            if applies.any():  # the faster hypothesis as more people to keep the gap to
                data = dataclasses.replace(
                    data,
                    centers=np.concatenate([data.centers, centers[applies]]),
                    clearance=np.concatenate([data.clearance, data.clearance[applies]]),
                    active=np.concatenate([data.active, applies[applies]]),
                )
                reach = np.concatenate([reach, reach[applies]])
        command = clip_speed(result.action, data.v_max)
        own = held_velocity_step_gaps(data, reach, command[None], c.evasion_steps)[0]
        if own.min() >= c.evasion_gap:
            return result
        candidates = candidate_velocities(c.evasion_directions, data.v_max)
        to_goal = observation.robot_goal - observation.robot_pos
        heading = to_goal / max(float(np.linalg.norm(to_goal)), 1e-9)
        switch = c.evasion_switch_step or c.evasion_steps  # held throughout: all the travel is the first velocity's
        if c.evasion_switch_step:
            gaps = switched_velocity_step_gaps(data, reach, candidates, c.evasion_steps, switch)
            first, then = np.divmod(np.arange(len(candidates) ** 2), len(candidates))
        else:
            gaps = held_velocity_step_gaps(data, reach, candidates, c.evasion_steps)
            first = then = np.arange(len(candidates))
        keeps = evasion_choices(gaps, own, c.evasion_gap, c.evasion_rule)
        if keeps.size == 0:
            return result
        travel = switch * candidates[first[keeps]] + (c.evasion_steps - switch) * candidates[then[keeps]]
        chosen = candidates[first[keeps[np.argmax(travel @ heading)]]]
        return dataclasses.replace(result, action=chosen, safe_action="evade")

    def _record(self, result: MPCResult) -> None:
        s = self._stats
        s["steps"] += 1
        s["failures"] += int(not result.ok)
        s["solve_time"] += result.solve_time
        s["max_solve_time"] = max(s["max_solve_time"], result.solve_time)
        s["slack_steps"] += int(result.ok and float(result.violation.max(initial=0.0)) > INSIDE_TOLERANCE)
        s["late_steps"] += int(result.solve_time > self.config.time_limit)
        s["evasions"] += int(result.safe_action == "evade")

    # ------------------------------------------------------------------ reporting
    @property
    def diagnostics(self) -> dict:
        """The last decision: status, safe action used, iterations, solve time, largest solver slack and
        largest measured disk violation (m)."""
        r = self.last
        if r is None:
            return {}
        return {
            "status": r.status,
            "ok": r.ok,
            "safe_action": r.safe_action,
            "iterations": r.iterations,
            "solve_time": r.solve_time,
            "max_slack": float(r.slacks.max(initial=0.0)),
            "max_violation": float(r.violation.max(initial=0.0)),
        }

    def episode_diagnostics(self) -> dict:
        """Per-episode summary for ``episodes.jsonl``."""
        s = self._stats
        steps = max(s["steps"], 1)
        return {
            "mpc_failure_rate": s["failures"] / steps,
            "mpc_mean_solve_ms": 1e3 * s["solve_time"] / steps,
            "mpc_max_solve_ms": 1e3 * s["max_solve_time"],
            "mpc_slack_rate": s["slack_steps"] / steps,
            "mpc_late_rate": s["late_steps"] / steps,
            "mpc_evasion_rate": s["evasions"] / steps,
        }

    def step_record(self) -> dict[str, np.ndarray]:
        """Arrays to keep with the trajectory for renders: the plan, and every disk of this step."""
        if self.last is None or self.estimate is None:
            return {}
        return {
            "plan": self.last.positions,
            "disk_centers": self.estimate.predictions[0],
            "disk_radii": self.estimate.radii[0],
            "disk_mask": self.estimate.mask[0],
        }
