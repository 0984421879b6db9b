"""The conformal MPC problem shared by both back ends: configuration, data of one step, result.

Holonomic single integrator over N steps of dt: ``p_{k+1} = p_k + dt u_k``, ``|u_k| <= v_max``.

    minimise   sum_k w_track(k) |p_k - r_k|^2 + w_effort |u_k|^2 + w_smooth |u_k - u_{k-1}|^2
               + sum_{h,k} decay^(k-1) (w_slack_l1 s_{h,k} + w_slack_l2 s_{h,k}^2)
    subject to |p_k - c_{h,k}| >= r_robot + r_h + delta_{h,k} + margin - s_{h,k},  s >= 0

for every observed human h and step k = 1..N, and one more disk per human around its current position
that the first planned position keeps clear of by ``personal_space`` (humans can turn at once; the
same buffer the RL cost uses). ``r_k`` walks from the robot towards the goal at full speed (and stops
there); ``c_{h,k}`` is the predicted position and ``delta_{h,k}`` the DtACI radius.
Beyond the predictor's K steps the prediction is extrapolated at its last velocity and the radius
keeps growing at its last rate. ``u_{-1}`` is the robot's current velocity. The slacks make every
instance feasible; their heavy price keeps them at zero whenever the disks can be avoided.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numba
import numpy as np

BACKENDS = ("osqp", "casadi")
EVASION_RULES = ("worst-gap", "latest-breach")
NLP_SOLVERS = ("ipopt", "fatrop")

EVASION_SETTINGS = (
    "evasion_steps",
    "evasion_gap",
    "evasion_rule",
    "evasion_directions",
    "evasion_switch_step",
    "evasion_top_speed",
)
"""The evasion check's own settings: read only when ``evasion`` is on."""

SETTINGS_ADDED = {"evasion_top_speed": 0.0}
"""MPCConfig fields added after runs were recorded, each with the value that gives the plans every run made
before it had: a resume compares a run that did not record the field against this value, so a later change
of the field's default is still caught."""

INSIDE_TOLERANCE = 1e-3
"""A plan is inside a disk when it lies more than this (m) within it: the solvers' own accuracy."""


def qp_solver_names() -> list[str]:
    """QP solvers the OSQP back end can use here: ``osqp`` and whatever qpsolvers finds installed."""
    try:
        import qpsolvers
    except ImportError:
        return ["osqp"]
    return sorted(set(qpsolvers.available_solvers) | {"osqp"})


