"""The nonlinear MPC: the plan problem, solved by fatrop or IPOPT, warm starts also by SQP.

The solver is built once per board (two instances: one for cold starts, one
for warm starts: the same interior-point solver with a small initial barrier
parameter, or with ``NmpcConfig.warm_solver = "sqp"`` CasADi's sqpmethod with
a Gauss-Newton Hessian and hpipm, see :func:`_sqp`); every
solve passes the state, the obstacles and the reference as parameters. With
``NmpcConfig.compiled`` the problem's functions run as compiled C
(:mod:`labeler.compiled`), else on CasADi's virtual machine; the numbers are
the same. A warm
start takes the previous solution's primal and dual values, shifted by the
stages elapsed since.

With ``warm_solver = "sqp"`` a plan may take several tries, in this order
(its status names each one when it took more than one): the SQP from the
warm start, or with ``cold_by_sqp`` from the cold guess; further single
steps while that ended a small step short of feasible
(``sqp_feasibility_steps``); with ``sqp_rescue``, ``solver`` from the point
where a failed SQP stopped; for a cold start, ``solver`` from the cold guess.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from common.dynamics import PlateModel
from common.geometry import BoardGeometry
from common.layout import Layout
from labeler import compiled, kernels
from labeler.buffered import Buffered
from labeler.config import NLP_SOLVERS, WARM_SOLVERS, NmpcConfig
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
        if c.warm_solver not in WARM_SOLVERS:
            raise ValueError(f"nmpc: unknown warm_solver {c.warm_solver!r}; choose one of {WARM_SOLVERS}")
        kernels.use(c.blasfeo)  # before CasADi loads hpipm and fatrop, which take the first BLASFEO loaded
        self.dt = dt
        self.problem = PlanProblem(layout, model, c, dt=dt)
        self.scenes = SceneBuilder(geometry or BoardGeometry(layout), n_holes=c.n_holes, n_walls_h=c.n_walls_h, n_walls_v=c.n_walls_v,
                                   corner_speed=c.corner_speed, corner_ramp_m=c.corner_ramp_m,
                                   corner_ramp_after_m=c.corner_ramp_after_m)
        t0 = time.perf_counter()
        self._cold = _build(self.problem, c, warm=False)
        self._warm = _build(self.problem, c, warm=True)
        flags = tuple(c.compile_flags.split())
        self.library = compiled.library(self._cold, flags=flags) if c.compiled else None
        """The compiled library of the plan's functions, or None (CasADi's virtual machine evaluates them)."""
        sqp = c.warm_solver == "sqp"
        warm_library = compiled.library(self._warm, flags=flags) if self.library is not None and sqp else self.library
        if self.library is not None and warm_library is not None:
            self._cold = _build(self.problem, c, warm=False, source=self.library)
            self._warm = _build(self.problem, c, warm=True, source=warm_library)
        else:
            self.library = None
        self._calls = {False: _Call(self._cold, self.problem, c.solver), True: _Call(self._warm, self.problem, c.warm_solver)}
        self._rescue = None
        """The cold solver with the warm start's settings, going on from where a failed ``sqp`` solve stopped."""
        if sqp and c.sqp_rescue:
            self._rescue = _Call(_build(self.problem, c, warm=True, source=self.library, name=c.solver), self.problem,
                                 f"{c.solver} from there")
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
        sqp = c.warm_solver == "sqp"
        t0, c0 = time.perf_counter(), time.thread_time()
        tries: list[_Try] = []
        cold = pb.cold_guess(state, scene) if previous is None else None
        if previous is not None:
            w0, lam_x0, lam_g0 = pb.shift(previous.primal, previous.lam_x, previous.lam_g, shift)
            w0 = w0.copy()
            w0[: len(state)] = state
            tries.append(self._run(self._calls[True], p, w0, lam_x0, lam_g0, sqp=sqp))
        elif c.cold_by_sqp:
            tries.append(self._run(self._calls[True], p, cold, None, None, sqp=True))
        if sqp and tries and not tries[-1].success and self._rescue is not None:
            tries.append(self._run(self._rescue, p, tries[-1].w, None, None, sqp=False))
        if cold is not None and not (tries and tries[-1].success):
            tries.append(self._run(self._calls[False], p, cold, None, None, sqp=False))
        last = tries[-1]
        w, lam_x, lam_g, stats = last.w, last.lam_x, last.lam_g, last.stats
        if len(tries) > 1:
            stats = dict(stats, return_status="; ".join(f"{t.name}: {t.stats.get('return_status')}" for t in tries))
        solve_ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        states, commands = pb.on_periods(*pb.unpack(w)[:2])
        success, status = judge(stats, w, cpu_ms, c.time_limit_s)
        return Plan(
            success=success,
            status=status,
            iterations=sum(t.steps for t in tries),
            solve_ms=solve_ms,
            warm=previous is not None,
            states=states,
            commands=commands,
            scene=scene,
            primal=w,
            lam_x=lam_x,
            lam_g=lam_g,
        )


    def _run(self, call: "_Call", p: np.ndarray, w0: np.ndarray, lam_x0, lam_g0, *, sqp: bool) -> "_Try":
        """One solve by ``call``; an ``sqp`` one judged by :func:`_sqp_verdict`, with up to
        ``sqp_feasibility_steps`` further steps when it ended infeasible."""
        w, lam_x, lam_g, stats = call(p, w0, lam_x0, lam_g0)
        steps = iterations(stats)
        if sqp:
            stats = _sqp_verdict(stats, call.violation(), self.config)
            for _ in range(self.config.sqp_feasibility_steps):
                if stats["success"] or not str(stats["return_status"]).startswith(SQP_INFEASIBLE):
                    break
                w, lam_x, lam_g, stats = call(p, w, lam_x, lam_g)  # one more step from where it ended
                steps += iterations(stats)
                stats = _sqp_verdict(stats, call.violation(), self.config)
        return _Try(w, lam_x, lam_g, stats, steps, call.name)


