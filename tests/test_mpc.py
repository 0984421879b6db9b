"""Conformal MPC: the QP against an independent solve, back-end agreement, constraints, infeasibility,
safe actions, bad options, and the safety fallback."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners import EpisodeInfo, ORCAPlanner
from planners.fallback import SafetyFallback
from planners.mpc import ConformalMPC, MPCConfig, StepData, make_solver
from planners.mpc.problem import (
    disk_steps,
    disk_violation,
    extend_predictions,
    plan_cost,
    reference_path,
    step_weights,
)
from sim.config import WorldConfig
from sim.world import CrowdWorld, episode_seed

INFO = EpisodeInfo("default", dt=0.25, time_limit=50.0, robot_radius=0.3, v_max=1.0)
CONFIG = MPCConfig()
# a generous time limit: these tests are about the solution, and a loaded machine must not make it "late"
SOLVERS = [
    ("osqp", MPCConfig(time_limit=30.0)),
    ("casadi", MPCConfig(time_limit=30.0)),
    ("casadi", MPCConfig(nlp_solver="fatrop", time_limit=30.0)),
]
SOLVER_IDS = ["osqp", "casadi-ipopt", "casadi-fatrop"]
# every disk priced in full (the default decays the price of far steps, which makes them advisory): the
# constructed scenes below check the model's disks at every step
HARD = [(backend, dataclasses.replace(config, slack_decay=1.0)) for backend, config in SOLVERS]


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
    return StepData(
        position=position,
        velocity=rng.uniform(-0.5, 0.5, 2),
        reference=reference_path(position, goal, 1.0, 0.25, N),
        centers=np.concatenate([now[:, None], centers], axis=1),
        clearance=np.concatenate([reach + CONFIG.personal_space, reach + grown + CONFIG.margin], axis=1),
        steps=disk_steps(CONFIG),
        active=np.ones(n_humans, bool) if active is None else active,
        dt=0.25,
        v_max=1.0,
    )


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
def test_plan_respects_speed_and_keeps_out_of_disks_the_solver_kept_slack_free(backend, config):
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
        np.testing.assert_allclose(result.violation, disk_violation(result.positions, data))
        # the solver's own slacks (not recomputed from the plan): where it kept one at zero, the exact disk
        # holds (for OSQP: the linearised half-plane is a tangent, outside the disk)
        free = result.slacks < 1e-6
        checked += int(free.sum())
        assert np.all(result.violation[free] < 2e-3), result.violation[free].max()
    assert checked >= 40


def standing_scene(humans, radii, deltas, goal=(6.0, 0.0), config=CONFIG):
    """The robot at the origin heading for ``goal``; humans standing at ``humans`` with radii ``radii`` and
    every DtACI radius ``deltas`` (one per human): disks of the exact clearance, by hand."""
    N = config.horizon
    humans = np.asarray(humans, float)
    radii = np.asarray(radii, float)[:, None]
    deltas = np.asarray(deltas, float)[:, None]
    centers = np.repeat(humans[:, None], N + 1, axis=1)
    clearance = np.concatenate(
        [
            np.full((len(humans), 1), 0.3) + radii + config.personal_space,
            np.repeat(0.3 + radii + deltas + config.margin, N, axis=1),
        ],
        axis=1,
    )
    return StepData(
        position=np.zeros(2),
        velocity=np.zeros(2),
        reference=reference_path(np.zeros(2), np.asarray(goal, float), 1.0, 0.25, N),
        centers=centers,
        clearance=clearance,
        steps=disk_steps(config),
        active=np.ones(len(humans), bool),
        dt=0.25,
        v_max=1.0,
    )


@pytest.mark.parametrize("backend, config", HARD, ids=SOLVER_IDS)
def test_plan_passes_one_person_at_the_exact_clearance(backend, config):
    # a person 2 m ahead, 5 cm left of the straight path: r_robot 0.3 + r_h 0.4 + delta 0.2 + margin 0.05
    data = standing_scene([[2.0, 0.05]], [0.4], [0.2], config=config)
    result = make_solver(backend, config, 1, 0.25, 1.0).solve(data)
    assert result.ok, result.status
    distance = np.linalg.norm(result.positions - [2.0, 0.05], axis=1)
    assert distance.min() >= 0.95 - 2e-3, distance.min()  # never inside the disk
    assert distance.min() <= 1.15  # and not absurdly far: the disk is what it avoids
    assert result.slacks.max() < 1e-4 and result.violation.max() < 2e-3
    assert result.positions[:, 1].min() < -0.3  # it goes round, on the side away from the person
    assert result.positions[-1, 0] > 1.0  # still making progress


@pytest.mark.parametrize("backend, config", HARD, ids=SOLVER_IDS)
def test_plan_takes_a_gap_wide_enough_and_only_then(backend, config):
    # two people 2 m ahead, r_h 0.3, delta 0.1: clearance 0.3 + 0.3 + 0.1 + 0.05 = 0.75 from each centre
    solver = make_solver(backend, config, 2, 0.25, 1.0)
    wide = solver.solve(standing_scene([[2.0, 0.8], [2.0, -0.8]], [0.3, 0.3], [0.1, 0.1], config=config))  # 0.8 >= 0.75
    assert wide.ok and wide.violation.max() < 2e-3
    assert np.abs(wide.positions[:, 1]).max() < 0.06  # straight through the middle
    assert wide.positions[-1, 0] > 1.7  # at speed (smoothness slows the start from rest)
    solver.reset()
    narrow = solver.solve(standing_scene([[2.0, 0.7], [2.0, -0.7]], [0.3, 0.3], [0.1, 0.1], config=config))
    assert narrow.ok and narrow.violation.max() < 2e-3
    # every point on the line between them is within 0.7 m of one of them: no plan gets through the gap
    through = (narrow.positions[:, 0] >= 2.0) & (np.abs(narrow.positions[:, 1]) < 0.7)
    assert not through.any()
    # (this symmetric scene is a local minimum: the plan stops at the gap's mouth, 0.75 m from both)
    assert (
        np.linalg.norm(narrow.positions[-1] - [2.0, 0.7]) == pytest.approx(0.75, abs=0.03)
        or np.abs(narrow.positions[:, 1]).max() > 0.3
    )


@pytest.mark.parametrize("backend, config", HARD, ids=SOLVER_IDS)
def test_plan_moves_away_as_the_radii_grow(backend, config):
    closest = []
    for delta in (0.0, 0.2, 0.5):
        solver = make_solver(backend, config, 1, 0.25, 1.0)
        result = solver.solve(standing_scene([[1.8, 0.05]], [0.35], [delta], config=config))
        assert result.ok
        d = np.linalg.norm(result.positions - [1.8, 0.05], axis=1).min()
        assert d >= 0.3 + 0.35 + delta + 0.05 - 2e-3, (delta, d)
        closest.append(d)
    assert closest[0] < closest[1] - 0.1 and closest[1] < closest[2] - 0.2


@pytest.mark.parametrize("backend, config", SOLVERS, ids=SOLVER_IDS)
def test_default_prices_keep_the_near_future_out_of_the_disks(backend, config):
    # with the decaying prices the first restart_steps steps hold (the rest is replanned every step)
    data = standing_scene([[1.2, 0.05]], [0.4], [0.2], config=config)
    result = make_solver(backend, config, 1, 0.25, 1.0).solve(data)
    assert result.ok
    near = data.steps <= config.restart_steps
    assert result.violation[:, near].max() < 2e-3


def test_step_data_clearances_by_hand():
    """The disks ConformalMPC builds: r_robot + r_h + personal space now, r_robot + r_h + delta_k + margin
    at the predicted steps, the radius growing by its last increment beyond the predictor's horizon."""
    from conformal import UncertaintyEstimate

    mpc = ConformalMPC(config=MPCConfig(horizon=7, margin=0.05, personal_space=0.25))
    mpc.reset(0, INFO)
    obs = observations(steps=1)[0]
    H = obs.human_mask.shape[0]
    first = int(np.flatnonzero(obs.human_mask)[0])
    obs = dataclasses.replace(obs, human_vel=np.where(np.arange(H)[:, None] == first, 0.0, [0.6, -0.3]))
    radii = np.tile([0.1, 0.2, 0.25, 0.35, 0.4], (H, 1))
    predictions = obs.human_pos[:, None] + np.arange(1, 6)[None, :, None] * np.array([0.2, 0.0])
    estimate = UncertaintyEstimate(
        predictions=predictions[None],
        radii=radii[None],
        mask=obs.human_mask[None],
        scores=np.zeros((1, H, 5)),
        score_valid=np.zeros((1, H, 5), bool),
        radii_before=radii[None],
        radii_at_pred=radii[None],
        covered_prob=np.zeros((1, H, 5)),
    )
    data = mpc.step_data(obs, estimate)
    r = 0.3 + obs.human_radius
    standing = obs.human_mask & (np.linalg.norm(obs.human_vel, axis=1) < 0.1)
    assert standing.any() and (obs.human_mask & ~standing).any()  # both kinds in this scene
    np.testing.assert_allclose(data.clearance[:, 0], r + np.where(standing, 0.1, 0.25))
    for k, delta in enumerate([0.1, 0.2, 0.25, 0.35, 0.4, 0.45, 0.5], start=1):
        np.testing.assert_allclose(data.clearance[:, k], r + delta + 0.05)
    np.testing.assert_allclose(data.centers[:, 0], obs.human_pos)
    np.testing.assert_allclose(data.centers[:, 7], obs.human_pos + [1.4, 0.0])
    assert data.active.tolist() == obs.human_mask.tolist()


