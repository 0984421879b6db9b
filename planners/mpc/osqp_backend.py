"""OSQP back end: sequential QP with the disks linearised around the shifted previous plan.

The QP is set up once with a fixed sparsity pattern (every human slot has its rows, switched off by an
infinite bound while unobserved); each step only updates values (``q``, ``A``'s disk rows, ``l``) and
solves, warm-started. Positions are eliminated: ``p = p_0 + L u`` with L block lower-triangular, so the
decision vector is ``z = [u_0 .. u_{N-1}, s_{1,1} .. s_{H,D}]`` (one slack per disk).

Disk h at step k, linearised at a point q with unit normal ``n = (q - c) / |q - c|``, becomes the
half-plane ``n . (p_k - c) >= R - s``: the tangent to the disk nearest to q, which lies outside the disk,
so a plan feasible for the QP keeps out of the real disks. Speed is bounded by a regular polygon
inscribed in the speed circle.
"""

from __future__ import annotations

import time

import numpy as np
import osqp
import scipy.sparse as sp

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

ACCEPTED = ("solved", "solved inaccurate")


class OSQPMPC:
    """Set up once for H human slots; call :meth:`solve` every step."""

    def __init__(self, config: MPCConfig, num_humans: int, dt: float, v_max: float):
        self.config, self.H, self.dt, self.v_max = config, int(num_humans), float(dt), float(v_max)
        N, H = config.horizon, self.H
        self.N = N
        self.steps = disk_steps(config)
        self.D = len(self.steps)
        self.nu, self.ns = 2 * N, H * self.D
        self.n = self.nu + self.ns
        self.L = np.kron(np.tril(np.ones((N, N))), np.eye(2)) * self.dt  # p = p0 + L u
        self._build_cost()
        self._build_constraints()
        self._solver = None
        self.reset()

    def reset(self) -> None:
        """Set the QP up afresh, forgetting the warm start (iterates, adapted step size): an episode
        must not depend on which episodes this solver served before."""
        if self.config.solver != "osqp":
            return
        config = self.config
        self._solver = osqp.OSQP()
        # copies: OSQP keeps and overwrites the arrays it is given, and its data scaling is computed here,
        # so a solver set up from mutated data would round differently from a fresh one
        self._solver.setup(
            self.P.copy(),
            self._q0.copy(),
            self.A.copy(),
            self._l0.copy(),
            self._u0.copy(),
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=1e-3,
            eps_rel=1e-3,
            max_iter=config.max_iter,
            time_limit=config.time_limit if config.realtime else 1e10,
            adaptive_rho=True,
            check_termination=10,
        )

    # ---------------------------------------------------------------- structure, built once
    def _build_cost(self) -> None:
        c, N = self.config, self.N
        w = np.repeat(step_weights(c), 2)
        diff = np.eye(2 * N) - np.eye(2 * N, k=-2)  # u_k - u_{k-1}
        self.diff = diff
        Puu = 2 * (self.L.T @ (w[:, None] * self.L)) + 2 * c.w_effort * np.eye(2 * N) + 2 * c.w_smooth * diff.T @ diff
        self.slack_scale = np.tile(slack_weights(c), self.H)  # slack of disk j of human h sits at h * D + j
        Pss = sp.diags(2 * c.w_slack_l2 * self.slack_scale)
        self.P = sp.block_diag([sp.csc_matrix(np.triu(Puu)), Pss], format="csc")
        self.w = w
        self._q0 = np.zeros(self.n)

    def _build_constraints(self) -> None:
        N, H, D, sides = self.N, self.H, self.D, self.config.polygon_sides
        rows, cols, vals = [], [], []
        # disks: row h * D + j (disk j constrains p_k, k = steps[j]) holds n_x dt, n_y dt on u_0..u_{k-1}
        # and 1 on its slack
        self._disk_entries = []  # (human, disk, coordinate) of every u entry, in construction order
        row_lengths = []
        for h in range(H):
            for j in range(D):
                r = h * D + j
                k = int(self.steps[j])
                for i in range(k):
                    for axis in (0, 1):
                        rows.append(r), cols.append(2 * i + axis), vals.append(1.0)
                        self._disk_entries.append((h, j, axis))
                rows.append(r), cols.append(self.nu + r), vals.append(1.0)
                row_lengths.append(2 * k + 1)
        n_disk_u = len(self._disk_entries)
        first = H * D
        angles = 2 * np.pi * np.arange(sides) / sides
        normals = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        for k in range(N):
            for i in range(sides):
                r = first + k * sides + i
                rows += [r, r]
                cols += [2 * k, 2 * k + 1]
                vals += [normals[i, 0], normals[i, 1]]
        first_slack = first + N * sides
        for i in range(self.ns):
            rows.append(first_slack + i), cols.append(self.nu + i), vals.append(1.0)
        self.m = first_slack + self.ns
        # tag each entry with its position so the CSC data order can be mapped back
        tags = np.arange(1, len(vals) + 1, dtype=np.float64)
        tagged = sp.csc_matrix((tags, (rows, cols)), shape=(self.m, self.n))
        self._csc_from_entry = tagged.data.astype(np.int64) - 1  # CSC slot -> construction entry
        self._values = np.array(vals)
        entries = np.array(self._disk_entries)
        row_start = np.cumsum([0] + row_lengths)[:-1]
        # index of each disk u entry within _values, in construction order
        self._disk_u_index = np.array(
            [
                row_start[h * D + j] + 2 * i + axis
                for h in range(H)
                for j in range(D)
                for i in range(int(self.steps[j]))
                for axis in (0, 1)
            ]
        )
        self._disk_h, self._disk_k, self._disk_axis = entries[:, 0], entries[:, 1], entries[:, 2]
        assert len(self._disk_u_index) == n_disk_u
        self.A = sp.csc_matrix(
            (self._values[self._csc_from_entry], tagged.indices, tagged.indptr), shape=(self.m, self.n)
        )
        speed_bound = self.v_max * np.cos(np.pi / sides)
        self._l0 = np.concatenate([np.full(H * D, -np.inf), np.full(N * sides, -np.inf), np.zeros(self.ns)])
        self._u0 = np.concatenate([np.full(H * D, np.inf), np.full(N * sides, speed_bound), np.full(self.ns, np.inf)])

    # ---------------------------------------------------------------- per step
    def _linearise(self, data: StepData, around: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normals (H, D, 2) of the disks' tangents nearest to the plan ``around`` (N, 2), and the lower
        bounds of the rows."""
        offset = around[self.steps - 1][None] - data.centers
        dist = np.linalg.norm(offset, axis=-1, keepdims=True)
        fallback = data.position[None, None] - data.centers  # coincident point: push away from the robot side
        fallback_dist = np.linalg.norm(fallback, axis=-1, keepdims=True)
        normal = np.where(
            dist > 1e-6,
            offset / np.maximum(dist, 1e-12),
            np.where(fallback_dist > 1e-6, fallback / np.maximum(fallback_dist, 1e-12), [1.0, 0.0]),
        )
        lower = data.clearance + np.sum(normal * (data.centers - data.position), axis=-1)
        lower = np.where(data.active[:, None], lower, -np.inf)
        return normal, lower

    def qp(self, data: StepData, around: np.ndarray) -> dict:
        """The QP (P upper triangle, q, A's values, l, u) linearised around ``around``; for tests and other solvers."""
        c = self.config
        normal, lower = self._linearise(data, around)
        values = self._values.copy()
        values[self._disk_u_index] = normal[self._disk_h, self._disk_k, self._disk_axis] * self.dt
        p0 = np.tile(data.position, self.N)
        q = np.zeros(self.n)
        d = np.zeros(2 * self.N)
        d[:2] = data.velocity
        q[: self.nu] = 2 * self.L.T @ (self.w * (p0 - data.reference.ravel())) - 2 * c.w_smooth * self.diff.T @ d
        q[self.nu :] = c.w_slack_l1 * self.slack_scale
        l, u = self._l0.copy(), self._u0.copy()
        l[: self.H * self.D] = lower.ravel()
        return {"P": self.P, "q": q, "Ax": values[self._csc_from_entry], "l": l, "u": u}

    def constraint_matrix(self, qp: dict) -> sp.csc_matrix:
        """``A`` of a :meth:`qp` (only its values change from step to step, so the QP carries just those)."""
        return sp.csc_matrix((qp["Ax"], self.A.indices, self.A.indptr), shape=self.A.shape)

    def solve(self, data: StepData, guess: np.ndarray | None = None) -> MPCResult:
        """SQP from ``guess`` (N, 2), the plan to linearise around first (default: the reference), and,
        with ``restarts``, also from the reference and from standing still when the first plan still
        cuts into a disk; the plan of least exact cost wins."""
        start = time.perf_counter()
        starts = start_plans(self.config, data, guess)
        best, best_slacks, best_cost, status, iterations, best_start = None, None, np.inf, "unsolved", 0, 0
        for i, around in enumerate(starts):
            if i > 0 and best is not None and not cuts_near_disk(self.config, data, plan_positions(data, best)):
                break  # the first plan keeps clear of the near future: keep it
            # restarts get one linearisation pass; the winner is refined below if it came from one
            run_status, z, its = self._sqp(data, around, passes=None if i == 0 else 1)
            iterations += its
            status = run_status if best is None else status
            if run_status not in ACCEPTED or z is None or not np.all(np.isfinite(z)):
                continue
            controls = z[: self.nu].reshape(self.N, 2)
            cost = plan_cost(self.config, data, controls)
            if cost < best_cost:
                best, best_slacks, best_cost, status, best_start = controls, z[self.nu :], cost, run_status, i
        if best is not None and best_start > 0 and self.config.sqp_iterations > 1:
            around = plan_positions(data, best)
            run_status, z, its = self._sqp(data, around, passes=self.config.sqp_iterations - 1)
            iterations += its
            if run_status in ACCEPTED and z is not None and np.all(np.isfinite(z)):
                refined = z[: self.nu].reshape(self.N, 2)
                if plan_cost(self.config, data, refined) < best_cost:
                    best, best_slacks = refined, z[self.nu :]
        elapsed = time.perf_counter() - start
        if best is None:
            return failed_result(status, iterations, elapsed, self.N, self.H)
        controls = best
        positions = plan_positions(data, controls)
        if self.config.realtime and elapsed > self.config.time_limit:
            return failed_result(f"late ({elapsed * 1e3:.1f} ms)", iterations, elapsed, self.N, self.H)
        action = clip_speed(controls[0], self.v_max)
        slacks = np.where(data.active[:, None], np.maximum(best_slacks.reshape(self.H, self.D), 0.0), 0.0)
        return MPCResult(
            action=action,
            controls=controls,
            positions=positions,
            slacks=slacks,
            violation=disk_violation(positions, data),
            status=status,
            ok=True,
            iterations=iterations,
            solve_time=elapsed,
        )

    def _sqp(self, data: StepData, around: np.ndarray, passes: int | None = None) -> tuple[str, np.ndarray | None, int]:
        """``passes`` (default ``sqp_iterations``) QPs, each linearised around the previous one's plan."""
        z, z_guess, status, iterations = None, None, "unsolved", 0
        for _ in range(passes or self.config.sqp_iterations):
            qp = self.qp(data, around)
            status, z, its = self._solve_qp(qp, z_guess)
            iterations += its
            if status not in ACCEPTED:
                return status, None, iterations
            z_guess = z
            around = data.position + (self.L @ z[: self.nu]).reshape(self.N, 2)
        return status, z, iterations

    def _solve_qp(self, qp: dict, z_guess: np.ndarray | None) -> tuple[str, np.ndarray | None, int]:
        if self._solver is not None:
            self._solver.update(q=qp["q"], l=qp["l"], u=qp["u"], Ax=qp["Ax"])
            if z_guess is not None:
                self._solver.warm_start(x=z_guess)
            result = self._solver.solve(raise_error=False)
            return result.info.status, result.x, int(result.info.iter)
        import qpsolvers

        A = self.constraint_matrix(qp).tocsr()
        upper = np.isfinite(qp["u"])
        lower = np.isfinite(qp["l"])
        G = sp.vstack([A[upper], -A[lower]], format="csc")
        h = np.concatenate([qp["u"][upper], -qp["l"][lower]])
        P = qp["P"] + sp.triu(qp["P"], k=1).T
        try:
            x = qpsolvers.solve_qp(P.tocsc(), qp["q"], G, h, solver=self.config.solver)
        except qpsolvers.SolverError as err:  # the solver's own failure; anything else is our bug and raises
            return f"solver error: {err}", None, 0
        return ("solved", x, 0) if x is not None else ("failed", None, 0)
