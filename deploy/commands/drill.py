"""``labyrinth drill``: a short online run that kills its parts one after another, and how it recovers.

Runs ``labyrinth dagger`` with the router as a process of its own and, once the
first weights are out, SIGKILLs each of ``--faults`` in turn (default: the
actor, the labeller service, the learner, the router and one Ray worker),
each ``--gap-s`` after the previous one recovered. The supervisor restarts
what died (``--restarts``, with backoff). Per fault it prints the time to
recover and the counts and versions before and after; for the whole run,
batch by batch against the learner's ledger, what was sent, stored, stored
twice and lost. The targets: every fault recovered, 0 lost, 0 stored twice.
The run ends as ``labyrinth dagger``'s does (``deploy/run_end.py``): ``final.safetensors``, the curve, and
``summary.json``, the faults' rows (``drill``) and the verdict (``all_recovered``) in it; ``--json`` prints it.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import TYPE_CHECKING

from deploy import options
from deploy.commands.dagger import add_dagger_options, dagger_options
from deploy.drill import ATTACKS, DEFAULT_FAULTS, FAULTS
from deploy.errors import UsageError
from deploy.online_run import DaggerOptions

if TYPE_CHECKING:
    from deploy.run_summary import RunSummary


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("drill", help="kill each part of a short online run in turn and time its recovery",
                       description=__doc__)
    add_dagger_options(p)
    g = p.add_argument_group("drill")
    g.add_argument("--faults", default=",".join(DEFAULT_FAULTS), metavar="LIST",
                   help=f"what to do to the run, in order, comma-separated: kill one of its parts "
                        f"({', '.join(f for f in FAULTS if f not in ATTACKS)}) or be an outsider "
                        f"({', '.join(ATTACKS)}: forge its weights, start a second dagger of its run id) "
                        f"(default: {','.join(DEFAULT_FAULTS)})")
    g.add_argument("--gap-s", type=options.positive_float, default=DaggerOptions.fault_gap_s, metavar="S",
                   help=f"seconds between one fault's recovery and the next fault (default: {DaggerOptions.fault_gap_s:g})")
    g.add_argument("--settle-s", type=options.positive_float, default=DaggerOptions.settle_s, metavar="S",
                   help=f"seconds the run goes on after the last fault recovered (default: {DaggerOptions.settle_s:g})")
    p.set_defaults(handler=main, budget_s=900.0, until_distance=0.0, final_episodes=0, increment=300)


def main(args: argparse.Namespace) -> int:
    faults = tuple(f.strip() for f in args.faults.split(",") if f.strip())
    unknown = [f for f in faults if f not in FAULTS]
    if unknown or not faults:
        raise UsageError(f"--faults {args.faults!r}: name one or more of {', '.join(FAULTS)}, comma-separated")
    if args.connect:
        raise UsageError("drill: --connect is not for a drill, which starts (and kills) its own router")
    if args.restarts < 1:
        raise UsageError("drill: --restarts must be at least 1, or nothing that is killed comes back")
    o = dataclasses.replace(dagger_options(args), faults=faults, router_process=True, increments=None,
                            until_distance=None, final_episodes=0, fault_gap_s=args.gap_s, settle_s=args.settle_s)
    from deploy import run_end
    from deploy.online_run import OnlineRun
    from deploy.run_summary import to_json

    ending = run_end.finish(o, OnlineRun(o).execute())
    if args.json:
        print(to_json(ending.summary))
    else:
        _print(ending.summary)
    s = ending.summary
    if s.failure or s.interrupted:
        print(f"labyrinth drill: {f'error: {s.failure}' if s.failure else f'interrupted ({s.interrupted})'}; "
              f"what the run gathered is in {o.run_dir}", file=sys.stderr)
    elif ending.exit_code != 0:
        print(f"labyrinth drill: not every fault recovered without loss; see {o.run_dir}/summary.json and its logs/",
              file=sys.stderr)
    return ending.exit_code


def _print(s: RunSummary) -> None:
    print(f"drill {s.run_id}: {s.end} after {s.wall_s:.0f} s; everything is in {s.run_dir}")
    print("counts when the run had recovered; versions when the fault came and when the next one came (or at the end)")
    print(f"{'fault':<11} {'killed at':>9} {'recover s':>9}  {'sent':>6} {'labelled':>8} {'stored':>6} {'dups':>5}  versions")
    for row in s.drill or ():
        a = row["after"] or {}
        rec = "-" if row["recover_s"] is None else f"{row['recover_s']:.1f}"
        print(f"{row['fault']:<11} {row['killed_at_s']:>9.1f} {rec:>9}  {a.get('states_sent', 0):>6} "
              f"{a.get('labelled', 0):>8} {a.get('stored', 0):>6} {a.get('duplicates_suppressed', 0):>5}  "
              f"v{row['version_before']} -> v{row['version_later']}" + (f"  ({row['error']})" if row["error"] else ""))
    d = s.delivery
    print(f"batches: {d.get('batches_sent')} sent, {d.get('batches_stored')} stored, {d.get('batches_lost')} lost, "
          f"{d.get('batches_stored_twice')} stored twice; states stored twice {d.get('states_stored_twice')}")
