"""Collecting labelled states on the simulated rig, for behaviour cloning and DAgger.

A :class:`~common.roles.Controller` drives the ball and a
:class:`~common.roles.Labeller` labels exactly the state estimate the driver
saw, at every step; both are parameters, so the same loop serves behaviour
cloning (the expert labels what the expert's closed loop visits), DAgger (the
network drives, the expert labels) and any mixture. Each row keeps its
label's provenance (solver, status, solve time, warm start); a state no solver
could label is kept with NaN commands and never trained on. Each episode
becomes one shard frame::

    with ShardWriter(out, meta=...) as writer:
        collect(rig, driver=policy, labeller=expert, seeds=range(20), writer=writer, run="bc-1")

A stateless controller (the baseline, the network) labels through
:class:`ControllerLabeller`: its own command for that state.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from common.rig import Rig
from common.files.dataset import NO_POLICY, UNLABELLED, Samples, ShardWriter, episode_id
from common import teachers
from common.roles import Controller, Label, Labeller, StateRefused, StepContext

log = logging.getLogger(__name__)

REFUSED = "refused"
"""Status of a row whose state the labeller refused (the reason is logged)."""


class ControllerLabeller:
    """A stateless controller as a labeller: its command for the state, timed; the solver is its name."""

    def __init__(self, controller: Controller):
        self.controller = controller
        self.name = controller.name
        self.teacher = teachers.controller(controller.name)

    def label(self, state: np.ndarray, context: StepContext) -> Label:
        t0 = time.perf_counter()
        commands = np.asarray(self.controller.act(state, context), dtype=float)
        ms = (time.perf_counter() - t0) * 1e3
        return Label(commands=commands, solver=self.controller.name, status="ok", solve_ms=ms, iterations=0,
                     warm=False, nmpc_ms=0.0)

    def forget(self) -> None:
        self.controller.reset(0)


@dataclass(frozen=True)
class CollectStats:
    """What a collection run produced."""

    episodes: int
    samples: int
    statuses: dict
    """Episode end status -> count."""
    labels: dict
    """Labelling solver -> rows (``none``: no solver could label the state)."""


def collect(
    rig: Rig,
    *,
    driver: Controller,
    labeller: Labeller,
    seeds: Iterable[int],
    writer: ShardWriter,
    run: str,
    source: str = "offline",
    policy_version: int = NO_POLICY,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> CollectStats:
    """Run one episode per seed; label every state the driver visits and append it to ``writer``.

    ``run`` names this collection run: episode ids are :func:`common.files.dataset.episode_id`
    of it and the seed, so that runs writing into one dataset never share one.
    ``noise`` (rad/s) is the standard deviation of Gaussian noise added to the
    executed command, never to the label: it widens the visited states around
    the driver's path (DART-style) so that the learner sees how to recover.
    """
    if rig.n != 1:
        raise ValueError("collect drives a single-ball rig; build the rig with one ball (n=1)")
    if not noise >= 0:
        raise ValueError(f"collect: noise {noise} must be >= 0 (the std of the noise on the executed command, rad/s)")
    rng = rng if rng is not None else np.random.default_rng(0)
    # A labeller that wraps the driver answers with the driver's command: drive with it.
    same = isinstance(labeller, ControllerLabeller) and labeller.controller is driver
    limit = rig.rate_max
    statuses: dict[str, int] = {}
    labels: dict[str, int] = {}
    episodes = samples = 0
    for seed in seeds:
        episode = episode_id(run, seed)
        obs = rig.reset(seed)
        driver.reset(seed)
        labeller.forget()
        rows = _Rows()
        while obs.running[0]:
            context = StepContext(obs.step, int(obs.waypoint[0]), episode)
            estimate = obs.estimate[0].copy()
            label = _label(labeller, estimate, context)
            u = label.commands if same and label.ok else driver.act(estimate, context)
            rows.add(estimate, context, label)
            if noise > 0:
                u = np.clip(u + rng.normal(0.0, noise, 2), -limit, limit)
            obs = rig.step(u)
        writer.append(rows.samples(episode, source=source, policy_version=policy_version, teacher=labeller.teacher))
        status = str(obs.status[0])
        statuses[status] = statuses.get(status, 0) + 1
        for solver in rows.solvers:
            labels[solver] = labels.get(solver, 0) + 1
        if rows.refused:
            log.warning("collect: episode %d (seed %d): the labeller refused %d state(s), kept unlabelled; first: %s",
                        episode, seed, len(rows.refused), rows.refused[0])
        episodes += 1
        samples += len(rows.states)
    return CollectStats(episodes, samples, statuses, labels)


def _label(labeller: Labeller, state: np.ndarray, context: StepContext) -> Label | str:
    try:
        return labeller.label(state, context)
    except StateRefused as exc:
        return str(exc)


class _Rows:
    """One episode's rows, column by column."""

    def __init__(self):
        self.states, self.commands, self.steps, self.waypoints = [], [], [], []
        self.solvers, self.statuses, self.solve_ms, self.warm = [], [], [], []
        self.refused: list[str] = []

    def add(self, state: np.ndarray, context: StepContext, label: Label | str) -> None:
        self.states.append(state)
        self.steps.append(context.step)
        self.waypoints.append(context.waypoint)
        if isinstance(label, str):
            self.refused.append(label)
            self.commands.append(np.full(2, np.nan))
            self.solvers.append(UNLABELLED)
            self.statuses.append(REFUSED)
            self.solve_ms.append(np.nan)
            self.warm.append(False)
            return
        self.commands.append(label.commands if label.ok else np.full(2, np.nan))
        self.solvers.append(label.solver if label.ok else UNLABELLED)
        self.statuses.append(label.status)
        self.solve_ms.append(label.solve_ms)
        self.warm.append(label.warm)

    def samples(self, episode: int, *, source: str, policy_version: int, teacher: str) -> Samples:
        return Samples.build(np.array(self.states), np.array(self.commands), episode=episode, step=np.array(self.steps),
                             source=source, solver=self.solvers, status=self.statuses,
                             solve_ms=np.array(self.solve_ms), warm=np.array(self.warm), policy_version=policy_version,
                             waypoint=np.array(self.waypoints), teacher=teacher)