def _full(P):
    import scipy.sparse as sp

    return (P + sp.triu(P, k=1).T).toarray()


def test_osqp_objective_plus_its_constant_is_plan_cost():
    """The QP's P and q are the MPC objective (``plan_cost``, the one source) for plans with zero slacks."""
    rng = np.random.default_rng(3)
    solver = make_solver("osqp", CONFIG, 4, 0.25, 1.0)
    w = np.repeat(step_weights(CONFIG), 2)
    for trial in range(10):
        data = scene(rng, n_humans=4, spread=20.0, active=np.array([True, False, True, False]))
        controls = rng.uniform(-0.7, 0.7, (CONFIG.horizon, 2))
        qp = solver.qp(data, data.reference)
        z = np.concatenate([controls.ravel(), np.zeros(solver.ns)])
        p0 = np.tile(data.position, CONFIG.horizon)
        tracking0 = float(w @ (p0 - data.reference.ravel()) ** 2)
        constant = tracking0 + CONFIG.w_smooth * float(data.velocity @ data.velocity)
        value = 0.5 * z @ _full(qp["P"]) @ z + qp["q"] @ z + constant
        violation = disk_violation(plan_positions_of(data, controls), data)
        if violation.max() == 0:
            assert value == pytest.approx(plan_cost(CONFIG, data, controls), rel=1e-9, abs=1e-9)
        # slack terms: a slack s on disk j of human h costs price_j (l1 s + l2 s^2), as plan_cost prices it
        s = np.zeros(solver.ns)
        s[1] = 0.3
        z_s = np.concatenate([controls.ravel(), s])
        extra = 0.5 * z_s @ _full(qp["P"]) @ z_s + qp["q"] @ z_s + constant - value
        price = CONFIG.slack_decay**0  # disk 1 (the first predicted step) of human 0 constrains step 1
        assert extra == pytest.approx(price * (CONFIG.w_slack_l1 * 0.3 + CONFIG.w_slack_l2 * 0.09))


