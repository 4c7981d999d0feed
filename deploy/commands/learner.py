"""``labyrinth learner``: the online learner, storing every labelled pair and retraining every increment.

Labelled pairs go to dataset shards in ``RUN_DIR/data`` as they arrive; each
new version goes to ``RUN_DIR/weights/`` and out to the actors. Training
runs on CUDA when present (``--device``), else on the CPU with ``--threads``.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from common import config, layout as layouts, metrics as m, mixture
from common.keys import Keys
from common.transport import Bus
from deploy import net, options, supervision
from deploy.errors import UsageError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("learner", help="run the online learner", description=__doc__)
    net.add_run(p)
    options.add_layout(p)
    p.add_argument("--run-dir", metavar="DIR", help="where the dataset shards and weights go")
    p.add_argument("--resume", metavar="RUN_DIR",
                   help="go on from the learner that stopped (or died) in RUN_DIR: its stored pairs, its batch "
                        "ledger and its newest weights, whose version the next one follows (labyrinth dagger "
                        "restarts a dead learner so)")
    p.add_argument("--increment", type=options.positive_int, help="new labelled pairs per retraining (default: 1000)")
    p.add_argument("--config", metavar="FILE", help="JSON file overriding DaggerConfig fields (learner/config.py)")
    p.add_argument("--init", metavar="MODEL", help="start from this model (its version is the first)")
    p.add_argument("--device", help="auto (default: CUDA when present), cpu, cuda or cuda:N")
    p.add_argument("--threads", type=options.positive_int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--name", help="process name (default: learner-HOST-PID)")
    net.add_transport(p)
    supervision.add_flag(p)
    p.set_defaults(handler=main)


def dagger_config(args: argparse.Namespace):
    from learner.config import DaggerConfig

    cfg = config.load(DaggerConfig, args.config)
    overrides: dict = {}
    if args.increment is not None:
        overrides["increment_samples"] = args.increment
    if args.device is not None:
        overrides["train"] = {"device": args.device}
    return config.merge(cfg, overrides, "command line") if overrides else cfg


def main(args: argparse.Namespace) -> int:
    import torch

    from learner.dagger import DaggerLearner
    from learner.service import ROLE, LearnerService
    from learner.train import pick_device

    if args.threads:
        torch.set_num_threads(args.threads)
    keys = Keys(net.run_id(args.run_id))
    board = layouts.load(args.layout)
    cfg = dagger_config(args)
    try:
        pick_device(cfg.train.device)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    init = mixture.load_policy(args.init, board=board.name) if args.init else None
    if isinstance(init, mixture.MixtureWeights):  # a mixture cannot be fine-tuned as one network
        log.warning("learner: --init %s is a mixture of experts; the learner trains a single network from scratch", args.init)
        init = None
    name = net.process_name(ROLE, args.name)
    if args.resume and args.run_dir and Path(args.resume) != Path(args.run_dir):
        raise UsageError(f"learner: --resume {args.resume} and --run-dir {args.run_dir} differ; give one of them")
    if not (args.resume or args.run_dir):
        raise UsageError("learner: say where the shards and weights go: --run-dir DIR (or --resume RUN_DIR)")
    run_dir = Path(args.resume or args.run_dir)
    if args.resume and not (run_dir / "data").is_dir():
        raise UsageError(f"learner: --resume {run_dir}: no data/ folder there; is it a learner's run directory?")
    with Bus.open(net.transport_config(args), keys, role=ROLE, process=name) as bus:
        with m.Reporter(bus) as report:
            service = LearnerService(bus, DaggerLearner(cfg, board=board.name, init=init, layout=board), run_dir, report,
                                     meta={"run": keys.run, "source": "online"}, resume_run=bool(args.resume))
            net.stop_on_signals(service.stopping)
            service.start()
            log.info("learner %s: run %s, board %s, device %s", name, keys.run, board.name, cfg.train.device)
            with supervision.watch(bus.session, args.supervisor, service.stopping):
                service.run()
            totals = report.close()
    (run_dir / "increments.json").write_text(json.dumps(service.increments, indent=1))
    print(json.dumps({"process": name, "totals": totals, "increments": len(service.increments)}))
    return 0
