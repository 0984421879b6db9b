"""The batched crowd world: B independent environments x H humans, stepped together.

State lives in arrays with a leading environment axis. A step computes every human's velocity from
the current state (robot included only when visible), integrates robot and humans, scores the
robot (collision, success, timeout) and then applies the crowd's random events (goal changes,
replacement of humans that reached their goal). Randomness comes only from each environment's own
``numpy.random.Generator``, seeded per episode, so an episode is the same whatever else is batched
with it.

Example::

    world = CrowdWorld(WorldConfig(), num_envs=4)
    world.reset(seeds=[0, 1, 2, 3])
    while not world.done.all():
        obs = world.observe()
        result = world.step(obs.robot_goal - obs.robot_pos)   # walk straight at the goal
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import spawn
from .config import WorldConfig
from .humans import HumanPolicy, make_human_policy
from .observation import Observation
from .social_force import desired_velocity
from .step_kernels import (
    COLLISION,
    RUNNING,
    SUCCESS,
    TIMEOUT,
    StepFlags,
    StepRules,
    advance,
    goal_directed_into,
    masked_humans,
    sense,
)

__all__ = ["COLLISION", "OUTCOMES", "RUNNING", "SUCCESS", "TIMEOUT", "CrowdWorld", "StepResult", "episode_seed"]

OUTCOMES = ("running", "success", "collision", "timeout")
"""Outcome names, indexed by the codes RUNNING, SUCCESS, COLLISION, TIMEOUT."""

SeedLike = int | np.random.SeedSequence


def _spawn_rules(config: WorldConfig) -> spawn.SpawnRules:
    hc = config.humans
    standing = hc.standing
    nd_lo, nd_hi = config.orca.neighbor_dist_range
    return spawn.SpawnRules(
        robot_radius=config.robot.radius,
        circle_radius=hc.circle_radius,
        spawn_noise=hc.spawn_noise,
        margin=hc.spawn_margin,
        radius_lo=hc.radius_range[0],
        radius_hi=hc.radius_range[1],
        vpref_lo=hc.v_pref_range[0],
        vpref_hi=hc.v_pref_range[1],
        orca_pref_speed=-1.0 if hc.orca_pref_speed is None else float(hc.orca_pref_speed),
        rushing_fraction=hc.rushing_fraction,
        rushing_speed=hc.rushing_speed,
        nd_lo=nd_lo,
        nd_hi=nd_hi,
        group_spread=hc.groups.spawn_spread if hc.groups is not None else 0.0,
        group_abreast=hc.groups is not None and hc.groups.formation == "abreast",
        group_gap=hc.groups.member_gap if hc.groups is not None else 0.0,
        group_clear_formation=hc.groups is not None and hc.groups.spawn_clearance == "formation",
        goal_noise_scale=hc.goal_noise_scale,
        goal_change_prob=hc.goal_change_prob,
        standing_spread=standing.cluster_spread if standing is not None else 0.0,
        standing_area=standing.area_half_size if standing is not None else 0.0,
        standing_gap=standing.gap if standing is not None else 0.0,
        max_tries=hc.max_spawn_tries,
    )


def episode_seed(seed: int, episode: int) -> np.random.SeedSequence:
    """The seed of episode ``episode`` of a run with base seed ``seed`` (independent streams)."""
    return np.random.SeedSequence(entropy=int(seed), spawn_key=(int(episode),))


@dataclass(frozen=True)
class HumanFutures:
    """The humans' true next steps (:meth:`CrowdWorld.human_futures`), slot by slot."""

    pos: np.ndarray
    """(B, S, H, 2) positions at t + 1 .. t + S (m)."""
    vel: np.ndarray
    """(B, S, H, 2) their velocities over each step (m/s)."""
    id: np.ndarray
    """(B, S, H) who is in the slot then (a replaced person is someone else)."""


@dataclass(frozen=True)
class StepResult:
    """What one step did, per environment."""

    outcome: np.ndarray
    """(B,) int: RUNNING, SUCCESS, COLLISION or TIMEOUT (latched once an episode ends)."""
    done: np.ndarray
    """(B,) bool: the episode ended at this step."""
    progress: np.ndarray
    """(B,) metres the robot got closer to its goal this step."""


