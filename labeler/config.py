"""Settings of the MPC expert: the nonlinear planner, the linear fallback, the
low-level tracker and the expert that ties them together.

Weights are dimensionless: each cost term is a quantity divided by its scale
(``position_scale_m`` and so on), squared, times its weight.

Every MPC stage lasts one control period of the rig, so that a plan's stages
line up with control steps; the period is not a setting here but is passed to
each solver by whoever builds it (from the rig's configuration).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

NLP_SOLVERS = ("fatrop", "ipopt")
"""NLP solvers the nonlinear MPC can be built with."""
WARM_SOLVERS = NLP_SOLVERS + ("sqp",)
"""NLP solvers of the warm-started solves: also ``sqp``, CasADi's sqpmethod with a Gauss-Newton Hessian and hpipm."""
QP_SOLVERS = ("daqp", "qpoases")
"""CasADi conic solvers of the condensed linear MPCs."""
BLASFEO_BUILDS = ("casadi", "haswell")
"""The BLASFEO builds the solvers can run on (:mod:`labeler.kernels`): the casadi wheel's own, or the AVX2 one."""
BLASFEO_CHOICES = BLASFEO_BUILDS + ("auto",)
"""What ``NmpcConfig.blasfeo`` may say: a build, or ``auto`` (the AVX2 build where this process can have it)."""
TIMING_MODES = ("realistic", "ideal")
"""How the closed loop counts computation time (see :mod:`labeler.policy`)."""
CLOCKS = ("wall", "cpu")
"""How the MPC's realistic timing mode times a solve: wall time, or the process's CPU time."""


