"""``labyrinth dagger``: the online DAgger pipeline on one machine, from a random network to the end.

Starts an embedded Zenoh router (or joins ``--connect``), the learner, the
labeller service (a local Ray pool of ``--labelers`` MPC experts), the rig
actor and the evaluator as separate processes, and ends the run at the first
of ``--increments`` K, an evaluated distance of ``--until-distance`` D, or
``--budget-s`` S. Then it compares the final network with the expert on the
same held-out seeds and writes everything to ``--run-dir``: dataset shards,
the weights of every version, metrics JSONL, the final model, the DAgger
curve (``dagger_curve.png``) and ``summary.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

from deploy import net, options
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dagger", help="run the online DAgger pipeline on this machine", description=__doc__)
    add_dagger_options(p)
    p.set_defaults(handler=main)


def add_dagger_options(p: argparse.ArgumentParser, *, layout_default: str = "brio") -> None:
    options.add_layout(p)
    from deploy.commands.labeler import default_labelers

    p.add_argument("--labelers", type=options.positive_int, default=default_labelers(),
                   help=f"MPC expert workers, one CPU each (default: cores minus one = {default_labelers()})")
    p.add_argument("--increments", type=options.positive_int, metavar="K", help="end after K retrainings")
    p.add_argument("--until-distance", type=float, default=1.0, metavar="D",
                   help="end when the network's evaluated average distance reaches D (default: 1.0; 0 disables)")
    p.add_argument("--budget-s", type=float, default=1500.0, metavar="S", help="end after S seconds (default: 1500)")
    p.add_argument("--run-dir", metavar="DIR", help="where everything goes (default: runs/RUN_ID)")
    p.add_argument("--run-id", metavar="ID", help="the run's id (default: from the time)")
    p.add_argument("--seed", type=options.non_negative_int, default=0, help="seed of the first training episode")
    p.add_argument("--init", metavar="MODEL", help="start from this model instead of a random network")
    p.add_argument("--eval-episodes", type=options.positive_int, default=3,
                   help="held-out episodes per evaluated version (default: 3)")
    p.add_argument("--final-episodes", type=options.non_negative_int,
                   help="held-out episodes of the final network-against-expert table (default: --eval-episodes; 0 skips it)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.add_argument("--restarts", type=options.non_negative_int, default=3, metavar="N",
                   help="restart a role whose process dies, up to N times each, with backoff (default: 3; 0: the "
                        "first death ends the run)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    g = p.add_argument_group("rig actor")
    g.add_argument("--beta", type=float, default=1.0,
                   help="the expert's share of control steps at version 0 (default: 1; 0 is the method's pure form)")
    g.add_argument("--beta-rounds", type=options.non_negative_int, default=15, metavar="R",
                   help="beta falls linearly to 0 over R versions (default: 15; 0 uses --beta-decay instead)")
    g.add_argument("--beta-decay", type=float, default=0.5, help="with --beta-rounds 0: factor on beta per version (default: 0.5)")
    g.add_argument("--batch", type=options.positive_int, help="states per batch (default: 8)")
    g.add_argument("--label-every", type=options.positive_int, default=2, metavar="K",
                   help="label every K-th visited state (default: 2; 1 labels all)")
    g.add_argument("--max-outstanding", type=options.positive_int, help="states sent and not labelled, at most (default: 64)")
    g.add_argument("--realtime", action="store_true", help="hold the rig's control rate, dropping states beyond the bound")
    g.add_argument("--label-timeout-s", type=options.positive_float, metavar="S",
                   help="write off sent states unlabelled after S seconds as lost in transit (default: 30)")
    g.add_argument("--deadline-ms", type=float, help="wait for the expert's command this long (default: one period with --realtime, else the label timeout)")
    g = p.add_argument_group("learner")
    g.add_argument("--increment", type=options.positive_int, help="new labelled pairs per retraining (default: 1000)")
    g.add_argument("--learner-config", metavar="FILE", help="JSON file overriding DaggerConfig fields")
    g.add_argument("--device", help="training device: auto (default), cpu, cuda")
    g.add_argument("--threads", type=options.positive_int, help="torch CPU threads of the learner")
    g = p.add_argument_group("labeller")
    g.add_argument("--max-in-flight", type=options.positive_int, help="calls in flight per worker (default: 2)")
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", help="use this router instead of an embedded one")
    g.add_argument("--listen", metavar="ENDPOINT", help="the embedded router's endpoint (default: a free port on 127.0.0.1)")
    options.add_rig(p)
    options.RosOptions.add(p)
    p.add_argument("--fake-rig", action="store_true",
                   help="with --rig ros: also start `labyrinth fake-rig` (the simulator behind the real rig's ROS 2 "
                        "interface) to try the physical pipeline without a board")


def _flags(args: argparse.Namespace, names: dict[str, str]) -> tuple[str, ...]:
    out: list[str] = []
    for attr, flag in names.items():
        value = getattr(args, attr, None)
        if value is None or value is False:
            continue
        out.extend([flag] if value is True else [flag, str(value)])
    return tuple(out)


def dagger_options(args: argparse.Namespace):
    from deploy.dagger import DaggerOptions

    if not 0.0 <= args.beta <= 1.0 or not 0.0 <= args.beta_decay <= 1.0:
        raise UsageError(f"--beta {args.beta} and --beta-decay {args.beta_decay} must lie in [0, 1]")
    if args.budget_s <= 0:
        raise UsageError(f"--budget-s must be positive, got {args.budget_s}")
    run = net.run_id(args.run_id)
    # Refuse what would stop a role at its start before anything starts: the board, the rig and learner
    # configs, the model to start from.
    options.rig_config(args)
    physical = options.RosOptions.from_args(args)
    physical.config()
    if args.fake_rig and physical.rig != "ros":
        raise UsageError("--fake-rig stands in for a physical board: use it with --rig ros")
    board = options.load_layout(args)
    from common import config
    from learner.config import DaggerConfig

    learner = config.load(DaggerConfig, args.learner_config) if args.learner_config else DaggerConfig()
    if args.init:
        from common import mixture

        mixture.load_policy(args.init, board=board.name)
    threads = args.threads or max(1, (os.cpu_count() or 2) - args.labelers)
    return DaggerOptions(
        layout=args.layout, labelers=args.labelers, increments=args.increments,
        until_distance=args.until_distance if args.until_distance > 0 else None, budget_s=args.budget_s,
        run_dir=Path(args.run_dir or f"runs/{run}"), run_id=run, seed=args.seed,
        connect=tuple(args.connect or ()), listen=args.listen or f"tcp/127.0.0.1:{net.free_port()}",
        eval_episodes=args.eval_episodes,
        final_episodes=args.eval_episodes if args.final_episodes is None else args.final_episodes,
        actor_args=_flags(args, {"beta": "--beta", "beta_decay": "--beta-decay", "beta_rounds": "--beta-rounds",
                                 "batch": "--batch",
                                 "label_every": "--label-every",
                                 "max_outstanding": "--max-outstanding", "realtime": "--realtime",
                                 "deadline_ms": "--deadline-ms", "label_timeout_s": "--label-timeout-s"}),
        learner_args=_flags(args, {"increment": "--increment", "learner_config": "--config", "device": "--device"})
        + ("--threads", str(threads)),
        labeler_args=_flags(args, {"max_in_flight": "--max-in-flight"}),
        rig_args=tuple(options.RigOptions.from_args(args).argv()),
        ros_args=tuple(physical.argv()) if physical.rig == "ros" else (),
        fake_rig=args.fake_rig,
        init=args.init, verbose=args.verbose, progress=not args.quiet, restarts=args.restarts,
        recipe=recipe(args, learner),
    )


def recipe(args: argparse.Namespace, learner) -> dict:
    """What the network learns from and how (issue 18's study names each of these)."""
    from labeler.config import ExpertConfig

    delay = ExpertConfig().plan_delay_steps
    return {
        "features": learner.train.features,
        "label": f"tracker along the plan of {delay} steps before" if delay else "the plan's first command",
        "beta": args.beta, "beta_rounds": args.beta_rounds, "beta_decay": args.beta_decay,
        "label_every": args.label_every,
        "increment": args.increment or learner.increment_samples,
        "first_epochs": learner.first_epochs, "epochs": learner.epochs, "min_steps": learner.min_steps,
        "batch_size": learner.train.batch_size, "lr": learner.train.lr, "lr_schedule": learner.train.lr_schedule,
    }


def main(args: argparse.Namespace) -> int:
    from common import config
    from deploy import report
    from deploy.dagger import DaggerRun

    o = dagger_options(args)
    run = DaggerRun(o)
    summary = run.execute()
    rig_json = json.dumps(config.to_dict(options.rig_config(args)))
    weights = sorted((o.run_dir / "weights").glob("v*.safetensors"))
    final_path = o.run_dir / "final.safetensors"
    if weights:
        shutil.copyfile(weights[-1], final_path)
    summary["final_model"] = str(final_path) if weights else None
    from actors.held_out import eval_seeds

    # an interrupted run is not held up by the final comparison (minutes): `labyrinth eval` can do it later
    seeds = (eval_seeds(o.final_episodes) if o.final_episodes and not summary.get("failure") and not summary.get("interrupted")
             else [])
    if seeds:
        controllers = {"network": ("nn", str(final_path))} if weights else {}
        controllers["expert"] = ("mpc", None)
        print(f"dagger: final comparison on {len(seeds)} held-out seeds ...", file=sys.stderr, flush=True)
        results = report.compare(controllers, layout=o.layout, rig_json=rig_json, seeds=seeds,
                                 workers=min(2, os.cpu_count() or 1))
        pick = lambda r: {"distance": r["distance"], "success_rate": r["success_rate"], "control_ms": r["control_ms"]}  # noqa: E731
        summary["final"] = pick(results["network"]) if "network" in results else None
        summary["expert"] = pick(results["expert"])
        summary["comparison"] = results
    expert_distance = summary.get("expert", {}).get("distance") if summary.get("expert") else None
    if summary["evals"]:
        report.plot_curve(summary["evals"], expert_distance, o.run_dir / "dagger_curve.png",
                          title=f"DAgger on {o.layout}: run {o.run_id}")
    (o.run_dir / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        _print_summary(summary, seeds)
    if summary.get("failure"):
        print(f"labyrinth dagger: error: {summary['failure']}\n(what the run gathered is in {o.run_dir})", file=sys.stderr)
        return 1
    if summary.get("interrupted"):
        print(f"labyrinth dagger: interrupted ({summary['interrupted']}); everything gathered is in {o.run_dir} "
              f"(compare its final model with `labyrinth eval --controllers mpc,nn:{final_path}`)", file=sys.stderr)
        return 130
    return 0


def _print_summary(s: dict, seeds: list[int]) -> None:
    from deploy import report

    c = s["counts"]
    print(f"run {s['run_id']} ended after {s['wall_s']:.0f} s ({s['end']}); everything is in {s['run_dir']}")
    print(f"{len(s['increments'])} increments, {c['labelled']} labelled ({c['failed']} failed), {c['dropped']} dropped, "
          f"{c['stored']} stored, {c['rejected']} rejected; totals {'reconcile' if s['reconciled'] else 'DO NOT reconcile'}")
    for row in s["increments"]:
        ev = "-" if row["eval_distance"] is None else f"{row['eval_distance']:.3f}"
        print(f"  v{row['version']:<3} {row['samples']:>7} samples  at {row['wall_s']:>7.1f} s  train {row['train_s']:>5.1f} s"
              f"  loss {row['loss']:.4g}  eval distance {ev}")
    if s.get("comparison"):
        print(report.table(s["comparison"], seeds))
