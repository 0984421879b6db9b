"""Safety fallback: the conformal MPC takes over whenever a policy's action would enter a conformal disk."""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from sim.observation import Observation

from .base import EpisodeInfo, Planner
from .mpc import ConformalMPC
from .mpc.problem import INSIDE_TOLERANCE, clip_speed, disk_violation, held_positions

FALLBACK_SETTINGS = ("check_steps", "stuck_steps", "stuck_progress", "takeover_steps", "policy_guide")
"""The fallback's own settings (``evaluate --fallback-option KEY=VALUE``), fields of :class:`SafetyFallback`."""

SETTINGS_BEFORE_RECORDING = {
    "check_steps": 3,
    "stuck_steps": 16,
    "stuck_progress": 0.5,
    "takeover_steps": 12,
    "policy_guide": 0.0,
}
"""The defaults of every run whose run.json records no fallback settings (runs recorded them from December 21,
2026): what its ``+fallback`` episodes ran with, where ``--fallback-option`` did not say otherwise."""


def check_fallback_settings(settings: dict) -> None:
    """Raise ``ValueError`` naming the first unknown key or bad value of ``settings`` (a subset of
    :data:`FALLBACK_SETTINGS`: step counts are ints, ``stuck_progress`` a finite number)."""
    for key, value in settings.items():
        if key not in FALLBACK_SETTINGS:
            raise ValueError(f"unknown fallback setting {key!r} (known: {', '.join(FALLBACK_SETTINGS)})")
        if key == "policy_guide":
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
                raise ValueError(f"policy_guide must be a number in [0, 1], got {value!r}")
            continue
        if key == "stuck_progress":
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < float("inf"):
                raise ValueError(f"stuck_progress must be a finite number >= 0, got {value!r}")
            continue
        lowest = 0 if key == "stuck_steps" else 1
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lowest:
            raise ValueError(f"{key} must be an integer >= {lowest}, got {value!r}")


def resolved_fallback_settings(given: dict) -> dict:
    """Every setting of :data:`FALLBACK_SETTINGS` as a fallback made with ``given`` (``--fallback-option``)
    runs with: ``given`` over :class:`SafetyFallback`'s defaults."""
    check_fallback_settings(given)
    defaults = {f.name: f.default for f in dataclasses.fields(SafetyFallback) if f.name in FALLBACK_SETTINGS}
    return {**defaults, **given}


