"""``labyrinth eval``: the method's table 3.1 and figure 3.2 for several controllers, on the same seeds.

Each ``--controllers`` SPEC is ``baseline``, ``mpc``, ``mpc@MEAN,STD`` (the MPC
with an emulated per-plan latency, e.g. ``mpc@46,32`` for the real rig's
expert), ``nn:MODEL`` or ``moe:POLICY``; ``mpc:FILE`` (or ``mpc@MEAN,STD:FILE``)
is the MPC with the settings of an ``--expert-config`` file (``deploy/experts/``), so
that two experts share one table; ``mpc-privileged`` (in the same forms) is the
MPC told each episode's true ball (:mod:`labeler.privileged`), on the simulator
only. Every controller runs ``--runs``
episodes on the seeds ``--seed`` on, in this one process pinned to one core,
so that control time (wall time per control step) is measured the same way
for all. ``--out DIR`` gets ``report.md`` (the table, the real rig's columns
beside it, every run below), ``report.json`` (keyed by controller),
``last_waypoints_<controller>.png`` (figure 3.2) and ``trajectories.png``.

``--rig ros`` runs the same table on a physical CyberRunner board over ROS 2
(``actors/ros/rig.py``; connect with ``--connect`` to the router the rig's
bridge or rmw_zenoh reaches): the runs follow one another with a reset
between them, and each is scored on the estimate, as the method's table was.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from common.wire.transport import DEFAULT_ENDPOINT
from deploy import controllers
from deploy.controllers import ControllerOptions
from deploy.errors import UsageError
from deploy.options import RigOptions, RosOptions, add_layout, non_negative_int, online_expert_config, positive_int

_SPEC = re.compile(r"^(baseline|mpc(?P<privileged>-privileged)?(@(?P<mean>[0-9.]+)(,(?P<std>[0-9.]+))?)?(:(?P<expert>.+))?"
                   r"|(?P<kind>nn|moe):(?P<model>.+))$")


@dataclass(frozen=True)
class Spec:
    """One column of the report."""

    label: str
    """The SPEC as given (the column's name)."""
    controller: ControllerOptions

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.label).strip("_")


def split_specs(text: str) -> list[str]:
    """The SPECs of a comma-separated list: ``mpc@46,32`` keeps its own comma (a bare number after an
    ``mpc@MEAN`` is its STD, with or without an expert file: ``mpc@46,32:FILE``)."""
    specs: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if specs and re.fullmatch(r"mpc(-privileged)?@[0-9.]+", specs[-1]) and re.fullmatch(r"[0-9.]+(:.+)?", part):
            specs[-1] += f",{part}"
        elif part:
            specs.append(part)
    return specs


def parse_spec(text: str, mpc_clock: str = "wall") -> Spec:
    m = _SPEC.match(text.strip())
    if not m:
        raise UsageError(f"--controllers: {text!r} is not a controller; use baseline, mpc, mpc@MEAN,STD, mpc:FILE, "
                         "mpc-privileged (the same forms), nn:MODEL or moe:POLICY")
    if m.group("kind"):
        return Spec(text, ControllerOptions(name="nn", model=m.group("model")))
    if text.startswith("mpc"):
        latency = (float(m.group("mean")), float(m.group("std") or 0.0)) if m.group("mean") else (0.0, 0.0)
        expert = online_expert_config(m.group("expert"))
        name = controllers.PRIVILEGED if m.group("privileged") else "mpc"
        return Spec(text, ControllerOptions(name=name, mpc_latency_ms=latency, mpc_clock=mpc_clock, mpc_expert=expert))
    return Spec(text, ControllerOptions(name=text))


