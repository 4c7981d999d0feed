"""A condensed linear MPC on the linearised ball model, solved as a small QP.

The states are eliminated (``X = Phi x0 + Gamma U``), leaving the ``2 N``
commands as the only variables: a dense but tiny QP with the tilt limits as
linear rows and the rate limits as bounds. The Hessian and constraint matrix
do not depend on the state, so they are built once and handed to CasADi's
conic interface as sparse matrices (dense ones make each solve far slower).
The linear MPC fallback and the low-level tracker are both instances of it,
differing in horizon, weights and reference.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from common import dynamics
from common.dynamics import NU, NX, PlateModel
from labeler.buffered import Buffered
from labeler.config import QP_SOLVERS, QpConfig
from labeler.result import SolveResult, iterations, judge


@dataclass(frozen=True, eq=False, kw_only=True)
class QpResult(SolveResult):
    """One solve of a condensed linear MPC."""

    commands: np.ndarray
    """(N, 2) tilt-rate commands."""
    states: np.ndarray
    """(N + 1, 6) predicted states of the linear model."""


class CondensedMpc:
    """``min sum |x_k - x_ref_k|_Q^2 + |u_k - u_ref_k|_R^2`` under tilt and rate limits."""

    def __init__(self, model: PlateModel, config: QpConfig, *, dt: float):
        if config.solver not in QP_SOLVERS:
            raise ValueError(f"linear mpc: unknown QP solver {config.solver!r}; choose one of {QP_SOLVERS}")
        self.model, self.config, self.dt = model, config, dt
        c, N = config, config.horizon
        a, b = dynamics.linearized(model, c.linearization_speed)
        ad, bd = dynamics.discretize(a, b, dt)
        self.ad, self.bd = ad, bd
        phi = np.zeros((N, NX, NX))
        gamma = np.zeros((N, NX, N, NU))
        power = np.eye(NX)
        for k in range(N):
            power = ad @ power
            phi[k] = power
            for j in range(k + 1):
                gamma[k, :, j] = np.linalg.matrix_power(ad, k - j) @ bd
        self.phi = phi.reshape(N * NX, NX)
        self.gamma = gamma.reshape(N * NX, N * NU)
        q = np.array([c.weight_position / c.position_scale_m**2] * 2 + [c.weight_velocity / c.speed_scale**2] * 2 + [c.weight_tilt / c.tilt_scale_rad**2] * 2)
        qs = np.tile(q, (N, 1))
        qs[-1, :4] *= c.weight_terminal
        self.q = qs.reshape(-1)
        self.r = np.full(N * NU, c.weight_rate / c.rate_scale**2)
        hessian = self.gamma.T @ (self.q[:, None] * self.gamma) + np.diag(self.r)
        tilt_rows = np.array([k * NX + i for k in range(N) for i in (4, 5)])
        self.tilt_rows = tilt_rows
        a_tilt = self.gamma[tilt_rows]
        self.tilt_max = np.tile(model.tilt_max, N)
        self._h = ca.sparsify(ca.DM(hessian))
        self._a = ca.sparsify(ca.DM(a_tilt))
        self._ubx = np.full(N * NU, model.rate_max)
        opts: dict = {"error_on_fail": False}
        if c.solver == "qpoases":
            opts.update(printLevel="none", sparse=False)
        self.solver = ca.conic("condensed_mpc", c.solver, {"h": self._h.sparsity(), "a": self._a.sparsity()}, opts)
        self._call = Buffered(self.solver, h=np.array(self._h.nonzeros()), a=np.array(self._a.nonzeros()),
                              lbx=-self._ubx, ubx=self._ubx)

    def solve(self, state: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> QpResult:
        """Commands from ``state`` tracking (N, 6) ``x_ref`` (and (N, 2) ``u_ref``) over stages 1..N."""
        N = self.config.horizon
        x0 = np.asarray(state, dtype=float).copy()
        x0[4:6] = np.clip(x0[4:6], -self.model.tilt_max, self.model.tilt_max)
        free = self.phi @ x0
        grad = self.gamma.T @ (self.q * (free - np.asarray(x_ref, dtype=float).reshape(-1)))
        if u_ref is not None:
            grad -= self.r * np.asarray(u_ref, dtype=float).reshape(-1)
        tilt_free = free[self.tilt_rows]
        t0, c0 = time.perf_counter(), time.thread_time()
        out = self._call(g=grad, lba=-self.tilt_max - tilt_free, uba=self.tilt_max - tilt_free)
        solve_ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        stats = self._call.stats()
        u = out["x"].copy()
        success, status = judge(stats, u, cpu_ms, self.config.time_limit_s)
        states = np.concatenate([x0[None], (free + self.gamma @ u).reshape(N, NX)])
        return QpResult(success=success, status=status, iterations=iterations(stats), solve_ms=solve_ms,
                        commands=u.reshape(N, NU), states=states)
