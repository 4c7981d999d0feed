"""What every MPC block returns: whether it succeeded, why not, and what it cost.

The nonlinear plan (:class:`labeler.nmpc.Plan`) and the condensed QPs
(:class:`labeler.condensed.QpResult`) extend :class:`SolveResult`, and both
decide success the same way, in :func:`judge`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False, kw_only=True)
class SolveResult:
    """One solve of an MPC block."""

    success: bool
    """Converged, finite and within the block's CPU time limit."""
    status: str
    """The solver's return status, or why the solve was rejected."""
    iterations: int
    """Solver iterations (-1 when the solver does not report them)."""
    solve_ms: float
    """Wall time of the solve call (ms)."""


def judge(stats: dict, values: np.ndarray, cpu_ms: float, time_limit_s: float) -> tuple[bool, str]:
    """(success, status) of a solve from the solver's ``stats()``: converged, finite, within its CPU time.

    ``cpu_ms`` is the CPU time the solving thread spent (``time.thread_time``),
    not its wall time: the same state and warm start then get the same verdict,
    and so the same label, on an idle machine and on a loaded one (where wall
    time also counts the other processes that took the core). The iteration
    limit bounds the work; the CPU limit only guards against a runaway solve.
    """
    status = str(stats.get("return_status", "unknown"))
    success = bool(stats.get("success", False))
    if success and not np.all(np.isfinite(values)):
        return False, "non-finite solution"
    if success and cpu_ms > time_limit_s * 1e3:
        return False, f"over the CPU time limit of {time_limit_s * 1e3:g} ms"
    return success, status


def iterations(stats: dict) -> int:
    """The iteration count a CasADi solver reports (``iter_count`` or ``iter``), -1 if none."""
    value = stats.get("iter_count", stats.get("iter"))
    return int(value) if value is not None else -1
