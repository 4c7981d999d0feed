"""``labyrinth actor``: the rig actor, driving the (simulated) rig with the current network.

It starts from a randomly initialised network (the method's start) or
``--init MODEL``, or from the newest weights if the learner already has some,
streams every visited state to the labellers, and swaps in each new version
between two control steps. With ``--evaluate N`` it is the evaluator instead:
it drives each new version for N held-out episodes without streaming.

``--rig ros`` drives a physical CyberRunner board over its ROS 2 topics
(``actors/ros_rig.py``) instead of the simulator, in real time: the board's
camera sets the rate, and whatever ends the actor (the run's stop, Ctrl-C,
SIGTERM, an error) sends the motors zero velocity last.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys

from common import layout as layouts, metrics as m, mixture
from common.keys import Keys
from common.transport import Bus
from deploy import net, options, supervision

log = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.0005


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("actor", help="run the rig actor (or, with --evaluate, the evaluator)", description=__doc__)
    net.add_run(p)
    options.add_layout(p)
    p.add_argument("--name", default="rig-0", help="the rig's name, unique in the run (default: rig-0)")
    p.add_argument("--incarnation", type=options.non_negative_int, default=0, metavar="K",
                   help="this rig's K-th restart (labyrinth dagger sets it when it restarts a dead actor): the "
                        "process is NAME.K, with its own batch numbers and episode seeds, so nothing it sends is "
                        "taken for a repeat of what the dead one sent (default: 0)")
    p.add_argument("--init", metavar="MODEL", help="start from this model instead of a random network")
    p.add_argument("--seed", type=options.non_negative_int, default=0, help="seed of the first episode and of the random network")
    p.add_argument("--batch", type=options.positive_int, default=8, help="states per batch (default: 8)")
    p.add_argument("--max-outstanding", type=options.positive_int, default=64,
                   help="states sent and not yet labelled, at most (default: 64)")
    p.add_argument("--label-timeout-s", type=options.positive_float, default=30.0, metavar="S",
                   help="write off a batch whose labels have not come back after S seconds (lost in transit; counted "
                        "as actor/expired) so that it frees its room (default: 30)")
    p.add_argument("--label-every", type=options.positive_int, default=1, metavar="K",
                   help="stream every K-th visited state for labelling (default: 1, all)")
    p.add_argument("--realtime", action="store_true",
                   help="hold the rig's control rate; states beyond --max-outstanding are dropped, oldest first")
    p.add_argument("--beta", type=float, default=0.0, help="the expert's share of control steps at version 0 (default: 0)")
    p.add_argument("--beta-decay", type=float, default=0.5, help="factor on beta per policy version (default: 0.5)")
    p.add_argument("--beta-rounds", type=options.non_negative_int, default=0, metavar="R",
                   help="beta falls linearly to 0 over R versions instead of by --beta-decay (default: 0, off)")
    p.add_argument("--deadline-ms", type=float, help="wait this long for the expert's command (default: one control period with --realtime, else the label timeout)")
    p.add_argument("--inference", default="auto", help="network inference path (default: auto, the fastest measured)")
    p.add_argument("--evaluate", type=options.positive_int, metavar="N",
                   help="be the evaluator: N held-out episodes per new version, no streaming")
    net.add_transport(p)
    options.add_rig(p)
    options.RosOptions.add(p)
    supervision.add_flag(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from actors.held_out import ROLE as EVAL_ROLE, HeldOutEvaluator, eval_seeds
    from actors.sim.rig import SimRig
    from actors.rig_actor import ROLE, ActorConfig, PolicySlot, RigActor, initial_policy

    # New weights are decoded on Zenoh's thread; a short GIL switch interval keeps
    # the control loop from waiting behind it for long (Python's default is 5 ms).
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    keys = Keys(net.run_id(args.run_id))
    board = layouts.load(args.layout)
    rig_cfg = options.rig_config(args)
    if args.init:  # a network, or a mixture of experts (`labyrinth moe`)
        policy = mixture.load_policy(args.init, board=board.name)
        if isinstance(policy, mixture.MixtureWeights):
            from actors.mixture import MixtureController

            policy = MixtureController(policy, board, inference=args.inference)
    else:
        policy = initial_policy(board.name, half_extent=board.half_extent, tilt_max=rig_cfg.model.tilt_max, seed=args.seed)
    role = EVAL_ROLE if args.evaluate else ROLE
    given = args.name if not args.evaluate else f"eval-{args.name}"
    name = net.process_name(role, f"{given}.{args.incarnation}" if args.incarnation else given)
    slot = PolicySlot(policy, board=board.name, inference=args.inference, layout=board)
    physical = options.RosOptions.from_args(args)
    ros_cfg = physical.config() if physical.rig == "ros" else None
    with Bus.open(net.transport_config(args), keys, role=role, process=name) as bus, \
            m.Reporter(bus) as report, contextlib.ExitStack() as rigs:
        if ros_cfg is not None:
            from actors.ros_rig import RosRig

            rig = rigs.enter_context(RosRig(bus.session, board, rig_cfg, ros_cfg, reporter=report))
        else:
            rig = SimRig(board, rig_cfg)
        if args.evaluate:
            worker = HeldOutEvaluator(bus, rig, slot, seeds=eval_seeds(args.evaluate), reporter=report)
        else:
            try:
                cfg = ActorConfig(batch=args.batch, max_outstanding=args.max_outstanding,
                                  realtime=args.realtime or ros_cfg is not None,  # a board cannot wait
                                  beta=args.beta, beta_decay=args.beta_decay, deadline_ms=args.deadline_ms, seed=args.seed,
                                  label_every=args.label_every, beta_rounds=args.beta_rounds,
                                  label_timeout_s=args.label_timeout_s)
            except ValueError as exc:
                from deploy.errors import UsageError

                raise UsageError(str(exc)) from None
            worker = RigActor(bus, rig, slot, cfg, report, run=keys.run, name=name, incarnation=args.incarnation)
        net.on_signals(lambda _: worker.stop(hurry=True))  # a signal: the labels of a few seconds, no more
        worker.start()
        log.info("%s %s: run %s, board %s, inference %s", role, name, keys.run, board.name, slot.inference)
        with supervision.watch(bus.session, args.supervisor, worker.stopping, on_gone=lambda: worker.stop(hurry=True)):
            worker.run()
        if ros_cfg is not None:
            rig.close()  # zero velocity, before the last report
        totals = report.close()
    out = {"process": name, "totals": totals}
    if ros_cfg is not None:
        out["rig"] = rig.stats()
    if not args.evaluate:
        out["versions"] = worker.versions
    print(json.dumps(out))
    return 0
