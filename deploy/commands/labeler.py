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
from pathlib import Path

from common.wire import metrics as m
from common.wire.keys import Keys
from common.wire.transport import Bus
from deploy import net, options, supervision
from deploy.roles import LabelerOptions, default_labelers

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("labeler", help="run the labeller service (Ray pool of MPC experts)", description=__doc__)
    net.add_run(p, required=False)
    options.add_layout(p)
    p.add_argument("--labelers", type=options.positive_int, default=default_labelers(),
                   help=f"expert workers, one CPU each (default: cores minus one = {default_labelers()})")
    p.add_argument("--ray-address", metavar="ADDR", help="join this Ray cluster (default: start a local Ray)")
    p.add_argument("--max-in-flight", type=options.positive_int, default=2,
                   help="calls in flight per worker (default: 2)")
    p.add_argument("--local", action="store_true", help="label in this process, without Ray (debugging)")
    p.add_argument("--stand-in-ms", type=options.positive_float, metavar="MS",
                   help="benchmarks of the pipeline only (labyrinth bench fleet): stand-in experts that answer each "
                        "state after MS asleep with a zero command, instead of the MPC")
    p.add_argument("--expert-config", metavar="FILE",
                   help="JSON file of the experts' settings over the reference expert's (ExpertConfig; deploy/experts/, "
                        "e.g. reference.json; default: none, the default expert, labeler.config.online())")
    p.add_argument("--name", help="process name (default: labeler-HOST-PID)")
    p.add_argument("--run-dir", metavar="DIR", help="keep a journal of the batches labelled and the counters in DIR, so "
                                                    "that a restarted service counts each batch once (labyrinth dagger "
                                                    "sets it)")
    p.add_argument("--incarnation", type=options.non_negative_int, default=0, metavar="K",
                   help="this service's K-th restart (labyrinth dagger sets it): it goes on from the journal and "
                        "counters in --run-dir (default: 0, a new journal)")
    options.add_settings(p, LabelerOptions)
    net.add_transport(p)
    options.add_rig(p)
    supervision.add_flag(p)
    p.set_defaults(handler=lambda args: main(options.handed(p, args) or LabelerOptions.from_args(args)))


def build_backend(o: LabelerOptions, spec):
    """The pool: Ray actors (or in-process workers with --local)."""
    if o.local:
        from labeler.dispatch import LocalBackend
        from labeler.worker import LabelWorker

        return LocalBackend({f"w{i}": LabelWorker(spec, name=f"w{i}") for i in range(o.labelers)})
    from deploy.ray_pool import RayBackend, init_ray

    init_ray(address=o.ray_address, num_cpus=None if o.ray_address else o.labelers)
    return RayBackend(spec, o.labelers)


def worker_spec(o: LabelerOptions):
    """What every worker of the pool is built from: the board, the rig's model and step, the expert's settings."""
    from labeler.worker import WorkerSpec

    return WorkerSpec.for_board(o.layout, o.rig.dt, o.rig.model, expert=o.expert, stand_in_ms=o.stand_in_ms)


def main(o: LabelerOptions) -> int:
    from labeler.dispatch import Dispatcher
    from labeler.journal import FILE, Journal
    from labeler.service import GIVE_UP_AFTER, RETRY_BACKOFF_S, ROLE, LabelService

    keys = Keys(o.run_id)
    spec = worker_spec(o)
    name = net.process_name(ROLE, o.name)
    journal = None
    if o.run_dir is not None:
        folder = Path(o.run_dir) / ROLE
        if not o.incarnation:
            (folder / FILE).unlink(missing_ok=True)
        journal = Journal(folder)
    backend = build_backend(o, spec)
    try:
        with Bus.open(o.transport, keys, role=ROLE, process=name) as bus:
            with m.Reporter(bus, lineage=ROLE,
                            carry=net.carried_counters(o.run_dir, ROLE, restarted=o.incarnation > 0)) as report:
                service = LabelService(bus, Dispatcher(backend, max_in_flight=o.max_in_flight,
                                                       give_up_after=GIVE_UP_AFTER, retry_backoff_s=RETRY_BACKOFF_S),
                                       report, journal=journal)
                net.stop_on_signals(service.stopping)
                service.start()
                log.info("labeler %s: %d workers on %s, run %s", name, o.labelers, o.layout, keys.run)
                with supervision.watch(bus.session, o.supervisor, service.stopping):
                    service.run()
                totals = report.close()
    finally:
        if journal is not None:
            journal.close()
        close = getattr(backend, "close", None)
        if close:
            close()
    print(json.dumps({"process": name, "totals": totals}))
    return 0