def plan_positions_of(data, controls):
    return data.position + np.cumsum(controls, axis=0) * data.dt


def test_osqp_disk_rows_are_the_tangent_half_planes():
    """Row (h, j) of A times z, against its bound, is n . (p_k - c) + s - clearance with n the unit normal
    from the disk centre to the linearisation point: the disk's tangent half-plane."""
    rng = np.random.default_rng(8)
    solver = make_solver("osqp", CONFIG, 5, 0.25, 1.0)
    for _ in range(5):
        data = scene(rng, n_humans=5, spread=3.0)
        around = data.reference + rng.normal(0, 0.3, data.reference.shape)
        qp = solver.qp(data, around)
        A = solver.constraint_matrix(qp).toarray()
        controls = rng.uniform(-0.7, 0.7, (CONFIG.horizon, 2))
        slacks = rng.uniform(0, 0.2, solver.ns)
        z = np.concatenate([controls.ravel(), slacks])
        positions = plan_positions_of(data, controls)
        D = len(data.steps)
        for h in range(5):
            for j, k in enumerate(data.steps):
                row = h * D + j
                normal = around[k - 1] - data.centers[h, j]
                normal /= np.linalg.norm(normal)
                expected = normal @ (positions[k - 1] - data.centers[h, j]) + slacks[row] - data.clearance[h, j]
                assert A[row] @ z - qp["l"][row] == pytest.approx(expected, abs=1e-9)
                assert qp["u"][row] == np.inf


@pytest.mark.parametrize("nlp_solver", ["ipopt", "fatrop"])
def test_casadi_objective_is_plan_cost(nlp_solver):
    """The NLP's cost, evaluated at a plan with its slacks set to the plan's violations, is ``plan_cost``."""
    import casadi as ca

    from planners.mpc.casadi_backend import build_nlp, build_staged_nlp, flat_layout, step_parameters

    rng = np.random.default_rng(6)
    H = 4
    config = MPCConfig(nlp_solver=nlp_solver)
    if nlp_solver == "fatrop":
        x, params, cost, *_, layout = build_staged_nlp(config, H, 0.25, 1.0)
    else:
        x, params, cost, *_ = build_nlp(config, H, 0.25, 1.0)
        layout = flat_layout(config.horizon, H, config.horizon + 1)
    f = ca.Function("f", [x, params], [cost])
    for _ in range(6):
        data = scene(rng, n_humans=H, spread=1.5)
        controls = rng.uniform(-0.7, 0.7, (config.horizon, 2))
        violation = disk_violation(plan_positions_of(data, controls), data)
        z = np.zeros(x.shape[0])
        z[layout.controls] = controls
        z[layout.slacks] = violation
        if layout.states is not None:
            positions = np.vstack([data.position, plan_positions_of(data, controls)])
            z[layout.states] = np.hstack([positions, np.vstack([data.velocity, controls])])
        value = float(f(z, step_parameters(data)))
        assert value == pytest.approx(plan_cost(config, data, controls), rel=1e-9)
        assert violation.max() > 0  # the slack terms took part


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
        assert plan_cost(CONFIG, data, b.controls) == pytest.approx(
            plan_cost(CONFIG, data, a.controls), rel=0.02, abs=0.05
        )


@pytest.mark.parametrize("backend, config", SOLVERS, ids=SOLVER_IDS)
def test_boxed_in_robot_gets_slacks_not_an_exception(backend, config):
    N = CONFIG.horizon
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = 0.75 * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # 8 people shoulder to shoulder
    centers = np.repeat(ring[:, None], N + 1, axis=1)
    reference = reference_path(np.zeros(2), np.array([5.0, 0]), 1.0, 0.25, N)
    data = StepData(
        position=np.zeros(2),
        velocity=np.zeros(2),
        reference=reference,
        centers=centers,
        clearance=np.full((8, N + 1), 0.7),
        steps=disk_steps(CONFIG),
        active=np.ones(8, bool),
        dt=0.25,
        v_max=1.0,
    )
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
    with pytest.raises(ValueError, match=r"evasion_steps must lie in \[1, horizon = 8\], got 9"):
        MPCConfig(evasion_steps=9)
    with pytest.raises(ValueError, match="evasion_gap must be >= 0, got -0.1"):
        MPCConfig(evasion_gap=-0.1)
    with pytest.raises(ValueError, match="evasion_directions must be >= 4, got 2"):
        MPCConfig(evasion_directions=2)
    with pytest.raises(ValueError, match=r"evasion_switch_step must lie in \[0, evasion_steps = 6\), got 6"):
        MPCConfig(evasion_switch_step=6)
    with pytest.raises(ValueError, match="evasion_rule must be one of .*, got 'nearest'"):
        MPCConfig(evasion_rule="nearest")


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
    for o in obs[2 : 2 + CONFIG.horizon]:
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


class Straight:
    """A policy that always commands the same velocity."""

    name = "straight"

    def __init__(self, direction):
        self.direction = np.asarray(direction, float)

    def reset(self, seed, info):
        pass

    def act(self, observation):
        return self.direction