class CrowdWorld:
    """B crowd-navigation environments advanced in lockstep."""

    def __init__(self, config: WorldConfig, num_envs: int, human_policy: HumanPolicy | None = None):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config = config
        self.num_envs = int(num_envs)
        self.num_humans = config.humans.num
        self.human_policy = human_policy or make_human_policy(config.humans.policy)
        B, H = self.num_envs, self.num_humans
        self.robot_pos = np.zeros((B, 2))
        self.robot_vel = np.zeros((B, 2))
        self.robot_goal = np.zeros((B, 2))
        self.human_pos = np.zeros((B, H, 2))
        self.human_vel = np.zeros((B, H, 2))
        self.human_goal = np.zeros((B, H, 2))
        self.human_radius = np.full((B, H), 0.3)
        self.human_v_max = np.ones((B, H))
        """Maximum speed of each human (its v_pref)."""
        self.human_pref_speed = np.ones((B, H))
        """Magnitude of the preferred velocity ORCA humans aim for."""
        self.human_rushing = np.zeros((B, H), dtype=bool)
        self.human_neighbor_dist = np.full((B, H), 10.0)
        """ORCA neighbour distance of each human (m), drawn at spawn from ``orca.neighbor_dist``."""
        self.human_id = np.zeros((B, H), dtype=np.int64)
        self.human_group = np.full((B, H), -1, dtype=np.int64)
        self.human_offset = np.zeros((B, H, 2))
        """Group members' offset from the group centre (their slot in the formation)."""
        self.group_goal = np.zeros((B, H, 2))
        self.group_members: list[list[np.ndarray]] = [[] for _ in range(B)]
        self.human_active = np.ones((B, H), dtype=bool)
        """False only while a slot is being respawned."""
        self.human_standing = np.zeros((B, H), dtype=bool)
        """People standing still (``humans.standing``): they never move, retarget or leave."""
        self._next_id = np.zeros(B, dtype=np.int64)
        self.step_count = np.zeros(B, dtype=np.int64)
        self.outcome = np.zeros(B, dtype=np.int64)
        self.observed = np.zeros((B, H), dtype=bool)
        self.relaxed_spawns = 0
        """Spawns that had to give up the clearance rule (crowded scenes)."""
        self.rngs: list[np.random.Generator] = [np.random.default_rng(np.random.SeedSequence(0)) for _ in range(B)]
        self._seeded = np.zeros(B, dtype=bool)
        # the kernels' named views of the arrays above (the same arrays, updated in place)
        self.crowd = spawn.Crowd(
            pos=self.human_pos,
            vel=self.human_vel,
            goal=self.human_goal,
            radius=self.human_radius,
            v_max=self.human_v_max,
            pref_speed=self.human_pref_speed,
            rushing=self.human_rushing,
            neighbor_dist=self.human_neighbor_dist,
            id=self.human_id,
            group=self.human_group,
            offset=self.human_offset,
            active=self.human_active,
            standing=self.human_standing,
            next_id=self._next_id,
            group_goal=self.group_goal,
        )
        self.robots = spawn.Robots(pos=self.robot_pos, goal=self.robot_goal)
        self.rules = _spawn_rules(config)
        self.step_rules = StepRules(
            v_max=config.robot.v_max,
            dt=config.dt,
            robot_radius=config.robot.radius,
            max_steps=config.max_steps,
            swept=config.collision_check == "swept",
            goal_change_every=config.goal_change_every,
        )

    # ------------------------------------------------------------------ reset
    def reset(self, seeds: Sequence[SeedLike], env_indices: Sequence[int] | None = None) -> None:
        """Start new episodes in ``env_indices`` (default: all), one seed each."""
        envs = np.arange(self.num_envs) if env_indices is None else np.asarray(env_indices, dtype=np.int64)
        seeds = list(seeds)
        if len(seeds) != len(envs):
            raise ValueError(f"reset got {len(seeds)} seeds for {len(envs)} environments")
        for b, seed in zip(envs, seeds):
            if not 0 <= b < self.num_envs:
                raise ValueError(f"environment index {b} out of range [0, {self.num_envs})")
            seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
            self.rngs[b] = np.random.Generator(np.random.PCG64(seq))
            self._reset_env(int(b))
        self._seeded[envs] = True
        self._update_observed()

    def _reset_env(self, b: int) -> None:
        rng = self.rngs[b]
        rc = self.config.robot
        a = rc.arena_half_size
        while True:
            start = rng.uniform(-a, a, 2)
            goal = rng.uniform(-a, a, 2)
            if np.linalg.norm(goal - start) >= rc.min_start_goal_dist:
                break
        self.robot_pos[b], self.robot_goal[b], self.robot_vel[b] = start, goal, 0.0
        self.step_count[b] = 0
        self.outcome[b] = RUNNING
        self._next_id[b] = 0
        self.human_active[b] = False
        self.human_standing[b] = False
        hc = self.config.humans
        if hc.groups is not None:
            self.group_members[b] = spawn.partition_into_groups(rng, self.num_humans, *hc.groups.size_range)
            for g, members in enumerate(self.group_members[b]):
                self._spawn_group(b, g, members)
            return
        self.group_members[b] = []
        standing = 0 if hc.standing is None else int(round(hc.standing.fraction * self.num_humans))
        if standing:
            for members in spawn.partition_into_groups(rng, standing, *hc.standing.cluster_size_range):
                self.relaxed_spawns += spawn.spawn_standing(rng, b, members, self.crowd, self.robots, self.rules)
        self._spawn_individuals(b, np.arange(standing, self.num_humans))

    def _spawn_individuals(self, b: int, slots: np.ndarray) -> None:
        self.relaxed_spawns += spawn.spawn_individuals(
            self.rngs[b], b, slots.astype(np.int64), self.crowd, self.robots, self.rules
        )

    def _spawn_group(self, b: int, group: int, members: np.ndarray) -> None:
        self.relaxed_spawns += spawn.spawn_group(
            self.rngs[b], b, members.astype(np.int64), group, self.crowd, self.robots, self.rules
        )

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> StepResult:
        """Advance every environment by one time step with robot velocities ``actions`` (B, 2).

        Actions longer than ``v_max`` are scaled down to ``v_max`` keeping their direction.
        """
        if not self._seeded.all():
            raise RuntimeError("reset every environment before stepping (CrowdWorld.reset)")
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {actions.shape}")
        if not np.isfinite(actions).all():
            bad = np.argwhere(~np.isfinite(actions).all(axis=1)).ravel()
            raise ValueError(f"actions must be finite; environment(s) {bad.tolist()} got {actions[bad].tolist()}")
        new_human_vel = self.human_policy.velocities(self)
        B, H = self.num_envs, self.num_humans
        flags = StepFlags(
            progress=np.zeros(B),
            done=np.zeros(B, dtype=bool),
            goal_change_due=np.zeros(B, dtype=bool),
            at_goal=np.zeros((B, H), dtype=bool),
        )
        advance(
            actions,
            self.robot_vel,
            self.robots,
            self.crowd,
            new_human_vel,
            self.step_count,
            self.outcome,
            self.step_rules,
            flags,
        )
        self._crowd_events(flags.goal_change_due, flags.at_goal, live=(self.outcome == RUNNING))
        self._update_observed()
        return StepResult(outcome=self.outcome.copy(), done=flags.done, progress=flags.progress)

    def _crowd_events(self, goal_change_due: np.ndarray, at_goal: np.ndarray, live: np.ndarray) -> None:
        """Goal changes and replacements, in environments whose episode goes on."""
        hc = self.config.humans
        changing = goal_change_due.any()
        for b in np.flatnonzero(goal_change_due) if changing else ():
            spawn.change_goals(self.rngs[b], b, self.crowd, self.robots, self.rules)
        if not hc.replace_at_goal:
            return
        if hc.groups is None:
            # arrival is judged on the goals in force after this step's goal changes
            if not at_goal.any():
                return
            if changing:
                at_goal = at_goal & (np.linalg.norm(self.human_goal - self.human_pos, axis=-1) < self.human_radius)
            for b in np.flatnonzero(at_goal.any(axis=1)):
                self._spawn_individuals(b, np.flatnonzero(at_goal[b]))
            return
        centroids, counts = self.group_centroids()
        arrived_groups = np.linalg.norm(centroids - self.group_goal, axis=-1) < hc.groups.spawn_spread
        arrived_groups &= (counts > 0) & live[:, None]
        for b, g in zip(*np.nonzero(arrived_groups)):
            self._spawn_group(b, g, self.group_members[b][g])

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything that decides the following steps, as plain data (arrays, generator states): a
        checkpoint that survives changes to the class."""
        arrays = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        return {
            "arrays": arrays,
            "rngs": [rng.bit_generator.state for rng in self.rngs],
            "group_members": [[m.copy() for m in g] for g in self.group_members],
            "relaxed_spawns": self.relaxed_spawns,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` in place (the kernels' named views keep pointing at the arrays)."""
        for key, value in state["arrays"].items():
            target = getattr(self, key, None)
            if isinstance(target, np.ndarray) and target.shape == value.shape:
                target[...] = value
        for rng, rng_state in zip(self.rngs, state["rngs"]):
            rng.bit_generator.state = rng_state
        self.group_members = [[np.asarray(m) for m in g] for g in state["group_members"]]
        self.relaxed_spawns = int(state["relaxed_spawns"])

    # ------------------------------------------------------------------ privileged roll-out
    def human_futures(self, steps: int) -> HumanFutures:
        """The crowd's next ``steps`` steps, simulated on a copy of the world (every random draw
        included), with the robot standing where it is and not scored: what the humans will actually do
        when they ignore the robot (it is invisible to them by default). Privileged information, for the
        authors' baselines; this world is left untouched."""
        ghost = copy.deepcopy(self)
        ghost.outcome[:] = RUNNING
        ghost.step_rules = ghost.step_rules._replace(score=False)
        B, H = self.num_envs, self.num_humans
        pos, vel = np.zeros((B, steps, H, 2)), np.zeros((B, steps, H, 2))
        ids = np.zeros((B, steps, H), dtype=np.int64)
        still = np.zeros((B, 2))
        for k in range(steps):
            ghost.step(still)
            pos[:, k], vel[:, k], ids[:, k] = ghost.human_pos, ghost.human_vel, ghost.human_id
        return HumanFutures(pos=pos, vel=vel, id=ids)

    # ------------------------------------------------------------------ views
    def group_centroids(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre of every group (B, G, 2) and its member count (B, G); G = H slots."""
        onehot = (self.human_group[:, :, None] == np.arange(self.num_humans)[None, None, :]).astype(float)
        counts = onehot.sum(axis=1)
        sums = np.einsum("bhg,bhd->bgd", onehot, self.human_pos)
        return sums / np.maximum(counts, 1)[..., None], counts

    def preferred_velocities(self, social_force: bool = False) -> np.ndarray:
        """Velocity every human would take with nobody around (B, H, 2).

        ORCA humans aim at their goal with ``human_pref_speed`` (CrowdNav's rule); social-force humans
        with their full ``v_max``. Group members also steer towards their slot in the formation.
        """
        if social_force:
            pref = desired_velocity(self.human_pos, self.human_goal, self.human_v_max)
        else:
            pref = goal_directed_into(
                self.human_pos, self.human_goal, self.human_pref_speed, np.empty_like(self.human_pos)
            )
        groups = self.config.humans.groups
        if groups is None:
            return pref
        centroids, _ = self.group_centroids()
        in_group = self.human_group >= 0
        g = np.where(in_group, self.human_group, 0)
        slot = np.take_along_axis(centroids, g[..., None], axis=1) + self.human_offset
        pref = pref + groups.cohesion_gain * (slot - self.human_pos) * in_group[..., None]
        speed = np.linalg.norm(pref, axis=-1, keepdims=True)
        cap = self.human_v_max[..., None]
        return pref * np.where(speed > cap, cap / np.maximum(speed, 1e-12), 1.0)

    def agents_seen_by_humans(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Positions (B, N, 2), velocities, radii (B, N) and presence (B, N) of every agent a human
        reacts to: the H humans, then the robot as agent H when it is visible."""
        if not self.config.robot.visible:
            return self.human_pos, self.human_vel, self.human_radius, self.human_active
        B = self.num_envs
        pos = np.concatenate([self.human_pos, self.robot_pos[:, None]], axis=1)
        vel = np.concatenate([self.human_vel, self.robot_vel[:, None]], axis=1)
        radius = np.concatenate([self.human_radius, np.full((B, 1), self.config.robot.radius)], axis=1)
        present = np.concatenate([self.human_active, np.ones((B, 1), dtype=bool)], axis=1)
        return pos, vel, radius, present

    def _update_observed(self) -> None:
        rc = self.config.robot
        sense(
            self.robot_pos,
            self.human_pos,
            self.human_radius,
            self.human_active,
            rc.radius,
            rc.sensor_range,
            self.observed,
        )

    @property
    def done(self) -> np.ndarray:
        """(B,) True where the current episode has ended."""
        return self.outcome != RUNNING

    @property
    def time(self) -> np.ndarray:
        return self.step_count * self.config.dt

    def observe(self) -> Observation:
        """The robot's observation of every environment (unobserved humans zeroed, id -1)."""
        B = self.num_envs
        pos, vel, radius, ids = masked_humans(
            self.human_pos, self.human_vel, self.human_radius, self.human_id, self.observed
        )
        return Observation(
            robot_pos=self.robot_pos.copy(),
            robot_vel=self.robot_vel.copy(),
            robot_goal=self.robot_goal.copy(),
            robot_radius=np.full(B, self.config.robot.radius),
            robot_v_max=np.full(B, self.config.robot.v_max),
            human_pos=pos,
            human_vel=vel,
            human_radius=radius,
            human_id=ids,
            human_mask=self.observed.copy(),
            time=self.step_count * self.config.dt,
        )
