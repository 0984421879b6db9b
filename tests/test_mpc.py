"""Conformal MPC: the QP against an independent solve, back-end agreement, constraints, infeasibility,
safe actions, bad options, and the safety fallback."""

from __future__ import annotations

import numpy as np
import pytest

from planners import EpisodeInfo, ORCAPlanner
from planners.fallback import SafetyFallback
from planners.mpc import ConformalMPC, MPCConfig, StepData, make_solver
from planners.mpc.problem import disk_steps, disk_violation, extend_predictions, plan_cost, reference_path
from sim.config import WorldConfig
from sim.world import CrowdWorld, episode_seed

INFO = EpisodeInfo("default", dt=0.25, time_limit=50.0, robot_radius=0.3, v_max=1.0)
CONFIG = MPCConfig()
# a generous time limit: these tests are about the solution, and a loaded machine must not make it "late"
SOLVERS = [("osqp", MPCConfig(time_limit=30.0)), ("casadi", MPCConfig(time_limit=30.0)),
           ("casadi", MPCConfig(nlp_solver="fatrop", time_limit=30.0))]
SOLVER_IDS = ["osqp", "casadi-ipopt", "casadi-fatrop"]


def scene(rng, n_humans=20, active=None, spread=3.0):
    """A random step: humans around the robot walking at random, with DtACI-sized radii."""
    N = CONFIG.horizon
    position = rng.uniform(-1, 1, 2)
    goal = position + rng.uniform(3, 8) * np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a)])
    now = position + rng.uniform(-spread, spread, (n_humans, 2))
    vel = rng.uniform(-1, 1, (n_humans, 2))
    predictions = now[:, None] + np.arange(1, 6)[None, :, None] * 0.25 * vel[:, None]
    radii = np.tile([0.1, 0.15, 0.2, 0.25, 0.3], (n_humans, 1))
    centers, grown = extend_predictions(predictions, radii, N)
    reach = 0.3 + rng.uniform(0.3, 0.5, (n_humans, 1))
    return StepData(position=position, velocity=rng.uniform(-0.5, 0.5, 2),
                    reference=reference_path(position, goal, 1.0, 0.25, N),
                    centers=np.concatenate([now[:, None], centers], axis=1),
                    clearance=np.concatenate([reach + CONFIG.personal_space, reach + grown + CONFIG.margin], axis=1),
                    steps=disk_steps(CONFIG), active=np.ones(n_humans, bool) if active is None else active,
                    dt=0.25, v_max=1.0)


def test_qp_matches_an_independent_cvxpy_solve():
    import cvxpy as cp
    rng = np.random.default_rng(0)
    solver = make_solver("osqp", MPCConfig(), 20, 0.25, 1.0)
    solver._solver.update_settings(eps_abs=1e-6, eps_rel=1e-6, max_iter=20000)
    for trial in range(8):
        data = scene(rng, active=rng.random(20) < 0.7)
        qp = solver.qp(data, data.reference)
        status, z, _ = solver._solve_qp(qp, None)
        assert status == "solved"
        import scipy.sparse as sp

        P = (qp["P"] + sp.triu(qp["P"], k=1).T).toarray()
        x = cp.Variable(solver.n)
        finite_l, finite_u = np.isfinite(qp["l"]), np.isfinite(qp["u"])
        A = solver.constraint_matrix(qp).toarray()
        constraints = [A[finite_l] @ x >= qp["l"][finite_l], A[finite_u] @ x <= qp["u"][finite_u]]
        problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(P)) + qp["q"] @ x), constraints)
        problem.solve(solver=cp.CLARABEL)
        assert problem.status == "optimal"
        np.testing.assert_allclose(z[: solver.nu], x.value[: solver.nu], atol=2e-3)
        assert 0.5 * z @ P @ z + qp["q"] @ z == pytest.approx(problem.value, rel=1e-3, abs=1e-3)