def one_person(robot, person, t, goal=(8.0, 0.0), radius=0.3, person_id=7):
    """The robot's observation of a world with one standing person (slot 0); 19 empty slots."""
    from sim.observation import Observation

    H = 20
    human_pos = np.zeros((H, 2))
    human_pos[0] = person
    mask = np.arange(H) == 0
    return Observation(
        robot_pos=np.asarray(robot, float),
        robot_vel=np.zeros(2),
        robot_goal=np.asarray(goal, float),
        robot_radius=np.float64(0.3),
        robot_v_max=np.float64(1.0),
        human_pos=human_pos,
        human_vel=np.zeros((H, 2)),
        human_radius=np.where(mask, radius, 0.0),
        human_id=np.where(mask, person_id, -1),
        human_mask=mask,
        time=np.float64(t * 0.25),
    )


def drive(fallback, person, steps, start=(0.0, 0.0)):
    """Let ``fallback`` drive a point robot past a standing person; (positions, intervened) per step."""
    fallback.reset(0, INFO)
    robot = np.asarray(start, float)
    positions, intervened = [], []
    for t in range(steps):
        action = fallback.act(one_person(robot, person, t))
        robot = robot + 0.25 * np.asarray(action)
        positions.append(robot.copy())
        intervened.append(fallback.last_intervened)
    return np.array(positions), np.array(intervened)


def test_fallback_overrides_a_policy_heading_into_a_person_in_time_and_gives_the_wheel_back():
    person = np.array([3.0, 0.1])
    fallback = SafetyFallback(Straight([1.0, 0.0]), mpc=ConformalMPC(config=MPCConfig(time_limit=30.0)))
    positions, intervened = drive(fallback, person, steps=40)
    distance = np.linalg.norm(positions - person, axis=1)
    assert not intervened[:3].any()  # far away: the policy drives
    assert intervened.any()  # then the MPC takes over ...
    # ... in time: never inside the personal-space disk (0.1 m beyond the radii for someone standing)
    assert distance.min() >= 0.3 + 0.3 + 0.1 - 0.02
    assert positions[-1, 0] > person[0] + 2.0  # the robot got past
    assert not intervened[-5:].any()  # and the policy drives again once the person is behind
    assert 0 < fallback.intervention_rate < 0.5
    unguarded = positions[0] + 0.25 * np.arange(40)[:, None] * np.array([1.0, 0.0])
    assert np.linalg.norm(unguarded - person, axis=1).min() < 0.2  # (without the fallback: a collision)


def test_fallback_builds_each_steps_data_once_when_it_intervenes(monkeypatch):
    # the check and the MPC's solve share one StepData (its route search is the costly part)
    mpc = ConformalMPC(config=MPCConfig(time_limit=30.0))
    calls = []
    build = mpc.step_data
    monkeypatch.setattr(mpc, "step_data", lambda *args: calls.append(1) or build(*args))
    fallback = SafetyFallback(Straight([1.0, 0.0]), mpc=mpc)
    _, intervened = drive(fallback, np.array([3.0, 0.1]), steps=20)
    assert intervened.any()
    assert len(calls) == 20


def test_fallback_check_steps_boundary():
    # holding 1 m/s, the robot centre is 0.25 m further each step; the personal-space disk (radius
    # 0.3 + 0.3 + 0.25 = 0.85) and the predicted disks (0.3 + 0.3 + delta + 0.05) around a person standing
    # at x = 1.95: step 3 reaches x = 0.75 (1.2 m away: outside all), step 4 x = 1.0 (0.95 m: inside the
    # disks of radius 0.65 + delta >= 0.95 only for delta >= 0.3, i.e. horizon >= 3)
    person = np.array([1.95, 0.0])
    for check_steps, expected in ((3, False), (4, True)):
        fallback = SafetyFallback(
            Straight([1.0, 0.0]), mpc=ConformalMPC(config=MPCConfig(time_limit=30.0)), check_steps=check_steps
        )
        fallback.reset(0, INFO)
        fallback.act(one_person([0.0, 0.0], person, 0))
        assert fallback.last_intervened == expected, check_steps


def planned_data(mpc):
    """``mpc``, made to record the StepData of every plan it makes, and the list they go into."""
    seen = []
    plan = mpc.plan
    mpc.plan = lambda observation, estimate, data: seen.append(data) or plan(observation, estimate, data)
    return mpc, seen


def test_fallback_policy_guide_points_the_mpc_along_the_policys_action():
    # a policy heading up and right into a person standing 1 m away: unsafe, so the MPC takes over;
    # its reference is the route to the goal (8, 0) with policy_guide 0, the policy's action held with 1,
    # the mix in between; the stuck takeover (the policy froze) keeps the route to the goal
    from planners.mpc.problem import held_positions

    person, action = np.array([0.45, 0.85]), np.array([0.6, 0.8])
    references, commands = {}, {}
    for guide in (0.0, 0.5, 1.0):
        mpc, seen = planned_data(ConformalMPC(config=MPCConfig(time_limit=30.0)))
        fallback = SafetyFallback(Straight(action), mpc=mpc, policy_guide=guide)
        fallback.reset(0, INFO)
        commands[guide] = fallback.act(one_person([0.0, 0.0], person, 0))
        assert fallback.last_intervened
        references[guide] = seen[0].reference
    data = seen[0]
    held = held_positions(data, action[None], data.reference.shape[0])[0]
    goal_route = references[0.0]
    np.testing.assert_allclose(goal_route[:, 1], 0.0, atol=1e-12)  # straight at the goal
    np.testing.assert_allclose(references[1.0], held)
    np.testing.assert_allclose(references[0.5], 0.5 * (goal_route + held))
    heading = lambda u: np.arctan2(u[1], u[0])  # noqa: E731
    assert abs(heading(commands[1.0]) - heading(action)) < abs(heading(commands[0.0]) - heading(action))
    # stuck: the MPC drives to the goal whatever the guide
    mpc, seen = planned_data(ConformalMPC(config=MPCConfig(time_limit=30.0)))
    frozen = SafetyFallback(Straight([0.0, 0.0]), mpc=mpc, policy_guide=1.0, stuck_steps=2, takeover_steps=3)
    drive(frozen, person=np.array([50.0, 50.0]), steps=6)
    assert frozen.stuck_takeovers == 1 and len(seen) == 3
    for data in seen:
        assert np.all(np.diff(data.reference[:, 0]) > 0)  # towards the goal, not standing with the policy
    for bad in (-0.1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="policy_guide"):
            SafetyFallback(ORCAPlanner(), policy_guide=bad)


