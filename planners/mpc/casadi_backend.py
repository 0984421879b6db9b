"""CasADi back end: the exact disk constraints, one NLP built once with parameters, IPOPT warm-started
from the shifted previous solution.

Decision variables: controls U (2 x N) and slacks S (H x N); positions follow from the dynamics.
Parameters: robot position and velocity, reference, disk centres (2 x H D), clearances (H x D). An
unobserved human gets clearance 0, which the constraint ``sqrt(|p - c|^2 + eps) + s >= clearance``
always meets.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .problem import (
    MPCConfig,
    MPCResult,
    StepData,
    clip_speed,
    disk_steps,
    disk_violation,
    failed_result,
    slack_weights,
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
    p0 = ca.SX.sym("p0", 2)
    v0 = ca.SX.sym("v0", 2)
    ref = ca.SX.sym("ref", 2, N)
    centres = ca.SX.sym("centres", 2, H * D)
    clearance = ca.SX.sym("clearance", H, D)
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
    params = ca.vertcat(p0, v0, ca.vec(ref), ca.vec(centres), ca.vec(clearance))
    lbx = np.concatenate([np.full(2 * N, -v_max), np.zeros(H * D)])
    ubx = np.concatenate([np.full(2 * N, v_max), np.full(H * D, np.inf)])
    return x, params, cost, ca.vertcat(*g), np.array(lbg, float), np.array(ubg, float), lbx, ubx


def step_parameters(data: StepData) -> np.ndarray:
    """The parameter vector of :func:`build_nlp` for one step (column-major, as ca.vec orders it)."""
    H, D = data.clearance.shape
    centres = data.centers.reshape(H * D, 2).T  # column h * D + j
    clearance = np.where(data.active[:, None], data.clearance, 0.0)
    return np.concatenate([data.position, data.velocity, data.reference.ravel(), centres.ravel(order="F"),
                           clearance.ravel(order="F")])


class CasadiMPC:
    """Built once for H human slots; call :meth:`solve` every step."""

    def __init__(self, config: MPCConfig, num_humans: int, dt: float, v_max: float):
        self.config, self.H, self.N = config, int(num_humans), config.horizon
        self.dt, self.v_max = float(dt), float(v_max)
        self.D = len(disk_steps(config))
        x, params, cost, g, self.lbg, self.ubg, self.lbx, self.ubx = build_nlp(config, self.H, self.dt, self.v_max)
        nlp = {"x": x, "p": params, "f": cost, "g": g}
        options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                   "ipopt.max_iter": min(config.max_iter, 200), "ipopt.tol": 1e-5, "ipopt.acceptable_tol": 1e-3,
                   "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-2,
                   "ipopt.max_cpu_time": config.time_limit * 5}
        self.solver = ca.nlpsol("conformal_mpc", "ipopt", nlp, options)
        self._lam_g = None

    def solve(self, data: StepData, guess: np.ndarray | None = None) -> MPCResult:
        """``guess`` (N, 2) is a plan of positions to start from (default: the reference)."""
        start = time.perf_counter()
        path = data.reference if guess is None else guess
        controls0 = np.diff(np.vstack([data.position, path]), axis=0) / self.dt
        speed = np.linalg.norm(controls0, axis=1, keepdims=True)
        controls0 = controls0 * np.minimum(1.0, self.v_max / np.maximum(speed, 1e-12))
        x0 = np.concatenate([controls0.ravel(), np.zeros(self.H * self.D)])
        kwargs = {"x0": x0, "p": step_parameters(data), "lbg": self.lbg, "ubg": self.ubg, "lbx": self.lbx,
                  "ubx": self.ubx}
        if self._lam_g is not None:
            kwargs["lam_g0"] = self._lam_g
        try:
            solution = self.solver(**kwargs)
        except RuntimeError as err:  # IPOPT raising inside CasADi: report, never crash an episode
            return failed_result(f"error: {err}", 0, time.perf_counter() - start, self.N, self.H)
        stats = self.solver.stats()
        elapsed = time.perf_counter() - start
        status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", 0))
        z = np.asarray(solution["x"]).ravel()
        if status not in ACCEPTED:
            return failed_result(status, iterations, elapsed, self.N, self.H)
        if elapsed > self.config.time_limit:
            return failed_result(f"late ({elapsed * 1e3:.1f} ms)", iterations, elapsed, self.N, self.H)
        self._lam_g = np.asarray(solution["lam_g"]).ravel()
        controls = z[: 2 * self.N].reshape(self.N, 2)
        positions = data.position + np.cumsum(controls, axis=0) * self.dt
        action = clip_speed(controls[0], self.v_max)
        return MPCResult(action=action, controls=controls, positions=positions,
                         slacks=disk_violation(positions, data), status=status, ok=True, iterations=iterations,
                         solve_time=elapsed)
