"""The nonlinear plan as an optimal control problem (no solver here).

Multiple shooting over ``N`` stages of the shared ball model
(:mod:`common.dynamics`), each stage one step of :func:`discrete_step`: by
default one midpoint evaluation of the model (``integrator = "midpoint"``),
or RK4 (:func:`common.dynamics.casadi_step`). A stage lasts one control period
``dt``, or ``m = coarse_periods`` of them from stage ``coarse_after`` on (a
coarse tail: the same span in fewer stages; the command is held over the
stage, and its running cost counts ``m`` times, as ``m`` periods would). The
decision variables are ordered stage by stage as a structure-exploiting solver
wants them::

    w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]
    u_k = (u_alpha, u_beta, hole_slack_k, wall_slack_k)

and constraints ordered the same way: for each stage the dynamics
``x_{k+1} - F(x_k, u_k) = 0``, then the stage's own rows (the initial state at
stage 0; then the holes, walls and border at every stage below
``obstacle_stride_after`` and at every ``obstacle_stride``-th stage from there
to N, since the far part of a plan is replanned long before it is reached).

Obstacle rows are dimensionless and softened by the stage's slacks (``h_k``
for holes, ``w_k`` for walls and border, both ``>= 0``):

* hole: ``|p - c| / (r_hole + margin) - 1 + h_k >= 0``;
* wall, ``capsule`` (default): the smoothed distance to the wall segment over
  the ball radius plus half-thickness, ``d_smooth / reach - 1 + w_k >= 0``;
  ``superellipse``: ``((dx / a)^q + (dy / b)^q)^(1/q) - 1 + w_k >= 0`` around
  the wall grown by ``reach``;
* border: ``(half_extent - r_ball - |p|) / 1 cm + w_k >= 0``.

The slacks cost linearly and quadratically, holes (where the ball is lost)
much more than walls (where it bounces), so the plan keeps clear whenever it
can and a perturbed state (already too close, or too fast to stop) still has
a plan. Tilt and tilt rate are hard bounds; the initial state is not bounded,
since measured tilts may sit slightly beyond the limits.

All board-specific numbers that change from state to state (initial state,
obstacles, reference) are parameters, so one build serves a whole board.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from common import dynamics
from common.dynamics import NU, NX, PlateModel
from common.layout import Layout
from labeler.config import NmpcConfig
from labeler.scene import Scene

NS = 2
"""Slack variables per stage: one for the holes, one for the walls and border."""
BORDER_SCALE_M = 0.01


@dataclass(frozen=True)
class ParameterBlock:
    """One block of the parameter vector: ``items`` columns of ``rows`` numbers each."""

    name: str
    rows: int
    items: int

    @property
    def size(self) -> int:
        return self.rows * self.items


class Parameters:
    """The layout of the plan's parameter vector, the one place that packs and splits it.

    Each block is stored item by item (an (items, rows) numpy array flattened
    row-major), which is CasADi's column-major (rows, items) matrix.
    """

    def __init__(self, blocks: list[ParameterBlock]):
        self.blocks = blocks
        self.size = sum(b.size for b in blocks)

    def pack(self, **values: np.ndarray) -> np.ndarray:
        """The numeric vector from one (items, rows) array per block (a (rows,) vector for one item)."""
        if set(values) != {b.name for b in self.blocks}:
            raise ValueError(f"nmpc parameters: expected blocks {[b.name for b in self.blocks]}, got {sorted(values)}")
        parts = []
        for b in self.blocks:
            v = np.asarray(values[b.name], dtype=float)
            if v.size != b.size:
                raise ValueError(f"nmpc parameters: block {b.name} needs {b.items} x {b.rows} numbers, got shape {v.shape}")
            parts.append(v.reshape(-1))
        return np.concatenate(parts)

    def split(self, p) -> dict:
        """Symbolic (rows, items) matrices, one per block, of the CasADi vector ``p``."""
        out, i = {}, 0
        for b in self.blocks:
            out[b.name] = ca.reshape(p[i : i + b.size], b.rows, b.items)
            i += b.size
        return out


@dataclass(frozen=True)
class Structure:
    """Stage sizes, as a structure-exploiting solver (fatrop) is told them."""

    N: int
    nx: list[int]
    nu: list[int]
    ng: list[int]


class PlanProblem:
    """Cost, constraints, bounds and parameter layout of the nonlinear plan."""

    def __init__(self, layout: Layout, model: PlateModel, config: NmpcConfig, *, dt: float):
        self.config = config
        self.model = model
        self.layout = layout
        self.dt = dt
        c = config
        self.N = N = c.horizon
        self.n_obstacles = c.n_holes + c.n_walls_h + c.n_walls_v + 4
        self.params = Parameters([
            ParameterBlock("state", NX, 1),
            ParameterBlock("reference", 2, N + 1),
            ParameterBlock("holes", 2, c.n_holes),
            ParameterBlock("walls_h", 3, c.n_walls_h),
            ParameterBlock("walls_v", 3, c.n_walls_v),
        ])
        self.stage_width = NX + NU + NS
        self.n_w = N * self.stage_width + NX
        p = ca.SX.sym("p", self.params.size)
        blocks = self.params.split(p)
        x0, ref, holes, walls_h, walls_v = (blocks[k] for k in ("state", "reference", "holes", "walls_h", "walls_v"))
        w = ca.SX.sym("w", self.n_w)
        xs = [w[k * self.stage_width : k * self.stage_width + NX] for k in range(N + 1)]
        us = [w[k * self.stage_width + NX : k * self.stage_width + NX + NU] for k in range(N)]
        ss = [w[k * self.stage_width + NX + NU : (k + 1) * self.stage_width] for k in range(N)]
        self.stage_periods = np.array(c.stage_periods)
        self.boundaries = np.concatenate([[0], np.cumsum(self.stage_periods)])
        """Control periods from the plan's start to each stage boundary (N + 1 of them)."""
        steps = {m: discrete_step(model, dt * m, c.integrator) for m in set(c.stage_periods)}
        g, lbg, ubg, eq = [], [], [], []
        obstacle = self._obstacle_rows(holes, walls_h, walls_v)
        self.guarded = [self._guards(k) for k in range(N)]
        for k in range(N):
            g.append(xs[k + 1] - steps[c.stage_periods[k]](xs[k], us[k]))
            _extend(lbg, ubg, eq, NX, 0.0, 0.0, True)
            if k == 0:
                g.append(xs[0] - x0)
                _extend(lbg, ubg, eq, NX, 0.0, 0.0, True)
            if self.guarded[k]:
                g.append(obstacle(xs[k][:2]) + ca.vertcat(ca.repmat(ss[k][0], c.n_holes, 1), ca.repmat(ss[k][1], self.n_obstacles - c.n_holes, 1)))
                _extend(lbg, ubg, eq, self.n_obstacles, 0.0, np.inf, False)
        self.nlp = {"x": w, "p": p, "f": self._cost(xs, us, ss, ref), "g": ca.vertcat(*g)}
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", self.nlp["g"].shape[0])
        self.gauss_newton = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [ca.triu(lam_f * ca.hessian(self.nlp["f"], w)[0])],
                                        ["x", "p", "lam_f", "lam_g"], ["hess"])
        """The Lagrangian's Hessian without the constraints' curvature: the cost's own, constant (the cost is
        quadratic), as sqpmethod's ``hess_lag``."""
        self.lbg, self.ubg, self.equality = np.array(lbg), np.array(ubg), eq
        self.structure = Structure(
            N=N,
            nx=[NX] * (N + 1),
            nu=[NU + NS] * N + [0],
            ng=[NX * (k == 0) + self.n_obstacles * self.guarded[k] for k in range(N)] + [0],
        )
        self.lbx, self.ubx = self._bounds()
        self.rows = [NX + ng for ng in self.structure.ng[:N]]
        """Constraint rows of each stage below N (dynamics, initial state at stage 0, obstacles)."""
        self._constraints = ca.Function("plan_g", [w, p], [self.nlp["g"]])
        self._shifts: dict[int, tuple] = {}

    # -- formulation --------------------------------------------------------
    def _guards(self, k: int) -> bool:
        """Whether stage ``k`` has obstacle rows: all stages before ``obstacle_stride_after``, every
        ``obstacle_stride``-th one from there on."""
        c = self.config
        return k < c.obstacle_stride_after or (k - c.obstacle_stride_after) % max(c.obstacle_stride, 1) == 0

    def _obstacle_rows(self, holes, walls_h, walls_v):
        c, lay = self.config, self.layout
        radius = lay.hole_radius + c.hole_margin_m
        reach = lay.ball_radius + lay.wall_half_thickness + c.wall_margin_m
        q = c.wall_exponent
        limit = lay.centre_limit
        capsule = c.wall_shape == "capsule"
        if c.wall_shape not in ("capsule", "superellipse"):
            raise ValueError(f"nmpc: unknown wall_shape {c.wall_shape!r}; choose capsule or superellipse")

        def rows(pos):
            out = []
            for j in range(c.n_holes):
                d = pos - holes[:, j]
                out.append(ca.sqrt(ca.sumsqr(d) + 1e-12) / radius - 1.0)
            # A wall is a box with flat ends; the capsule is inscribed in it (its
            # segment shortened by the half-thickness at each end), so it meets
            # the box's sides and ends and rounds only the corners.
            h = lay.wall_half_thickness
            for j in range(c.n_walls_h):
                x0, x1, y = walls_h[0, j], walls_h[1, j], walls_h[2, j]
                dx, dy, half = pos[0] - (x0 + x1) / 2, pos[1] - y, ca.fmax((x1 - x0) / 2 - h, 0.0)
                out.append(_capsule(dx, dy, half, reach) if capsule else _superellipse(dx, dy, half + reach, reach, q))
            for j in range(c.n_walls_v):
                y0, y1, x = walls_v[0, j], walls_v[1, j], walls_v[2, j]
                dx, dy, half = pos[0] - x, pos[1] - (y0 + y1) / 2, ca.fmax((y1 - y0) / 2 - h, 0.0)
                out.append(_capsule(dy, dx, half, reach) if capsule else _superellipse(dx, dy, reach, half + reach, q))
            for axis in range(2):
                out.append((limit[axis] - pos[axis]) / BORDER_SCALE_M)
                out.append((limit[axis] + pos[axis]) / BORDER_SCALE_M)
            return ca.vertcat(*out)

        return rows

    def _cost(self, xs, us, ss, ref):
        c = self.config
        f = 0
        for k in range(self.N):
            m = c.stage_periods[k]
            v_ref = (ref[:, k + 1] - ref[:, k]) / (self.dt * m)
            for term in (
                c.weight_position * ca.sumsqr(xs[k][:2] - ref[:, k]) / c.position_scale_m**2,
                c.weight_velocity * ca.sumsqr(xs[k][2:4] - v_ref) / c.speed_scale**2,
                c.weight_tilt * ca.sumsqr(xs[k][4:6]) / c.tilt_scale_rad**2,
                c.weight_rate * ca.sumsqr(us[k]) / c.rate_scale**2,
                c.weight_hole_slack * ss[k][0] + c.weight_hole_slack_sq * ss[k][0] ** 2,
                c.weight_wall_slack * ss[k][1] + c.weight_wall_slack_sq * ss[k][1] ** 2,
            ):
                f += term if m == 1 else m * term
        xn = xs[self.N]
        f += c.weight_terminal * (
            ca.sumsqr(xn[:2] - ref[:, self.N]) / c.position_scale_m**2 + ca.sumsqr(xn[2:4]) / c.speed_scale**2
        )
        return f

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lbx = np.full((self.N + 1, self.stage_width), -np.inf)
        ubx = np.full((self.N + 1, self.stage_width), np.inf)
        tilt = self.model.tilt_max
        lbx[1:, 4:6], ubx[1:, 4:6] = -tilt, tilt
        lbx[:, NX : NX + NU], ubx[:, NX : NX + NU] = -self.model.rate_max, self.model.rate_max
        lbx[:, NX + NU :], ubx[:, NX + NU :] = 0.0, np.inf
        return lbx.reshape(-1)[: self.n_w], ubx.reshape(-1)[: self.n_w]

    # -- numbers in and out ---------------------------------------------------
    def parameters(self, state: np.ndarray, scene: Scene) -> np.ndarray:
        """The parameter vector for ``state`` in ``scene``."""
        return self.params.pack(state=state, reference=scene.reference, holes=scene.holes,
                                walls_h=scene.walls_h, walls_v=scene.walls_v)

    def cold_guess(self, state: np.ndarray, scene: Scene) -> np.ndarray:
        """A start with no previous solution: the reference positions, at rest (or with ``cold_guess_moving``
        at the reference's own speed, its centred difference at each stage boundary), no slack."""
        w = np.zeros((self.N + 1, self.stage_width))
        w[:, :2] = scene.reference
        if self.config.cold_guess_moving:
            times = np.asarray(self.boundaries, float) * self.dt
            w[1:, 2:4] = np.gradient(np.asarray(scene.reference, float), times, axis=0)[1:]
        w[0, :NX] = state
        w[:, NX + NU :] = 1e-3
        return w.reshape(-1)[: self.n_w]

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N+1, 6) states, (N, 2) commands and (N, 2) hole and wall slacks of a solution."""
        full = np.concatenate([w, np.zeros(self.stage_width - NX)]).reshape(self.N + 1, self.stage_width)
        return full[:, :NX].copy(), full[:-1, NX : NX + NU].copy(), full[:-1, NX + NU :].copy()

    def on_periods(self, states: np.ndarray, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A plan's (N+1, 6) states and (N, 2) commands at every control period it spans: the states
        interpolated linearly within a coarse stage (its tilts exactly), each stage's command held over it."""
        if self.boundaries[-1] == self.N:
            return states, commands
        lo, weight = self._at(np.arange(self.boundaries[-1] + 1))
        blend = weight[:, None]
        return (1 - blend) * states[lo] + blend * states[lo + 1], commands[lo[:-1]]

    def shift(self, w: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray, steps: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Primal and dual solution moved ``steps`` control periods earlier, the tail repeated: each stage
        takes the states of the solution at its boundary's time ``steps`` periods on (interpolated within a
        coarse stage) and the commands, slacks and multipliers of the stage that time falls in."""
        if steps <= 0:
            return w, lam_x, lam_g
        if steps not in self._shifts:
            self._shifts[steps] = self._shift_map(steps)
        lo, hi, weight, g_index = self._shifts[steps]
        moved = [(1 - weight) * v[lo] + weight * v[hi] for v in (w, lam_x)]
        return moved[0], moved[1], np.append(lam_g, 0.0)[g_index]

    def _at(self, periods: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each time (in periods from the plan's start, past the end clamped to it): the stage it falls in
        (the last one at the end) and how far into it it lies (0 to 1)."""
        b = self.boundaries
        t = np.minimum(periods, b[-1])
        lo = np.minimum(np.searchsorted(b, t, side="right") - 1, self.N - 1)
        return lo, (t - b[lo]) / (b[lo + 1] - b[lo])

    def _shift_map(self, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Where :meth:`shift` takes each entry from: two stage-layout indices and the weight between them,
        and the index of each constraint multiplier (``len(lam_g)``: none, a zero)."""
        stage, weight = self._at(self.boundaries + steps)
        width = self.stage_width
        column = np.arange(width)
        lo = stage[:, None] * width + column
        hi = np.where(column < NX, lo + width, lo)
        share = np.where(column < NX, weight[:, None], 0.0)
        return lo.reshape(-1)[: self.n_w], hi.reshape(-1)[: self.n_w], share.reshape(-1)[: self.n_w], self._g_index(stage)

    def _g_index(self, stage: np.ndarray) -> np.ndarray:
        N, n_obs = self.N, self.n_obstacles
        bounds = np.cumsum([0] + self.rows)
        rows = [np.arange(bounds[k], bounds[k + 1]) for k in range(N)]
        initial = rows[0][NX : 2 * NX]
        obs = [r[-n_obs:] if self.guarded[k] else None for k, r in enumerate(rows)]
        none = np.full(n_obs, bounds[-1])
        out = []
        for k in range(N):
            src = int(stage[k])
            out.append(rows[src][:NX])
            if k == 0:
                out.append(initial)
            if self.guarded[k]:
                # The nearest stage to src that has obstacle rows (src itself when strides line up).
                near = next((obs[j] for j in (src, src - 1, src + 1, k) if 0 <= j < N and obs[j] is not None), None)
                out.append(near if near is not None else none)
        return np.concatenate(out)

    def constraints(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Constraint values of ``w`` (for checks and tests)."""
        return np.asarray(self._constraints(w, p)).reshape(-1)


def discrete_step(model: PlateModel, dt: float, method: str) -> ca.Function:
    """``F(s, u) -> s(t + dt)`` of the shared model, by RK4 or by one midpoint step.

    ``midpoint`` evaluates :func:`common.dynamics.derivative` once, at the
    stage's mean tilt (the tilt moves linearly under a held rate command), and
    moves the ball with that acceleration held over the stage: exact for the
    tilt, second order for the ball, and a quarter of RK4's cost (which matters
    most in the Hessian, the solver's dearest evaluation).
    """
    if method == "rk4":
        return dynamics.casadi_step(model, dt, "SX")
    if method != "midpoint":
        raise ValueError(f"nmpc: unknown integrator {method!r}; choose rk4 or midpoint")
    f = dynamics.casadi_dynamics(model, "SX")
    s = ca.SX.sym("s", NX)
    u = ca.SX.sym("u", NU)
    mid = ca.vertcat(s[:4], s[4:6] + (dt / 2) * u)
    acc = f(mid, u)[2:4]
    nxt = ca.vertcat(s[:2] + dt * s[2:4] + (dt * dt / 2) * acc, s[2:4] + dt * acc, s[4:6] + dt * u)
    return ca.Function("plate_midpoint", [s, u], [nxt], ["s", "u"], ["s_next"])


def _capsule(along, across, half: float, reach: float, eps: float = 1e-3):
    """Smoothed distance to a segment of half-length ``half`` (along one axis), over ``reach``, minus 1.

    ``0.5 (|t - h| + |t + h|) - h`` is how far ``t`` lies beyond ``[-h, h]``;
    each ``|.|`` is smoothed as ``sqrt(. ^ 2 + eps ^ 2)``.
    """
    beyond = 0.5 * (ca.sqrt((along - half) ** 2 + eps**2) + ca.sqrt((along + half) ** 2 + eps**2)) - ca.sqrt(half**2 + eps**2)
    return ca.sqrt(beyond**2 + across**2 + 1e-12) / reach - 1.0


def _superellipse(dx, dy, a, b, q: int):
    return ((dx / a) ** q + (dy / b) ** q) ** (1.0 / q) - 1.0


def _extend(lbg: list, ubg: list, eq: list, n: int, lo: float, hi: float, equality: bool) -> None:
    lbg.extend([lo] * n)
    ubg.extend([hi] * n)
    eq.extend([equality] * n)
