"""The expert: the nonlinear MPC, with the linear MPC as fallback.

::

    expert = Expert(layout)
    label = expert.label(state, context)   # context: waypoint, episode, step
    if label.ok:
        learn(state, label.commands)

``label`` warm-starts the nonlinear MPC from its previous solution when the
context names the next state(s) of the same episode, and starts cold
otherwise. When the nonlinear MPC fails (not converged, infeasible, non-finite,
over its time limit) a warm start is retried cold once, then the linear MPC
answers. When both fail the label says so and carries no commands: the caller
skips the state rather than learn a made-up command.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from common.dynamics import NX, PlateModel
from common.geometry import BoardGeometry
from common.layout import Layout
from labeler.config import ExpertConfig
from labeler.lmpc import LinearMpc
from labeler.nmpc import NonlinearMpc, Plan

NMPC, LMPC, NONE = "nmpc", "lmpc", "none"


class StateError(ValueError):
    """A state the expert refuses to label; the message says why and what to do."""


class LabelContext(Protocol):
    """Where a state sits in its episode (``actors.controller.StepContext`` fits)."""

    step: int
    waypoint: int
    episode: int


@dataclass(frozen=True)
class Where:
    """A plain :class:`LabelContext` for callers outside an episode loop."""

    waypoint: int
    episode: int = -1
    step: int = 0


@dataclass(frozen=True, eq=False)
class Label:
    """The expert's answer for one state."""

    commands: np.ndarray | None
    """(2,) tilt-rate commands (rad/s), or None when both MPCs failed."""
    solver: str
    """Which solver gave the commands: ``nmpc``, ``lmpc``, or ``none``."""
    status: str
    """``ok``, or what failed (each solver's own status)."""
    solve_ms: float
    """Wall time of all solves for this label (ms)."""
    iterations: int
    """Iterations of the solver that gave the commands (all tries of the NMPC when it failed)."""
    warm: bool
    """Whether the nonlinear MPC was warm-started."""
    nmpc_ms: float
    """Wall time of the nonlinear MPC's attempts (ms)."""
    lmpc_ms: float = 0.0
    """Wall time of the fallback (ms; 0 when not needed)."""
    plan_states: np.ndarray | None = field(default=None, repr=False)
    """(n + 1, 6) predicted states of the solver that answered (for a tracker)."""
    plan_commands: np.ndarray | None = field(default=None, repr=False)
    """(n, 2) its planned commands."""

    @property
    def ok(self) -> bool:
        return self.commands is not None


class Expert:
    """Labels states of one board."""

    def __init__(self, layout: Layout, model: PlateModel | None = None, config: ExpertConfig | None = None):
        self.layout = layout
        self.model = model or PlateModel()
        self.config = config or ExpertConfig()
        self.geometry = BoardGeometry(layout)
        self.nmpc = NonlinearMpc(layout, self.model, self.config.nmpc, geometry=self.geometry)
        self.lmpc = LinearMpc(self.nmpc.scenes, self.model, self.config.lmpc)
        self._last: tuple[int, int, Plan] | None = None

    def forget(self) -> None:
        """Drop the warm-start memory (the next label starts cold)."""
        self._last = None

    def label(self, state: np.ndarray, context: LabelContext) -> Label:
        """Commands for ``state``; see the module docstring for the fallback order."""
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
        if plan.success:
            self._last = (context.episode, context.step, plan)
            return Label(plan.commands[0].copy(), NMPC, "ok", nmpc_ms, plan.iterations, tries[0].warm, nmpc_ms, 0.0, plan.states, plan.commands)
        self._last = None
        nmpc_status = "; ".join(f"nmpc {'warm' if p.warm else 'cold'}: {p.status}" for p in tries)
        t1 = time.perf_counter()
        qp = self.lmpc.solve(state, context.waypoint)
        lmpc_ms = (time.perf_counter() - t1) * 1e3
        total = nmpc_ms + lmpc_ms
        if qp.success:
            return Label(qp.commands[0].copy(), LMPC, nmpc_status, total, qp.iterations, tries[0].warm, nmpc_ms, lmpc_ms, qp.states, qp.commands)
        return Label(None, NONE, f"{nmpc_status}; lmpc: {qp.status}", total, iterations, tries[0].warm, nmpc_ms, lmpc_ms)

    def _warm_start(self, context: LabelContext) -> tuple[Plan | None, int]:
        if self._last is None:
            return None, 0
        episode, step, plan = self._last
        shift = context.step - step
        if episode != context.episode or not 0 < shift <= self.config.warm_max_gap:
            return None, 0
        return plan, shift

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
