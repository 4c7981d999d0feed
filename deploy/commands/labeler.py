"""``labyrinth labeler``: the labeller service, a Ray pool of MPC experts answering streamed states.

It starts a local Ray with ``--labelers`` CPUs (one expert worker per CPU;
default: the machine's cores minus one, at least one), or joins the cluster
at ``--ray-address``, and labels every state batch published under the run's
key, publishing the labels with their provenance.
"""
from __future__ import annotations

import argparse
import json
import logging
import os

from common import metrics as m
from common.keys import Keys
from common.transport import Bus
from deploy import net, options, supervision

log = logging.getLogger(__name__)


def default_labelers() -> int:
    return max(1, (os.cpu_count() or 2) - 1)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("labeler", help="run the labeller service (Ray pool of MPC experts)", description=__doc__)
    net.add_run(p)
    options.add_layout(p)
    p.add_argument("--labelers", type=options.positive_int, default=default_labelers(),
                   help=f"expert workers, one CPU each (default: cores minus one = {default_labelers()})")
    p.add_argument("--ray-address", metavar="ADDR", help="join this Ray cluster (default: start a local Ray)")
    p.add_argument("--max-in-flight", type=options.positive_int, default=2,
                   help="calls in flight per worker (default: 2)")
    p.add_argument("--local", action="store_true", help="label in this process, without Ray (debugging)")
    p.add_argument("--name", help="process name (default: labeler-HOST-PID)")
    net.add_transport(p)
    options.add_rig(p)
    supervision.add_flag(p)
    p.set_defaults(handler=main)


def build_backend(args: argparse.Namespace, spec):
    """The pool: Ray actors (or in-process workers with --local)."""
    if args.local:
        from labeler.dispatch import LocalBackend
        from labeler.worker import LabelWorker

        return LocalBackend({f"w{i}": LabelWorker(spec, name=f"w{i}") for i in range(args.labelers)})
    from deploy.ray_pool import RayBackend, init_ray

    init_ray(address=args.ray_address, num_cpus=None if args.ray_address else args.labelers)
    return RayBackend(spec, args.labelers)


def main(args: argparse.Namespace) -> int:
    from labeler.dispatch import Dispatcher
    from labeler.service import ROLE, LabelService
    from labeler.worker import WorkerSpec

    keys = Keys(net.run_id(args.run_id))
    rig = options.rig_config(args)
    spec = WorkerSpec.for_board(args.layout, rig.dt, rig.model)
    name = net.process_name(ROLE, args.name)
    backend = build_backend(args, spec)
    try:
        with Bus.open(net.transport_config(args), keys, role=ROLE, process=name) as bus:
            with m.Reporter(bus) as report:
                service = LabelService(bus, Dispatcher(backend, max_in_flight=args.max_in_flight), report)
                net.stop_on_signals(service.stopping)
                service.start()
                log.info("labeler %s: %d workers on %s, run %s", name, args.labelers, args.layout, keys.run)
                with supervision.watch(bus.session, args.supervisor, service.stopping):
                    service.run()
                totals = report.close()
    finally:
        close = getattr(backend, "close", None)
        if close:
            close()
    print(json.dumps({"process": name, "totals": totals}))
    return 0
