"""``labyrinth actor``: the rig actor, driving the (simulated) rig with the current network.

It starts from a randomly initialised network (the method's start) or
``--init MODEL``, or from the newest weights if the learner already has some,
streams every visited state to the labellers, and swaps in each new version
between two control steps. With ``--evaluate N`` it is the evaluator instead:
it drives each new version for N held-out episodes without streaming.

``--rig ros`` drives a physical CyberRunner board over its ROS 2 topics
(``actors/ros/rig.py``) instead of the simulator, in real time: the board's
camera sets the rate, and whatever ends the actor (the run's stop, Ctrl-C,
SIGTERM, SIGHUP, its supervisor gone, an error) sends the motors zero
velocity as it begins to stop, and last.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import threading

from common import layout as layouts
from common.wire import metrics as m
from common.files import mixture
from common.wire.keys import Keys
from common.wire.transport import Bus
from deploy import net, options, supervision
from deploy.errors import UsageError
from deploy.roles import ACTOR_FLAGS, ActorOptions

log = logging.getLogger(__name__)

MAX_RIGS = 512
"""Rigs one actor process drives at most: four figures each go in its metrics report (common.wire.schema.Numbers)."""

def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("actor", help="run the rig actor (or, with --evaluate, the evaluator)", description=__doc__)
    net.add_run(p, required=False)
    options.add_layout(p)
    p.add_argument("--name", help="the rig's name, unique in the run (default: rig-0; with --rigs K, the prefix of the "
                                  "rigs' names: NAME-0 ... NAME-(K-1), default rig)")
    p.add_argument("--rigs", type=options.positive_int, default=1, metavar="K",
                   help="drive K simulated rigs at once, each with its own episodes, seeds and expert's turns, so that "
                        "while one waits for its label the others drive on (default: 1)")
    p.add_argument("--incarnation", type=options.non_negative_int, default=0, metavar="K",
                   help="this rig's K-th restart (labyrinth dagger sets it when it restarts a dead actor): the "
                        "process is NAME.K, with its own batch numbers and episode seeds, so nothing it sends is "
                        "taken for a repeat of what the dead one sent (default: 0)")
    p.add_argument("--init", metavar="MODEL", help="start from this model instead of a random network")
    p.add_argument("--inference", default="auto", help="network inference path (default: auto, the fastest measured)")
    p.add_argument("--evaluate", type=options.positive_int, metavar="N",
                   help="be the evaluator: N held-out episodes per new version, no streaming")
    p.add_argument("--run-dir", metavar="DIR", help="keep the rig's counters in DIR, so that a restart (--incarnation) "
                                                    "goes on counting where the dead process stopped (labyrinth dagger "
                                                    "sets it)")
    options.add_settings(p, ActorOptions)
    ACTOR_FLAGS.add(p.add_argument_group("rig actor (actors/rig_actor.py: ActorConfig)"))
    net.add_transport(p)
    options.add_rig(p)
    options.RosOptions.add(p)
    supervision.add_flag(p)
    p.set_defaults(handler=lambda args: main(options.handed(p, args) or ActorOptions.from_args(args)))


def main(o: ActorOptions) -> int:
    from actors.held_out import ROLE as EVAL_ROLE, HeldOutEvaluator, eval_seeds
    from actors.sim.rig import SimRig
    from actors.rig_actor import ROLE, PolicySlot, RigActor, initial_policy

    # New weights are decoded on Zenoh's thread; a short GIL switch interval keeps
    # the control loop from waiting behind it for long (Python's default is 5 ms).
    sys.setswitchinterval(net.SWITCH_INTERVAL_S)
    keys = Keys(o.run_id)
    board = layouts.load(o.layout)
    if o.init:  # a network, or a mixture of experts (`labyrinth moe`)
        policy = mixture.load_policy(o.init, board=board.name)
        if isinstance(policy, mixture.MixtureWeights):
            from actors.mixture import MixtureController

            policy = MixtureController(policy, board, inference=o.inference)
    else:
        policy = initial_policy(board.name, half_extent=board.half_extent, tilt_max=o.rig.model.tilt_max, seed=o.actor.seed)
    role = EVAL_ROLE if o.evaluate else ROLE
    if o.rigs > MAX_RIGS:
        raise UsageError(f"actor: --rigs {o.rigs}: one actor process drives at most {MAX_RIGS} rigs (their figures "
                         "travel in its one metrics report); start more actor processes with their own --name")
    if o.rigs > 1 and (o.ros is not None or o.evaluate):
        raise UsageError("actor: --rigs is for simulated rigs: a physical rig is one rig, and the evaluator drives one")
    base = o.name or ("rig-0" if o.rigs == 1 else "rig")
    given = (base if o.rigs == 1 else f"{base}s") if not o.evaluate else f"eval-{base}"
    """What the process goes on as across restarts: the rig's name, a fleet's NAMEs, the evaluator's."""
    name = net.process_name(role, f"{given}.{o.incarnation}" if o.incarnation else given)
    slot = PolicySlot(policy, board=board.name, inference=o.inference, layout=board)
    carry = net.carried_counters(o.run_dir, given, restarted=o.incarnation > 0)
    with Bus.open(o.transport, keys, role=role, process=name) as bus, \
            m.Reporter(bus, lineage=given, carry=carry) as report, contextlib.ExitStack() as rigs:
        if o.ros is not None:
            from actors.ros.rig import RosRig

            rig = rigs.enter_context(RosRig(bus.session, board, o.rig, o.ros, reporter=report))
            rig.rehearse_with(lambda: slot.current)  # the network driving now, swapped in or not
        else:
            rig = SimRig(board, o.rig)
        if o.evaluate:
            worker = HeldOutEvaluator(bus, rig, slot, seeds=eval_seeds(o.evaluate), reporter=report)
        else:
            fleet = [rig] + [SimRig(board, o.rig) for _ in range(o.rigs - 1)]
            worker = RigActor(bus, fleet, slot, o.actor, report, run=keys.run, name=base, incarnation=o.incarnation)
        net.on_signals(lambda _: worker.stop(hurry=True))  # a signal: the labels of a few seconds, no more
        if o.ros is not None:  # however it is told to stop (a signal, dagger's STOP, its supervisor gone), the board
            threading.Thread(target=lambda: worker.stopping.wait() and rig.halt(), name="rig-halt", daemon=True).start()
        worker.start()
        log.info("%s %s: run %s, board %s, inference %s", role, name, keys.run, board.name, slot.inference)
        with supervision.watch(bus.session, o.supervisor, worker.stopping, on_gone=lambda: worker.stop(hurry=True)):
            worker.run()
        if o.ros is not None:
            rig.close()  # zero velocity, before the last report
        totals = report.close()
    out = {"process": name, "totals": totals}
    if o.ros is not None:
        out["rig"] = rig.stats()
    if not o.evaluate:
        out["versions"] = worker.versions
    print(json.dumps(out))
    return 0