@pytest.mark.parametrize("backend, config", SOLVERS, ids=SOLVER_IDS)
def test_plan_respects_speed_and_disks_when_feasible(backend, config):
    rng = np.random.default_rng(1)
    solver = make_solver(backend, config, 6, 0.25, 1.0)
    checked = 0
    for _ in range(15):
        data = scene(rng, n_humans=6, spread=4.0)
        result = solver.solve(data)
        assert result.ok, result.status
        assert np.linalg.norm(result.action) <= 1.0 + 1e-9
        assert np.all(np.linalg.norm(result.controls, axis=1) <= 1.0 + 2e-3)  # within solver tolerance
        np.testing.assert_allclose(result.positions, data.position + np.cumsum(result.controls, 0) * 0.25)
        if result.slacks.max() < 1e-6:  # the solver found the disks avoidable: they must then hold
            checked += 1
            assert disk_violation(result.positions, data).max() < 1e-3
    assert checked >= 5


def test_qpsolvers_route_gives_the_osqp_plan():
    rng = np.random.default_rng(4)
    other = make_solver("osqp", MPCConfig(solver="clarabel", time_limit=30.0), 6, 0.25, 1.0)
    reference = make_solver("osqp", MPCConfig(time_limit=30.0), 6, 0.25, 1.0)
    for _ in range(3):
        data = scene(rng, n_humans=6, spread=4.0)
        a, b = other.solve(data), reference.solve(data)
        assert a.ok and b.ok
        assert np.linalg.norm(a.action - b.action) < 0.05


@pytest.mark.parametrize("backend", ["osqp", "casadi"])
def test_restarts_never_raise_the_cost_and_help_when_the_guess_is_stale(backend):
    rng = np.random.default_rng(7)
    lowered = 0
    for _ in range(20):
        data = scene(rng, spread=2.5)
        stale = data.reference[::-1].copy()  # a previous plan heading back the way the robot came
        costs = []
        for restarts in (True, False):  # fresh solvers: no warm start carried over from another scene
            solver = make_solver(backend, MPCConfig(restarts=restarts, time_limit=30.0), 20, 0.25, 1.0)
            result = solver.solve(data, stale)
            assert result.ok
            costs.append(plan_cost(CONFIG, data, result.controls))
        assert costs[0] <= costs[1] + 1e-6
        lowered += costs[0] < costs[1] - 1e-3
    assert lowered >= 1  # OSQP's linearisation needs restarts more: 15 of these 20, IPOPT 4


@pytest.mark.parametrize("nlp_solver", ["ipopt", "fatrop"])
def test_backends_agree_on_easy_scenes(nlp_solver):
    rng = np.random.default_rng(2)
    osqp_solver = make_solver("osqp", MPCConfig(time_limit=30.0), 2, 0.25, 1.0)
    casadi_solver = make_solver("casadi", MPCConfig(nlp_solver=nlp_solver, time_limit=30.0), 2, 0.25, 1.0)
    for _ in range(6):
        data = scene(rng, n_humans=2, spread=6.0)
        a, b = osqp_solver.solve(data), casadi_solver.solve(data)
        assert a.ok and b.ok
        assert np.linalg.norm(a.action - b.action) < 0.1


def test_fatrop_and_ipopt_solve_the_same_problem():
    rng = np.random.default_rng(5)
    ipopt = make_solver("casadi", MPCConfig(restarts=False, time_limit=30.0), 20, 0.25, 1.0)
    fatrop = make_solver("casadi", MPCConfig(nlp_solver="fatrop", restarts=False, time_limit=30.0), 20, 0.25, 1.0)
    for _ in range(8):
        data = scene(rng, spread=3.0)  # crowded: slacks are active at the optimum
        a, b = ipopt.solve(data), fatrop.solve(data)
        assert a.ok and b.ok, (a.status, b.status)
        assert plan_cost(CONFIG, data, b.controls) == pytest.approx(plan_cost(CONFIG, data, a.controls), rel=0.02,
                                                                   abs=0.05)


@pytest.mark.parametrize("backend, config", SOLVERS, ids=SOLVER_IDS)
def test_boxed_in_robot_gets_slacks_not_an_exception(backend, config):
    N = CONFIG.horizon
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = 0.75 * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # 8 people shoulder to shoulder
    centers = np.repeat(ring[:, None], N + 1, axis=1)
    reference = reference_path(np.zeros(2), np.array([5.0, 0]), 1.0, 0.25, N)
    data = StepData(position=np.zeros(2), velocity=np.zeros(2), reference=reference, centers=centers,
                    clearance=np.full((8, N + 1), 0.7), steps=disk_steps(CONFIG), active=np.ones(8, bool), dt=0.25,
                    v_max=1.0)
    result = make_solver(backend, config, 8, 0.25, 1.0).solve(data)
    assert result.ok, result.status
    assert result.slacks.max() > 0.01


