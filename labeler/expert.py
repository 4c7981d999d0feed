"""The expert: the nonlinear MPC, with the linear MPC as fallback.

::

    expert = Expert(layout, dt=rig_config.dt)
    label = expert.label(state, StepContext(step, waypoint, episode))
    if label.ok:
        learn(state, label.commands)

``label`` warm-starts the nonlinear MPC from its previous solution when the
context names the next state(s) of the same episode, and starts cold
otherwise. Its memory (the warm start and the recent plans) is kept per
episode, for the :data:`EPISODE_MEMORY` episodes labelled last: a worker
that labels several rigs' episodes interleaved (a fleet) gives each the
labels it would give it alone. The previous plan is shifted by the steps elapsed, or reused as it
is with ``ExpertConfig.warm_shift`` off (neighbouring states that are not
time successors, as in the offline tube). When the nonlinear MPC fails (not converged, infeasible, non-finite,
over its iteration or CPU time limit) a warm start is retried cold once, then the linear MPC
answers. When both fail the label says so and carries no commands: the caller
skips the state rather than learn a made-up command.
"""
from __future__ import annotations

import copy
import dataclasses
import time
from collections import OrderedDict, deque
from dataclasses import replace

import numpy as np

from common import dynamics, teachers
from common.dynamics import NX, PlateModel
from common.geometry import BoardGeometry
from common.layout import Layout
from common.roles import LMPC, NMPC, NONE, Label, StateRefused, StepContext
from labeler import kernels
from labeler.config import ExpertConfig
from labeler.lmpc import LinearMpc
from labeler.nmpc import NonlinearMpc, Plan
from labeler.tracker import Tracker

PLAN_MEMORY = 16
"""Plans of the latest labelled states of an episode kept for its tracked labels (in any order of arrival)."""
EPISODE_MEMORY = 256
"""Episodes whose warm start and plans are kept (the least recently labelled goes first): more than the rigs a
worker serves at once. With one memory for all, four interleaved rigs warm-started 0.6 % of their labels."""


def settings(config: ExpertConfig, model: PlateModel, dt: float) -> dict:
    """What an expert's labels depend on besides the states and their episodes: its settings, the model it plans
    with and its stages' period (the digest in its teacher's name, :mod:`common.teachers`). ``nmpc.blasfeo`` is
    left out at ``casadi``, the build every expert ran on before the setting came, and the corner slowing
    (``corner_speed`` and its ramps) where it slows nothing: their teachers keep their names; ``auto`` is
    resolved first (:func:`resolved`), so that a name says which build its labels ran on."""
    config = resolved(config)
    expert = dataclasses.asdict(config)
    if config.nmpc.blasfeo == "casadi":
        del expert["nmpc"]["blasfeo"]
    if config.nmpc.corner_speed == 1.0:
        for unused in ("corner_speed", "corner_ramp_m", "corner_ramp_after_m"):
            del expert["nmpc"][unused]
    return {"expert": expert, "model": dataclasses.asdict(model), "dt": float(dt)}


def resolved(config: ExpertConfig) -> ExpertConfig:
    """``config`` with ``nmpc.blasfeo`` the build it names in this process (``auto`` resolved), so that its teacher's
    name says which build its labels ran on."""
    build = kernels.resolve(config.nmpc.blasfeo)
    return config if build == config.nmpc.blasfeo else replace(config, nmpc=replace(config.nmpc, blasfeo=build))


class _Memory:
    """What the expert remembers of one episode: its last solution (to warm-start from) and its recent plans."""

    __slots__ = ("last", "plans")

    def __init__(self) -> None:
        self.last: tuple[int, Plan] | None = None
        self.plans: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=PLAN_MEMORY)


class StateError(StateRefused):
    """A state the expert refuses to label; the message says why and what to do."""


