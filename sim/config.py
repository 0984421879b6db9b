"""Configuration dataclasses of the simulator. Every default number lives here.

Defaults follow the authors' released code (GenSafeNav, CrowdNav++ lineage); where the paper's text says
otherwise the field's doc notes it. Units: metres, seconds, metres per second.

Configs are frozen and validated on construction; change them with :func:`dataclasses.replace` or
:func:`common.config.apply_overrides` (nested ``{"humans": {"num": 10}}`` dictionaries, as scenario
files hold them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common.config import ConfigError, check_finite


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


def _check_range(name: str, value: tuple[float, float], lower: float = 0.0) -> None:
    _check(
        len(value) == 2 and lower <= value[0] <= value[1],
        f"{name} must be a (low, high) pair with {lower} <= low <= high, got {value!r}",
    )


@dataclass(frozen=True)
class ORCAConfig:
    """ORCA parameters, as CrowdNav passes them to RVO2."""

    neighbor_dist: float | tuple[float, float] = (5.0, 10.0)
    """Centre-to-centre distance (m) within which an agent considers the others. A number: every agent
    uses it (CrowdNav++: 10). A ``(low, high)`` pair: each human draws its own uniformly when it is
    spawned, as the authors' code does in effect (it re-samples U(5, 10) for every agent it builds)."""
    max_neighbors: int = -1
    """Most neighbours considered, nearest first; -1 means all."""
    time_horizon: float = 5.0
    """Time (s) for which velocities are made collision-free. Larger: earlier, more cautious reactions."""
    time_horizon_obst: float = 5.0
    """Horizon for static obstacles (unused: the scene has none; kept for RVO2 parity)."""
    radius_padding: float = 0.01
    """Added to every radius ORCA sees (CrowdNav's ``radius + 0.01``)."""
    safety_space: float = 0.15
    """Extra clearance (m) added to every radius ORCA sees."""
    precision: str = "float32"
    """Arithmetic of the ORCA kernel: ``"float32"`` performs RVO2's single-precision operations in
    RVO2's order (bit-identical velocities); ``"float64"`` is more accurate near degenerate contacts."""

    def __post_init__(self) -> None:
        check_finite(self, "orca.")
        _check(
            self.precision in ("float32", "float64"),
            f"orca.precision must be 'float32' or 'float64', got {self.precision!r}",
        )
        low, high = self.neighbor_dist_range
        _check(
            0 < low <= high < math.inf,
            f"orca.neighbor_dist must be a finite number > 0 or a (low, high) pair with 0 < low <= high, "
            f"got {self.neighbor_dist!r}",
        )
        _check(
            self.max_neighbors == -1 or self.max_neighbors >= 0,
            f"orca.max_neighbors must be -1 (all) or >= 0, got {self.max_neighbors!r}",
        )
        _check(self.time_horizon > 0, f"orca.time_horizon must be > 0, got {self.time_horizon!r}")
        _check(self.time_horizon_obst > 0, f"orca.time_horizon_obst must be > 0, got {self.time_horizon_obst!r}")
        _check(self.radius_padding >= 0, f"orca.radius_padding must be >= 0, got {self.radius_padding!r}")
        _check(self.safety_space >= 0, f"orca.safety_space must be >= 0, got {self.safety_space!r}")

    @property
    def neighbor_dist_range(self) -> tuple[float, float]:
        """``neighbor_dist`` as a (low, high) pair (equal bounds for a fixed distance)."""
        nd = self.neighbor_dist
        if isinstance(nd, tuple):
            _check(len(nd) == 2, f"orca.neighbor_dist must be a number or a (low, high) pair, got {nd!r}")
            return float(nd[0]), float(nd[1])
        return float(nd), float(nd)

    @property
    def padding(self) -> float:
        """Total padding added to each radius."""
        return self.radius_padding + self.safety_space


