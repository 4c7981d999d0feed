"""``labyrinth data``: look into dataset directories.

``labyrinth data info DIR... [--json]`` prints the samples, the distinct
state ids, the counts by labelling solver, by source and by teacher (the
expert that gave the labels, :mod:`common.teachers`), and the boards;
for the labels of a states file (``labyrinth label``) also the states that
are missing and the rows that repeat a state id.
"""
from __future__ import annotations

import argparse
import json

from common.files import dataset


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="look into dataset directories", description=__doc__)
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    info = verbs.add_parser("info", help="what a dataset holds (samples, state ids, solvers, sources, teachers, boards)")
    info.add_argument("paths", nargs="+", metavar="DIR", help="dataset directories or shard files")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    s = dataset.summary(args.paths)
    if args.json:
        print(json.dumps(s))
        return 0
    print(f"samples         {s['samples']}  ({s['trainable']} trainable) in {s['shards']} shards")
    print(f"unique states   {s['unique_states']}  ({s['repeated_state_ids']} rows repeat a state id)")
    print("by solver       " + ", ".join(f"{k} {v}" for k, v in s["solvers"].items()))
    print("by source       " + ", ".join(f"{k} {v}" for k, v in s["sources"].items()))
    print("by teacher      " + (", ".join(f"{k} {v}" for k, v in s["teachers"].items()) or "-"))
    print(f"boards          {', '.join(s['boards']) or '-'}")
    if "states" in s:
        print(f"states file     {s['states_file']}: {s['states']} states, {s['missing']} missing")
    return 0