def test_fallback_mpc_failure_replays_only_a_fresh_plan():
    from planners.mpc.problem import failed_result

    person = np.array([1.6, 0.05])
    mpc = ConformalMPC(config=MPCConfig(time_limit=30.0))
    fallback = SafetyFallback(Straight([1.0, 0.0]), mpc=mpc, stuck_steps=0)  # the robot is placed by hand here
    fallback.reset(0, INFO)
    robot = np.zeros(2)
    action = fallback.act(one_person(robot, person, 0))
    assert fallback.last_intervened and mpc.last.ok
    plan = mpc.last.controls.copy()
    robot = robot + 0.25 * action
    real_solve = mpc._solver.solve
    mpc._solver.solve = lambda data, guess=None: failed_result("injected", 0, 0.0, mpc.config.horizon, 20)
    action = fallback.act(one_person(robot, person, 1))  # intervening again, the solver fails
    assert fallback.last_intervened and mpc.last.safe_action == "previous plan"
    np.testing.assert_allclose(action, plan[1])  # the plan made one step ago, at the step it planned for now
    # one step of the policy driving drops the plan: a failed intervention right after brakes
    mpc._solver.solve = real_solve
    fallback.act(one_person(robot, person + [0.0, 40.0], 2, person_id=9))
    assert not fallback.last_intervened
    mpc._solver.solve = lambda data, guess=None: failed_result("injected", 0, 0.0, mpc.config.horizon, 20)
    action = fallback.act(one_person(robot, person, 3, person_id=10))
    assert fallback.last_intervened and mpc.last.safe_action == "brake"
    np.testing.assert_array_equal(action, [0.0, 0.0])
    # the policy drives for many steps (the person far away), then a failed intervention: brake, no stale plan
    mpc._solver.solve = real_solve
    for t in range(4, 30):
        fallback.act(one_person([-20.0, 0.0], person + [0.0, 40.0], t))
        assert not fallback.last_intervened
    mpc._solver.solve = lambda data, guess=None: failed_result("injected", 0, 0.0, mpc.config.horizon, 20)
    action = fallback.act(one_person([0.0, 0.0], person, 30, person_id=8))  # someone new, close ahead
    assert fallback.last_intervened and mpc.last.safe_action == "brake"
    np.testing.assert_array_equal(action, [0.0, 0.0])


def test_fallback_passes_a_policy_heading_away_untouched():
    person = np.array([1.5, 0.0])
    away = SafetyFallback(Straight([-1.0, 0.0]), mpc=ConformalMPC(config=MPCConfig(time_limit=30.0)))
    positions, intervened = drive(away, person, steps=10)
    assert not intervened.any() and away.intervention_rate == 0.0
    np.testing.assert_allclose(positions[-1], [-2.5, 0.0])
    wrapped = SafetyFallback(ORCAPlanner())
    assert wrapped.name == "orca+fallback"
    with pytest.raises(ValueError, match="check_steps"):
        SafetyFallback(ORCAPlanner(), check_steps=0)


def test_an_error_in_our_code_raises_instead_of_braking():
    planner = ConformalMPC(config=MPCConfig(time_limit=30.0))
    planner.reset(0, INFO)
    obs = observations(steps=2)
    planner.act(obs[0])

    def broken(data, guess=None):
        raise TypeError("a bug")

    planner._solver.solve = broken
    with pytest.raises(TypeError, match="a bug"):
        planner.act(obs[1])


def test_unknown_or_missing_qp_solver_is_rejected_when_the_config_is_made():
    with pytest.raises(ValueError, match="installed: .*osqp"):
        MPCConfig(solver="clarabl")
    with pytest.raises(ValueError, match="proxqp"):
        MPCConfig(solver="proxqp")
    with pytest.raises(ValueError, match="horizon must be >= 2"):
        MPCConfig(horizon=1)
    with pytest.raises(ValueError, match="time_limit must be finite"):
        MPCConfig(time_limit=float("inf"))
    with pytest.raises(ValueError, match="restart_steps"):
        MPCConfig(restart_steps=-3)
    with pytest.raises(ValueError, match="max_iter"):
        MPCConfig(max_iter=0)


def test_fallback_takes_over_a_policy_that_froze_and_hands_back():
    # a policy that stands still, nobody around: safe, but stuck; the MPC drives for takeover_steps
    fallback = SafetyFallback(
        Straight([0.0, 0.0]),
        mpc=ConformalMPC(config=MPCConfig(time_limit=30.0)),
        stuck_steps=8,
        stuck_progress=0.5,
        takeover_steps=6,
    )
    positions, intervened = drive(fallback, person=np.array([50.0, 50.0]), steps=30)
    assert not intervened[:8].any()  # the first window is still filling: the policy keeps the wheel
    assert intervened[8:14].all() and not intervened[14]  # stuck at step 9: six MPC steps, then back
    assert fallback.stuck_takeovers >= 2  # it froze again, and was taken over again
    assert positions[-1, 0] > 1.5  # the robot got on towards the goal (8, 0)
    off = SafetyFallback(Straight([0.0, 0.0]), mpc=ConformalMPC(config=MPCConfig(time_limit=30.0)), stuck_steps=0)
    positions, intervened = drive(off, person=np.array([50.0, 50.0]), steps=30)
    assert not intervened.any() and np.allclose(positions, 0.0)