@dataclass(frozen=True)
class SocialForceConfig:
    """Social force (Helbing) as CrowdNav implements it.

    ``dv = dt * (KI (v_des - v) + sum_j A exp((r_i + r_j - d_ij) / B) n_ij)``, then ``|v| <= v_pref``.
    """

    A: float = 2.0
    """Interaction strength (m/s^2)."""
    B: float = 1.0
    """Interaction range (m)."""
    KI: float = 1.0
    """Inverse relaxation time (1/s) towards the desired velocity."""

    def __post_init__(self) -> None:
        check_finite(self, "social_force.")
        _check(self.A >= 0, f"social_force.A must be >= 0, got {self.A!r}")
        _check(self.B > 0, f"social_force.B must be > 0, got {self.B!r}")
        _check(self.KI >= 0, f"social_force.KI must be >= 0, got {self.KI!r}")


@dataclass(frozen=True)
class GroupConfig:
    """Cohesive groups: members share a goal (with a formation offset) and its changes."""

    size_range: tuple[int, int] = (2, 5)
    """Smallest and largest group size."""
    spawn_spread: float = 1.0
    """Members spawn within this distance (m) of the group centre."""
    cohesion_gain: float = 1.0
    """Gain (1/s) of the preferred-velocity pull towards the member's slot in the formation."""
    member_safety_space: float = 0.02
    """ORCA safety space between members of the same group (m); tighter than between strangers."""
    formation: str = "cluster"
    """``"cluster"``: members spawn anywhere within ``spawn_spread`` of the centre; ``"abreast"``: side by
    side in a line across their heading (``member_gap`` apart beyond their radii), the line turning with
    the group at every goal change: a wide moving wall."""
    member_gap: float = 0.1
    """Free space (m) between neighbours in an ``abreast`` line."""
    as_unit: bool = False
    """The group avoids others as one wide agent (ORCA on a disk around its members, which then keep
    their slots in the formation), instead of each member avoiding everyone on its own."""
    spawn_clearance: str = "formation"
    """What a group's spawn keeps clear of the robot's start and goal and of the other people:
    ``"formation"``, every member's whole body, ``humans.spawn_margin`` beyond it, as for people who walk
    alone (an ``abreast`` line reaches half its width from the centre); ``"centre"``, a disk of
    ``spawn_spread`` plus the largest radius round the centre and no margin, the rule until December 2026,
    which a line of 4 or 5 outgrows (the built-in ``groups`` keeps it; see its file)."""

    def __post_init__(self) -> None:
        check_finite(self, "groups.")
        lo, hi = self.size_range
        _check(1 <= lo <= hi, f"groups.size_range must satisfy 1 <= low <= high, got {self.size_range!r}")
        _check(self.spawn_spread > 0, f"groups.spawn_spread must be > 0, got {self.spawn_spread!r}")
        _check(self.cohesion_gain >= 0, f"groups.cohesion_gain must be >= 0, got {self.cohesion_gain!r}")
        _check(
            self.formation in ("cluster", "abreast"),
            f"groups.formation must be 'cluster' or 'abreast', got {self.formation!r}",
        )
        _check(self.member_gap >= 0, f"groups.member_gap must be >= 0, got {self.member_gap!r}")
        _check(
            self.spawn_clearance in ("formation", "centre"),
            f"groups.spawn_clearance must be 'formation' or 'centre', got {self.spawn_clearance!r}",
        )
        _check(
            self.member_safety_space >= 0, f"groups.member_safety_space must be >= 0, got {self.member_safety_space!r}"
        )


@dataclass(frozen=True)
class StandingConfig:
    """People who stand still (waiting, talking), alone or in small clusters, while the others walk."""

    fraction: float = 0.7
    """Share of the humans who stand (rounded); they never move, change goal or leave."""
    cluster_size_range: tuple[int, int] = (1, 3)
    """Smallest and largest number of people standing together."""
    cluster_spread: float = 0.5
    """Members of a cluster stand within this distance (m) of its centre."""
    area_half_size: float = 5.0
    """Clusters stand in ``[-a, a]^2`` (the robot's start and goal lie in ``[-6, 6]^2``)."""
    gap: float = 1.2
    """Free space (m) a cluster keeps, beyond the radii, from the robot's start and goal and from every
    other standing person: wider than the robot (0.6 m), so a way through always remains."""

    def __post_init__(self) -> None:
        check_finite(self, "standing.")
        _check(0 <= self.fraction <= 1, f"standing.fraction must be in [0, 1], got {self.fraction!r}")
        lo, hi = self.cluster_size_range
        _check(
            1 <= lo <= hi, f"standing.cluster_size_range must satisfy 1 <= low <= high, got {self.cluster_size_range!r}"
        )
        _check(self.cluster_spread >= 0, f"standing.cluster_spread must be >= 0, got {self.cluster_spread!r}")
        _check(self.area_half_size > 0, f"standing.area_half_size must be > 0, got {self.area_half_size!r}")
        _check(self.gap >= 0, f"standing.gap must be >= 0, got {self.gap!r}")


