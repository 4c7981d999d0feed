"""``labyrinth dagger``: the online DAgger pipeline on one machine, from a random network to the end.

Starts an embedded Zenoh router (or joins ``--connect``), the learner, the
labeller service (a local Ray pool of ``--labelers`` MPC experts), the rig
actor and the evaluator as separate processes, and ends the run at the first
of ``--increments`` K, an evaluated distance of ``--until-distance`` D, or
``--budget-s`` S. Then it compares the final network with the expert on the
same held-out seeds and writes everything to ``--run-dir``: dataset shards,
the weights of every version, metrics JSONL, the final model, the DAgger
curve (``dagger_curve.png``), the comparison (``comparison.md``: ``labyrinth eval``'s table),
``summary.json``, and the settings each role
was handed (``config/ROLE.json``, the frozen configs it reads with ``--settings``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from actors.rig_actor import ActorConfig
from common import layout as layouts
from common.files import mixture
from deploy import net, options
from deploy.commands.labeler import default_labelers
from deploy.commands.learner import add_learner_flags, learner_config
from deploy.online_run import COMMAND_SET, DaggerOptions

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
        layout=args.layout, labelers=default_labelers(), run_dir=Path(args.run_dir or f"runs/{run}"), run_id=run,
        connect=tuple(args.connect or ()), listen=args.listen or f"tcp/127.0.0.1:{net.free_port()}", init=args.init,
        verbose=args.verbose, progress=not args.quiet, restarts=args.restarts,
        actor=ACTOR_FLAGS.apply(ACTOR_FLAGS.overrides(args), base=DaggerOptions().actor),
        rig=options.RigOptions.from_args(args).config(), ros=physical.config() if physical.rig == "ros" else None,
        learner=learner_config(args.config, increment=args.increment, device=args.device))
    o = FLAGS.apply(FLAGS.overrides(args), base=base)
    board = layouts.load(o.layout)
    if o.init:
        mixture.load_policy(o.init, board=board.name)
    return o


def handle(args: argparse.Namespace) -> int:
    """``labyrinth dagger`` (and ``run``): the namespace read once, then the run."""
    return main(dagger_options(args), json_out=args.json)


def main(o: DaggerOptions, *, json_out: bool = False) -> int:
    from common import config
    from deploy import report
    from deploy.online_run import OnlineRun
    from deploy.run_summary import to_json

    summary = OnlineRun(o).execute()
    rig_json = json.dumps(config.to_dict(o.rig))
    weights = sorted((o.run_dir / "weights").glob("v*.safetensors"))
    final_path = o.run_dir / "final.safetensors"
    if weights:
        shutil.copyfile(weights[-1], final_path)
    summary = dataclasses.replace(summary, final_model=str(final_path) if weights else None)
    from actors.held_out import eval_seeds

    # an interrupted run is not held up by the final comparison (minutes): `labyrinth eval` can do it later
    final = o.final_table_episodes
    seeds = eval_seeds(final) if final and not summary.failure and not summary.interrupted else []
    table = None
    if seeds:
        controllers = {"network": ("nn", str(final_path))} if weights else {}
        controllers["expert"] = ("mpc", None)
        print(f"dagger: final comparison on {len(seeds)} held-out seeds ...", file=sys.stderr, flush=True)
        episodes = report.compare(controllers, layout=o.layout, rig_json=rig_json, seeds=seeds,
                                  workers=min(2, os.cpu_count() or 1))
        comparison = report.comparison(episodes)
        table = report.table(episodes, o.layout, seeds)
        (o.run_dir / "comparison.md").write_text(table.markdown())
        summary = dataclasses.replace(summary, comparison=comparison, comparison_table=str(o.run_dir / "comparison.md"),
                                      final=None if comparison.network is None else comparison.network.score,
                                      expert=comparison.expert.score)
    if summary.evals:
        report.plot_curve(summary.evals, summary.expert_distance, o.run_dir / "dagger_curve.png",
                          title=f"DAgger on {o.layout}: run {o.run_id}")
    (o.run_dir / "summary.json").write_text(to_json(summary, indent=1))
    if json_out:
        print(to_json(summary))
    else:
        _print_summary(summary, table)
    if summary.failure:
        print(f"labyrinth dagger: error: {summary.failure}\n(what the run gathered is in {o.run_dir})", file=sys.stderr)
        return 1
    if summary.interrupted:
        print(f"labyrinth dagger: interrupted ({summary.interrupted}); everything gathered is in {o.run_dir} "
              f"(compare its final model with `labyrinth eval --controllers mpc,nn:{final_path}`)", file=sys.stderr)
        return 130
    return 0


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