def test_held_velocity_gaps_by_hand():
    from planners.mpc.problem import candidate_velocities, held_velocity_step_gaps

    N = CONFIG.horizon
    centers = np.zeros((2, N + 1, 2))
    centers[0, 1:] = [1.0, 0.0]  # standing 1 m ahead (column 0, the current position, is not used)
    centers[1, 1:] = [0.0, 0.5]  # inactive
    data = StepData(
        position=np.zeros(2),
        velocity=np.zeros(2),
        reference=np.zeros((N, 2)),
        centers=centers,
        clearance=np.ones((2, N + 1)),
        steps=disk_steps(CONFIG),
        active=np.array([True, False]),
        dt=0.25,
        v_max=1.0,
    )
    reach = np.array([0.6, 0.6])
    velocities = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    # held at 1 m/s towards the person for 2 steps: 0.5 m left between centres, less 0.6 of radii
    step_gaps = held_velocity_step_gaps(data, reach, velocities, 2)
    np.testing.assert_allclose(step_gaps.min(axis=1), [-0.1, np.hypot(1.0, 0.25) - 0.6, 0.4])
    np.testing.assert_allclose(
        step_gaps, [[0.15, -0.1], [np.hypot(1.0, 0.25) - 0.6, np.hypot(1.0, 0.5) - 0.6], [0.4, 0.4]]
    )
    data = dataclasses.replace(data, active=np.zeros(2, bool))
    assert np.all(np.isinf(held_velocity_step_gaps(data, reach, velocities, 2)))
    candidates = candidate_velocities(8, 2.0)
    assert candidates.shape == (33, 2) and np.all(candidates[0] == 0)
    np.testing.assert_allclose(np.linalg.norm(candidates[1:], axis=1), np.repeat([0.5, 1.0, 1.5, 2.0], 8))


def test_evasion_choices_by_hand():
    from planners.mpc.problem import evasion_choices, first_breach

    gap = 0.1
    step_gaps = np.array(
        [
            [0.09, 0.3, 0.3, 0.3],  # the largest worst gap, but under the gap at once
            [0.5, 0.4, 0.2, 0.08],  # under the gap only at the last step
            [0.3, 0.02, 0.5, 0.5],
        ]
    )
    np.testing.assert_array_equal(first_breach(step_gaps, gap), [0, 3, 1])
    own = np.array([0.2, 0.0, -0.1, -0.2])  # the command: breaches at step 1, worst -0.2
    np.testing.assert_array_equal(evasion_choices(step_gaps, own, gap, "worst-gap"), [0])
    np.testing.assert_array_equal(evasion_choices(step_gaps, own, gap, "latest-breach"), [1])
    # velocities that keep the gap throughout are all offered, whatever the rule
    keeping = np.vstack([step_gaps, [0.2, 0.2, 0.2, 0.2], [1.0, 1.0, 1.0, 1.0]])
    for rule in ("worst-gap", "latest-breach"):
        np.testing.assert_array_equal(evasion_choices(keeping, own, gap, rule), [3, 4])
    # none beats a command that breaches last and by as little
    own = np.array([0.5, 0.5, 0.5, 0.09])
    for rule in ("worst-gap", "latest-breach"):
        assert evasion_choices(step_gaps, own, gap, rule).size == 0
    # a later breach beats the command even with a smaller worst gap
    own = np.array([0.5, 0.05, 0.5, 0.5])
    np.testing.assert_array_equal(evasion_choices(step_gaps, own, gap, "latest-breach"), [1])
    np.testing.assert_array_equal(evasion_choices(step_gaps, own, gap, "worst-gap"), [0])


def standing_people(positions, reach=0.6, horizon=8):
    """A step's data with people standing at ``positions`` (their predictions stay put), robot at the origin."""
    positions = np.asarray(positions, float)
    centers = np.repeat(positions[:, None], horizon + 1, axis=1)
    return StepData(
        position=np.zeros(2),
        velocity=np.zeros(2),
        reference=np.zeros((horizon, 2)),
        centers=centers,
        clearance=np.full((len(positions), horizon + 1), reach),
        steps=np.arange(horizon + 1),
        active=np.ones(len(positions), bool),
        dt=0.25,
        v_max=1.0,
    )


def test_switched_motions_gaps_by_hand_and_held_ones_among_them():
    """Velocity i held for ``switch`` steps, then j: row i * V + j. One person standing at (1, 0), bodies
    0.6 m apart at contact; up at 1 m/s for a step, then along x: positions (0, .25), (.25, .25), (.5, .25),
    (.75, .25)."""
    from planners.mpc.problem import candidate_velocities, held_velocity_step_gaps, switched_velocity_step_gaps

    data = standing_people([[1.0, 0.0]])
    velocities = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    gaps = switched_velocity_step_gaps(data, np.array([0.6]), velocities, 4, 1)
    expected = np.hypot(1.0 - np.array([0.0, 0.25, 0.5, 0.75]), 0.25) - 0.6  # 0.431, 0.191, -0.041, -0.246
    np.testing.assert_allclose(gaps[2 * 3 + 1], expected)
    np.testing.assert_allclose(gaps[0 * 3 + 0], 0.4)  # standing still
    # a velocity followed by itself is that velocity held; someone out of view counts for nothing
    rng = np.random.default_rng(0)
    data = scene(rng, active=rng.random(20) < 0.6)
    reach = np.full(20, 0.6)
    candidates = candidate_velocities(12, 1.0)
    held = held_velocity_step_gaps(data, reach, candidates, 6)
    switched = switched_velocity_step_gaps(data, reach, candidates, 6, 2)
    same = np.arange(len(candidates)) * (len(candidates) + 1)
    np.testing.assert_allclose(switched[same], held)
    data.active[:] = False
    assert np.isinf(switched_velocity_step_gaps(data, reach, candidates, 6, 2)).all()


