"""``labyrinth bench mpc``: speed and reliability of the MPC expert.

Labels ``--states`` states sampled on and around the reference path the way
online DAgger visits them (``labeler.offline.sampling.PerturbedStates``): short
rollouts (``--rollout`` states each) from a perturbed state near the path,
moved on under the expert's command plus the error of an imperfect learner,
each state seen through estimation noise. The first state of a rollout is
labelled cold, the following ones warm (consecutive states of one episode).
The linear MPC is timed on every state as well.

Prints JSON: ``nmpc_warm_ms``, ``nmpc_cold_ms``, ``lmpc_ms`` (each median and
p90, and for the NMPC the number of labels and their median iterations),
``rollouts``, ``nmpc_fraction``, ``fallback_fraction``, ``failed_fraction``
and ``labels_per_s_per_core`` (labels per second of labelling wall time, one
process). Pin it to one core (``taskset -c 1``) for the per-core figure.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from actors.sim.config import RigConfig
from common import layout as layouts
from common.roles import LMPC, NMPC, NONE, StepContext
from deploy.options import add_layout, non_negative_int, positive_int
from labeler.config import NLP_SOLVERS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mpc", help="speed and reliability of the MPC expert", description=__doc__)
    add_layout(p)
    p.add_argument("--states", type=positive_int, default=300, help="states to label (default: 300)")
    p.add_argument("--rollout", type=positive_int, default=6, help="consecutive states per rollout (default: 6)")
    p.add_argument("--solver", choices=NLP_SOLVERS, default=NLP_SOLVERS[0],
                   help=f"NLP solver of the nonlinear MPC (default: {NLP_SOLVERS[0]})")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the sampled states (default: 0)")
    p.set_defaults(handler=lambda args: main(args.layout, args.states, args.rollout, args.solver, args.seed))


def main(layout_name: str, states: int, rollout: int, solver: str, seed: int) -> int:
    from labeler.config import ExpertConfig
    from labeler.expert import Expert
    from labeler.offline.sampling import Perturbation, PerturbedStates

    layout = layouts.load(layout_name)
    rig = RigConfig()
    base = ExpertConfig()
    expert = Expert(layout, rig.model, replace(base, nmpc=replace(base.nmpc, solver=solver)), dt=rig.dt)
    sampler = PerturbedStates(layout, rig.model, Perturbation(), np.random.default_rng(seed), dt=rig.dt)
    times = {True: [], False: []}
    iterations = {True: [], False: []}
    lmpc, solvers = [], []
    busy = 0.0
    episode = 0
    while len(solvers) < states:
        state, waypoint = sampler.start()
        for step in range(min(rollout, states - len(solvers))):
            seen = sampler.observe(state)
            t0 = time.perf_counter()
            label = expert.label(seen, StepContext(step=step, waypoint=waypoint, episode=episode))
            busy += time.perf_counter() - t0
            times[label.warm].append(label.nmpc_ms)
            if label.solver == NMPC:
                iterations[label.warm].append(label.iterations)
            solvers.append(label.solver)
            lmpc.append(expert.lmpc.solve(seen, waypoint).solve_ms)
            state = sampler.advance(state, label.commands if label.ok else np.zeros(2))
            if not sampler.on_board(state):
                break
        episode += 1
    n = len(solvers)
    result = {
        "layout": layout.name,
        "states": n,
        "rollouts": episode,
        "solver": expert.config.nmpc.solver,
        "qp_solver": expert.config.lmpc.solver,
        "nmpc_warm_ms": _stats(times[True], iterations[True]),
        "nmpc_cold_ms": _stats(times[False], iterations[False]),
        "lmpc_ms": _stats(lmpc),
        "nmpc_fraction": round(solvers.count(NMPC) / n, 4),
        "fallback_fraction": round(solvers.count(LMPC) / n, 4),
        "failed_fraction": round(solvers.count(NONE) / n, 4),
        "labels_per_s_per_core": round(n / busy, 1),
    }
    print(json.dumps(result))
    return 0


def _stats(values: list[float], iterations: list[int] | None = None) -> dict:
    out = {"median": None, "p90": None}
    if values:
        v = np.asarray(values)
        out = {"median": round(float(np.median(v)), 3), "p90": round(float(np.percentile(v, 90)), 3)}
    if iterations is not None:
        out["labels"] = len(values)
        out["median_iterations"] = float(np.median(iterations)) if iterations else None
    return out
