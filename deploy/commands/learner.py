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

from common import layout as layouts
from common.wire import metrics as m
from common.files import mixture
from common.wire.keys import Keys
from common.wire.transport import Bus
from deploy import net, options, supervision
from deploy.errors import UsageError
from deploy.roles import LearnerOptions
from learner.config import LearnerConfig

log = logging.getLogger(__name__)


def add_learner_flags(group: argparse._ActionsContainer, *, config_flag: str = "--config") -> None:
    """``--increment``, ``--device`` and the LearnerConfig file (``labyrinth dagger`` names it ``--learner-config``)."""
    group.add_argument("--increment", type=options.positive_int,
                       help=f"new labelled pairs per retraining (default: {LearnerConfig.increment_samples})")
    group.add_argument(config_flag, metavar="FILE", dest="config",
                       help="JSON file overriding LearnerConfig fields (learner/config.py)")
    group.add_argument("--device", help="auto (default: CUDA when present), cpu, cuda or cuda:N")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("learner", help="run the online learner", description=__doc__)
    net.add_run(p, required=False)
    options.add_layout(p)
    p.add_argument("--run-dir", metavar="DIR", help="where the dataset shards and weights go")
    p.add_argument("--resume", metavar="RUN_DIR",
                   help="go on from the learner that stopped (or died) in RUN_DIR: its stored pairs, its batch "
                        "ledger and its newest weights, whose version the next one follows (labyrinth dagger "
                        "restarts a dead learner so)")
    add_learner_flags(p)
    p.add_argument("--init", metavar="MODEL", help="start from this model (its version is the first)")
    p.add_argument("--threads", type=options.positive_int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--name", help="process name (default: learner-HOST-PID)")
    options.add_settings(p, LearnerOptions)
    net.add_transport(p)
    supervision.add_flag(p)
    p.set_defaults(handler=lambda args: main(options.handed(p, args) or LearnerOptions.from_args(args)))


def main(o: LearnerOptions) -> int:
    import torch

    from learner.online import OnlineLearner
    from learner.service import ROLE, LearnerService
    from learner.train import pick_device

    if o.threads:
        torch.set_num_threads(o.threads)
    keys = Keys(o.run_id)
    board = layouts.load(o.layout)
    cfg = o.config
    try:
        pick_device(cfg.train.device)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    init = mixture.load_policy(o.init, board=board.name) if o.init else None
    if isinstance(init, mixture.MixtureWeights):  # a mixture cannot be fine-tuned as one network
        log.warning("learner: --init %s is a mixture of experts; the learner trains a single network from scratch", o.init)
        init = None
    name = net.process_name(ROLE, o.name)
    if o.resume and o.run_dir and Path(o.resume) != Path(o.run_dir):
        raise UsageError(f"learner: --resume {o.resume} and --run-dir {o.run_dir} differ; give one of them")
    if not (o.resume or o.run_dir):
        raise UsageError("learner: say where the shards and weights go: --run-dir DIR (or --resume RUN_DIR)")
    run_dir = Path(o.resume or o.run_dir)
    if o.resume and not (run_dir / "data").is_dir():
        raise UsageError(f"learner: --resume {run_dir}: no data/ folder there; is it a learner's run directory?")
    with Bus.open(o.transport, keys, role=ROLE, process=name) as bus:
        with m.Reporter(bus, lineage=ROLE, carry=net.carried_counters(run_dir, ROLE, restarted=bool(o.resume))) as report:
            service = LearnerService(bus, OnlineLearner(cfg, board=board.name, init=init, layout=board), run_dir, report,
                                     meta={"run": keys.run, "source": "online"}, resume_run=bool(o.resume))
            net.stop_on_signals(service.stopping)
            service.start()
            log.info("learner %s: run %s, board %s, device %s", name, keys.run, board.name, cfg.train.device)
            with supervision.watch(bus.session, o.supervisor, service.stopping):
                service.run()
            totals = report.close()
    (run_dir / "increments.json").write_text(json.dumps(service.increments, indent=1))
    print(json.dumps({"process": name, "totals": totals, "increments": len(service.increments)}))
    return 0