@dataclass(frozen=True)
class NmpcConfig:
    """The nonlinear MPC: horizon, obstacles, reference, cost and solver. The defaults are the reference expert's
    (``deploy/experts/reference.json``); the commands run :func:`online`'s unless told otherwise."""

    horizon: int = 100
    """Stages of the plan."""
    coarse: tuple[tuple[int, int], ...] = ()
    """The far part of the plan (replanned long before it is reached) on coarser grids: ``(stages, periods)``
    blocks of stages lasting ``periods`` control periods each, after the first ``horizon`` minus their stages,
    which last one period; empty: every stage lasts one period."""
    integrator: str = "midpoint"
    """Discretisation of the shared model per stage: ``midpoint`` (one evaluation) or ``rk4``."""
    lookahead_waypoints: int = 3
    """The plan heads for the waypoint this many ahead of the last one reached."""
    reference_speed: float = 0.06
    """Pace (m/s) at which the reference advances along the path towards that waypoint."""
    corner_speed: float = 1.0
    """Fraction of ``reference_speed`` the reference slows to at a right-angle corner of the path (at a gentler
    corner less slowing, in proportion to its turn angle; :class:`labeler.scene.CornerPace`); 1: no slowing."""
    corner_ramp_m: float = 0.02
    """How far before a corner the reference is slowed (m), with ``corner_speed`` below 1."""
    corner_ramp_after_m: float | None = None
    """How far after a corner the reference is still slowed (m; 0: the full speed again at once; None: as far as
    ``corner_ramp_m`` before it)."""
    obstacles_along_reference: bool = False
    """Keep out of the obstacles nearest to the ball or to any point of the plan's reference path (True), or
    nearest to the ball alone (False): along the path, fewer obstacles cover the ground the plan crosses."""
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
    """NLP solver of cold starts (and of warm starts with ``warm_solver`` the same): ``fatrop`` or ``ipopt``."""
    warm_solver: str = "fatrop"
    """NLP solver of warm starts: ``fatrop``, ``ipopt``, or ``sqp`` (sequential quadratic programming: CasADi's
    sqpmethod, each step a QP of the structured problem solved by hpipm, with the cost's own Hessian (Gauss-Newton:
    the constraints' curvature left out), which from a nearby solution takes two or three steps where an
    interior point method takes five to ten)."""
    cold_by_sqp: bool = False
    """With ``warm_solver`` ``sqp``: solve a cold start by the same SQP, from the cold guess (the reference path
    at rest), and by ``solver`` only when that fails. From that guess SQP converges in 3 steps (4 at p90) where
    fatrop takes 7-12 iterations, to the same plans (first commands 0.0001-0.0002 rad/s apart, median)."""
    sqp_rescue: bool = False
    """With ``warm_solver`` ``sqp``: an SQP solve (warm or cold) that fails goes on from the point it stopped at by
    ``solver`` with the warm start's settings (``warm_mu_init``, ``warm_bound_push``), before a cold start from the
    cold guess. The SQP steps of the Gauss-Newton Hessian leave out the obstacles' curvature, and where a plan
    leans on its slacks they shrink slowly (0.035 a step after 10) or alternate; fatrop then ends in 5-9
    iterations from where SQP stopped, against 20-48 from the cold guess, at the same plan."""
    sqp_step_tol: float = 1e-3
    """A warm ``sqp`` solve has converged when its last step moved no variable by more than this (m, m/s, rad,
    rad/s and the dimensionless slacks) and its point satisfies the constraints within ``sqp_feasibility_tol``."""
    sqp_qp_mu0: float = 10.0
    """Initial barrier parameter of hpipm in each QP of an ``sqp`` solve (10: hpipm's own in its ``speed_abs``
    mode). The plan's cost puts 1e4 on a squared centimetre; 30 took 8-10 % less time a QP on ``brio`` and
    ``cyberrunner_hard``, the plans' first commands within 1e-3 rad/s of those at 10 (p99)."""
    sqp_feasibility_tol: float = 1e-6
    """Largest constraint violation of a converged ``sqp`` solve (the rows are metres, m/s, radians and
    dimensionless obstacle distances)."""
    sqp_feasibility_steps: int = 0
    """Further SQP steps a warm ``sqp`` solve may take, one at a time, from its own end point when its last step
    was within ``sqp_step_tol`` but the point misses ``sqp_feasibility_tol`` (a step within 1e-2 leaves a
    violation of its square's order, 1e-6 to 1e-4; the next step, one QP, squares it again), before the solve
    counts as failed and the expert retries cold (0: none, it fails at once)."""
    sqp_max_iter: int = 10
    """Steps of a warm ``sqp`` solve before it counts as failed (and the expert retries cold)."""
    cold_guess_moving: bool = False
    """The cold guess moves along the reference at the reference's own speed (its centred difference at each
    stage boundary), instead of resting on it: on ``cyberrunner_hard`` a cold SQP of ``fast.json`` then takes 2.9 steps where
    it took 3.4 (mean over the 114-116 cold starts among 603 labels of rollouts of 6 states)."""
    sqp_line_search: int = 3
    """Backtracking trials of each ``sqp`` step on sqpmethod's merit function (0: every step taken whole)."""
    max_iter: int = 60
    """Iteration limit of one solve."""
    tol: float = 1e-3
    """Convergence tolerance of the NLP solver."""
    warm_mu_init: float = 3e-4
    """Initial barrier parameter of a warm-started solve (a small one: the start is near the solution)."""
    warm_bound_push: float = 1e-6
    """How far a warm start is pushed inside its bounds (bound_push and bound_frac)."""
    time_limit_s: float = 0.2
    """A solve whose thread spent more CPU time than this counts as failed (CPU, not wall time: a loaded
    machine does not turn a label into another; ``max_iter`` bounds the work)."""
    print_level: int = 0
    """Solver output (0: silent)."""
    compiled: bool = False
    """Evaluate the problem's functions as compiled C (generated by CasADi, built by the system C compiler once
    per problem and machine, cached; about a tenth faster; CasADi's virtual machine when there is no compiler)."""
    compile_flags: str = "-O1"
    """C compiler flags (-O1: a few minutes to compile; -O0 compiles in seconds but runs slower than the
    virtual machine)."""
    blasfeo: str = "casadi"
    """The BLASFEO under hpipm and fatrop (:mod:`labeler.kernels`): ``casadi``, the casadi wheel's generic build,
    ``haswell``, BLASFEO's AVX2 and FMA build (installed by ``labyrinth kernels --install``), 0.5-1.0 of the
    time per label, or ``auto``: ``haswell`` where this process can have it, else ``casadi``
    (:func:`labeler.kernels.resolve`). One per process; the two round differently, so labels name the build
    they ran on, never ``auto``."""

    def __post_init__(self) -> None:
        check_corner_slowing(self.corner_speed, self.corner_ramp_m, self.corner_ramp_after_m)
        if self.blasfeo not in BLASFEO_CHOICES:
            raise ValueError(f"nmpc: unknown blasfeo {self.blasfeo!r}; choose one of {BLASFEO_CHOICES}")
        if self.cold_by_sqp and self.warm_solver != "sqp":
            raise ValueError(f"nmpc: cold_by_sqp needs warm_solver 'sqp' (the solver it uses), got {self.warm_solver!r}")
        if self.sqp_feasibility_steps < 0:
            raise ValueError(f"nmpc: sqp_feasibility_steps must be >= 0, got {self.sqp_feasibility_steps}")
        if any(n < 1 or m < 1 for n, m in self.coarse) or sum(n for n, _ in self.coarse) > self.horizon:
            raise ValueError(f"nmpc: coarse blocks (stages, periods) need stages >= 1 and periods >= 1, and at most "
                             f"horizon ({self.horizon}) stages in all; got {list(self.coarse)}")

    @property
    def stage_periods(self) -> tuple[int, ...]:
        """Control periods of each stage."""
        fine = self.horizon - sum(n for n, _ in self.coarse)
        return (1,) * fine + tuple(m for n, m in self.coarse for _ in range(n))

    @property
    def periods(self) -> int:
        """Control periods the plan spans."""
        return sum(self.stage_periods)


