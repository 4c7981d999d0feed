"""``labyrinth bench``: benchmarks that measure and print JSON."""
from __future__ import annotations

import argparse

from deploy.bench import fleet, label, learner, mpc, pipeline, policy, rig, sim, train

BENCHES = [sim, mpc, policy, train, learner, pipeline, fleet, label, rig]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (print JSON)", description=__doc__)
    benches = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for module in BENCHES:
        module.register(benches)