@dataclass(frozen=True)
class MPCConfig:
    """Conformal MPC settings (units: m, s, m/s)."""

    horizon: int = 8
    """Steps N of the plan (8 x 0.25 s = 2 s)."""
    margin: float = 0.05
    """Extra clearance added to every predicted disk (m)."""
    personal_space: float = 0.25
    """Clearance (m, beyond the radii) the next position keeps from each human's current position."""
    w_track: float = 0.25
    """Weight of the distance to the reference at each step (grows linearly to 2x at the last step)."""
    w_terminal: float = 1.0
    """Extra weight of the last step's distance to the reference."""
    w_effort: float = 0.05
    """Weight of the control effort |u_k|^2."""
    w_smooth: float = 0.3
    """Weight of the control change |u_k - u_{k-1}|^2 (u_{-1} is the current velocity)."""
    w_slack_l1: float = 200.0
    """Price per metre of disk violation (exact penalty: large enough, the disks hold whenever they can)."""
    w_slack_l2: float = 200.0
    """Price per square metre of disk violation (keeps the QP strictly convex)."""
    slack_decay: float = 0.4
    """The price of violating a disk at step k is scaled by ``max(slack_decay ** (k - 1), slack_floor)``:
    the near future is (almost) hard, the far future, where predictions and radii are least certain,
    advisory."""
    slack_floor: float = 0.0
    """Smallest multiplier of a disk's slack price, however far ahead (0: the decay alone)."""
    polygon_sides: int = 16
    """The OSQP back end bounds the speed by this regular polygon inscribed in the speed circle."""
    sqp_iterations: int = 2
    """OSQP back end: linearise the disks and solve this many times per step."""
    restarts: bool = True
    """When the plan from the shifted previous plan cuts into a disk within the first ``restart_steps``
    steps, also start from the straight reference and from standing still, and keep the plan of least
    exact cost (the disks are non-convex: which side to pass a person on is decided by the start)."""
    restart_steps: int = 3
    """A plan that enters a disk within this many steps triggers the restarts."""
    evasion: bool = True
    """Last resort against contact (``evasion=False`` is the MPC without it): when the chosen command, held
    for ``evasion_steps`` steps, would bring the robot within ``evasion_gap`` of a person's predicted body
    (robot and human radii only: no DtACI radius, margin or personal space), the best held velocity by
    ``evasion_rule`` is used instead (:func:`evasion_choices`). With every disk of a crowded scene violated
    at once, the slacks' summed price may buy a deep cut into one disk for shallow cuts elsewhere; this step
    looks at the gaps only. It lowers the collision rate of ``mpc`` and of every
    ``+fallback`` method in the crowded scenarios (docs/mpc.md)."""
    evasion_steps: int = 6
    """Steps (of dt) each candidate velocity is held for the evasion check (6 x 0.25 s)."""
    evasion_gap: float = 0.1
    """Gap (m) between bodies below which the evasion check replaces the command."""
    evasion_rule: str = "latest-breach"
    """How the evasion check ranks the held velocities when none keeps ``evasion_gap`` at every checked
    step: ``"latest-breach"`` first by the step at which the gap first falls below ``evasion_gap`` (later is
    better), then by the smallest gap; ``"worst-gap"`` (the default until December 2026) by the smallest gap
    over the steps alone. The worst gap over 1.5 s is often a far step's, so "worst-gap" can trade a
    near-contact now for room later; "latest-breach" keeps the near steps clear first, and has fewer
    collisions under ``mpc`` in every scenario (docs/mpc.md, "The ranking rule")."""
    evasion_directions: int = 48
    """Headings of the candidate velocities (each at 1/4, 1/2, 3/4 and all of v_max, plus standing still)."""
    evasion_switch_step: int = 2
    """The evasion check's candidate motions: with k >= 1, every candidate velocity held for k steps, then
    any candidate velocity for the rest ((1 + 4 x ``evasion_directions``) squared motions, 193 x 193 by
    default; the command is the first velocity, and the robot checks again at the next step); with 0, each
    velocity held throughout. In a squeeze, a sidestep followed by a turn keeps the gap where no single
    velocity does (docs/mpc.md)."""
    evasion_top_speed: float = 0.0
    """With a speed > 0 (m/s): a person seen faster than this earlier in the episode and slower now is also
    checked, by the evasion check, going on along their heading at the highest speed they were seen at (the
    check keeps the gap to both): a rusher slowed by the crowd speeds up again. 0 turns it off."""
    route: bool = True
    """Reference along the shortest way round the people who stand still (:mod:`planners.mpc.route`),
    instead of the straight line to the goal, whenever one of them blocks that line: without it the
    robot parks in front of a standing person (the freezing robot)."""
    standing_speed: float = 0.1
    """An observed person slower than this (m/s) counts as standing (for the route and their buffer)."""
    standing_personal_space: float = 0.1
    """The personal space (m) kept from a person standing still, instead of ``personal_space``: the buffer
    is there for a sudden turn or step, which a standing person's DtACI radii would show first; a full
    buffer on both sides closes every gap narrower than 1.1 m between people waiting or talking."""
    route_cell: float = 0.1
    """Grid resolution of the route search (m)."""
    time_limit: float = 0.1
    """Solve deadline (s), not the episode's time limit: a solve slower than this counts as late."""
    realtime: bool = True
    """Act on the wall clock, as on a robot: a late solve is replaced by the safe action, the solvers stop
    at ``time_limit`` and a restart that would not fit is skipped. ``False`` (what ``evaluate`` uses) makes
    the plans independent of the machine's speed and load, so the same seeds give the same numbers:
    solves run to their iteration limits and late ones are only counted (``mpc_late_rate``)."""
    max_iter: int = 1000
    """Solver iteration limit (OSQP; IPOPT and fatrop are capped at 200)."""
    solver: str = "osqp"
    """QP solver for the linearised problem: ``"osqp"`` (set up once, warm started) or any solver name
    qpsolvers knows (``"clarabel"``, ``"proxqp"``, ...), solved from scratch."""
    nlp_solver: str = "ipopt"
    """CasADi back end: ``"ipopt"`` (condensed problem) or ``"fatrop"`` (the same problem in staged form,
    solved by the structure-exploiting interior-point solver)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"mpc.{f.name} must be finite, got {value!r}")
        for name in (
            "horizon",
            "polygon_sides",
            "sqp_iterations",
            "restart_steps",
            "max_iter",
            "evasion_steps",
            "evasion_directions",
            "evasion_switch_step",
        ):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise ValueError(f"mpc.{name} must be an integer, got {value!r}")
        if self.horizon < 2:
            raise ValueError(f"mpc.horizon must be >= 2 (the plan is shifted by one step), got {self.horizon!r}")
        if self.margin < 0:
            raise ValueError(f"mpc.margin must be >= 0, got {self.margin!r}")
        if self.personal_space < 0:
            raise ValueError(f"mpc.personal_space must be >= 0, got {self.personal_space!r}")
        for name in ("w_track", "w_terminal", "w_effort", "w_smooth", "w_slack_l1", "w_slack_l2"):
            if getattr(self, name) < 0:
                raise ValueError(f"mpc.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.w_slack_l2 <= 0:
            raise ValueError(f"mpc.w_slack_l2 must be > 0 (keeps the QP strictly convex), got {self.w_slack_l2!r}")
        if not 0 < self.slack_decay <= 1:
            raise ValueError(f"mpc.slack_decay must lie in (0, 1], got {self.slack_decay!r}")
        if not 0 <= self.slack_floor <= 1:
            raise ValueError(f"mpc.slack_floor must lie in [0, 1], got {self.slack_floor!r}")
        if self.polygon_sides < 4:
            raise ValueError(f"mpc.polygon_sides must be >= 4, got {self.polygon_sides!r}")
        if self.sqp_iterations < 1:
            raise ValueError(f"mpc.sqp_iterations must be >= 1, got {self.sqp_iterations!r}")
        if not 1 <= self.restart_steps <= self.horizon:
            raise ValueError(f"mpc.restart_steps must lie in [1, horizon = {self.horizon}], got {self.restart_steps!r}")
        if not 1 <= self.evasion_steps <= self.horizon:
            raise ValueError(f"mpc.evasion_steps must lie in [1, horizon = {self.horizon}], got {self.evasion_steps!r}")
        if self.evasion_gap < 0:
            raise ValueError(f"mpc.evasion_gap must be >= 0, got {self.evasion_gap!r}")
        if self.evasion_rule not in EVASION_RULES:
            raise ValueError(f"mpc.evasion_rule must be one of {EVASION_RULES}, got {self.evasion_rule!r}")
        if not 0 <= self.evasion_switch_step < self.evasion_steps:
            raise ValueError(
                f"mpc.evasion_switch_step must lie in [0, evasion_steps = {self.evasion_steps}), "
                f"got {self.evasion_switch_step!r}"
            )
        if self.evasion_top_speed < 0:
            raise ValueError(f"mpc.evasion_top_speed must be >= 0, got {self.evasion_top_speed!r}")
        if self.evasion_directions < 4:
            raise ValueError(f"mpc.evasion_directions must be >= 4, got {self.evasion_directions!r}")
        if self.max_iter < 1:
            raise ValueError(f"mpc.max_iter must be >= 1, got {self.max_iter!r}")
        if self.time_limit <= 0:
            raise ValueError(f"mpc.time_limit must be > 0, got {self.time_limit!r}")
        if not 0 <= self.standing_personal_space <= self.personal_space:
            raise ValueError(
                f"mpc.standing_personal_space must lie in [0, personal_space], got {self.standing_personal_space!r}"
            )
        if self.standing_speed < 0:
            raise ValueError(f"mpc.standing_speed must be >= 0, got {self.standing_speed!r}")
        if not 0.01 <= self.route_cell <= 1.0:
            raise ValueError(f"mpc.route_cell must lie in [0.01, 1] m, got {self.route_cell!r}")
        if self.nlp_solver not in NLP_SOLVERS:
            raise ValueError(f"mpc.nlp_solver must be one of {NLP_SOLVERS}, got {self.nlp_solver!r}")
        if not isinstance(self.solver, str) or self.solver not in qp_solver_names():
            raise ValueError(
                f"mpc.solver {self.solver!r} is not an installed QP solver; installed: "
                f"{', '.join(qp_solver_names())} (qpsolvers lists more it can use once installed)"
            )


def disk_steps(config: MPCConfig) -> np.ndarray:
    """(D,) the planned step each disk constrains: the personal-space disk (step 1), then steps 1..N."""
    return np.concatenate([[1], np.arange(1, config.horizon + 1)])


@dataclass(frozen=True)
class StepData:
    """Everything one solve needs (H human slots, D = N + 1 disks each, N steps)."""

    position: np.ndarray
    """(2,) robot position now."""
    velocity: np.ndarray
    """(2,) robot velocity now (u_{-1})."""
    reference: np.ndarray
    """(N, 2) reference positions r_1..r_N."""
    centers: np.ndarray
    """(H, D, 2) disk centres: the current position, then the predictions at steps 1..N."""
    clearance: np.ndarray
    """(H, D) required centre distance: r_robot + r_h + personal_space, then r_robot + r_h + delta + margin."""
    steps: np.ndarray
    """(D,) the planned step (1..N) each disk constrains (:func:`disk_steps`)."""
    active: np.ndarray
    """(H,) humans observed now (their disks are enforced)."""
    dt: float
    v_max: float


@dataclass(frozen=True)
class MPCResult:
    """One solve: the command and the plan behind it."""

    action: np.ndarray
    """(2,) velocity command (m/s)."""
    controls: np.ndarray
    """(N, 2) planned velocities."""
    positions: np.ndarray
    """(N, 2) planned positions p_1..p_N (NaN when no plan was found)."""
    slacks: np.ndarray
    """(H, D) the solver's own slack variables (m): how far it chose to let each disk be violated. For the
    OSQP back end they are slacks of the linearised disks."""
    violation: np.ndarray
    """(H, D) how far the plan actually lies inside each exact disk (m), measured afterwards."""
    status: str
    """Solver status, or why the safe action was used."""
    ok: bool
    """False when the safe action replaced the solver's."""
    iterations: int
    solve_time: float
    """Seconds spent in the solver(s)."""
    safe_action: str = ""
    """"", "previous plan" or "brake" when the solve failed, was late or did not converge; "evade" when the
    evasion check replaced the command (``action`` then differs from ``controls[0]``)."""
    extra: dict = field(default_factory=dict)


