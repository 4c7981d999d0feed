"""The one interface every controller has: state estimate in, two commands out.

The baseline, the MPC expert and the network policy all plug into the rig this
way::

    controller.reset(seed)
    while running:
        u = controller.act(estimate, context)   # (6,) -> (2,) tilt-rate commands
        estimate, context = rig.step(u)
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepContext:
    """What a controller may know besides the state estimate."""

    step: int
    """Control steps since the episode began."""
    waypoint: int
    """Index of the last waypoint reached, as tracked on the state estimate."""
    episode: int = 0
    """Episode identifier (its seed), so a controller can tell episodes apart."""


class Controller(ABC):
    """Maps a state estimate to tilt-rate commands."""

    name: str = "controller"

    def reset(self, seed: int) -> None:
        """Forget everything from the previous episode."""

    @abstractmethod
    def act(self, state: np.ndarray, context: StepContext) -> np.ndarray:
        """Two tilt-rate commands (rad/s) for the (6,) state estimate."""

    def act_batch(self, states: np.ndarray, waypoints: np.ndarray, step: int) -> np.ndarray:
        """(n, 2) commands for (n, 6) states; controllers override this when they can vectorise."""
        return np.stack([self.act(s, StepContext(step, int(w))) for s, w in zip(states, waypoints)])
