"""``labyrinth label``: label a states file of ``labyrinth augment`` with the MPC expert, on Ray.

The same workers and dispatcher as the online labeller service; the chunked,
resumable loop is labeler/offline/labeling.py. Without ``--ray-address`` a local Ray
starts with ``--labelers`` CPUs; with it, the command joins that cluster and
runs one worker per CPU there (or ``--labelers``). Interrupted (Ctrl-C, a
crash, a lost node), the same command again continues where it stopped; the
end counts every state id across the shards (each exactly once).
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from actors.sim.config import RigConfig
from common import config, layout as layouts
from common.files import statefile
from common.solvers import LMPC, NMPC, NONE
from common.wire.transport import TransportConfig
from deploy import net, options
from deploy.errors import UsageError
from labeler.config import ExpertConfig
from labeler.offline.labeling import OfflineConfig

log = logging.getLogger(__name__)

FLAGS = options.ConfigFlags(OfflineConfig)
"""A flag per scalar OfflineConfig field: ``--chunk``, ``--order``, ``--max-in-flight``, ``--stall-s`` ..."""


@dataclass(frozen=True)
class LabelOptions:
    """Everything ``labyrinth label`` is told."""

    states: str
    """The states file of ``labyrinth augment``."""
    out: Path
    """The dataset directory for the labelled shards."""
    offline: OfflineConfig
    """How the states are cut into chunks and fed to the pool: defaults, then ``--offline-config``, then flags."""
    expert: ExpertConfig
    """The offline expert (labeler/config.py: offline), then ``--expert-config``."""
    rig: RigConfig
    """The rig whose model the expert plans on."""
    labelers: int | None = None
    """Expert workers (None: this machine's cores, or the Ray cluster's CPUs)."""
    ray_address: str | None = None
    """The Ray cluster to join (None: start a local Ray)."""
    layout: str | None = None
    """The board the states must have been made for (None: not checked)."""
    local: bool = False
    """Label in this process, without Ray."""
    run_id: str | None = None
    """Publish labeller metrics under this run id (None: publish none)."""
    transport: TransportConfig | None = None
    """How to reach the router, with ``run_id``."""
    json: bool = False
    """Print one JSON object at the end."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "LabelOptions":
        return cls(states=args.states, out=Path(args.out),
                   offline=FLAGS.apply(FLAGS.overrides(args), path=args.offline_config),
                   expert=options.expert_config(args.expert_config), rig=options.RigOptions.from_args(args).config(),
                   labelers=args.labelers, ray_address=args.ray_address, layout=args.layout, local=args.local,
                   run_id=net.run_id(args.run_id) if args.run_id else None,
                   transport=net.transport_config(args) if args.run_id else None, json=args.json)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("label", help="label an augmented states file with the expert (Ray, resumable)",
                       description=__doc__)
    p.add_argument("--states", required=True, metavar="STATES", help="states file written by `labyrinth augment`")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset directory for the labelled shards")
    p.add_argument("--labelers", type=options.positive_int, metavar="N",
                   help="expert workers, one CPU each (default: this machine's cores; with --ray-address, the cluster's CPUs)")
    p.add_argument("--ray-address", metavar="ADDR", help="join this Ray cluster (default: start a local Ray)")
    p.add_argument("--expert-config", metavar="FILE",
                   help="JSON file of the expert's settings over the reference expert's, as offline sets it "
                        "(labeler/config.py; default: none, offline(online()), the default expert)")
    p.add_argument("--layout", metavar="L", help="check that the states were made for this board")
    p.add_argument("--local", action="store_true", help="label in this process, without Ray (debugging)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    chunks = p.add_argument_group("chunks and the pool (labeler/offline/labeling.py: OfflineConfig)")
    chunks.add_argument("--offline-config", metavar="FILE", help="JSON file overriding OfflineConfig fields; flags win")
    FLAGS.add(chunks)
    watch = p.add_argument_group("metrics for `labyrinth monitor` (optional)")
    watch.add_argument("--run-id", metavar="ID", help="publish labeller metrics under this run id on the router")
    net.add_transport(p)
    options.add_rig(p)
    p.set_defaults(handler=lambda args: main(LabelOptions.from_args(args)))


def main(o: LabelOptions) -> int:
    from labeler.offline.labeling import OfflineError, label_states
    from labeler.worker import WorkerSpec

    states = statefile.open_states(o.states)
    if o.layout:
        states.check_board(layouts.load(o.layout))
    spec = WorkerSpec(layout=states.header["layout"], dt=o.rig.dt, model=config.to_dict(o.rig.model),
                      expert=config.to_dict(o.expert))
    backend, workers = _backend(o, spec)
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` ends like Ctrl-C (after ray.init, which sets its own)
    view = _Progress(states.count, workers)
    try:
        with _metrics(o) as watch:
            result = label_states(states, backend, o.out, o.offline, expert=spec.expert,
                                  on_progress=lambda p: (view.update(p), watch and watch.update(p)))
        cpu_s = _worker_cpu_s(backend)
    except OfflineError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        view.close()
        print(f"labyrinth label: interrupted; {o.out} keeps every chunk written so far. "
              "Run the same command again to continue.", file=sys.stderr)
        return 130
    finally:
        view.close()
        close = getattr(backend, "close", None)
        if close:
            close()
    p, chk = result.progress, result.check
    solvers = chk.solvers
    summary = {
        "states": states.count,
        "labelled": solvers.get(NMPC, 0) + solvers.get(LMPC, 0),
        "fallback": solvers.get(LMPC, 0),
        "failed": solvers.get(NONE, 0),
        "seconds": round(p.elapsed_s, 2),
        "labels_per_s": round(p.labels_per_s, 1),
        "resumed": p.resumed,
        "workers": workers,
        "labels_per_s_per_core": round(p.labels_per_s / workers, 1),
        "labels_per_cpu_s": round(p.done / cpu_s, 1) if cpu_s else None,
        "this_run": {"labelled": p.done, "fallback": p.fallback, "failed": p.failed},
        "resubmitted": result.resubmitted,
        "check": {"ok": chk.ok, "samples": chk.samples, "unique_states": chk.unique, "duplicates": chk.duplicates,
                  "missing": chk.missing},
        "out": str(o.out),
        "ray": getattr(backend, "address", None),
    }
    if o.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['labelled']} of {states.count} states labelled ({summary['fallback']} by the fallback, "
              f"{summary['failed']} failed) in {o.out}; this run {p.done} in {p.elapsed_s:.0f} s, "
              f"{p.labels_per_s:.1f} labels/s on {workers} workers")
    if not chk.ok:
        print(f"labyrinth label: error: the final check failed: {summary['check']}", file=sys.stderr)
        return 1
    return 0


def _worker_cpu_s(backend) -> float:
    """CPU seconds the workers spent labelling (0 when the pool cannot say): on a shared machine, the
    per-core rate that wall time hides."""
    stats = getattr(backend, "stats", None)
    if stats is None:
        return 0.0
    return float(sum(s.get("cpu_s", 0.0) for s in stats().values()))


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _backend(o: LabelOptions, spec):
    """The worker pool and its size: in-process workers with --local, else Ray actors."""
    if o.local:
        from labeler.dispatch import LocalBackend
        from labeler.worker import LabelWorker

        n = o.labelers or 1
        return LocalBackend({f"w{i}": LabelWorker(spec, name=f"w{i}") for i in range(n)}), n
    import os

    from deploy.ray_pool import RayBackend, init_ray

    local_cpus = o.labelers or os.cpu_count() or 1
    address = init_ray(address=o.ray_address, num_cpus=None if o.ray_address else local_cpus)
    import ray

    n = o.labelers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    joined = o.ray_address or os.environ.get("RAY_ADDRESS")
    log.info("label: %d workers on Ray at %s (%s)", n, address, "joined" if joined else "started locally")
    return RayBackend(spec, n, prefix="offline-w"), n


class _Progress:
    """A tqdm bar on a terminal (labels/s, ETA, fallback and failure percentages), a log line a minute otherwise."""

    def __init__(self, total: int, workers: int):
        from tqdm import tqdm

        self.tty = sys.stderr.isatty()
        self.bar = tqdm(total=total, unit="label", desc=f"label ({workers} workers)", file=sys.stderr,
                        disable=not self.tty, smoothing=0.05, dynamic_ncols=True)
        self.shown = None
        self.logged = 0.0

    def update(self, p) -> None:
        if self.shown is None:
            self.bar.initial = self.bar.n = p.resumed
            self.bar.refresh()
            self.shown = p.resumed
        new = p.resumed + p.done - self.shown
        self.shown += new
        fallback = 100 * p.fallback / p.done if p.done else 0.0
        failed = 100 * p.failed / p.done if p.done else 0.0
        self.bar.set_postfix_str(f"fallback {fallback:.2f}%, failed {failed:.2f}%", refresh=False)
        self.bar.update(new)
        now = time.monotonic()
        if not self.tty and (now - self.logged > 60 or self.shown == p.total):
            self.logged = now
            rate = p.labels_per_s
            eta = (p.total - self.shown) / rate if rate else float("inf")
            print(f"label: {self.shown}/{p.total} ({100 * self.shown / p.total:.1f}%), {rate:.1f} labels/s, "
                  f"ETA {eta / 60:.1f} min, fallback {fallback:.2f}%, failed {failed:.2f}%, "
                  f"workers {p.workers}", file=sys.stderr, flush=True)

    def close(self) -> None:
        self.bar.close()


def _metrics(o: LabelOptions):
    """Labeller metrics on the router when --run-id is given (for `labyrinth monitor`), else nothing."""
    import contextlib

    if not o.run_id:
        return contextlib.nullcontext(None)
    from common.wire import metrics as m
    from common.wire.keys import Keys
    from common.wire.transport import Bus

    @contextlib.contextmanager
    def watch():
        keys = Keys(o.run_id)
        with Bus.open(o.transport, keys, role="labeler", process=net.process_name("label")) as bus:
            with m.Reporter(bus) as report:
                report.rate(m.LABELS_PER_S, m.LABELLED)
                yield _Watch(report)

    return watch()


class _Watch:
    """Feeds the reporter's counters from the loop's progress (which holds totals)."""

    def __init__(self, report):
        self.report = report
        self.last = (0, 0, 0)

    def update(self, p) -> None:
        from common.wire import metrics as m

        labelled, fallback, failed = p.done - p.failed, p.fallback, p.failed
        for name, now, before in zip((m.LABELLED, m.FALLBACK, m.FAILED), (labelled, fallback, failed), self.last):
            if now > before:
                self.report.count(name, now - before)
        self.last = (labelled, fallback, failed)
        self.report.gauge(m.WORKERS, p.workers)
        self.report.gauge("labeler/progress", (p.resumed + p.done) / p.total if p.total else 1.0)
