"""``labyrinth bench mpc``: speed and reliability of the MPC expert, and its labels against a reference.

Labels ``--states`` states sampled on and around the reference path the way
online DAgger visits them (``labeler.offline.sampling.PerturbedStates``): short
rollouts (``--rollout`` states each) from a perturbed state near the path,
moved on under the expert's command plus the error of an imperfect learner,
each state seen through estimation noise. The first state of a rollout is
labelled cold, the following ones warm (consecutive states of one episode).
The linear MPC is timed on every state as well.

The expert is the online one (``labeler.config.online()``), or with
``--expert-config FILE`` the reference (``ExpertConfig``'s defaults) with the
file's fields. With ``--reference FILE`` (another such file, as
``deploy/experts/reference.json``, the expert before issue 34) every state is
labelled by both, one after the other, so that both are timed in one sitting
on the same core; the rollouts then move on under the reference's labels (the
states are those the reference alone would see with this seed). Both run in
this one process, so both must run on the same BLASFEO (labeler/kernels.py):
to compare ``fast-haswell.json`` with ``fast.json`` or ``reference.json``, run the bench once per file.

Prints JSON: ``blasfeo`` (the BLASFEO build the solvers ran on, as the
libraries this process loaded say: ``casadi`` or ``haswell``), ``label_ms``
(the whole label call, wall time: median, p90 and p99), ``label_cpu_ms`` (the same calls' CPU time, of the labelling thread: on
a machine that other processes load, nearer what a quiet core gives than the
wall time, which counts their turns on the core), ``nmpc_warm_ms`` and ``nmpc_cold_ms`` (the nonlinear MPC's part,
retries included, with the number of labels and their median iterations),
``lmpc_ms``, ``rollouts``, ``nmpc_fraction``, ``fallback_fraction``,
``failed_fraction`` and ``labels_per_s_per_core`` (labels per second of
labelling wall time, one process); with ``--reference`` the same figures of
the reference under ``reference``, and ``labels``: the difference of the two
experts' commands (rad/s, the larger axis) over the states both labelled,
median, p99 and max, and ``labels_by_nmpc`` the same over the states both
labelled by the nonlinear MPC (not where one fell back to the linear one).
Pin it to one core (``--core``) for the per-core figures.

With ``--repeat N`` each expert labels each state N times from the same
memory (its warm start and plans rewound, :meth:`labeler.expert.Expert.rewind`)
and the times are the fastest of the N: on a machine that other processes
load, the least disturbed. The N labels of a state must be the same to the
last bit (a label is a function of the state, the episode and the settings,
not of the machine's speed); ``repeats_differing`` counts the states where
they were not.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from actors.sim.config import RigConfig
from common import layout as layouts
from common.roles import LMPC, NMPC, NONE, StepContext
from deploy.errors import UsageError
from deploy.options import add_layout, non_negative_int, positive_int
from labeler import kernels
from labeler.config import NLP_SOLVERS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mpc", help="speed and reliability of the MPC expert", description=__doc__)
    add_layout(p)
    p.add_argument("--states", type=positive_int, default=300, help="states to label (default: 300)")
    p.add_argument("--rollout", type=positive_int, default=6, help="consecutive states per rollout (default: 6)")
    p.add_argument("--solver", choices=NLP_SOLVERS,
                   help="NLP solver of the nonlinear MPC's cold starts (default: the expert's own)")
    p.add_argument("--expert-config", metavar="FILE", help="JSON file overriding ExpertConfig fields of the expert")
    p.add_argument("--reference", metavar="FILE",
                   help="also label every state with this expert (an --expert-config file, e.g. deploy/experts/reference.json)")
    p.add_argument("--core", type=non_negative_int, help="CPU to pin to (default: as started)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the sampled states (default: 0)")
    p.add_argument("--repeat", type=positive_int, default=1,
                   help="label each state this many times from the same memory, timing the fastest (default: 1)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    if args.core is not None:
        os.sched_setaffinity(0, {args.core})
    layout = layouts.load(args.layout)
    rig = RigConfig()
    configs = {"expert": _config(args.expert_config, args.solver)}
    if args.reference:
        configs["reference"] = _config(args.reference, None)
        _same_blasfeo(configs["expert"], configs["reference"])
    experts = {name: _Timed(_expert(layout, rig, cfg), args.repeat) for name, cfg in configs.items()}
    driver = experts["reference" if args.reference else "expert"]

    def label(seen: np.ndarray, context: StepContext) -> np.ndarray:
        for timed in experts.values():
            timed.label(seen, context)
        return driver.commands[-1]

    labelled, episode = drive_rollouts(layout, rig, args.seed, args.states, args.rollout, label)
    result = {"layout": layout.name, "states": labelled, "rollouts": episode, **experts["expert"].figures()}
    if args.reference:
        result["reference"] = experts["reference"].figures()
        ours, theirs = experts["expert"], experts["reference"]
        result["labels"] = command_differences(ours.commands, theirs.commands)
        both = [a == b == NMPC for a, b in zip(ours.solvers, theirs.solvers)]
        result["labels_by_nmpc"] = command_differences(np.asarray(ours.commands)[both], np.asarray(theirs.commands)[both])
    print(json.dumps(result))
    return 0


def drive_rollouts(layout, rig: RigConfig, seed: int, states: int, rollout: int, label) -> tuple[int, int]:
    """Label ``states`` states sampled as DAgger visits them (the module docstring): rollouts of up to ``rollout``
    consecutive states, each moved on under the command ``label(seen, context)`` returns (zeros where it is not
    finite) and ended early when the ball leaves the board. Returns (states labelled, rollouts)."""
    from labeler.offline.sampling import Perturbation, PerturbedStates

    sampler = PerturbedStates(layout, rig.model, Perturbation(), np.random.default_rng(seed), dt=rig.dt)
    episode = labelled = 0
    while labelled < states:
        state, waypoint = sampler.start()
        for step in range(min(rollout, states - labelled)):
            command = label(sampler.observe(state), StepContext(step=step, waypoint=waypoint, episode=episode))
            labelled += 1
            state = sampler.advance(state, command if np.all(np.isfinite(command)) else np.zeros(2))
            if not sampler.on_board(state):
                break
        episode += 1
    return labelled, episode


def _same_blasfeo(ours, theirs) -> None:
    """UsageError unless both expert configs run on the same BLASFEO (one per process, labeler/kernels.py)."""
    from labeler import kernels

    mine, other = kernels.resolve(ours.nmpc.blasfeo), kernels.resolve(theirs.nmpc.blasfeo)
    if mine != other:
        raise UsageError(f"bench mpc: the expert runs on blasfeo {mine!r} and --reference on "
                         f"{other!r}, and one process runs on one BLASFEO: run `bench mpc` once per "
                         "file, or compare with `bench label --reference`, whose reference labels in other processes")


def _config(path: str | None, solver: str | None):
    """The online expert's config (``labeler.config.online()``, or the reference overridden by the file at
    ``path``), its cold solver ``solver`` if given."""
    from dataclasses import replace

    from deploy.options import online_expert_config

    cfg = online_expert_config(path)
    return replace(cfg, nmpc=replace(cfg.nmpc, solver=solver)) if solver else cfg


def _expert(layout, rig: RigConfig, cfg):
    from labeler.expert import Expert

    return Expert(layout, rig.model, cfg, dt=rig.dt)


class _Timed:
    """One expert labelling the bench's states, with what each label cost."""

    def __init__(self, expert, repeat: int = 1):
        self.expert = expert
        self.repeat = repeat
        self.differing = 0
        """States whose repeated labels were not all the same."""
        self.label_ms: list[float] = []
        self.label_cpu_ms: list[float] = []
        self.nmpc_ms = {True: [], False: []}
        self.iterations = {True: [], False: []}
        self.lmpc_ms: list[float] = []
        self.solvers: list[str] = []
        self.commands: list[np.ndarray] = []

    def label(self, state: np.ndarray, context: StepContext) -> None:
        start = self.expert.checkpoint() if self.repeat > 1 else None
        wall, cpu, labels = [], [], []
        for i in range(self.repeat):
            if i:
                self.expert.rewind(start)
            t0, c0 = time.perf_counter(), time.thread_time()
            labels.append(self.expert.label(state, context))
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
        label = labels[-1]  # the one the expert's memory now follows
        self.differing += any(not _same(other, label) for other in labels)
        self.label_ms.append(min(wall))
        self.label_cpu_ms.append(min(cpu))
        self.nmpc_ms[label.warm].append(min(other.nmpc_ms for other in labels))
        if label.solver == NMPC:
            self.iterations[label.warm].append(label.iterations)
        self.solvers.append(label.solver)
        self.commands.append(label.commands if label.ok else np.full(2, np.nan))
        self.lmpc_ms.append(self.expert.lmpc.solve(state, context.waypoint).solve_ms)

    def figures(self) -> dict:
        n, c = len(self.solvers), self.expert.config
        return {
            "solver": c.nmpc.solver,
            "warm_solver": c.nmpc.warm_solver,
            "horizon": c.nmpc.horizon,
            "compiled": self.expert.nmpc.library is not None,
            "blasfeo": kernels.running(),
            "qp_solver": c.lmpc.solver,
            "label_ms": _stats(self.label_ms),
            "label_cpu_ms": _stats(self.label_cpu_ms),
            "nmpc_warm_ms": _stats(self.nmpc_ms[True], self.iterations[True]),
            "nmpc_cold_ms": _stats(self.nmpc_ms[False], self.iterations[False]),
            "lmpc_ms": _stats(self.lmpc_ms),
            "nmpc_fraction": round(self.solvers.count(NMPC) / n, 4),
            "fallback_fraction": round(self.solvers.count(LMPC) / n, 4),
            "failed_fraction": round(self.solvers.count(NONE) / n, 4),
            "labels_per_s_per_core": round(n / (sum(self.label_ms) * 1e-3), 1),
            **({"repeat": self.repeat, "repeats_differing": self.differing} if self.repeat > 1 else {}),
        }


def _same(a, b) -> bool:
    """Whether two labels of one state are the same: solver, status and commands to the last bit."""
    same_commands = (a.commands is None and b.commands is None) or (
        a.commands is not None and b.commands is not None and np.array_equal(a.commands, b.commands))
    return a.solver == b.solver and a.status == b.status and same_commands


def command_differences(commands, reference) -> dict:
    """The larger axis's |command - reference command| over the states both experts labelled (rad/s)."""
    d = np.abs(np.asarray(commands) - np.asarray(reference)).max(axis=1)
    d = d[np.isfinite(d)]
    if not len(d):
        return {"compared": 0}
    return {"compared": int(len(d)), "median": float(np.median(d)), "p99": float(np.percentile(d, 99)),
            "max": float(d.max())}


def _stats(values: list[float], iterations: list[int] | None = None) -> dict:
    out = {"median": None, "p90": None, "p99": None}
    if values:
        v = np.asarray(values)
        out = {key: round(float(np.percentile(v, q)), 3) for key, q in (("median", 50), ("p90", 90), ("p99", 99))}
    if iterations is not None:
        out["labels"] = len(values)
        out["median_iterations"] = float(np.median(iterations)) if iterations else None
    return out