def check_corner_slowing(speed: float, ramp_m: float, after_m: float | None) -> None:
    """Refuse a corner slowing (``NmpcConfig.corner_speed`` and its ramps) that no reference can follow."""
    if not 0.0 < speed <= 1.0 or ramp_m <= 0.0 or (after_m or 0.0) < 0.0:
        raise ValueError(f"nmpc: corner_speed must lie in (0, 1] (1: no slowing at corners), corner_ramp_m be > 0 "
                         f"and corner_ramp_after_m >= 0 (m), got {speed}, {ramp_m} and {after_m}")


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
    """A solve whose thread spent more CPU time than this counts as failed (CPU, not wall time)."""


def _tracker() -> QpConfig:
    return QpConfig(horizon=18, weight_position=1.0, weight_velocity=0.2, weight_tilt=0.1, weight_rate=0.01, weight_terminal=5.0)


@dataclass(frozen=True)
class ExpertConfig:
    """The expert: the nonlinear MPC with the linear MPC as its fallback (the defaults: the reference expert;
    :func:`online` is the default one)."""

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
    plan_delay_steps: int = 2
    """The label is the tracker's command at the visited state along the plan made this many control
    steps earlier in the same episode, as the expert runs in closed loop (its plans arrive one to three
    periods late on the rig; the tracker steers from the newest estimate). 0 labels with the first
    command of a plan from the state itself. On brio under ``real`` (seeds 26000-26004) plans applied at
    once reached the goal 1 time in 5, plans 2 steps late with the tracker 5 in 5 (docs/learning.md).
    A state with no plan that old (an episode's first steps, the offline tube) gets its own plan's
    first command."""
    plan_ahead_steps: int = 0
    """With ``plan_delay_steps`` 0 (a state with no past, the offline tube): plan from the state the
    expert's model predicts this many control periods ahead, the tilts held, and label with that plan's
    first command. A command acts on the rig only after the servos' lags (18 and 38 ms) and the
    estimate's latency. Applied every step on brio under ``real`` (tuning seeds 27000-27014), the plan
    from the state itself reached the goal in 9 of 15 runs (past waypoint 10 in 11), the plan 2 periods
    ahead in 14 (15), like the tracked closed-loop expert (14, 15) (docs/learning.md)."""
    warm_shift: bool = True
    """Shift a warm start by the steps elapsed since the previous solution (time successors: an episode).
    False reuses the previous solution as it is: for neighbouring states that are not time successors,
    such as the offline tube labelled in order (see :func:`offline`)."""


OFFLINE_TIME_LIMIT_S = 10.0
"""CPU time limit of the offline expert's solves: labelling offline has no deadline (the iteration limit
bounds the work)."""


OFFLINE_PLAN_AHEAD_STEPS = 2
"""How far ahead the offline expert plans from (see ``ExpertConfig.plan_ahead_steps``)."""


def online() -> ExpertConfig:
    """The expert the commands run when no ``--expert-config`` names another (``labyrinth run``, ``dagger``,
    ``eval``'s ``mpc``, the labellers; issue 34): the plan of :class:`NmpcConfig`'s defaults (the reference
    expert, ``deploy/experts/reference.json``) on 38 stages whose last 14 last 2 and 10 periods (the same 100
    periods), kept clear of the obstacles nearest to the plan's path, warm-started by SQP steps of hpipm,
    its functions compiled, on the AVX2 BLASFEO where the host has it. Its labels are the reference's within
    0.005 rad/s (median) in 0.12-0.34 of the time per label, and it drives in closed loop as well
    (docs/results.md, seventh to tenth sittings). ``deploy/experts/fast.json`` is this expert on the
    casadi wheel's BLASFEO, ``fast-haswell.json`` on the AVX2 one."""
    return ExpertConfig(nmpc=NmpcConfig(
        horizon=38, coarse=((8, 2), (6, 10)), obstacle_stride=1, obstacles_along_reference=True,
        n_holes=3, n_walls_h=3, n_walls_v=3, warm_solver="sqp", sqp_step_tol=0.01, compiled=True,
        sqp_feasibility_steps=2, cold_by_sqp=True, sqp_rescue=True, sqp_max_iter=6, sqp_qp_mu0=30.0, blasfeo="auto"))


def offline(base: ExpertConfig | None = None) -> ExpertConfig:
    """``base`` (default: the reference, ``ExpertConfig()``) as ``labyrinth label`` runs it on the offline tube,
    whose default is ``offline(online())``: consecutive states of a chunk
    are neighbours, not time successors, so a warm start reuses the neighbour's plan unshifted; the
    problem's functions run compiled (the same plans, faster); no solve is rejected for its wall time
    (iteration limits bound the work). The tube's states have no past, so each label is its own plan's
    first command (``plan_delay_steps`` 0), never a neighbour's plan tracked; the plan starts from the
    state the model predicts ``OFFLINE_PLAN_AHEAD_STEPS`` periods ahead (``plan_ahead_steps``)."""
    base = base or ExpertConfig()
    return replace(base, nmpc=replace(base.nmpc, compiled=True, time_limit_s=OFFLINE_TIME_LIMIT_S),
                   lmpc=replace(base.lmpc, time_limit_s=OFFLINE_TIME_LIMIT_S), warm_shift=False, plan_delay_steps=0,
                   plan_ahead_steps=OFFLINE_PLAN_AHEAD_STEPS)