def test_bad_options_are_clear_errors():
    with pytest.raises(ValueError, match="horizon"):
        MPCConfig(horizon=-2)
    with pytest.raises(ValueError, match="margin"):
        MPCConfig(margin=-0.1)
    with pytest.raises(ValueError, match="backend"):
        ConformalMPC(backend="gurobi-magic")
    with pytest.raises(ValueError, match="slack_decay"):
        MPCConfig(slack_decay=0.0)
    with pytest.raises(ValueError, match="nlp_solver"):
        MPCConfig(nlp_solver="snopt")


def observations(seed=0, steps=12):
    world = CrowdWorld(WorldConfig(), 1)
    world.reset([episode_seed(seed, 3)])
    out = []
    for _ in range(steps):
        out.append(world.observe()[0])
        world.step(np.zeros((1, 2)))
    return out


def test_planner_runs_and_reports():
    planner = ConformalMPC(config=MPCConfig(time_limit=30.0))
    planner.reset(0, INFO)
    for obs in observations():
        action = planner.act(obs)
        assert action.shape == (2,) and np.linalg.norm(action) <= 1.0 + 1e-9
    d = planner.diagnostics
    assert d["ok"] and d["status"] in ("solved", "solved inaccurate") and d["solve_time"] > 0
    record = planner.step_record()
    assert record["plan"].shape == (CONFIG.horizon, 2) and record["disk_centers"].shape == (20, 5, 2)
    assert set(planner.episode_diagnostics()) >= {"mpc_failure_rate", "mpc_mean_solve_ms"}


def test_late_solve_uses_the_previous_plan_then_brakes():
    planner = ConformalMPC(config=MPCConfig(time_limit=10.0))
    planner.reset(0, INFO)
    obs = observations()
    planner.act(obs[0])
    good = planner.last
    assert good.ok
    planner._solver.config = MPCConfig(time_limit=1e-9)  # every later solve is "late"
    action = planner.act(obs[1])
    assert not planner.last.ok and planner.last.safe_action == "previous plan"
    np.testing.assert_allclose(action, good.controls[1])
    for o in obs[2:2 + CONFIG.horizon]:
        action = planner.act(o)
    assert planner.last.safe_action == "brake" and np.all(action == 0)
    assert planner.diagnostics["status"].startswith("late")


def test_without_realtime_a_slow_solve_is_counted_not_replaced():
    planner = ConformalMPC(config=MPCConfig(time_limit=1e-9, realtime=False))
    planner.reset(0, INFO)
    for obs in observations(steps=3):
        planner.act(obs)
        assert planner.last.ok and not planner.last.safe_action
    assert planner.episode_diagnostics()["mpc_late_rate"] == 1.0


def test_fallback_intervenes_only_when_the_policy_heads_into_a_disk():
    class Straight:
        name = "straight"

        def __init__(self, direction):
            self.direction = np.asarray(direction, float)

        def reset(self, seed, info):
            pass

        def act(self, observation):
            return self.direction

    obs = observations(steps=3)[-1]
    import dataclasses

    ahead = obs.robot_pos + np.array([0.6, 0.0])
    blocked = dataclasses.replace(obs, human_pos=np.where(np.arange(20)[:, None] == 0, ahead, obs.human_pos + 50),
                                  human_mask=np.arange(20) == 0, human_vel=np.zeros((20, 2)),
                                  human_id=np.arange(20), human_radius=np.full(20, 0.3))
    into = SafetyFallback(Straight([1.0, 0.0]))
    into.reset(0, INFO)
    action = into.act(blocked)
    assert into.last_intervened and into.interventions == 1
    assert not np.allclose(action, [1.0, 0.0])
    away = SafetyFallback(Straight([-1.0, 0.0]))
    away.reset(0, INFO)
    np.testing.assert_allclose(away.act(blocked), [-1.0, 0.0])
    assert not away.last_intervened and away.intervention_rate == 0.0
    wrapped = SafetyFallback(ORCAPlanner())
    assert wrapped.name == "orca+fallback"
    with pytest.raises(ValueError, match="check_steps"):
        SafetyFallback(ORCAPlanner(), check_steps=0)
