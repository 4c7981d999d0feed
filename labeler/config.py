"""Settings of the MPC expert: the nonlinear planner, the linear fallback, the
low-level tracker and the expert that ties them together.

Weights are dimensionless: each cost term is a quantity divided by its scale
(``position_scale_m`` and so on), squared, times its weight.

Every MPC stage lasts one control period of the rig, so that a plan's stages
line up with control steps; the period is not a setting here but is passed to
each solver by whoever builds it (from the rig's configuration).
"""
from __future__ import annotations

from dataclasses import dataclass, field

NLP_SOLVERS = ("fatrop", "ipopt")
"""NLP solvers the nonlinear MPC can be built with."""
QP_SOLVERS = ("daqp", "qpoases")
"""CasADi conic solvers of the condensed linear MPCs."""
TIMING_MODES = ("realistic", "ideal")
"""How the closed loop counts computation time (see :mod:`labeler.policy`)."""


@dataclass(frozen=True)
class NmpcConfig:
    """The nonlinear MPC: horizon, obstacles, reference, cost and solver."""

    horizon: int = 100
    """Stages of the plan."""
    integrator: str = "midpoint"
    """Discretisation of the shared model per stage: ``midpoint`` (one evaluation) or ``rk4``."""
    lookahead_waypoints: int = 3
    """The plan heads for the waypoint this many ahead of the last one reached."""
    reference_speed: float = 0.06
    """Pace (m/s) at which the reference advances along the path towards that waypoint."""
    n_holes: int = 5
    """Nearest holes kept out of."""
    n_walls_h: int = 4
    """Nearest horizontal walls kept out of."""
    n_walls_v: int = 6
    """Nearest vertical walls kept out of."""
    hole_margin_m: float = 0.003
    """Clearance beyond the hole radius that the ball centre keeps from a hole centre (m)."""
    obstacle_stride_after: int = 20
    """Stages from this one on keep out of holes and walls only every ``obstacle_stride``-th stage (fewer rows to solve)."""
    obstacle_stride: int = 2
    """Spacing of the obstacle rows from ``obstacle_stride_after`` on."""
    wall_margin_m: float = 0.0
    """Clearance beyond ball radius plus wall half-thickness kept from a wall (m)."""
    wall_shape: str = "capsule"
    """Smooth wall model: ``capsule`` (smoothed segment distance) or ``superellipse``."""
    wall_exponent: int = 4
    """Exponent of the superellipse walls (even; higher is boxier)."""
    position_scale_m: float = 0.01
    """Scale of the position error to the reference (m)."""
    speed_scale: float = 0.05
    """Scale of the ball's velocity error to the reference's (m/s)."""
    tilt_scale_rad: float = 0.1
    """Scale of the tilt (rad)."""
    rate_scale: float = 1.5
    """Scale of the tilt-rate command (rad/s)."""
    weight_position: float = 1.0
    """Weight of the position error, per stage."""
    weight_velocity: float = 0.5
    """Weight of the velocity error, per stage."""
    weight_tilt: float = 0.1
    """Weight of the tilt, per stage."""
    weight_rate: float = 2.0
    """Weight of the tilt-rate command, per stage (high: the actuators lag, and a
    bang-bang plan that ignores the lag makes the closed loop oscillate)."""
    weight_terminal: float = 20.0
    """Weight of the position error and speed at the last stage."""
    weight_hole_slack: float = 100.0
    """Linear weight of the hole slack (dimensionless: a fraction of the kept radius)."""
    weight_hole_slack_sq: float = 1000.0
    """Quadratic weight of the hole slack."""
    weight_wall_slack: float = 10.0
    """Linear weight of the wall and border slack (a fraction of the ball radius plus half-thickness)."""
    weight_wall_slack_sq: float = 100.0
    """Quadratic weight of the wall and border slack."""
    solver: str = "fatrop"
    """NLP solver: ``fatrop`` or ``ipopt``."""
    max_iter: int = 60
    """Iteration limit of one solve."""
    tol: float = 1e-3
    """Convergence tolerance of the NLP solver."""
    warm_mu_init: float = 3e-4
    """Initial barrier parameter of a warm-started solve (a small one: the start is near the solution)."""
    warm_bound_push: float = 1e-6
    """How far a warm start is pushed inside its bounds (bound_push and bound_frac)."""
    time_limit_s: float = 0.2
    """A solve that takes longer than this counts as failed."""
    print_level: int = 0
    """Solver output (0: silent)."""


@dataclass(frozen=True)
class QpConfig:
    """A condensed linear MPC (used by the fallback and by the tracker)."""

    horizon: int = 20
    """Stages."""
    solver: str = "daqp"
    """CasADi conic solver: ``daqp`` or ``qpoases``."""
    reference_speed: float = 0.1
    """Pace (m/s) of the reference along the path (fallback only; the tracker follows the plan)."""
    linearization_speed: float = 0.05
    """Rolling speed at which the model is linearised (m/s)."""
    weight_position: float = 1.0
    """Weight of the position error, per stage (scale ``position_scale_m``)."""
    weight_velocity: float = 0.05
    """Weight of the velocity error, per stage (scale ``speed_scale``)."""
    weight_tilt: float = 0.01
    """Weight of the tilt error, per stage (scale ``tilt_scale_rad``)."""
    weight_rate: float = 0.02
    """Weight of the tilt-rate command, per stage (scale ``rate_scale``)."""
    weight_terminal: float = 10.0
    """Factor on the position and velocity weights at the last stage."""
    position_scale_m: float = 0.01
    speed_scale: float = 0.2
    tilt_scale_rad: float = 0.1
    rate_scale: float = 1.5
    time_limit_s: float = 0.05
    """A solve that takes longer than this counts as failed."""


def _tracker() -> QpConfig:
    return QpConfig(horizon=18, weight_position=1.0, weight_velocity=0.2, weight_tilt=0.1, weight_rate=0.01, weight_terminal=5.0)


@dataclass(frozen=True)
class ExpertConfig:
    """The expert: the nonlinear MPC with the linear MPC as its fallback."""

    nmpc: NmpcConfig = field(default_factory=NmpcConfig)
    """The nonlinear planner."""
    lmpc: QpConfig = field(default_factory=QpConfig)
    """The linear fallback, 20 stages toward the next waypoint."""
    tracker: QpConfig = field(default_factory=_tracker)
    """The 18-stage tracking MPC that follows the plan in closed loop."""
    retry_cold: bool = True
    """After a failed warm start, try the nonlinear MPC once more from a cold start."""
    board_tolerance_m: float = 0.005
    """How far past the board's edge an estimate may lie before it is refused (m): a noisy
    estimate of a ball pressed against the border can read a little outside."""
    warm_max_gap: int = 5
    """Warm-start only from a solution at most this many steps old (same episode)."""