def extend_predictions(predictions: np.ndarray, radii: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Predictions (H, K, 2) and radii (H, K) over ``horizon`` steps: beyond K the last predicted
    velocity is kept and the radius grows by its last increment (never shrinks)."""
    H, K, _ = predictions.shape
    if horizon <= K:
        return predictions[:, :horizon], radii[:, :horizon]
    extra = np.arange(1, horizon - K + 1)[None, :, None]
    last_step = predictions[:, -1] - (predictions[:, -2] if K > 1 else predictions[:, -1])
    centers = np.concatenate([predictions, predictions[:, -1:] + extra * last_step[:, None]], axis=1)
    growth = np.maximum(radii[:, -1] - (radii[:, -2] if K > 1 else 0.0), 0.0)
    grown = np.concatenate([radii, radii[:, -1:] + extra[..., 0] * growth[:, None]], axis=1)
    return centers, grown


def settings_in_use(settings: dict) -> dict:
    """``settings`` (MPCConfig fields by name) without those the MPC they configure never reads (the
    evasion check's, when it is off): a change to these changes no plan."""
    if settings.get("evasion", True):
        return dict(settings)
    return {key: value for key, value in settings.items() if key not in EVASION_SETTINGS}


def reference_path(position: np.ndarray, goal: np.ndarray, v_max: float, dt: float, horizon: int) -> np.ndarray:
    """Points r_1..r_N from ``position`` towards ``goal`` at ``v_max``, stopping at the goal."""
    offset = goal - position
    dist = float(np.linalg.norm(offset))
    direction = offset / dist if dist > 1e-9 else np.zeros(2)
    travelled = np.minimum(np.arange(1, horizon + 1) * v_max * dt, dist)
    return position + travelled[:, None] * direction


def slack_weights(config: MPCConfig) -> np.ndarray:
    """(D,) multiplier of each disk's slack price: that of the step it constrains."""
    return np.maximum(config.slack_decay ** (disk_steps(config) - 1.0), config.slack_floor)


def step_weights(config: MPCConfig) -> np.ndarray:
    """Tracking weight of steps 1..N."""
    N = config.horizon
    w = config.w_track * (1.0 + np.arange(N) / max(N - 1, 1))
    w[-1] += config.w_terminal
    return w


def disk_violation(positions: np.ndarray, data: StepData) -> np.ndarray:
    """(H, D) how far the planned positions lie inside each active disk (m, >= 0)."""
    dist = np.linalg.norm(positions[data.steps - 1][None] - data.centers, axis=-1)
    return np.where(data.active[:, None], np.maximum(data.clearance - dist, 0.0), 0.0)


def candidate_velocities(directions: int, v_max: float) -> np.ndarray:
    """(1 + 4 directions, 2) velocities the evasion check tries: standing still, then ``directions`` evenly
    spaced headings at 1/4, 1/2, 3/4 and all of ``v_max``."""
    heading = np.linspace(0.0, 2.0 * np.pi, directions, endpoint=False)
    unit = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    return np.concatenate([np.zeros((1, 2))] + [s * v_max * unit for s in (0.25, 0.5, 0.75, 1.0)])


def held_positions(data: StepData, velocities: np.ndarray, steps: int) -> np.ndarray:
    """(V, steps, 2) the robot's positions at steps 1..``steps`` with each velocity (V, 2) held from now."""
    k = np.arange(1, steps + 1)
    return data.position + k[None, :, None] * data.dt * velocities[:, None]


def held_velocity_step_gaps(data: StepData, reach: np.ndarray, velocities: np.ndarray, steps: int) -> np.ndarray:
    """(V, steps) for each velocity (V, 2) held from now, the smallest gap (m) at each of steps
    1..``steps`` between the robot and any active human's predicted position, less ``reach`` (H,), the sum
    of their radii; +inf with nobody active. Negative: the bodies would overlap."""
    positions = held_positions(data, velocities, steps)  # (V, S, 2)
    centers = data.centers[:, 1 : steps + 1]  # (H, S, 2): the predictions (column 0 is the current position)
    gaps = np.linalg.norm(positions[:, None] - centers[None], axis=-1) - reach[None, :, None]  # (V, H, S)
    return np.where(data.active[None, :, None], gaps, np.inf).min(axis=1)


def switched_velocity_step_gaps(
    data: StepData, reach: np.ndarray, velocities: np.ndarray, steps: int, switch: int
) -> np.ndarray:
    """(V * V, steps) like :func:`held_velocity_step_gaps`, for each pair (first, then) of ``velocities``:
    ``first`` held for ``switch`` steps, then ``then`` for the rest (row ``i * V + j``: first i, then j)."""
    V = len(velocities)
    first = held_velocity_step_gaps(data, reach, velocities, switch)  # (V, switch)
    start = held_positions(data, velocities, switch)[:, -1]  # (V, 2)
    centers = np.ascontiguousarray(data.centers[data.active][:, switch + 1 : steps + 1])  # (H, R, 2)
    then = _switched_gaps(start, np.ascontiguousarray(velocities), centers, reach[data.active], data.dt)
    return np.concatenate([np.repeat(first, V, axis=0), then.reshape(V * V, -1)], axis=1)


@numba.njit(cache=True)
def _switched_gaps(start, velocities, centers, reach, dt):  # pragma: no cover - compiled
    """(V, V, R): from each start (V, 2), with each velocity (V, 2) held, the smallest gap to any person
    (centres (H, R, 2), ``reach`` (H,)) at each of the R steps."""
    V, H, R = start.shape[0], centers.shape[0], centers.shape[1]
    out = np.full((V, V, R), np.inf)
    for i in range(V):
        for j in range(V):
            for k in range(R):
                x = start[i, 0] + (k + 1) * dt * velocities[j, 0]
                y = start[i, 1] + (k + 1) * dt * velocities[j, 1]
                best = np.inf
                for h in range(H):
                    gap = np.sqrt((x - centers[h, k, 0]) ** 2 + (y - centers[h, k, 1]) ** 2) - reach[h]
                    best = min(best, gap)
                out[i, j, k] = best
    return out


def first_breach(step_gaps: np.ndarray, gap: float) -> np.ndarray:
    """(V,) the index of the first step whose gap in ``step_gaps`` (V, S) is below ``gap``; S when none is."""
    below = step_gaps < gap
    return np.where(below.any(axis=1), below.argmax(axis=1), step_gaps.shape[1])


def evasion_choices(step_gaps: np.ndarray, own: np.ndarray, gap: float, rule: str) -> np.ndarray:
    """Indices of the held velocities (their ``step_gaps``, (V, S)) the evasion check may choose among,
    given the command's own gaps ``own`` (S,), which breach ``gap``: those that keep ``gap`` at every step
    if any do; else the best under ``rule`` ("worst-gap": the largest smallest gap; "latest-breach": the
    latest first breach, then the largest smallest gap), and only if it does better than the command
    (empty otherwise)."""
    worst, own_worst = step_gaps.min(axis=1), float(own.min())
    keeps = np.flatnonzero(worst >= gap)
    if keeps.size:
        return keeps
    pool = np.ones(len(worst), dtype=bool)
    if rule == "latest-breach":
        breach, own_breach = first_breach(step_gaps, gap), int(first_breach(own[None], gap)[0])
        latest = int(breach.max())
        if latest < own_breach:
            return np.empty(0, dtype=int)
        pool = breach == latest
        if latest > own_breach:
            own_worst = -np.inf  # a later breach beats the command whatever the gaps
    best = float(worst[pool].max())
    if best <= own_worst:
        return np.empty(0, dtype=int)
    return np.flatnonzero(pool & (worst >= best))


def start_plans(config: MPCConfig, data: StepData, guess: np.ndarray | None) -> list[np.ndarray]:
    """Plans (N, 2) to start from, in order: ``guess`` (or the reference), then with ``restarts`` the
    reference and standing still."""
    starts = [data.reference if guess is None else guess]
    if config.restarts:
        if guess is not None:
            starts.append(data.reference)
        starts.append(np.tile(data.position, (config.horizon, 1)))
    return starts


def cuts_near_disk(config: MPCConfig, data: StepData, positions: np.ndarray) -> bool:
    """Whether a plan enters a disk within the first ``restart_steps`` steps (the cue for a restart)."""
    near = data.steps <= config.restart_steps
    return bool((disk_violation(positions, data)[:, near] > INSIDE_TOLERANCE).any())


def failed_result(status: str, iterations: int, elapsed: float, horizon: int, num_humans: int) -> MPCResult:
    """A result that carries no plan (NaN plan, zero command): the planner substitutes its safe action."""
    nan = np.full((horizon, 2), np.nan)
    return MPCResult(
        action=np.zeros(2),
        controls=nan,
        positions=nan.copy(),
        slacks=np.zeros((num_humans, horizon + 1)),
        violation=np.zeros((num_humans, horizon + 1)),
        status=status,
        ok=False,
        iterations=iterations,
        solve_time=elapsed,
        safe_action="brake",
    )


def clip_speed(u: np.ndarray, v_max: float) -> np.ndarray:
    """``u`` scaled down to ``v_max`` if longer, direction kept."""
    speed = float(np.linalg.norm(u))
    return u * (v_max / speed) if speed > v_max else u


def plan_positions(data: StepData, controls: np.ndarray) -> np.ndarray:
    """(N, 2) positions p_1..p_N reached by the controls (N, 2) from the robot's position."""
    return data.position + np.cumsum(controls, axis=0) * data.dt


def plan_cost(config: MPCConfig, data: StepData, controls: np.ndarray) -> float:
    """The exact objective of a plan (controls (N, 2)), disk violations priced as slacks."""
    positions = plan_positions(data, controls)
    w = step_weights(config)
    tracking = float(np.sum(w * np.sum((positions - data.reference) ** 2, axis=1)))
    effort = config.w_effort * float(np.sum(controls**2))
    previous = np.vstack([data.velocity, controls[:-1]])
    smooth = config.w_smooth * float(np.sum((controls - previous) ** 2))
    violation = disk_violation(positions, data)
    price = slack_weights(config)[None, :]
    slack = float(np.sum(price * (config.w_slack_l1 * violation + config.w_slack_l2 * violation**2)))
    return tracking + effort + smooth + slack
