"""``labyrinth run``: the main job.

Until the online DAgger pipeline lands, the main job runs the simulated rig on
the default board with the baseline controller and prints the evaluation table.
"""
from __future__ import annotations

import argparse

from deploy import options
from deploy.commands import sim


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="the main job (simulated rig, embedded defaults)", description=__doc__)
    options.add_layout(p)
    p.add_argument("--episodes", type=options.positive_int, default=5)
    p.add_argument("--seed", type=options.non_negative_int, default=0)
    options.add_rig(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    args.controller = "baseline"
    args.json = False
    args.record = None
    return sim.main(args)
