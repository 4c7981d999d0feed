"""``labyrinth collect``: labelled states from closed-loop episodes on the simulated rig.

``--controller`` labels every visited state; ``--driver`` (default: the same
controller) steers the ball. Behaviour cloning lets the expert drive and
label; DAgger lets the network drive (``--driver nn --model M``) and the expert
label. Samples go to append-only shards in ``--out`` (see common/dataset.py).
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from actors.collect import collect
from actors.rig import SimRig
from common import config
from common.dataset import NO_POLICY, ShardWriter
from deploy import controllers, options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("collect", help="write labelled states from simulated episodes to dataset shards", description=__doc__)
    options.add_layout(p)
    p.add_argument("--controller", default="baseline", help=f"labelling controller, one of {sorted(controllers.CONTROLLERS)} (default: baseline)")
    p.add_argument("--driver", help="controller that steers the ball (default: the labelling controller)")
    p.add_argument("--episodes", type=options.positive_int, default=10, help="number of episodes (default: 10)")
    p.add_argument("--seed", type=options.non_negative_int, default=0, help="seed of the first episode; episode i uses seed+i")
    p.add_argument("--noise", type=float, default=0.0, metavar="RAD_S",
                   help="std of Gaussian noise on the executed command, never on the label (default: 0)")
    p.add_argument("--source", choices=("offline", "online"), default="offline", help="provenance recorded with each sample")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset directory; new shards are added, old ones kept")
    options.add_rig(p)
    for add in controllers.OPTION_HOOKS:
        add(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    layout = options.load_layout(args)
    rig_cfg = options.rig_config(args)
    labeller = controllers.make(args.controller, layout, rig_cfg, args)
    driver = labeller if args.driver in (None, args.controller) else controllers.make(args.driver, layout, rig_cfg, args)
    version = controllers.describe(driver).get("policy_version", NO_POLICY)
    meta = {"board": layout.name, "labeller": labeller.name, "driver": driver.name, "noise": args.noise,
            "rig": config.to_dict(rig_cfg)}
    seeds = range(args.seed, args.seed + args.episodes)
    with ShardWriter(args.out, meta=meta) as writer:
        stats = collect(SimRig(layout, rig_cfg), driver=driver, labeller=labeller, seeds=seeds, writer=writer,
                        source=args.source, policy_version=version, noise=args.noise,
                        rng=np.random.default_rng(args.seed))
    print(json.dumps({"out": args.out, "shards": [str(p) for p in writer.paths], "episodes": stats.episodes,
                      "samples": stats.samples, "statuses": stats.statuses}))
    return 0
