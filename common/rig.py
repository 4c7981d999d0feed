"""The rig contract: what every rig (the simulator, a physical board, one of your own) is to its users.

A rig holds ``n`` balls on one board; a controller drives it one control period a step::

    obs = rig.reset(seed)                       # a RigStep: (n, 6) estimates, waypoints, status codes, step
    while obs.running.any():
        obs = rig.step(commands)                # (n, 2) tilt-rate commands

Users of a rig (episodes, the rig actor, the held-out evaluator) know only this module:
:class:`actors.sim.rig.SimRig` and :class:`actors.ros.rig.RosRig` are its two implementations.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from common.geometry import Progress
    from common.layout import Layout

RUNNING, GOAL, FELL, TIMEOUT = "running", "goal", "fell", "timeout"
STATUS_NAMES = np.array([RUNNING, GOAL, FELL, TIMEOUT])
RUN_CODE, GOAL_CODE, FELL_CODE, TIMEOUT_CODE = range(4)
"""Status codes: indices into STATUS_NAMES (every rig reports them, the simulated and the physical)."""


@dataclass(frozen=True)
class RigStep:
    """What the rig reports after a control step, for ``n`` balls."""

    estimate: np.ndarray
    """(n, 6) filtered state (x, y, vx, vy, alpha, beta)."""
    waypoint: np.ndarray
    """(n,) last waypoint reached, tracked on the estimate."""
    codes: np.ndarray
    """(n,) status codes, indices into STATUS_NAMES."""
    step: int

    @property
    def status(self) -> np.ndarray:
        """(n,) one of running, goal, fell, timeout."""
        return STATUS_NAMES[self.codes]

    @property
    def running(self) -> np.ndarray:
        return self.codes == RUN_CODE


@dataclass(frozen=True)
class Outcome:
    """What one episode on a rig came to, scored on the true state: what an episode's result and its recording
    both hold."""

    seed: int
    status: str
    """How it ended: goal, fell, timeout (or running)."""
    steps: int
    time_s: float
    last_waypoint: int
    distance: float
    """Fraction of the path length covered, 0 to 1."""

    def to_json(self) -> dict:
        return {"seed": self.seed, "status": self.status, "steps": self.steps, "time_s": round(self.time_s, 4),
                "last_waypoint": self.last_waypoint, "distance": round(self.distance, 4)}


class Rig(Protocol):
    """A labyrinth with ``n`` balls that a controller drives, one control period a step.

    ``reset`` and ``step`` return the rig's report, a :class:`RigStep`: the (n, 6) estimates, the waypoints
    reached, the status codes, the step.
    """

    n: int
    paced: bool
    """Whether ``step`` returns at the rig's own rate (a physical rig's camera) so that a real-time loop need not sleep."""
    layout: Layout
    """The board."""

    @property
    def dt(self) -> float:
        """The control period (s)."""

    @property
    def rate_max(self) -> float:
        """The largest tilt-rate command its servos take (rad/s)."""

    def reset(self, seed: int) -> RigStep:
        """Start an episode (the simulator's seed; a physical rig resets its board) and report the first state."""

    def step(self, commands: np.ndarray) -> RigStep:
        """Apply the (n, 2) tilt-rate commands for one control period and report the next state."""

    @property
    def true_state(self) -> np.ndarray:
        """(n, 6) what the evaluation scores on (the physical rig's estimate; the simulator's truth)."""

    def true_progress(self, i: int = 0) -> Progress:
        """Progress of ball ``i`` along the path, on that state."""
