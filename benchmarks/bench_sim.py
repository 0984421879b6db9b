"""Simulator throughput: our batched world and gym env against CrowdNav-style RVO2 stepping.

Prints env-steps per second of
  (a) the batched world, B environments x 20 ORCA humans (one ``CrowdWorld.step``: human ORCA, robot and
      human integration, collision/success checks, goal changes and replacements, sensing),
  (b) the single gymnasium env ``CrowdNav-v0`` (``env.step`` with its observation dict),
  (c) a CrowdNav-style reference step: every human queries its own RVO2 simulator (CrowdNav's ORCA
      policy keeps one per human and refreshes all agents' positions and velocities each step), then
      the scene is integrated and collisions and sensing are checked per human in Python,
  (d) one shared RVO2 simulator for all humans of an env (set all agents, one ``doStep``), integrated
      with numpy,
and the ratios a/c, a/d, b/c. Run: ``python benchmarks/bench_sim.py [--envs 128] [--seconds 3]``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from targets import Targets, add_check_flag  # benchmarks/ is the script's directory

from sim.config import WorldConfig
from sim.env import CrowdNavEnv
from sim.world import CrowdWorld, episode_seed

try:
    import pyrvo
except ImportError:  # pragma: no cover
    pyrvo = None


def timed(step, seconds: float, per_call: int) -> float:
    """Env-steps per second of ``step`` (which advances ``per_call`` env-steps), after a warm-up."""
    for _ in range(3):
        step()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        calls += 1
    return calls * per_call / (time.perf_counter() - start)


def bench_batched(n_envs: int, seconds: float) -> float:
    world = CrowdWorld(WorldConfig(), n_envs)
    world.reset([episode_seed(0, e) for e in range(n_envs)])
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n_envs, 2))

    def step():
        world.step(actions)
        done = np.flatnonzero(world.done)
        if len(done):
            world.reset([episode_seed(1, int(e) + int(world.step_count.sum())) for e in done], done)

    return timed(step, seconds, n_envs)


def bench_gym(seconds: float) -> float:
    env = CrowdNavEnv()
    env.reset(seed=0)
    action = np.array([0.5, 0.5], dtype=np.float32)

    def step():
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()

    return timed(step, seconds, 1)


class CrowdNavReference:
    """One env stepped the way CrowdNav does it: a Python object per human, an RVO2 simulator per human."""

    def __init__(self, world: CrowdWorld, b: int):
        cfg = world.config
        self.pad, self.dt, self.H = cfg.orca.padding, cfg.dt, world.num_humans
        self.pos = world.human_pos[b].copy()
        self.vel = world.human_vel[b].copy()
        self.radius = world.human_radius[b].copy()
        self.goal = world.human_goal[b].copy()
        self.v_pref = world.human_v_max[b].copy()
        self.robot = world.robot_pos[b].copy()
        self.sims = [None] * self.H

    def _human_velocity(self, i: int) -> tuple[float, float]:
        order = [i] + [j for j in range(self.H) if j != i]
        sim = self.sims[i]
        if sim is None:  # CrowdNav builds the simulator once, then refreshes it every step
            sim = pyrvo.RVOSimulator(self.dt, 10.0, self.H - 1, 5.0, 5.0, 0.3, 1.0)
            for j in order:
                sim.add_agent(
                    tuple(self.pos[j]),
                    10.0,
                    self.H - 1,
                    5.0,
                    5.0,
                    float(self.radius[j] + self.pad),
                    float(self.v_pref[j]) if j == i else 1.0,
                    tuple(self.vel[j]),
                )
            self.sims[i] = sim
        else:
            for k, j in enumerate(order):
                sim.set_agent_position(k, (float(self.pos[j, 0]), float(self.pos[j, 1])))
                sim.set_agent_velocity(k, (float(self.vel[j, 0]), float(self.vel[j, 1])))
        offset = self.goal[i] - self.pos[i]
        dist = np.linalg.norm(offset)
        sim.set_agent_pref_velocity(0, tuple(offset / dist if dist > 1 else offset))
        for k in range(1, self.H):
            sim.set_agent_pref_velocity(k, (0.0, 0.0))
        sim.do_step()
        return sim.get_agent_velocity(0).to_tuple()

    def step(self, action: np.ndarray) -> None:
        new_vel = [self._human_velocity(i) for i in range(self.H)]
        self.robot = self.robot + action * self.dt
        collided, visible = False, []
        for i in range(self.H):
            self.vel[i] = new_vel[i]
            self.pos[i] = self.pos[i] + self.vel[i] * self.dt
            gap = np.linalg.norm(self.pos[i] - self.robot) - self.radius[i] - 0.3
            collided |= bool(gap < 0)
            visible.append(gap <= 5.0)


class SharedRVO2Reference:
    """One env with a single RVO2 simulator shared by all its humans."""

    def __init__(self, world: CrowdWorld, b: int):
        cfg = world.config
        self.dt, self.H = cfg.dt, world.num_humans
        self.pos = world.human_pos[b].copy()
        self.vel = world.human_vel[b].copy()
        self.goal = world.human_goal[b].copy()
        self.robot = world.robot_pos[b].copy()
        self.radius = world.human_radius[b].copy()
        self.sim = pyrvo.RVOSimulator(self.dt, 10.0, self.H - 1, 5.0, 5.0, 0.3, 1.0)
        for j in range(self.H):
            self.sim.add_agent(
                tuple(self.pos[j]),
                10.0,
                self.H - 1,
                5.0,
                5.0,
                float(self.radius[j] + cfg.orca.padding),
                float(world.human_v_max[b, j]),
                tuple(self.vel[j]),
            )

    def step(self, action: np.ndarray) -> None:
        offset = self.goal - self.pos
        dist = np.linalg.norm(offset, axis=1, keepdims=True)
        pref = np.where(dist > 1, offset / np.maximum(dist, 1e-12), offset)
        for j in range(self.H):
            self.sim.set_agent_position(j, (float(self.pos[j, 0]), float(self.pos[j, 1])))
            self.sim.set_agent_velocity(j, (float(self.vel[j, 0]), float(self.vel[j, 1])))
            self.sim.set_agent_pref_velocity(j, (float(pref[j, 0]), float(pref[j, 1])))
        self.sim.do_step()
        self.vel = np.array([self.sim.get_agent_velocity(j).to_tuple() for j in range(self.H)])
        self.pos = self.pos + self.vel * self.dt
        self.robot = self.robot + action * self.dt
        gap = np.linalg.norm(self.pos - self.robot, axis=1) - self.radius - 0.3
        _ = (gap < 0).any(), gap <= 5.0


def bench_reference(cls, seconds: float) -> float:
    world = CrowdWorld(WorldConfig(), 8)
    world.reset([episode_seed(0, e) for e in range(8)])
    envs = [cls(world, b) for b in range(8)]
    action = np.array([0.5, 0.5])
    state = {"k": 0}

    def step():
        envs[state["k"] % len(envs)].step(action)
        state["k"] += 1

    return timed(step, seconds, 1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=128)
    parser.add_argument("--seconds", type=float, default=3.0)
    add_check_flag(parser)
    args = parser.parse_args()
    a = bench_batched(args.envs, args.seconds)
    b = bench_gym(args.seconds)
    print(f"(a) batched world, B={args.envs}, H=20, ORCA humans: {a:12,.0f} env-steps/s")
    print(f"(b) single gym env CrowdNav-v0:                {b:12,.0f} env-steps/s")
    if pyrvo is None:
        print("pyrvo is not installed: references (c) and (d) skipped (pip install pyrvo)")
        return 1 if args.check else 0
    c = bench_reference(CrowdNavReference, args.seconds)
    d = bench_reference(SharedRVO2Reference, args.seconds)
    print(f"(c) CrowdNav-style, one RVO2 sim per human:     {c:12,.0f} env-steps/s")
    print(f"(d) one shared RVO2 sim per env:               {d:12,.0f} env-steps/s")
    targets = Targets()
    targets.at_least("a/c batched world vs CrowdNav-style", a / c, 100, "x")
    targets.at_least("a/d batched world vs shared RVO2", a / d, 5, "x")
    targets.at_least("b/c gym env vs CrowdNav-style", b / c, 20, "x")
    return targets.report(args.check)


if __name__ == "__main__":
    sys.exit(main())
