"""The nonlinear MPC: the plan problem, solved by fatrop or IPOPT.

The solver is built once per board (two instances of it: one tuned for cold
starts, one for warm starts with a small initial barrier parameter); every
solve passes the state, the obstacles and the reference as parameters. With
``NmpcConfig.compiled`` the problem's functions run as compiled C
(:mod:`labeler.compiled`), else on CasADi's virtual machine; the numbers are
the same. A warm
start takes the previous solution's primal and dual values, shifted by the
stages elapsed since.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from common.dynamics import PlateModel
from common.geometry import BoardGeometry
from common.layout import Layout
from labeler import compiled
from labeler.config import NLP_SOLVERS, NmpcConfig
from labeler.problem import PlanProblem
from labeler.result import SolveResult, iterations, judge
from labeler.scene import Scene, SceneBuilder

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False, kw_only=True)
class Plan(SolveResult):
    """One solve of the nonlinear MPC."""

    warm: bool
    """Whether it started from a previous solution."""
    states: np.ndarray
    """(P+1, 6) planned states, one per control period of the P the plan spans, the first being the given state."""
    commands: np.ndarray
    """(P, 2) planned tilt-rate commands, one per control period."""
    scene: Scene
    primal: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray


class NonlinearMpc:
    """Plans toward the waypoint ``lookahead`` ahead, clear of holes and walls."""

    def __init__(self, layout: Layout, model: PlateModel, config: NmpcConfig | None = None, *, dt: float,
                 geometry: BoardGeometry | None = None):
        self.config = c = config or NmpcConfig()
        if c.solver not in NLP_SOLVERS:
            raise ValueError(f"nmpc: unknown solver {c.solver!r}; choose one of {NLP_SOLVERS}")
        self.dt = dt
        self.problem = PlanProblem(layout, model, c, dt=dt)
        self.scenes = SceneBuilder(geometry or BoardGeometry(layout), n_holes=c.n_holes, n_walls_h=c.n_walls_h, n_walls_v=c.n_walls_v)
        t0 = time.perf_counter()
        self._cold = _build(self.problem, c, warm=False)
        self._warm = _build(self.problem, c, warm=True)
        self.library = compiled.library(self._cold, flags=tuple(c.compile_flags.split())) if c.compiled else None
        """The compiled library of the plan's functions, or None (CasADi's virtual machine evaluates them)."""
        if self.library is not None:
            self._cold = _build(self.problem, c, warm=False, source=self.library)
            self._warm = _build(self.problem, c, warm=True, source=self.library)
        self._calls = {False: _Call(self._cold, self.problem), True: _Call(self._warm, self.problem)}
        log.info("nmpc: built %s solvers for %s in %.1f s (%s)", c.solver, layout.name, time.perf_counter() - t0,
                 "compiled" if self.library else "virtual machine")

    def scene(self, state: np.ndarray, waypoint: int) -> Scene:
        c = self.config
        return self.scenes.scene(state[:2], waypoint, lookahead=c.lookahead_waypoints, speed=c.reference_speed, dt=self.dt,
                                 stages=c.horizon, periods=self.problem.boundaries,
                                 along_reference=c.obstacles_along_reference)

    def solve(self, state: np.ndarray, waypoint: int, *, previous: Plan | None = None, shift: int = 1) -> Plan:
        """Plan from ``state``; warm-started from ``previous`` (``shift`` stages ago) if given."""
        pb, c = self.problem, self.config
        scene = self.scene(state, waypoint)
        p = pb.parameters(state, scene)
        if previous is not None:
            w0, lam_x0, lam_g0 = pb.shift(previous.primal, previous.lam_x, previous.lam_g, shift)
            w0 = w0.copy()
            w0[: len(state)] = state
            call = self._calls[True]
        else:
            w0, lam_x0, lam_g0 = pb.cold_guess(state, scene), None, None
            call = self._calls[False]
        t0, c0 = time.perf_counter(), time.thread_time()
        w, lam_x, lam_g, stats = call(p, w0, lam_x0, lam_g0)
        solve_ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        states, commands = pb.on_periods(*pb.unpack(w)[:2])
        success, status = judge(stats, w, cpu_ms, c.time_limit_s)
        return Plan(
            success=success,
            status=status,
            iterations=iterations(stats),
            solve_ms=solve_ms,
            warm=previous is not None,
            states=states,
            commands=commands,
            scene=scene,
            primal=w,
            lam_x=lam_x,
            lam_g=lam_g,
        )


class _Call:
    """One solver of the plan, called through CasADi's function buffer: the inputs and outputs are numpy
    arrays that the solver reads and writes in place (the keyword call converts each to a CasADi matrix and
    back, about 1 ms a solve for this problem's 10 vectors); the bounds are set once."""

    def __init__(self, solver: ca.Function, problem: PlanProblem):
        self.solver = solver
        self._in = {name: np.zeros(solver.sparsity_in(i).nnz()) for i, name in enumerate(solver.name_in())}
        self._out = {name: np.zeros(solver.sparsity_out(i).nnz()) for i, name in enumerate(solver.name_out())}
        for name, value in (("lbx", problem.lbx), ("ubx", problem.ubx), ("lbg", problem.lbg), ("ubg", problem.ubg)):
            self._in[name][:] = value
        self._buffer, self._eval = solver.buffer()
        for i, name in enumerate(solver.name_in()):
            self._buffer.set_arg(i, memoryview(self._in[name]))
        for i, name in enumerate(solver.name_out()):
            self._buffer.set_res(i, memoryview(self._out[name]))

    def __call__(self, p: np.ndarray, x0: np.ndarray, lam_x0: np.ndarray | None, lam_g0: np.ndarray | None):
        """(primal, lam_x, lam_g, stats) of one solve from ``x0`` (and the multipliers; None: zeros)."""
        self._in["p"][:] = p
        self._in["x0"][:] = x0
        self._in["lam_x0"][:] = 0.0 if lam_x0 is None else lam_x0
        self._in["lam_g0"][:] = 0.0 if lam_g0 is None else lam_g0
        self._eval()
        out = self._out
        return out["x"].copy(), out["lam_x"].copy(), out["lam_g"].copy(), self._buffer.stats()


def _build(problem: PlanProblem, c: NmpcConfig, *, warm: bool, source: Path | None = None) -> ca.Function:
    """The solver of ``problem``, its functions from the compiled library ``source`` if given."""
    nlp = str(source) if source is not None else problem.nlp
    common = {"print_time": False, "error_on_fail": False, "calc_lam_p": False}
    if source is None:
        common["expand"] = True
    if c.solver == "fatrop":
        s = problem.structure
        inner = {"print_level": c.print_level, "max_iter": c.max_iter, "tol": c.tol}
        if warm:
            inner.update(mu_init=c.warm_mu_init, bound_push=c.warm_bound_push, bound_frac=c.warm_bound_push)
        opts = dict(common, structure_detection="manual", N=s.N, nx=s.nx, nu=s.nu, ng=s.ng, equality=problem.equality, fatrop=inner)
        return ca.nlpsol("nmpc", "fatrop", nlp, opts)
    inner = {"print_level": 0, "max_iter": c.max_iter, "tol": c.tol, "sb": "yes"}
    if warm:
        inner.update(
            warm_start_init_point="yes",
            mu_init=c.warm_mu_init,
            warm_start_bound_push=c.warm_bound_push,
            warm_start_bound_frac=c.warm_bound_push,
            warm_start_mult_bound_push=c.warm_bound_push,
        )
    return ca.nlpsol("nmpc", "ipopt", nlp, dict(common, ipopt=inner))