HUMAN_POLICIES = ("orca", "social_force")


@dataclass(frozen=True)
class HumanConfig:
    """The crowd: how many humans, how they are drawn, spawned, retargeted and moved."""

    num: int = 20
    """Humans per environment, always present (one leaving is replaced at once)."""
    policy: str = "orca"
    """Motion model: ``"orca"`` or ``"social_force"``."""
    radius_range: tuple[float, float] = (0.3, 0.5)
    """Radius (m), uniform, drawn for every new human."""
    v_pref_range: tuple[float, float] = (0.5, 1.5)
    """Preferred (and maximum) speed (m/s), uniform, drawn for every new human."""
    orca_pref_speed: float | None = 1.0
    """Magnitude of the preferred velocity ORCA humans aim for. CrowdNav's ORCA uses a unit vector
    towards the goal with ``v_pref`` only as the maximum speed (1.0); ``None`` uses ``v_pref``."""
    circle_radius: float = 6.0 * math.sqrt(2.0)
    """Humans spawn on a circle of this radius (m) around the origin, goal at the opposite point."""
    spawn_noise: float = 2.0
    """Spawn offset: ``U(0, spawn_noise)`` added to x and to y (the authors' code; one-sided)."""
    goal_noise_scale: float = 1.0
    """Goal change noise: ``(U(0, 1) - 0.5) * v_pref * goal_noise_scale`` added to x and to y."""
    spawn_margin: float = 0.25
    """Clearance (m) beyond the two radii required between a spawn (or new goal) and other agents'
    positions and goals."""
    goal_change_interval: float = 5.0
    """Seconds between random goal changes (paper text: "every five steps")."""
    goal_change_prob: float = 0.5
    """Chance that each human takes a new goal at each change."""
    replace_at_goal: bool = True
    """A human within its radius of its goal is replaced by a fresh one (new attributes and identity)."""
    rushing_fraction: float = 0.0
    """Fraction of humans (drawn at spawn, replacements included) that rush."""
    rushing_speed: float = 2.0
    """Preferred and maximum speed (m/s) of rushing humans."""
    groups: GroupConfig | None = None
    """Set to make humans come in cohesive groups."""
    standing: StandingConfig | None = None
    """Set to make some humans stand still (the freezing-robot test)."""
    max_spawn_tries: int = 1000
    """Rejection-sampling attempts before a spawn gives up the clearance rule (never loops forever)."""

    def __post_init__(self) -> None:
        check_finite(self, "humans.")
        _check(isinstance(self.num, int) and self.num >= 1, f"humans.num must be an integer >= 1, got {self.num!r}")
        _check(self.policy in HUMAN_POLICIES, f"humans.policy must be one of {HUMAN_POLICIES}, got {self.policy!r}")
        _check_range("humans.radius_range", self.radius_range)
        _check(self.radius_range[0] > 0, f"humans.radius_range must be positive, got {self.radius_range!r}")
        _check_range("humans.v_pref_range", self.v_pref_range)
        _check(
            self.orca_pref_speed is None or self.orca_pref_speed > 0,
            f"humans.orca_pref_speed must be > 0 or null, got {self.orca_pref_speed!r}",
        )
        _check(self.circle_radius > 0, f"humans.circle_radius must be > 0, got {self.circle_radius!r}")
        _check(self.spawn_noise >= 0, f"humans.spawn_noise must be >= 0, got {self.spawn_noise!r}")
        _check(self.goal_noise_scale >= 0, f"humans.goal_noise_scale must be >= 0, got {self.goal_noise_scale!r}")
        _check(self.spawn_margin >= 0, f"humans.spawn_margin must be >= 0, got {self.spawn_margin!r}")
        _check(
            self.goal_change_interval > 0, f"humans.goal_change_interval must be > 0, got {self.goal_change_interval!r}"
        )
        _check(
            0 <= self.goal_change_prob <= 1, f"humans.goal_change_prob must be in [0, 1], got {self.goal_change_prob!r}"
        )
        _check(
            0 <= self.rushing_fraction <= 1, f"humans.rushing_fraction must be in [0, 1], got {self.rushing_fraction!r}"
        )
        _check(self.rushing_speed > 0, f"humans.rushing_speed must be > 0, got {self.rushing_speed!r}")
        _check(self.max_spawn_tries >= 1, f"humans.max_spawn_tries must be >= 1, got {self.max_spawn_tries!r}")
        _check(
            self.groups is None or self.standing is None,
            "humans.groups and humans.standing cannot be combined (choose one crowd structure)",
        )


