"""CasADi back end: the exact disk constraints, one NLP built once with parameters, warm-started from
the shifted previous solution (and restarted from the reference and from standing still when that plan
cuts into a disk in the near future).

Two formulations of the same problem, by NLP solver:

- ``ipopt``: decision variables are the controls U (2 x N) and slacks S (H x D); positions follow from
  the dynamics (condensed).
- ``fatrop``: the staged optimal-control form fatrop's structure detection needs: per stage k the state
  ``X_k = (p_k, u_{k-1})`` (the previous control is a state so the smoothness cost stays stage-wise), then
  ``U_k = (u_k, slacks of the disks at step k + 1)``, with the dynamics as equality constraints,
  everything ordered stage by stage.

Parameters: robot position and velocity, reference, disk centres (2 x H D), clearances (H x D). An
unobserved human gets clearance 0, which the constraint ``sqrt(|p - c|^2 + eps) + s >= clearance``
always meets.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .problem import (
    MPCConfig,
    MPCResult,
    StepData,
    clip_speed,
    cuts_near_disk,
    disk_steps,
    disk_violation,
    failed_result,
    plan_cost,
    plan_positions,
    slack_weights,
    start_plans,
    step_weights,
)

EPS = 1e-6
ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Feasible_Point_Found", "SUCCESS")


def build_nlp(config: MPCConfig, num_humans: int, dt: float, v_max: float):
    """The symbolic problem: (decision vector, parameter vector, cost, constraints, lbg, ubg, lbx, ubx)."""
    N, H = config.horizon, num_humans
    steps = disk_steps(config)
    D = len(steps)
    U = ca.SX.sym("U", 2, N)
    S = ca.SX.sym("S", H, D)
    p0, v0, ref, centres, clearance, params = _symbolic_parameters(N, H, D)
    w = step_weights(config)
    cost, g, lbg, ubg = 0, [], [], []
    p, u_prev, positions = p0, v0, []
    for k in range(N):
        p = p + dt * U[:, k]
        positions.append(p)
        cost += w[k] * ca.sumsqr(p - ref[:, k]) + config.w_effort * ca.sumsqr(U[:, k])
        cost += config.w_smooth * ca.sumsqr(U[:, k] - u_prev)
        u_prev = U[:, k]
        g.append(ca.sumsqr(U[:, k]))
        lbg.append(-ca.inf), ubg.append(v_max**2)
    price = slack_weights(config)
    for j in range(D):
        p = positions[int(steps[j]) - 1]
        for h in range(H):
            distance = ca.sqrt(ca.sumsqr(p - centres[:, h * D + j]) + EPS)
            g.append(distance + S[h, j] - clearance[h, j])
            lbg.append(0.0), ubg.append(ca.inf)
        cost += price[j] * (config.w_slack_l1 * ca.sum1(S[:, j]) + config.w_slack_l2 * ca.sumsqr(S[:, j]))
    x = ca.vertcat(ca.vec(U), ca.vec(S))
    lbx = np.concatenate([np.full(2 * N, -v_max), np.zeros(H * D)])
    ubx = np.concatenate([np.full(2 * N, v_max), np.full(H * D, np.inf)])
    return x, params, cost, ca.vertcat(*g), np.array(lbg, float), np.array(ubg, float), lbx, ubx


@dataclass(frozen=True)
class Layout:
    """Where the controls (N, 2), the slacks (H, D) and, in the staged form, the states (N + 1, 4) sit in
    the decision vector."""

    controls: np.ndarray
    slacks: np.ndarray
    states: np.ndarray | None = None


def flat_layout(N: int, H: int, D: int) -> Layout:
    """The condensed form: vec(U) then vec(S), column-major as ``ca.vec`` orders them."""
    return Layout(controls=np.arange(2 * N).reshape(N, 2), slacks=2 * N + np.arange(H * D).reshape(D, H).T)


def _symbolic_parameters(N: int, H: int, D: int):
    p0, v0 = ca.SX.sym("p0", 2), ca.SX.sym("v0", 2)
    ref = ca.SX.sym("ref", 2, N)
    centres, clearance = ca.SX.sym("centres", 2, H * D), ca.SX.sym("clearance", H, D)
    return p0, v0, ref, centres, clearance, ca.vertcat(p0, v0, ca.vec(ref), ca.vec(centres), ca.vec(clearance))


def build_staged_nlp(config: MPCConfig, num_humans: int, dt: float, v_max: float):
    """The problem of :func:`build_nlp` in staged form, for fatrop: (x, params, cost, g, lbg, ubg, lbx, ubx,
    layout)."""
    N, H = config.horizon, num_humans
    steps = disk_steps(config)
    D = len(steps)
    p0, v0, ref, centres, clearance, params = _symbolic_parameters(N, H, D)
    w, price = step_weights(config), slack_weights(config)
    X = [ca.SX.sym(f"X{k}", 4) for k in range(N + 1)]
    disks_at = [np.flatnonzero(steps == k + 1) for k in range(N)]
    U = [ca.SX.sym(f"U{k}", 2 + H * len(disks_at[k])) for k in range(N)]
    cost, g, lbg, ubg = 0, [X[0] - ca.vertcat(p0, v0)], [0.0] * 4, [0.0] * 4
    for k in range(N):
        u = U[k][:2]
        position = X[k][:2] + dt * u
        g.append(X[k + 1] - ca.vertcat(position, u))
        lbg += [0.0] * 4
        ubg += [0.0] * 4
        cost += w[k] * ca.sumsqr(position - ref[:, k]) + config.w_effort * ca.sumsqr(u)
        cost += config.w_smooth * ca.sumsqr(u - X[k][2:])
        g.append(ca.sumsqr(u))
        lbg.append(-ca.inf), ubg.append(v_max**2)
        for a, j in enumerate(disks_at[k]):
            slack = U[k][2 + a * H : 2 + (a + 1) * H]
            for h in range(H):
                g.append(ca.sqrt(ca.sumsqr(position - centres[:, h * D + j]) + EPS) + slack[h] - clearance[h, j])
                lbg.append(0.0), ubg.append(ca.inf)
            cost += price[j] * (config.w_slack_l1 * ca.sum1(slack) + config.w_slack_l2 * ca.sumsqr(slack))
        # fatrop takes no variable bounds: the slacks' sign is a stage constraint too
        g.append(U[k][2:])
        lbg += [0.0] * (U[k].shape[0] - 2)
        ubg += [ca.inf] * (U[k].shape[0] - 2)
    x = ca.vertcat(*[v for k in range(N) for v in (X[k], U[k])], X[N])
    controls, states, slacks, offset = [], [], np.zeros((H, D), dtype=np.int64), 0
    for k in range(N + 1):
        states.append(offset + np.arange(4))
        offset += 4
        if k < N:
            controls.append(offset + np.arange(2))
            for a, j in enumerate(disks_at[k]):
                slacks[:, j] = offset + 2 + a * H + np.arange(H)
            offset += U[k].shape[0]
    layout = Layout(controls=np.array(controls), slacks=slacks, states=np.array(states))
    free = np.full(offset, np.inf)
    return (x, params, cost, ca.vertcat(*g), np.array(lbg, float), np.array(ubg, float), -free, free, layout)


def step_parameters(data: StepData) -> np.ndarray:
    """The parameter vector of :func:`build_nlp` for one step (column-major, as ca.vec orders it)."""
    H, D = data.clearance.shape
    centres = data.centers.reshape(H * D, 2).T  # column h * D + j
    clearance = np.where(data.active[:, None], data.clearance, 0.0)
    return np.concatenate(
        [data.position, data.velocity, data.reference.ravel(), centres.ravel(order="F"), clearance.ravel(order="F")]
    )


class CasadiMPC:
    """Built once for H human slots; call :meth:`solve` every step."""

    def __init__(self, config: MPCConfig, num_humans: int, dt: float, v_max: float):
        self.config, self.H, self.N = config, int(num_humans), config.horizon
        self.dt, self.v_max = float(dt), float(v_max)
        self.D = len(disk_steps(config))
        max_iter = min(config.max_iter, 200)
        if config.nlp_solver == "fatrop":
            x, params, cost, g, self.lbg, self.ubg, self.lbx, self.ubx, self.layout = build_staged_nlp(
                config, self.H, self.dt, self.v_max
            )
            options = {
                "structure_detection": "auto",
                "equality": [bool(e) for e in self.lbg == self.ubg],
                "print_time": False,
                "fatrop.print_level": 0,
                "fatrop.max_iter": max_iter,
                "fatrop.tol": 1e-4,
                "fatrop.mu_init": 1e-1,
            }
        else:
            x, params, cost, g, self.lbg, self.ubg, self.lbx, self.ubx = build_nlp(config, self.H, self.dt, self.v_max)
            self.layout = flat_layout(self.N, self.H, self.D)
            options = {
                "ipopt.print_level": 0,
                "print_time": False,
                "ipopt.sb": "yes",
                "ipopt.max_iter": max_iter,
                "ipopt.tol": 1e-5,
                "ipopt.acceptable_tol": 1e-3,
                "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-2,
            }
            if config.realtime:
                options["ipopt.max_cpu_time"] = config.time_limit * 5
        self.solver = ca.nlpsol("conformal_mpc", config.nlp_solver, {"x": x, "p": params, "f": cost, "g": g}, options)
        self._x_size = x.shape[0]
        self._lam_g = None

    def reset(self) -> None:
        """Forget the warm start (multipliers): a new episode must not depend on the previous one."""
        self._lam_g = None

    def solve(self, data: StepData, guess: np.ndarray | None = None) -> MPCResult:
        """``guess`` (N, 2) is a plan of positions to start from (default: the reference). With
        ``restarts``, a plan that still cuts into a disk within ``restart_steps`` steps is solved again
        from the reference and from standing still (with ``realtime``, while twice the slowest solve so far
        still fits in the time limit), and the plan of least exact cost is kept."""
        start = time.perf_counter()
        params = step_parameters(data)
        best, best_slacks, best_cost, best_duals = None, None, np.inf, None
        status, iterations, slowest = "unsolved", 0, 0.0
        for i, path in enumerate(start_plans(self.config, data, guess)):
            elapsed = time.perf_counter() - start
            if i > 0 and (
                best is not None
                and not cuts_near_disk(self.config, data, plan_positions(data, best))
                or self.config.realtime
                and elapsed + 2 * slowest > self.config.time_limit
            ):
                break  # the plan is clear, or another (cold, so slower) start would likely make the step late
            run_status, its, controls, slacks, duals = self._solve_from(path, params, data, warm_duals=i == 0)
            slowest = max(slowest, time.perf_counter() - start - elapsed)
            iterations += its
            status = run_status if best is None else status
            if controls is None:
                continue
            cost = plan_cost(self.config, data, controls)
            if cost < best_cost:
                best, best_slacks, best_cost, best_duals, status = controls, slacks, cost, duals, run_status
        elapsed = time.perf_counter() - start
        if best is None:
            return failed_result(status, iterations, elapsed, self.N, self.H)
        if self.config.realtime and elapsed > self.config.time_limit:
            return failed_result(f"late ({elapsed * 1e3:.1f} ms)", iterations, elapsed, self.N, self.H)
        self._lam_g = best_duals
        positions = plan_positions(data, best)
        slacks = np.where(data.active[:, None], np.maximum(best_slacks, 0.0), 0.0)
        return MPCResult(
            action=clip_speed(best[0], self.v_max),
            controls=best,
            positions=positions,
            slacks=slacks,
            violation=disk_violation(positions, data),
            status=status,
            ok=True,
            iterations=iterations,
            solve_time=elapsed,
        )

    def _solve_from(self, path: np.ndarray, params: np.ndarray, data: StepData, warm_duals: bool):
        """One NLP solve started from the controls that follow ``path``: (status, iterations,
        controls (N, 2) or None, slacks (H, D), constraint multipliers)."""
        controls0 = np.diff(np.vstack([data.position, path]), axis=0) / self.dt
        speed = np.linalg.norm(controls0, axis=1, keepdims=True)
        controls0 = controls0 * np.minimum(1.0, self.v_max / np.maximum(speed, 1e-12))
        x0 = np.zeros(self._x_size)  # slacks start at zero
        x0[self.layout.controls] = controls0
        if self.layout.states is not None:
            positions = data.position + self.dt * np.vstack([np.zeros(2), np.cumsum(controls0, axis=0)])
            x0[self.layout.states] = np.hstack([positions, np.vstack([data.velocity, controls0])])
        kwargs = {"x0": x0, "p": params, "lbg": self.lbg, "ubg": self.ubg, "lbx": self.lbx, "ubx": self.ubx}
        if warm_duals and self._lam_g is not None and self.config.nlp_solver == "ipopt":
            kwargs["lam_g0"] = self._lam_g
        try:
            solution = self.solver(**kwargs)
        except RuntimeError as err:  # the solver raising inside CasADi: report, never crash an episode
            return f"error: {err}", 0, None, None, None
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", 0))
        z = np.asarray(solution["x"]).ravel()
        if status not in ACCEPTED and not stats.get("success", False) or not np.all(np.isfinite(z)):
            return status, iterations, None, None, None
        return (
            status,
            iterations,
            z[self.layout.controls],
            z[self.layout.slacks],
            np.asarray(solution["lam_g"]).ravel(),
        )