class _Try(NamedTuple):
    """One solver's attempt within a plan."""

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    stats: dict
    steps: int
    """Its iterations (SQP steps)."""
    name: str
    """Which solver made it (in the status of a plan that took several)."""

    @property
    def success(self) -> bool:
        return bool(self.stats.get("success", False))


class _Call:
    """One solver of the plan, called through its function buffer (:mod:`labeler.buffered`), the bounds set once."""

    def __init__(self, solver: ca.Function, problem: PlanProblem, name: str):
        self.solver = solver
        self.name = name
        """What the plan's status calls it."""
        self._call = Buffered(solver, lbx=problem.lbx, ubx=problem.ubx, lbg=problem.lbg, ubg=problem.ubg)

    def __call__(self, p: np.ndarray, x0: np.ndarray, lam_x0: np.ndarray | None, lam_g0: np.ndarray | None):
        """(primal, lam_x, lam_g, stats) of one solve from ``x0`` (and the multipliers; None: zeros)."""
        out = self._call(p=p, x0=x0, lam_x0=0.0 if lam_x0 is None else lam_x0, lam_g0=0.0 if lam_g0 is None else lam_g0)
        return out["x"].copy(), out["lam_x"].copy(), out["lam_g"].copy(), self._call.stats()

    def violation(self) -> float:
        """The largest bound or constraint violation of the last solve's point."""
        x, g, i = self._call.outputs["x"], self._call.outputs["g"], self._call.inputs
        worst = max(np.max(i["lbx"] - x), np.max(x - i["ubx"]), np.max(i["lbg"] - g), np.max(g - i["ubg"]))
        return max(float(worst), 0.0) if np.isfinite(worst) else float("inf")


SQP_CONVERGED = "Search_Direction_Becomes_Too_Small"
"""sqpmethod's status when its last step was within ``min_step_size`` (its own KKT test is off: see :func:`_sqp`)."""
SQP_INFEASIBLE = "infeasible after the last step"
"""The start of an ``sqp`` solve's status when its last step was small but its point not feasible (:func:`_sqp_verdict`)."""


def _sqp_verdict(stats: dict, violation: float, c: NmpcConfig) -> dict:
    """``stats`` of an ``sqp`` solve with success as this module defines it: the last step within
    ``sqp_step_tol`` (sqpmethod reports that as not converged) and the point feasible within
    ``sqp_feasibility_tol`` (sqpmethod carries on past a QP that failed)."""
    status = str(stats.get("return_status", "unknown"))
    if status != SQP_CONVERGED:
        return dict(stats, success=False)
    if not violation <= c.sqp_feasibility_tol:
        return dict(stats, success=False, return_status=f"{SQP_INFEASIBLE} (violation {violation:.2g})")
    return dict(stats, success=True, return_status="converged")


def _build(problem: PlanProblem, c: NmpcConfig, *, warm: bool, source: Path | None = None, name: str | None = None) -> ca.Function:
    """The solver of ``problem`` (cold or warm: ``solver`` or ``warm_solver``, or ``name`` with the warm settings),
    its functions from the compiled library ``source`` if given."""
    nlp = str(source) if source is not None else problem.nlp
    common = {"print_time": False, "error_on_fail": False, "calc_lam_p": False}
    if source is None:
        common["expand"] = True
    name = name or (c.warm_solver if warm else c.solver)
    if name == "sqp":
        return _sqp(problem, c, nlp, common, source)
    if name == "fatrop":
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


def _sqp(problem: PlanProblem, c: NmpcConfig, nlp, common: dict, source: Path | None) -> ca.Function:
    """CasADi's sqpmethod on the structured problem: a Gauss-Newton Hessian (:attr:`PlanProblem.gauss_newton`),
    each QP solved by hpipm, ending when a step moves no variable by more than ``sqp_step_tol``. Its KKT test
    is off (``tol_pr`` and ``tol_du`` 0): that test would end at once at a start that is already feasible, and
    hpipm's bound multipliers leave its dual residual far from 0 at the solution."""
    s = problem.structure
    qp = {"N": s.N, "nx": s.nx, "nu": s.nu, "ng": s.ng, "error_on_fail": False, "hpipm": {"mode": "speed_abs", "mu0": c.sqp_qp_mu0}}
    hess = ca.external("nlp_hess_l", str(source)) if source is not None else problem.gauss_newton
    opts = dict(common, qpsol="hpipm", qpsol_options=qp, hess_lag=hess, max_iter=c.sqp_max_iter,
                min_step_size=c.sqp_step_tol, tol_pr=0.0, tol_du=0.0, max_iter_ls=c.sqp_line_search,
                print_header=False, print_iteration=c.print_level > 0, print_status=c.print_level > 0)
    return ca.nlpsol("nmpc_sqp", "sqpmethod", nlp, opts)
