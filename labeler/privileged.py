"""The privileged MPC: the closed-loop expert planning with each episode's true ball, in simulation only.

The simulator draws every episode's true rig (``actors.sim.mismatch``); the
ordinary expert plans with the nominal model and never sees it. This one is
told it, for evaluation (issue 36: how much of the expert's falls are its
model's), and as a labeller (:class:`PrivilegedLabeller`, ``labyrinth
collect --controller mpc-privileged``), whose rows name their teacher
``mpc-privileged@DIGEST``, another teacher than the nominal expert::

    policy = PrivilegedMpc(MpcPolicy(expert), truth=read, expert=build)
    obs = rig.reset(seed)          # the rig draws the episode's truth first,
    policy.reset(seed)             # then the policy reads it (read()) and
    u = policy.act(state, context) # plans with it

At each reset it calls ``truth()`` for the episode's :class:`Privilege` and,
when the true model differs from the one it planned with, builds a new expert
for it (``expert(model)``): the plan's model numbers are constants of the
CasADi problem (:class:`labeler.problem.PlanProblem`), so a new model is a new
build, about 1.5 s on the virtual machine, outside the episode's control time
(the commands build these with ``nmpc.compiled`` off, which would compile C for
every episode: ``deploy.controllers``).
The expert's nonlinear plan, its linear fallback and the tracker all get the
true model (damping, rolling resistance, rolling factor).

The board's lean (a tilt offset the sensor does not see) enters as a change
of coordinates, not of model: every state handed on has the lean added to
its tilt, so the plan and the tracker work in the board's true angle, which
is what the shared model's ``sin(tilt)`` wants. Commands are tilt rates, the
same in either coordinate; only the tilt bounds move with the lean (by the
offset, a few tenths of a degree of 9 and 6). The actuators' true lags and the
servo backlash are not told: the plan's model has neither. Nor is what lies
outside the drawn truth: the board's surface irregularities and dents, and
the sensing (latency, noise, lost frames) behind the estimate it is given.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from common import teachers
from common.dynamics import PlateModel
from common.roles import Controller, Label, StepContext
from labeler.expert import Expert, settings
from labeler.policy import MpcPolicy

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Privilege:
    """What the privileged MPC is told of one episode's true rig."""

    model: PlateModel
    """The true ball model (float fields): what the expert plans with."""
    lean: np.ndarray
    """(2,) the board's lean beyond the sensed tilt (rad), added to each state's tilt."""


def _read(truth: Callable[[], Privilege]) -> tuple[Privilege, np.ndarray]:
    """The episode's truth, and its lean checked: two finite angles."""
    told = truth()
    lean = np.asarray(told.lean, dtype=float)
    if lean.shape != (2,) or not np.all(np.isfinite(lean)):
        raise ValueError(f"mpc-privileged: the episode's lean must be two finite angles (rad), got {lean!r}")
    return told, lean


def _built(build: Callable[[PlateModel], Expert], model: PlateModel, seconds: list[float]) -> Expert:
    """``build(model)``, its seconds appended to ``seconds``."""
    t0 = time.perf_counter()
    expert = build(model)
    seconds.append(time.perf_counter() - t0)
    return expert


def _leaning(state: np.ndarray, lean: np.ndarray) -> np.ndarray:
    """A copy of ``state`` with the board's lean added to its tilt (the caller's estimate is left as it was)."""
    seen = np.array(state, dtype=float)
    seen[4:6] += lean
    return seen


class PrivilegedMpc(Controller):
    """:class:`MpcPolicy` with each episode's true ball: see the module docstring."""

    name = "mpc-privileged"

    def __init__(self, policy: MpcPolicy, *, truth: Callable[[], Privilege], expert: Callable[[PlateModel], Expert]):
        self.policy = policy
        self._truth = truth
        self._expert = expert
        self.lean = np.zeros(2)
        self.build_s: list[float] = []
        """Seconds of each expert built for an episode's true model."""

    @property
    def model(self) -> PlateModel:
        """The model the current episode plans with."""
        return self.policy.expert.model

    def reset(self, seed: int) -> None:
        told, lean = _read(self._truth)
        if told.model != self.policy.expert.model:
            self.policy.use_expert(_built(self._expert, told.model, self.build_s))
            log.debug("mpc-privileged: episode %d: expert built for its true model in %.2f s", seed, self.build_s[-1])
        self.lean = lean
        self.policy.reset(seed)

    def act(self, state: np.ndarray, context: StepContext) -> np.ndarray:
        return self.policy.act(_leaning(state, self.lean), context)

    def describe(self) -> dict:
        """The MPC's summary fields, and how many experts were built per true model and how long each took."""
        built = np.asarray(self.build_s) if self.build_s else np.zeros(1)
        return dict(self.policy.describe(), privileged={"experts_built": len(self.build_s),
                                                        "build_s_mean": round(float(built.mean()), 3)})


class PrivilegedLabeller:
    """The privileged expert as a labeller (:class:`common.roles.Labeller`; ``labyrinth collect --controller
    mpc-privileged``): each episode's states are labelled by an expert built for its true ball, each told the
    board's true lean. The rows keep the estimates as the rig gave them (what a network sees) and name their
    teacher ``mpc-privileged@DIGEST`` (:mod:`common.teachers`), never the nominal expert's name.

    The truth is read at the first label after :meth:`forget`, which the collection calls after each reset."""

    def __init__(self, expert: Expert, *, truth: Callable[[], Privilege], build: Callable[[PlateModel], Expert]):
        self.expert = expert
        self.teacher = teachers.name(teachers.PRIVILEGED, settings(expert.config, expert.model, expert.dt))
        self._truth = truth
        self._build = build
        self._told = False
        self.lean = np.zeros(2)
        self.build_s: list[float] = []
        """Seconds of each expert built for an episode's true model."""

    def forget(self) -> None:
        """A new episode: drop the expert's memory and read the truth again at the next label."""
        self.expert.forget()
        self._told = False

    def label(self, state: np.ndarray, context: StepContext) -> Label:
        if not self._told:
            told, self.lean = _read(self._truth)
            if told.model != self.expert.model:
                self.expert = _built(self._build, told.model, self.build_s)
            self._told = True
        return self.expert.label(_leaning(state, self.lean), context)
