"""The expert in closed loop: nonlinear plans followed by the low-level tracker.

Each control step the tracker (18 stages, well within the period) steers from
the newest estimate along the newest available plan. A new plan is started
from the current estimate whenever the previous one has arrived, as the
planning thread on the real rig does.

Two timing modes:

* ``realistic``: a plan becomes available only after its measured solve time
  (so a 40 ms plan is used from the third control step after its state), and
  each tracker command takes effect after the tracker's measured solve time
  (the previous command holds until then; the rig sees the time-weighted
  mean over the period);
* ``ideal``: computation takes no time: a fresh plan every step, commands
  applied at once. An upper bound on what the expert can do.

``latency_ms=(mean, std)`` emulates another machine's expert in the realistic
mode (the real rig's took 46 +- 32 ms per plan, its solve included): each plan
takes effect after a latency drawn per plan from a gamma distribution of that
mean and standard deviation (positive and skewed, as solve times are; constant
when ``std`` is 0), from a generator seeded by the episode. This machine's own
solve time is not added, so the plans take effect at the same steps on a fast
host and on a slow or busy one; a plan whose solve here took longer than its
drawn latency is counted (``describe()['solve_over_latency']``), not delayed
more. (The tracker's command still waits the tracker's own measured solve
time within its control period, a fraction of a period that a busy core
lengthens.)

``clock`` says how the realistic mode measures a solve: ``wall`` (the
default) is the solver's wall time, what a dedicated machine would see, but on
a shared one it also counts the other processes that took the core;
``cpu`` is the process's CPU time over the solve, which they do not inflate.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from common.roles import LMPC, NMPC, Controller, Label, StepContext
from labeler.config import CLOCKS, TIMING_MODES
from labeler.expert import Expert
from labeler.tracker import Tracker

log = logging.getLogger(__name__)

LATENCY_STREAM = 0x1A7E
"""Tag mixed with the episode seed for the emulated latency's generator."""


@dataclass(frozen=True, eq=False)
class _Plan:
    states: np.ndarray
    commands: np.ndarray
    step: int
    """Control step of the state it was planned from."""
    ready_step: int
    """First control step at which it may be used."""