def test_in_a_squeeze_the_evasion_check_finds_a_sidestep_then_a_turn():
    """Twenty people walking within 2 m of the robot, which brakes (its command): no velocity held for 1.5 s
    keeps 0.1 m from everyone (the best keeps 3 cm), but one held for 2 steps and then changed does (20 cm).
    With switched motions the check commands the first velocity of such a motion; held alone, it cannot."""
    import dataclasses

    from planners.mpc.problem import (
        candidate_velocities,
        failed_result,
        held_velocity_step_gaps,
        switched_velocity_step_gaps,
    )

    data = scene(np.random.default_rng(149), spread=2.0)
    reach = np.full(20, 0.6)
    candidates = candidate_velocities(48, 1.0)
    V = len(candidates)
    held = held_velocity_step_gaps(data, reach, candidates, 6).min(axis=1)
    switched = switched_velocity_step_gaps(data, reach, candidates, 6, 2).min(axis=1).reshape(V, V)
    assert held.max() < 0.1 <= switched.max(), (held.max(), switched.max())  # measured: 0.030, 0.197
    observation = dataclasses.replace(one_person(data.position, [0.0, 0.0], 0), human_radius=np.full(20, 0.3))
    brake = failed_result("injected", 0, 0.0, 8, 20)
    for switch in (2, 0):
        mpc = ConformalMPC(config=MPCConfig(evasion_switch_step=switch))
        mpc.reset(0, INFO)
        result = mpc._evade(brake, data, observation)
        assert result.safe_action == "evade"
        (first,) = np.flatnonzero(np.all(np.isclose(candidates, result.action), axis=1))
        if switch:
            assert switched[first].max() >= 0.1  # it goes on to keep the gap
        else:
            assert held[first] < 0.1  # the best of the held velocities, which all breach


def approaching(t, start=1.75, speed=1.0):
    """The robot at the origin, goal 8 m ahead; one person walking straight at it along x."""
    return one_person([0.0, 0.0], [start - speed * 0.25 * t, 0.0], t)


@pytest.mark.parametrize(("evasion", "rule"), [(True, "worst-gap"), (True, "latest-breach"), (False, "worst-gap")])
def test_a_brake_into_a_person_walking_at_the_robot_is_replaced_by_the_best_held_velocity(evasion, rule):
    from planners.mpc.problem import failed_result

    mpc = ConformalMPC(config=MPCConfig(time_limit=30.0, evasion=evasion, evasion_rule=rule, evasion_switch_step=0))
    mpc.reset(0, INFO)
    mpc._ensure(20)
    mpc._solver.solve = lambda data, guess=None: failed_result("injected", 0, 0.0, mpc.config.horizon, 20)
    for t in range(3):  # the predictor learns the person's 1 m/s from its positions
        action = mpc.act(approaching(t))
    # the person's predicted x over the next steps: 1.0, 0.75, 0.5, ...; braking meets them at 0.6 m
    if not evasion:
        assert mpc.last.safe_action == "brake" and np.all(action == 0)
        assert mpc.episode_diagnostics()["mpc_evasion_rate"] == 0
        return
    assert mpc.last.safe_action == "evade" and not mpc.last.ok
    assert np.linalg.norm(action) <= 1.0 + 1e-9
    k = np.arange(mpc.config.evasion_steps)
    robot = (k + 1)[:, None] * 0.25 * action  # held for the checked steps
    person = np.stack([1.0 - 0.25 * k, np.zeros_like(k, dtype=float)], axis=1)
    assert np.linalg.norm(robot - person, axis=1).min() - 0.6 >= mpc.config.evasion_gap - 1e-6
    assert action[0] > 0  # of the velocities that keep the gap, it takes one that gains towards the goal
    # at t = 0 the person seems to stand (no velocity yet); from t = 1 braking would meet them
    assert mpc.episode_diagnostics()["mpc_evasion_rate"] == pytest.approx(2 / 3)


def test_a_command_that_keeps_the_gap_is_left_alone():
    mpc = ConformalMPC(config=MPCConfig(time_limit=30.0, evasion=True))
    mpc.reset(0, INFO)
    for t in range(3):
        mpc.act(approaching(t, start=6.0))  # far enough that the plan's own command keeps clear
        assert mpc.last.ok and mpc.last.safe_action == ""
    assert mpc.episode_diagnostics()["mpc_evasion_rate"] == 0


def moving_person(robot, person, velocity, t, person_id=7):
    """``one_person`` with the person's observed velocity set."""
    observation = one_person(robot, person, t, person_id=person_id)
    human_vel = np.zeros((20, 2))
    human_vel[0] = velocity
    return dataclasses.replace(observation, human_vel=human_vel)