@dataclass(frozen=True)
class EvalOptions:
    """Everything ``labyrinth eval`` is told."""

    specs: tuple[Spec, ...]
    layout: str
    runs: int
    seed: int
    out: Path
    rig: RigOptions
    json: bool = False
    core: int | None = None
    physical: RosOptions = RosOptions()
    """``--rig ros``: a board over ROS 2 instead of the simulator."""
    connect: tuple[str, ...] = ()
    """The router to reach the board through (with ``--rig ros``)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "EvalOptions":
        specs = tuple(parse_spec(s, args.mpc_clock) for s in split_specs(args.controllers))
        if not specs:
            raise UsageError("--controllers: name at least one controller")
        labels = [s.label for s in specs]
        if len(set(labels)) != len(labels):
            raise UsageError(f"--controllers: {labels} names a controller twice")
        return cls(specs=specs, layout=args.layout, runs=args.runs, seed=args.seed, out=Path(args.out),
                   rig=RigOptions.from_args(args), json=args.json, core=args.core,
                   physical=RosOptions.from_args(args), connect=tuple(args.connect or ()))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="table 3.1 and figure 3.2 for several controllers on the same seeds", description=__doc__)
    p.add_argument("--controllers", required=True, metavar="SPEC[,SPEC...]",
                   help="baseline, mpc, mpc@MEAN,STD, mpc:FILE (an --expert-config file), mpc-privileged (the MPC "
                   "planning with each episode's true ball, simulator only; the same forms), nn:MODEL, moe:POLICY, "
                   "comma-separated")
    add_layout(p)
    p.add_argument("--runs", type=positive_int, default=15, help="episodes per controller (default: 15)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the first run; run i uses seed+i (default: 0)")
    p.add_argument("--out", default="eval", metavar="DIR", help="where the report goes (default: eval)")
    p.add_argument("--core", type=int, help="CPU to pin to (default: the first one allowed)")
    p.add_argument("--json", action="store_true", help="print report.json's content")
    controllers.add_mpc_clock(p)
    RigOptions.add(p)
    RosOptions.add(p)
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="with --rig ros: the Zenoh router to reach the board through (default: tcp/127.0.0.1:7447)")
    p.set_defaults(handler=lambda args: main(EvalOptions.from_args(args)))


def main(options: EvalOptions) -> int:
    from actors.sim.rig import SimRig
    from actors.threads import limit_blas_threads
    from common import layout as layouts

    core = options.core if options.core is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    limit_blas_threads(1)
    board = layouts.load(options.layout)
    rig_cfg = options.rig.config()
    seeds = list(range(options.seed, options.seed + options.runs))
    sim = None if options.physical.rig == "ros" else SimRig(board, rig_cfg)
    truth = controllers.simulator_truth(sim) if sim is not None else None  # a physical board has none
    built = [(s, controllers.make(s.controller, board, rig_cfg, truth=truth)) for s in options.specs]  # every model checked first
    with contextlib.ExitStack() as stack:
        if sim is None:
            from actors.ros.rig import RosRig
            from common.wire.transport import TransportConfig, open_session

            session = open_session(TransportConfig(connect=options.connect or (DEFAULT_ENDPOINT,), identity="actor"))
            stack.callback(session.close)
            rig = stack.enter_context(RosRig(session, board, rig_cfg, options.physical.config()))
        else:
            rig = sim
        return _run(options, board, rig, rig_cfg, seeds, built, core)


def _run(options: EvalOptions, board, rig, rig_cfg, seeds, built, core) -> int:
    from actors.episode import run_episode
    from actors.episode import Summary
    from actors.eval_table import Table
    from deploy import plotting

    reports, trajectories = {}, {}
    bar = tqdm(total=len(built) * len(seeds), desc=f"eval {board.name}", unit="run", file=sys.stderr,
               disable=not sys.stderr.isatty())
    for spec, controller in built:
        results = []
        if hasattr(rig, "rehearse_with"):  # a physical rig's wait for each frame warms this controller's step
            rig.rehearse_with(lambda controller=controller: controller)
        for seed in seeds:
            results.append(run_episode(rig, controller, seed, record=True))
            bar.update(1)
            bar.set_postfix(controller=spec.label, status=results[-1].status)
        reports[spec.label] = Summary.of(results).to_json()
        described = controllers.describe(controller)
        for key in ("plan_latency_ms", "solve_over_latency", "privileged"):
            if described.get(key):
                reports[spec.label][key] = described[key]
        trajectories[spec.label] = [{"trajectory": r.trajectory.tolist(), "status": r.status} for r in results]
    bar.close()
    table = Table(board.name, tuple(seeds), reports)
    out = options.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.md").write_text(table.markdown())
    data = {"board": board.name, "seeds": seeds, "core": core, "controllers": table.to_json()}
    (out / "report.json").write_text(json.dumps(data, indent=1))
    for spec in options.specs:
        plotting.draw_last_waypoints(board, reports[spec.label]["last_waypoints"], out / f"last_waypoints_{spec.slug}.png",
                                     title=f"{board.name}, {spec.label}")
    plotting.draw_trajectories(board, trajectories, out / "trajectories.png")
    if options.json:
        print(json.dumps(data))
    else:
        print(table.markdown(runs=False))
        print(f"report: {out / 'report.md'}")
    return 0

