"""Per-step solve time of the conformal MPC back ends, next to a naive CasADi version.

Episode states are recorded first (default scenario, the robot driven by the OSQP MPC itself, all 20
humans treated as observed so every step has 20 people's disks), then replayed, in order, through
  - the OSQP back end (set up once, values updated, warm-started from the shifted previous plan),
  - the CasADi back end (NLP built once with parameters, warm-started), with IPOPT and with fatrop,
  - a naive CasADi/IPOPT version that rebuilds the same NLP with ``casadi.Opti`` at every step (what a
    user writes first),
and the median and 99th percentile of the wall time of one step's solve are printed, with the ratio. Each
back end replays the states ``--repeat`` times with a fresh solver and the replay with the lowest median is
reported, as ``timeit`` reports its best round: a neighbour's load only ever adds time.
Run: ``python benchmarks/bench_mpc.py [--states 300] [--naive 60] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import casadi as ca
import numpy as np
from targets import Targets, add_check_flag  # benchmarks/ is the script's directory

from conformal import ConstantVelocityPredictor, UncertaintyPipeline
from planners import EpisodeInfo
from planners.mpc import ConformalMPC, MPCConfig, StepData, make_solver
from planners.mpc.casadi_backend import build_nlp, step_parameters
from sim.config import WorldConfig
from sim.world import CrowdWorld, episode_seed

INFO = EpisodeInfo("default", dt=0.25, time_limit=50.0, robot_radius=0.3, v_max=1.0)


def record_states(count: int, seed: int = 0) -> list[tuple[StepData, int]]:
    """(step data, episode number) of consecutive steps of MPC-driven episodes, 20 humans observed."""
    states: list[tuple[StepData, int]] = []
    episode = 0
    while len(states) < count:
        world = CrowdWorld(WorldConfig(), 1)
        world.reset([episode_seed(seed, episode)])
        planner = ConformalMPC()
        planner.reset(0, INFO)
        pipeline = UncertaintyPipeline(1, world.num_humans, ConstantVelocityPredictor(), INFO.dt)
        while not world.done[0] and len(states) < count:
            obs = world.observe()[0]
            everyone = dataclasses.replace(
                obs,
                human_pos=world.human_pos[0].copy(),
                human_vel=world.human_vel[0].copy(),
                human_radius=world.human_radius[0].copy(),
                human_id=world.human_id[0].copy(),
                human_mask=np.ones(20, bool),
            )
            estimate = pipeline.update(everyone.human_pos[None], everyone.human_id[None], everyone.human_mask[None])
            states.append((planner.step_data(everyone, estimate), episode))
            world.step(planner.act(obs)[None])
        episode += 1
    return states


def naive_solve(data: StepData, config: MPCConfig) -> float:
    """Build the exact-disk NLP from scratch (the back end's own symbolic problem, rebuilt and compiled
    anew) and solve it cold; returns seconds."""
    start = time.perf_counter()
    H = data.clearance.shape[0]
    x, params, cost, g, lbg, ubg, lbx, ubx = build_nlp(config, H, data.dt, data.v_max)
    solver = ca.nlpsol(
        "naive",
        "ipopt",
        {"x": x, "p": params, "f": cost, "g": g},
        {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": 200},
    )
    try:
        solver(x0=np.zeros(x.shape[0]), p=step_parameters(data), lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx)
    except RuntimeError:
        pass  # a failed naive solve still cost its time
    return time.perf_counter() - start


def replay(solver, states) -> np.ndarray:
    times, plan, last_episode = [], None, None
    for data, episode in states:
        guess = None
        if plan is not None and episode == last_episode:
            guess = np.vstack([plan[1:], plan[-1:] + (plan[-1] - plan[-2])])
        start = time.perf_counter()
        result = solver.solve(data, guess)
        times.append(time.perf_counter() - start)
        plan = result.positions if result.ok else None
        last_episode = episode
    return np.array(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=300)
    parser.add_argument("--naive", type=int, default=60, help="states replayed through the naive version")
    parser.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="replays per back end; the one with the lowest median is reported (shared machines have noisy minutes)",
    )
    add_check_flag(parser)
    args = parser.parse_args()
    config = MPCConfig()
    states = record_states(args.states)
    print(f"{len(states)} recorded states, 20 observed humans, horizon {config.horizon}")
    results: dict[str, np.ndarray] = {}
    contenders = {
        "osqp": ("osqp", config),
        "casadi (ipopt)": ("casadi", config),
        "casadi (fatrop)": ("casadi", dataclasses.replace(config, nlp_solver="fatrop")),
    }
    for name, (backend, backend_config) in contenders.items():
        rounds = []
        for _ in range(args.repeat):  # a fresh solver per round; keep the round with the lowest median
            solver = make_solver(backend, backend_config, 20, INFO.dt, INFO.v_max)
            replay(solver, states[:5])  # warm-up
            rounds.append(replay(solver, states))
        results[name] = min(rounds, key=np.median)
    naive_rounds = [np.array([naive_solve(d, config) for d, _ in states[: args.naive]]) for _ in range(args.repeat)]
    results["naive casadi (rebuild every step)"] = min(naive_rounds, key=np.median)
    for name, t in results.items():
        print(
            f"{name:34s} median {np.median(t) * 1e3:8.2f} ms   p99 {np.percentile(t, 99) * 1e3:8.2f} ms   "
            f"({len(t)} steps)"
        )
    naive = np.median(results["naive casadi (rebuild every step)"])
    print(
        f"ratio naive / osqp (median): {naive / np.median(results['osqp']):.0f}x (target >= 30); "
        f"naive / casadi (ipopt): {naive / np.median(results['casadi (ipopt)']):.1f}x; "
        f"naive / casadi (fatrop): {naive / np.median(results['casadi (fatrop)']):.1f}x"
    )
    targets = Targets()
    targets.at_most("osqp median solve", 1e3 * np.median(results["osqp"]), 2.0, " ms")
    targets.at_most("osqp p99 solve", 1e3 * np.percentile(results["osqp"], 99), 10.0, " ms")
    targets.at_most("casadi (ipopt) median solve", 1e3 * np.median(results["casadi (ipopt)"]), 15.0, " ms")
    targets.at_least("naive rebuild / osqp (median)", naive / np.median(results["osqp"]), 30, "x")
    return targets.report(args.check)


if __name__ == "__main__":
    sys.exit(main())