def test_top_speed_hypothesis_by_hand():
    """A person seen at 2 m/s and walking at 0.5 m/s now is also checked going on at 2 m/s along their
    heading; one never faster than the threshold, one at their top speed now, or one standing, is not."""
    mpc = ConformalMPC(config=MPCConfig(evasion_top_speed=1.5))
    mpc.reset(0, INFO)
    for t, velocity in enumerate(([2.0, 0.0], [1.0, 0.0], [0.5, 0.0])):
        observation = moving_person([0.0, 0.0], [-2.0, 0.0], velocity, t)
        estimate = mpc.observe(observation)
    data = mpc.step_data(observation, estimate)
    centers, applies = mpc.top_speed_hypothesis(data, observation)
    assert applies[0] and not applies[1:].any()
    np.testing.assert_allclose(centers[0, :, 0], -2.0 + 2.0 * 0.25 * np.arange(9))  # disk 0 is now
    np.testing.assert_allclose(centers[0, :, 1], 0.0)
    for velocity, expected in (([0.0, 2.0], False), ([0.0, 0.05], False), ([0.0, 1.9], True)):
        observation = moving_person([0.0, 0.0], [-2.0, 0.0], velocity, 3)
        mpc.observe(observation)  # a top speed is kept whatever the heading: 2.0 now, still 2.0 after
        assert mpc.top_speed_hypothesis(data, observation)[1][0] == expected, velocity
    slow = ConformalMPC(config=MPCConfig(evasion_top_speed=1.5))
    slow.reset(0, INFO)
    for t, velocity in enumerate(([1.4, 0.0], [0.5, 0.0])):
        observation = moving_person([0.0, 0.0], [-2.0, 0.0], velocity, t)
        slow.observe(observation)
    assert not slow.top_speed_hypothesis(data, observation)[1].any()  # never faster than 1.5 m/s
    # another person in that slot: their own (lower) top speed counts, not the slot's
    mpc.observe(moving_person([0.0, 0.0], [-2.0, 0.0], [0.5, 0.0], 4, person_id=8))
    assert not mpc.top_speed_hypothesis(data, moving_person([0.0, 0.0], [-2.0, 0.0], [0.5, 0.0], 4, 8))[1].any()
    with pytest.raises(ValueError, match="evasion_top_speed must be >= 0, got -1"):
        MPCConfig(evasion_top_speed=-1.0)


def ahead_command():
    """An MPC result commanding 1 m/s along x, its plan held throughout."""
    from planners.mpc.problem import MPCResult

    ahead = np.tile([1.0, 0.0], (8, 1))
    return MPCResult(
        action=np.array([1.0, 0.0]),
        controls=ahead,
        positions=np.cumsum(0.25 * ahead, axis=0),
        slacks=np.zeros((20, 9)),
        violation=np.zeros((20, 9)),
        status="solved",
        ok=True,
        iterations=1,
        solve_time=0.0,
    )


def evade_after(config, track):
    """The evasion check's answer to :func:`ahead_command` once the MPC has seen one person along ``track``
    (one (x, velocity) on the x axis per step), the robot standing at the origin."""
    mpc = ConformalMPC(config=config)
    mpc.reset(0, INFO)
    for t, (x, velocity) in enumerate(track):
        observation = moving_person([0.0, 0.0], [x, 0.0], velocity, t)
        estimate = mpc.observe(observation)
    return mpc._evade(ahead_command(), mpc.step_data(observation, estimate), observation)


def test_evasion_keeps_the_gap_to_a_slowed_rusher_coming_from_behind():
    """The robot drives on at 1 m/s; 1.375 m behind, a person walks the same way at 0.5 m/s after running
    at 2 m/s. At their speed now they never catch up and the command stands; at their top speed they close
    1 m/s and are within 0.1 m after 0.75 s, so with ``evasion_top_speed`` the check replaces the command by
    a motion that keeps the gap to both hypotheses."""
    track = [(-2.0, [2.0, 0.0]), (-1.5, [2.0, 0.0]), (-1.375, [0.5, 0.0])]
    results = {top: evade_after(MPCConfig(evasion_top_speed=top), track) for top in (0.0, 1.5)}
    assert results[0.0].safe_action == "" and np.allclose(results[0.0].action, [1.0, 0.0])
    assert results[1.5].safe_action == "evade"
    assert abs(results[1.5].action[1]) > 0.2  # out of the person's line, not running on ahead of them


@pytest.mark.parametrize("method", ["mpc", "orca+fallback"])
def test_an_mpc_on_the_truth_is_shown_where_people_go_before_each_step(method):
    """``--predictor truth``: before each step the harness shows every environment's MPC (alone or under
    the fallback) the crowd's true next steps, so its predictions are where the people it observes then
    are (exactly: they do not see the robot) and their DtACI scores are zero; a planner not shown the truth
    refuses to predict."""
    from harness.methods import act_all, make_planners

    B = 3
    world = CrowdWorld(WorldConfig(), B)
    world.reset([episode_seed(5, e) for e in range(B)])
    planners, batched = make_planners(method, B, {"predictor": "truth"})
    assert not batched and all(p.privileged and p.future_steps == 5 for p in planners)
    for b, planner in enumerate(planners):
        planner.reset(b, INFO)
    mpcs = [getattr(p, "mpc", p) for p in planners]
    checked = 0
    for _ in range(30):
        running = ~world.done
        before = world.observe()
        actions = act_all(planners, False, before, world)
        shown = [m.estimate for m in mpcs]
        world.step(actions)
        for b in np.flatnonzero(running & ~world.done):
            same = shown[b].mask[0] & (world.human_id[b] == before.human_id[b])
            np.testing.assert_allclose(shown[b].predictions[0][same, 0], world.human_pos[b, same], atol=1e-12)
            np.testing.assert_array_equal(shown[b].scores[0][shown[b].score_valid[0]], 0.0)
            checked += int(same.sum())
    assert checked > 100
    with pytest.raises(ValueError, match="pass world"):
        act_all(planners, False, world.observe())
    with pytest.raises(RuntimeError, match="before show"):
        planners[0].act(world.observe()[0])