class MpcPolicy(Controller):
    """Maps state estimates to tilt-rate commands through the expert and tracker."""

    name = "mpc"

    def __init__(self, expert: Expert, *, timing: str = "realistic", latency_ms: tuple[float, float] = (0.0, 0.0),
                 clock: str = "wall"):
        if timing not in TIMING_MODES:
            raise ValueError(f"mpc: unknown timing mode {timing!r}; choose one of {TIMING_MODES}")
        if clock not in CLOCKS:
            raise ValueError(f"mpc: unknown clock {clock!r}; choose one of {CLOCKS}")
        self.clock = clock
        mean, std = (float(v) for v in latency_ms)
        if not (mean >= 0 and std >= 0) or (std > 0 and mean == 0):
            raise ValueError(f"mpc: latency {mean} +- {std} ms must have mean >= 0 and std >= 0 (and a positive mean when std > 0)")
        if mean > 0 and timing != "realistic":
            raise ValueError("mpc: an emulated latency needs the realistic timing mode (the ideal mode counts no time)")
        self.latency_ms = (mean, std)
        self.expert = expert
        self.dt = expert.dt
        self.tracker = Tracker(expert.model, expert.config.tracker, dt=expert.dt)
        self.timing = timing
        self.counts = {NMPC: 0, LMPC: 0, "failed": 0, "tracker_failed": 0}
        self.plan_ms: list[float] = []
        self.latency_ms_log: list[float] = []
        """Per plan that succeeded: what it waited to take effect (ms): its solve time, or the emulated latency."""
        self.extra_ms: list[float] = []
        self.over_latency = 0
        """Plans whose solve on this machine took longer than their emulated latency (counted, not waited for)."""
        self.reset(0)

    def use_expert(self, expert: Expert) -> None:
        """Plan with ``expert`` from the next reset on, its model the tracker's too; the counts and times go on
        (the privileged MPC gives each episode an expert of its own: :mod:`labeler.privileged`)."""
        self.expert = expert
        self.dt = expert.dt
        self.tracker = Tracker(expert.model, expert.config.tracker, dt=expert.dt)

    def reset(self, seed: int) -> None:
        self._latency_rng = np.random.default_rng([int(seed), LATENCY_STREAM])
        self.expert.forget()
        self._plan: _Plan | None = None
        self._pending: _Plan | None = None
        self._command = np.zeros(2)

    def act(self, state: np.ndarray, context: StepContext) -> np.ndarray:
        step = context.step
        if self._pending is not None and self._pending.ready_step <= step:
            self._plan, self._pending = self._pending, None
        if self._pending is None:
            self._start_plan(state, context)
        if self._plan is None:
            return self._apply(self._command, 0.0)
        t0 = time.process_time()
        result = self.tracker.track(state, self._plan.states, self._plan.commands, step - self._plan.step)
        solve_ms = result.solve_ms if self.clock == "wall" else (time.process_time() - t0) * 1e3
        if result.success:
            command = result.commands[0]
        else:
            self.counts["tracker_failed"] += 1
            stage = min(step - self._plan.step, len(self._plan.commands) - 1)
            command = self._plan.commands[stage]
        return self._apply(command, solve_ms)

    def _start_plan(self, state: np.ndarray, context: StepContext) -> None:
        t0 = time.process_time()
        label: Label = self.expert.plan(state, context)
        solve_ms = label.solve_ms if self.clock == "wall" else (time.process_time() - t0) * 1e3
        self.plan_ms.append(solve_ms)
        if not label.ok:
            self.counts["failed"] += 1
            log.debug("mpc: no label at step %d (%s)", context.step, label.status)
            return
        self.counts[label.solver] += 1
        if self.latency_ms[0] > 0:
            latency_ms = self._extra_latency_ms()  # the emulated machine's latency, its solve included
            self.over_latency += solve_ms > latency_ms
        else:
            latency_ms = solve_ms
        self.latency_ms_log.append(latency_ms)
        delay = int(np.ceil(latency_ms * 1e-3 / self.dt - 1e-9)) if self.timing == "realistic" else 0
        plan = _Plan(label.plan_states, label.plan_commands, context.step, context.step + delay)
        if delay == 0:
            self._plan = plan
        else:
            self._pending = plan

    def _extra_latency_ms(self) -> float:
        """The emulated latency of one plan (0 without one)."""
        mean, std = self.latency_ms
        if mean == 0:
            return 0.0
        extra = mean if std == 0 else float(self._latency_rng.gamma((mean / std) ** 2, std * std / mean))
        self.extra_ms.append(extra)
        return extra

    def _apply(self, command: np.ndarray, solve_ms: float) -> np.ndarray:
        """The command the rig sees this period (realistic: the old one until the new is ready)."""
        command = np.asarray(command, dtype=float)
        if self.timing == "realistic":
            late = min(solve_ms * 1e-3 / self.dt, 1.0)
            applied = late * self._command + (1.0 - late) * command
        else:
            applied = command
        self._command = command
        return applied

    def describe(self) -> dict:
        """Summary fields for ``labyrinth sim``: the timing mode and how plans went."""
        ms = np.asarray(self.plan_ms) if self.plan_ms else np.zeros(1)
        out = {
            "timing": self.timing,
            "clock": self.clock,
            "plans": dict(self.counts),
            "plan_ms": {"median": round(float(np.median(ms)), 3), "p90": round(float(np.percentile(ms, 90)), 3)},
        }
        if self.latency_ms_log:
            total = np.asarray(self.latency_ms_log)
            out["plan_latency_ms"] = {"mean": round(float(total.mean()), 3), "std": round(float(total.std()), 3)}
        if self.latency_ms[0] > 0:
            extra = np.asarray(self.extra_ms) if self.extra_ms else np.zeros(1)
            out["emulated_latency_ms"] = {"mean": self.latency_ms[0], "std": self.latency_ms[1],
                                          "drawn_mean": round(float(extra.mean()), 3), "drawn_std": round(float(extra.std()), 3)}
            plans = len(self.latency_ms_log)
            out["solve_over_latency"] = {"plans": self.over_latency,
                                         "share": round(self.over_latency / plans, 4) if plans else 0.0}
        return out