@dataclass
class SafetyFallback:
    """Wraps any :class:`Planner`. Each step the wrapped policy proposes an action; if holding it for the
    next ``check_steps`` steps would bring the robot inside any conformal disk of the MPC's problem
    (predicted position, human radius, DtACI radius and margin; plus the personal-space disk around
    each current position), the MPC's action is used instead.

    The MPC's uncertainty pipeline is updated every step, so its radii stay current whoever drives; its
    last plan is dropped whenever the policy drives, so a failed solve while it intervenes replays only a
    plan made during the current intervention (else the robot brakes). ``interventions`` counts the steps
    the MPC took over.

    A policy that keeps the robot safe by not moving (ORCA in front of people standing still: the
    freezing robot) is also taken over: when the robot got less than ``stuck_progress`` m closer to its
    goal over the last ``stuck_steps`` steps, the MPC, whose reference routes round standing people,
    drives for ``takeover_steps`` steps (``stuck_takeovers`` counts these).
    """

    policy: Planner
    mpc: ConformalMPC = field(default_factory=ConformalMPC)
    check_steps: int = 3
    """Steps ahead (of dt) the policy's action is held to check it (3 x 0.25 s)."""
    stuck_steps: int = 16
    """Window (steps, 4 s) over which the policy must make progress; 0 turns the liveness check off."""
    stuck_progress: float = 0.5
    """Metres of progress towards the goal that window must show (a walk at 1 m/s makes 4)."""
    takeover_steps: int = 12
    """Steps (3 s) the MPC drives once the policy is found stuck."""
    policy_guide: float = 0.0
    """Where the MPC's reference points when it takes over from an unsafe action: 0 along the route to the
    goal, 1 along the policy's action held, in between a mix of the two. ``evaluate`` sets 1 under a learned
    policy (``harness.methods.LEARNED_FALLBACK``), where it collides less; under ORCA it collides more."""
    name: str = ""

    def __post_init__(self) -> None:
        check_fallback_settings({key: getattr(self, key) for key in FALLBACK_SETTINGS})
        if not self.name:
            self.name = f"{getattr(self.policy, 'name', 'policy')}+fallback"
        self._clear()

    def _clear(self) -> None:
        self.steps = self.interventions = self.stuck_takeovers = 0
        self.last_intervened = False
        self._distances: collections.deque = collections.deque(maxlen=self.stuck_steps + 1)
        self._takeover_left = 0

    def reset(self, seed: int, info: EpisodeInfo) -> None:
        self.policy.reset(seed, info)
        self.mpc.reset(seed, info)
        self._clear()

    def act(self, observation: Observation) -> np.ndarray:
        proposed = np.asarray(self.policy.act(observation), dtype=np.float64)
        estimate = self.mpc.observe(observation)
        data = self.mpc.step_data(observation, estimate)
        self.steps += 1
        self._distances.append(float(np.linalg.norm(observation.robot_goal - observation.robot_pos)))
        if self._takeover_left == 0 and self.stuck():
            self._takeover_left = self.takeover_steps
            self.stuck_takeovers += 1
        held = held_positions(data, clip_speed(proposed, data.v_max)[None], data.reference.shape[0])[0]
        if self._takeover_left == 0 and not self.unsafe(held, data):
            self.last_intervened = False
            self.mpc.forget_plan()  # the policy drives: an MPC plan from before is no longer where the robot is
            return proposed
        stuck_takeover = self._takeover_left > 0
        if stuck_takeover:
            self._takeover_left -= 1
            if self._takeover_left == 0:
                self._distances.clear()  # the policy gets a fresh window
        self.interventions += 1
        self.last_intervened = True
        if self.policy_guide > 0 and not stuck_takeover:
            guided = (1.0 - self.policy_guide) * data.reference + self.policy_guide * held
            data = dataclasses.replace(data, reference=guided)
        return self.mpc.plan(observation, estimate, data).action

    @property
    def privileged(self) -> bool:
        """Whether its MPC (``--predictor truth``, a diagnostic) or the policy it wraps (the authors'
        baselines) must be shown the crowd's true future before each step."""
        return self.mpc.privileged or self.policy_privileged

    @property
    def future_steps(self) -> int:
        return max(self.mpc.future_steps, self.policy.future_steps if self.policy_privileged else 0)

    @property
    def policy_privileged(self) -> bool:
        """Whether the policy it wraps plans on the true future (it then has ``future_steps``)."""
        return bool(getattr(self.policy, "privileged", False))

    def show_future(self, futures) -> None:
        """The truth for the next step (a one-environment :class:`~sim.world.HumanFutures`), to whichever
        of its MPC and its policy plans on it."""
        if self.mpc.privileged:
            self.mpc.show_future(futures)
        if self.policy_privileged:
            self.policy.show_future(futures)

    def stuck(self) -> bool:
        """The robot got less than ``stuck_progress`` m closer to its goal over the last ``stuck_steps``."""
        d = self._distances
        return self.stuck_steps > 0 and len(d) == d.maxlen and d[0] - d[-1] < self.stuck_progress

    def unsafe(self, held: np.ndarray, data) -> bool:
        """Would the robot, holding the policy's action (its positions ``held``, (N, 2), over the horizon),
        enter a disk within ``check_steps`` steps (steps beyond the horizon are not checked)?"""
        checked = data.steps <= min(self.check_steps, data.reference.shape[0])
        return bool((disk_violation(held, data)[:, checked] > INSIDE_TOLERANCE).any())

    @property
    def intervention_rate(self) -> float:
        return self.interventions / self.steps if self.steps else 0.0

    @property
    def diagnostics(self) -> dict:
        return {
            "intervened": self.last_intervened,
            "intervention_rate": self.intervention_rate,
            **(self.mpc.diagnostics if self.last_intervened else {}),
        }

    def episode_diagnostics(self) -> dict:
        out = {"fallback_rate": self.intervention_rate, "fallback_stuck_takeovers": self.stuck_takeovers}
        if self.interventions:
            out.update(self.mpc.episode_diagnostics())
        return out

    def step_record(self) -> dict[str, np.ndarray]:
        record = self.mpc.step_record() if self.last_intervened else {}
        estimate = self.mpc.estimate
        if estimate is None:
            return record
        N = self.mpc.config.horizon
        return {
            "plan": record.get("plan", np.full((N, 2), np.nan)),
            "disk_centers": estimate.predictions[0],
            "disk_radii": estimate.radii[0],
            "disk_mask": estimate.mask[0],
            "intervened": np.array(self.last_intervened),
        }


@dataclass
class _Proposal:
    """The policy of one environment's :class:`SafetyFallback` in a :class:`BatchedSafetyFallback`: it
    hands over the action the batched policy proposed for that environment this step."""

    name: str
    action: np.ndarray | None = None

    def reset(self, seed: int, info: EpisodeInfo) -> None:
        self.action = None

    def act(self, observation: Observation) -> np.ndarray:
        if self.action is None:
            raise RuntimeError("no proposal for this step: BatchedSafetyFallback.act_batch sets it")
        action, self.action = self.action, None
        return action


class BatchedSafetyFallback:
    """The safety fallback under a policy that acts for a whole batch (``evaluate --batch-policies``): the
    policy proposes for every environment in one call, then each environment's own :class:`SafetyFallback`
    (its MPC, its checks, its counters) takes the proposal or takes over, exactly as it would from a policy
    of its own. ``make_fallback(policy)`` builds one environment's fallback around a given policy."""

    def __init__(self, policy, num_envs: int, make_fallback, name: str):
        self.policy = policy
        self.name = name
        self.fallbacks: list[SafetyFallback] = [
            make_fallback(_Proposal(getattr(policy, "name", "policy"))) for _ in range(num_envs)
        ]

    def reset_envs(self, envs, seeds, info: EpisodeInfo) -> None:
        self.policy.reset_envs(envs, seeds, info)
        for b, seed in zip(envs, seeds, strict=True):
            self.fallbacks[b].reset(seed, info)

    def act_batch(self, observation: Observation, active: np.ndarray | None = None) -> np.ndarray:
        proposals = self.policy.act_batch(observation, active)
        actions = np.zeros((len(self.fallbacks), 2))
        rows = range(len(self.fallbacks)) if active is None else np.flatnonzero(active)
        for b in rows:
            self.fallbacks[b].policy.action = proposals[b]
            actions[b] = self.fallbacks[b].act(observation[b])
        return actions

    def episode_diagnostics(self, env: int) -> dict:
        return self.fallbacks[env].episode_diagnostics()

    def step_record(self, env: int) -> dict[str, np.ndarray]:
        return self.fallbacks[env].step_record()
