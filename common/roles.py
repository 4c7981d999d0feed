"""The roles of the system, declared in one place.

Every part of labyrinth-dagger plays one of three roles, and the roles meet
only through these interfaces (and, across processes, through the messages of
:mod:`common.wire.messages`):

* a :class:`Controller` maps a state estimate to two tilt-rate commands; an
  episode on the rig runs one in its loop (``actors.episode.run_episode``)::

      obs = rig.reset(seed)
      controller.reset(seed)
      while obs.running[0]:
          context = StepContext(step=obs.step, waypoint=int(obs.waypoint[0]), episode=seed)
          u = controller.act(obs.estimate[0], context)   # (6,) -> (2,)
          obs = rig.step(u)

* a :class:`Labeller` answers a visited state with the expert's command and
  its provenance (a :class:`Label`)::

      label = labeller.label(state, context)
      if label.ok:
          keep(state, label.commands, label.solver)

* a :class:`Learner` aggregates labelled pairs and trains the policy on them::

      learner.add(samples)
      if learner.due():
          publish(learner.train())

The rig they drive is a :class:`common.rig.Rig`: the simulated one (``actors.sim.rig.SimRig``)
or a physical board over ROS 2 (``actors.ros.rig.RosRig``); the loop above is
the same for both. None of them knows whether it runs in one process or spread
over a cluster.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Protocol

import numpy as np

from common.samples import Samples
from common.solvers import LABEL_SOLVERS, LMPC, NMPC, NONE  # noqa: F401  (the names the roles answer with)

if TYPE_CHECKING:  # a Learner's weights; the model file module (I/O) is not imported by the roles
    from common.geometry import Progress
    from common.files.modelfile import PolicyWeights


@dataclass(frozen=True)
class StepContext:
    """Where a state sits in its episode: what a controller or labeller may know besides the state."""

    step: int
    """Control steps since the episode began."""
    waypoint: int
    """Index of the last waypoint reached, as tracked on the state estimate."""
    episode: int = -1
    """Episode identifier, so that a controller or labeller can tell episodes apart (-1: none)."""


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

    def describe(self) -> dict:
        """Summary fields the controller reports about itself (timing mode, inference path, ...)."""
        return {}


@dataclass(frozen=True, eq=False, kw_only=True)
class Label:
    """The expert's answer for exactly one visited state, with its provenance."""

    commands: np.ndarray | None
    """(2,) tilt-rate commands (rad/s), or None when no solver could answer."""
    solver: str
    """Which solver gave the commands: one of :data:`LABEL_SOLVERS`."""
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


class StateRefused(ValueError):
    """A state a labeller will not label (non-finite, off the board, ...); the message says why."""


class Labeller(Protocol):
    """Labels visited states (the MPC expert is one)."""

    teacher: str
    """Who the labels are from, as each dataset row names it (:mod:`common.teachers`)."""

    def label(self, state: np.ndarray, context: StepContext) -> Label:
        """The expert's command for ``state``; a state it will not label raises :class:`StateRefused`."""

    def forget(self) -> None:
        """Drop any memory of earlier states (the next label starts cold)."""


class Learner(ABC):
    """Aggregates labelled pairs and trains the policy on everything gathered so far."""

    @abstractmethod
    def add(self, samples: Samples) -> None:
        """Store labelled pairs (rows a solver could not label are kept but never trained on)."""

    @abstractmethod
    def due(self) -> bool:
        """Whether enough new pairs arrived since the last training to train again."""

    @abstractmethod
    def train(self) -> PolicyWeights:
        """Train on every usable pair so far; the new policy, with its version bumped."""

    @abstractmethod
    def latest(self) -> PolicyWeights | None:
        """The newest trained policy (None before the first training)."""