@dataclass(frozen=True)
class RobotConfig:
    """The holonomic robot and its sensor."""

    radius: float = 0.3
    """Robot radius (m) (paper text: 0.2)."""
    v_max: float = 1.0
    """Maximum speed (m/s); actions (vx, vy) are rescaled to norm <= v_max."""
    sensor_range: float = 5.0
    """Humans whose boundary is within this distance (m) of the robot's boundary are observed (360 deg)."""
    visible: bool = False
    """Whether humans see (and avoid) the robot."""
    arena_half_size: float = 6.0
    """Start and goal are drawn uniformly in ``[-a, a]^2``."""
    min_start_goal_dist: float = 8.0
    """Start and goal are redrawn until at least this far apart (m)."""

    def __post_init__(self) -> None:
        check_finite(self, "robot.")
        _check(self.radius > 0, f"robot.radius must be > 0, got {self.radius!r}")
        _check(self.v_max > 0, f"robot.v_max must be > 0, got {self.v_max!r}")
        _check(self.sensor_range >= 0, f"robot.sensor_range must be >= 0, got {self.sensor_range!r}")
        _check(self.arena_half_size > 0, f"robot.arena_half_size must be > 0, got {self.arena_half_size!r}")
        _check(
            0 <= self.min_start_goal_dist < 2 * math.sqrt(2) * self.arena_half_size,
            f"robot.min_start_goal_dist must be in [0, {2 * math.sqrt(2) * self.arena_half_size:.3g}), "
            f"got {self.min_start_goal_dist!r}",
        )


COLLISION_CHECKS = ("discrete", "swept")


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines the simulated world."""

    dt: float = 0.25
    """Time step (s)."""
    time_limit: float = 48.75
    """Episode time limit (s): an episode still running after ``time_limit / dt`` moves times out. The
    default is what the authors' code does: its 50 s limit is checked one second early and before success,
    so a success registers only within 195 moves (48.75 s). The paper's text says 50 s (200 moves)."""
    collision_check: str = "discrete"
    """``"discrete"``: centre distance < r_robot + r_h after the step; ``"swept"``: also during it."""
    humans: HumanConfig = field(default_factory=HumanConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    orca: ORCAConfig = field(default_factory=ORCAConfig)
    social_force: SocialForceConfig = field(default_factory=SocialForceConfig)

    def __post_init__(self) -> None:
        check_finite(self, "")
        _check(0 < self.dt < math.inf, f"dt must be a finite number > 0, got {self.dt!r}")
        _check(
            self.dt <= self.time_limit < math.inf, f"time_limit must be a finite number >= dt, got {self.time_limit!r}"
        )
        _check(
            self.collision_check in COLLISION_CHECKS,
            f"collision_check must be one of {COLLISION_CHECKS}, got {self.collision_check!r}",
        )

    @property
    def max_steps(self) -> int:
        """Steps before an episode times out."""
        return int(round(self.time_limit / self.dt))

    @property
    def goal_change_every(self) -> int:
        """Steps between random goal changes."""
        return max(1, int(round(self.humans.goal_change_interval / self.dt)))
