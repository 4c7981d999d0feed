"""``labyrinth dagger``: the online DAgger pipeline on one machine, from a random network to the end.

Starts an embedded Zenoh router (or joins ``--connect``), the learner, the
labeller service (a local Ray pool of ``--labelers`` MPC experts), the rig
actor and the evaluator as separate processes, and ends the run at the first
of ``--increments`` K, an evaluated distance of ``--until-distance`` D, or
``--budget-s`` S. Then it compares the final network with the expert on the
same held-out seeds (``deploy/run_end.py``) and writes everything to ``--run-dir``: dataset shards,
the weights of every version, metrics JSONL, the final model, the DAgger
curve (``dagger_curve.png``), the comparison (``comparison.md``: ``labyrinth eval``'s table),
``summary.json`` (its fields: ``deploy/run_summary.py``), and the options each role
process was handed (``config/NAME.json``, its whole options value, which it reads with ``--settings``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from actors.rig_actor import ActorConfig
from common import layout as layouts
from common.files import mixture
from deploy import net, options
from deploy.commands.learner import add_learner_flags
from deploy.online_run import COMMAND_SET, DaggerOptions
from deploy.roles import default_labelers, learner_config

if TYPE_CHECKING:
    from actors.eval_table import Table
    from deploy.run_summary import RunSummary


ACTOR_FLAGS = options.ConfigFlags(ActorConfig, defaults=DaggerOptions().actor)
"""The rig actor's flags, as ``labyrinth actor`` has them, over the run's defaults (the expert drives at first)."""
FLAGS = options.ConfigFlags(DaggerOptions, skip=COMMAND_SET, defaults=DaggerOptions(labelers=default_labelers()),
                            dest_prefix="")
"""A flag per DaggerOptions field but those the command sets (plain dests: ``drill`` gives them its defaults)."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dagger", help="run the online DAgger pipeline on this machine", description=__doc__)
    add_dagger_options(p)
    p.set_defaults(handler=handle)


def add_dagger_options(p: argparse.ArgumentParser, *, layout_default: str = "brio") -> None:
    options.add_layout(p)
    p.add_argument("--run-dir", metavar="DIR", help="where everything goes (default: runs/RUN_ID)")
    p.add_argument("--run-id", metavar="ID", help="the run's id (default: from the time)")
    p.add_argument("--init", metavar="MODEL", help="start from this model instead of a random network")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.add_argument("--restarts", type=options.non_negative_int, default=3, metavar="N",
                   help="restart a role whose process dies, up to N times each, with backoff (default: 3; 0: the "
                        "first death ends the run)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--expert-config", metavar="FILE",
                   help="JSON file of the expert's settings (the labellers and the final comparison's MPC) over the "
                        "reference expert's (ExpertConfig; deploy/experts/, e.g. reference.json; default: none, the "
                        "default expert, labeler.config.online())")
    FLAGS.add(p.add_argument_group("the run (deploy/online_run.py: DaggerOptions)"))
    ACTOR_FLAGS.add(p.add_argument_group("rig actor (actors/rig_actor.py: ActorConfig)"))
    g = p.add_argument_group("learner (learner/config.py: LearnerConfig)")
    add_learner_flags(g, config_flag="--learner-config")
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", help="use this router instead of an embedded one")
    g.add_argument("--listen", metavar="ENDPOINT", help="the embedded router's endpoint (default: a free port on 127.0.0.1)")
    options.add_rig(p)
    options.RosOptions.add(p)


def dagger_options(args: argparse.Namespace) -> DaggerOptions:
    """The run as the command line gives it, every role's settings parsed once; what would stop a role at its
    start (the board, a config, the model to start from) is refused before anything starts."""
    run = net.run_id(args.run_id)
    physical = options.RosOptions.from_args(args)
    base = DaggerOptions(
        layout=args.layout, labelers=default_labelers(), run_dir=args.run_dir and Path(args.run_dir), run_id=run,
        connect=tuple(args.connect or ()), listen=args.listen, init=args.init,
        verbose=args.verbose, progress=not args.quiet, restarts=args.restarts,
        actor=ACTOR_FLAGS.apply(ACTOR_FLAGS.overrides(args), base=DaggerOptions().actor),
        rig=options.RigOptions.from_args(args).config(), ros=physical.config() if physical.rig == "ros" else None,
        learner=learner_config(args.config, increment=args.increment, device=args.device),
        expert=options.online_expert_config(args.expert_config))
    o = FLAGS.apply(FLAGS.overrides(args), base=base)
    board = layouts.load(o.layout)
    if o.init:
        mixture.load_policy(o.init, board=board.name)
    return o


def handle(args: argparse.Namespace) -> int:
    """``labyrinth dagger`` (and ``run``): the namespace read once, then the run."""
    return main(dagger_options(args), json_out=args.json)


def main(o: DaggerOptions, *, json_out: bool = False) -> int:
    from deploy import run_end
    from deploy.online_run import OnlineRun
    from deploy.run_summary import to_json

    ending = run_end.finish(o, OnlineRun(o).execute())
    summary = ending.summary
    if json_out:
        print(to_json(summary))
    else:
        _print_summary(summary, ending.table)
    if summary.failure:
        print(f"labyrinth dagger: error: {summary.failure}\n(what the run gathered is in {o.run_dir})", file=sys.stderr)
    elif summary.interrupted:
        later = (f" (compare its final model with `labyrinth eval --controllers mpc,nn:{summary.final_model}`)"
                 if summary.final_model else "")
        print(f"labyrinth dagger: interrupted ({summary.interrupted}); everything gathered is in {o.run_dir}{later}",
              file=sys.stderr)
    return ending.exit_code


def _print_summary(s: RunSummary, table: Table | None) -> None:
    c = s.counts
    print(f"run {s.run_id} ended after {s.wall_s:.0f} s ({s.end}); everything is in {s.run_dir}")
    print(f"{len(s.increments)} increments, {c.labelled} labelled ({c.failed} failed), {c.dropped} dropped, "
          f"{c.stored} stored, {c.rejected} rejected; totals {'reconcile' if s.reconciled else 'DO NOT reconcile'}")
    for row in s.increments:
        ev = "-" if row.eval_distance is None else f"{row.eval_distance:.3f}"
        print(f"  v{row.version:<3} {row.samples:>7} samples  at {row.wall_s:>7.1f} s  train {row.train_s:>5.1f} s"
              f"  loss {row.loss:.4g}  eval distance {ev}")
    if table:
        print(table.markdown(runs=False))  # the runs, seed by seed, are in comparison.md
        print(f"comparison: {s.comparison_table}")
