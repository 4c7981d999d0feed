"""The one ball-on-plate model, written once for numpy and for CasADi.

State ``s = (x, y, vx, vy, alpha, beta)``: ball position and velocity on the
board (metres, m/s) and the two tilt angles (rad). Input ``u = (u_alpha,
u_beta)``: tilt angular-velocity commands (rad/s).

Sign convention: a positive ``alpha`` tilts the board so that the ball rolls
towards +x; a positive ``beta`` rolls it towards +y.

A solid ball rolling without slipping on a plane tilted by ``alpha``::

    x'' = (5/7) g (sin(alpha) - h_x) - c x' - (5/7) g mu_r x' / |v|_eps

with ``c`` viscous damping, ``mu_r`` the rolling-resistance coefficient (made
smooth by ``|v|_eps = sqrt(|v|^2 + eps^2)`` so that CASADI can differentiate it)
and ``h_x`` the local slope of the surface (zero for the controller's model; the
simulator feeds its surface irregularities through it). Likewise for y with beta.

The same functions run on numpy arrays (last axis the state) and on CasADi
``SX``/``MX`` column vectors: only :class:`Ops` differs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

NX = 6
"""State size: (x, y, vx, vy, alpha, beta)."""
NU = 2
"""Input size: (u_alpha, u_beta)."""


@dataclass(frozen=True)
class PlateModel:
    """Physical parameters of ball and plate."""

    gravity: float = 9.81
    """Gravitational acceleration (m/s^2)."""
    rolling_factor: float = 5.0 / 7.0
    """Fraction of gravity that accelerates a rolling solid sphere (5/7)."""
    damping: float = 0.25
    """Viscous damping of the ball velocity (1/s)."""
    rolling_resistance: float = 0.002
    """Rolling-resistance coefficient (dimensionless)."""
    speed_eps: float = 0.005
    """Speed (m/s) below which rolling resistance fades smoothly to zero."""
    alpha_max_deg: float = 9.0
    """Tilt range about the x-rolling axis (degrees, +-)."""
    beta_max_deg: float = 6.0
    """Tilt range about the y-rolling axis (degrees, +-)."""
    rate_max: float = 1.5
    """Largest tilt angular-velocity command (rad/s, +-)."""

    @property
    def tilt_max(self) -> np.ndarray:
        """(alpha_max, beta_max) in radians."""
        return np.radians([self.alpha_max_deg, self.beta_max_deg])

    @property
    def gain(self) -> float:
        """Acceleration per unit sin(tilt): (5/7) g."""
        return self.rolling_factor * self.gravity


@dataclass(frozen=True)
class Ops:
    """The handful of array operations the model needs, per backend."""

    sin: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    sumsq: Callable[[Any], Any]
    concat: Callable[[list], Any]
    part: Callable[[Any, int, int], Any]


NUMPY = Ops(
    sin=np.sin,
    sqrt=np.sqrt,
    sumsq=lambda v: (v * v).sum(axis=-1, keepdims=True),
    concat=lambda parts: np.concatenate(parts, axis=-1),
    part=lambda s, a, b: s[..., a:b],
)


def _casadi_ops() -> Ops:
    import casadi as ca

    return Ops(
        sin=ca.sin,
        sqrt=ca.sqrt,
        sumsq=ca.sumsqr,
        concat=lambda parts: ca.vertcat(*parts),
        part=lambda s, a, b: s[a:b],
    )


def ball_acceleration(vel, tilt, model: PlateModel, ops: Ops = NUMPY, slope=0.0):
    """Acceleration of the ball (2-vector, or (..., 2) in numpy)."""
    k = model.gain
    speed = ops.sqrt(ops.sumsq(vel) + model.speed_eps**2)
    return k * (ops.sin(tilt) - slope) - model.damping * vel - (k * model.rolling_resistance) * vel / speed


def derivative(state, u, model: PlateModel, ops: Ops = NUMPY, slope=0.0):
    """Time derivative of the 6-d state under tilt-rate input ``u``."""
    vel = ops.part(state, 2, 4)
    tilt = ops.part(state, 4, 6)
    return ops.concat([vel, ball_acceleration(vel, tilt, model, ops, slope), u])


def rk4(f: Callable[[Any, Any], Any], state, u, dt: float):
    """One classical Runge-Kutta step of ``s' = f(s, u)`` (any backend)."""
    k1 = f(state, u)
    k2 = f(state + (dt / 2) * k1, u)
    k3 = f(state + (dt / 2) * k2, u)
    k4 = f(state + dt * k3, u)
    return state + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def casadi_dynamics(model: PlateModel, symbolic: str = "SX"):
    """CasADi function ``f(s, u) -> s'`` built from :func:`derivative`."""
    import casadi as ca

    sym = getattr(ca, symbolic)
    s = sym.sym("s", NX)
    u = sym.sym("u", NU)
    return ca.Function("plate_dynamics", [s, u], [derivative(s, u, model, _casadi_ops())], ["s", "u"], ["ds"])


def casadi_step(model: PlateModel, dt: float, symbolic: str = "SX"):
    """CasADi function ``F(s, u) -> s(t + dt)`` (one RK4 step)."""
    import casadi as ca

    f = casadi_dynamics(model, symbolic)
    sym = getattr(ca, symbolic)
    s = sym.sym("s", NX)
    u = sym.sym("u", NU)
    return ca.Function("plate_step", [s, u], [rk4(lambda a, b: f(a, b), s, u, dt)], ["s", "u"], ["s_next"])


def linearized(model: PlateModel, reference_speed: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A, B) of :func:`derivative` on a level plate at zero tilt.

    Each velocity row is the exact Jacobian with the ball rolling along that
    axis at ``reference_speed``. At rest (0) the smooth rolling resistance acts
    as strong damping ``(5/7) g mu_r / eps``; at a typical rolling speed
    (0.05 m/s) it nearly vanishes, which suits a filter or a linear MPC.
    """
    k = model.gain
    eps2 = model.speed_eps**2
    c = model.damping + k * model.rolling_resistance * eps2 / (reference_speed**2 + eps2) ** 1.5
    a = np.zeros((NX, NX))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 2] = a[3, 3] = -c
    a[2, 4] = a[3, 5] = k
    b = np.zeros((NX, NU))
    b[4, 0] = b[5, 1] = 1.0
    return a, b


def discretize(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of (A, B) by the matrix exponential."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a * dt
    block[:n, n:] = b * dt
    e = _expm(block)
    return e[:n, :n], e[:n, n:]


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series."""
    norm = np.linalg.norm(m, ord=np.inf)
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    x = m / (2**squarings)
    term = np.eye(len(m))
    total = term.copy()
    for i in range(1, 20):
        term = term @ x / i
        total = total + term
    for _ in range(squarings):
        total = total @ total
    return total