class Expert:
    """Labels states of one board (a :class:`common.roles.Labeller`); every MPC stage lasts ``dt``,
    the rig's control period."""

    def __init__(self, layout: Layout, model: PlateModel | None = None, config: ExpertConfig | None = None, *, dt: float):
        self.layout = layout
        self.model = model or PlateModel()
        self.config = resolved(config or ExpertConfig())
        """The settings, ``nmpc.blasfeo`` resolved to the build this process runs (:func:`labeler.kernels.resolve`)."""
        if self.config.plan_delay_steps < 0:  # before the solvers' build (seconds)
            raise ValueError(f"expert: plan_delay_steps must be >= 0, got {self.config.plan_delay_steps}")
        self.dt = dt
        self.teacher = teachers.name(teachers.MPC, settings(self.config, self.model, dt))
        """Who these labels are from (``mpc@DIGEST``, :mod:`common.teachers`): each dataset row names it."""
        self.geometry = BoardGeometry(layout)
        self.nmpc = NonlinearMpc(layout, self.model, self.config.nmpc, dt=dt, geometry=self.geometry)
        self.lmpc = LinearMpc(self.nmpc.scenes, self.model, self.config.lmpc, dt=dt)
        self.tracker = Tracker(self.model, self.config.tracker, dt=dt)
        self._episodes: OrderedDict[int, _Memory] = OrderedDict()
        """Episode -> its warm start and recent plans, the most recently labelled last."""

    def forget(self) -> None:
        """Drop the warm-start and plan memory (the next label starts cold, from its own plan)."""
        self._episodes.clear()

    def checkpoint(self) -> OrderedDict:
        """A copy of the expert's memory of every episode, for :meth:`rewind`."""
        return copy.deepcopy(self._episodes)

    def rewind(self, checkpoint: OrderedDict) -> None:
        """Back to the memory of ``checkpoint``: the next label is the one that followed it (benchmarks label a
        state again from the same memory, the same label, to time it more than once)."""
        self._episodes = copy.deepcopy(checkpoint)

    def _memory(self, episode: int) -> "_Memory":
        memory = self._episodes.pop(episode, None) or _Memory()
        self._episodes[episode] = memory
        while len(self._episodes) > EPISODE_MEMORY:
            self._episodes.popitem(last=False)
        return memory

    def label(self, state: np.ndarray, context: StepContext) -> Label:
        """Commands for ``state``: the tracker along an earlier plan of the episode (``plan_delay_steps``),
        else the first command of the plan from ``state``; see the module docstring."""
        delay = self.config.plan_delay_steps
        if delay == 0 and self.config.plan_ahead_steps:
            return self._plan_ahead(state, context, self.config.plan_ahead_steps)
        planned = self.plan(state, context)
        if delay == 0 or not planned.ok:
            return planned
        self._memory(context.episode).plans.append((context.step, planned.plan_states, planned.plan_commands))
        older = self._older_plan(context, delay)
        if older is None:
            return planned
        step, states, commands = older
        stage = context.step - step
        t0 = time.perf_counter()
        tracked = self.tracker.track(np.asarray(state, dtype=float), states, commands, stage)
        track_ms = (time.perf_counter() - t0) * 1e3
        if tracked.success:
            command, status = tracked.commands[0].copy(), f"tracked {stage}"
        else:
            command, status = commands[min(stage, len(commands) - 1)].copy(), f"plan {stage}; tracker: {tracked.status}"
        return replace(planned, commands=command, status=status, solve_ms=planned.solve_ms + track_ms)

    def predicted(self, state: np.ndarray, steps: int) -> np.ndarray:
        """The state ``steps`` control periods after ``state`` by the expert's model, the tilts held, kept on
        the board."""
        f = lambda s, u: dynamics.derivative(s, u, self.model)  # noqa: E731
        ahead, hold = np.asarray(state, dtype=float), np.zeros(2)
        for _ in range(steps):
            ahead = dynamics.rk4(f, ahead, hold, self.dt)
        half = self.layout.half_extent
        ahead[:2] = np.clip(ahead[:2], -half, half)
        return ahead

    def _plan_ahead(self, state: np.ndarray, context: StepContext, steps: int) -> Label:
        """The first command of the plan from the state ``steps`` periods ahead (``plan_ahead_steps``)."""
        planned = self.plan(self.predicted(self.check(state, context.waypoint), steps), context)
        return replace(planned, status=f"{planned.status}; ahead {steps}") if planned.ok else planned

    def _older_plan(self, context: StepContext, delay: int) -> tuple[int, np.ndarray, np.ndarray] | None:
        """The newest plan of this episode made at least ``delay`` and at most ``delay + warm_max_gap`` steps ago."""
        best = None
        for step, states, commands in self._memory(context.episode).plans:
            age = context.step - step
            if delay <= age <= delay + self.config.warm_max_gap:
                if best is None or step > best[0]:
                    best = (step, states, commands)
        return best

    def plan(self, state: np.ndarray, context: StepContext) -> Label:
        """The plan from ``state`` and its first command; see the module docstring for the fallback order."""
        state = self.check(state, context.waypoint)
        previous, shift = self._warm_start(context)
        t0 = time.perf_counter()
        plan = self.nmpc.solve(state, context.waypoint, previous=previous, shift=shift)
        tries = [plan]
        if not plan.success and previous is not None and self.config.retry_cold:
            plan = self.nmpc.solve(state, context.waypoint)
            tries.append(plan)
        nmpc_ms = (time.perf_counter() - t0) * 1e3
        iterations = sum(p.iterations for p in tries)
        memory = self._memory(context.episode)
        if plan.success:
            memory.last = (context.step, plan)
            return Label(commands=plan.commands[0].copy(), solver=NMPC, status="ok", solve_ms=nmpc_ms,
                         iterations=plan.iterations, warm=tries[0].warm, nmpc_ms=nmpc_ms,
                         plan_states=plan.states, plan_commands=plan.commands)
        memory.last = None
        nmpc_status = "; ".join(f"nmpc {'warm' if p.warm else 'cold'}: {p.status}" for p in tries)
        t1 = time.perf_counter()
        qp = self.lmpc.solve(state, context.waypoint)
        lmpc_ms = (time.perf_counter() - t1) * 1e3
        total = nmpc_ms + lmpc_ms
        if qp.success:
            return Label(commands=qp.commands[0].copy(), solver=LMPC, status=nmpc_status, solve_ms=total,
                         iterations=qp.iterations, warm=tries[0].warm, nmpc_ms=nmpc_ms, lmpc_ms=lmpc_ms,
                         plan_states=qp.states, plan_commands=qp.commands)
        return Label(commands=None, solver=NONE, status=f"{nmpc_status}; lmpc: {qp.status}", solve_ms=total,
                     iterations=iterations, warm=tries[0].warm, nmpc_ms=nmpc_ms, lmpc_ms=lmpc_ms)

    def _warm_start(self, context: StepContext) -> tuple[Plan | None, int]:
        last = self._memory(context.episode).last
        if last is None:
            return None, 0
        step, plan = last
        shift = context.step - step
        if not 0 < shift <= self.config.warm_max_gap:
            return None, 0
        return plan, shift if self.config.warm_shift else 0

    def check(self, state: np.ndarray, waypoint: int) -> np.ndarray:
        """``state`` as a float (6,) array, or :class:`StateError` saying what is wrong."""
        s = np.asarray(state, dtype=float)
        if s.shape != (NX,):
            raise StateError(f"expert: state has shape {s.shape}; pass one (6,) estimate (x, y, vx, vy, alpha, beta)")
        if not np.all(np.isfinite(s)):
            raise StateError(
                f"expert: state {np.array2string(s, precision=4)} has non-finite entries; "
                "label only finite estimates (drop frames where tracking was lost)"
            )
        half = self.layout.half_extent + self.config.board_tolerance_m
        if np.any(np.abs(s[:2]) > half):
            raise StateError(
                f"expert: state position ({s[0]:.4f}, {s[1]:.4f}) m lies off the board "
                f"(|x| <= {half[0]:.4f}, |y| <= {half[1]:.4f} with the tolerance); positions are metres from the board centre "
                f"of layout {self.layout.name!r}, check the board and the units"
            )
        n = len(self.layout.waypoints)
        if not 0 <= int(waypoint) < n:
            raise StateError(f"expert: waypoint {waypoint} out of range; layout {self.layout.name!r} has waypoints 0..{n - 1}")
        return s
