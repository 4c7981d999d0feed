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
from pathlib import Path

from common import config, statefile
from common.solvers import LMPC, NMPC, NONE
from deploy import net, options
from deploy.errors import UsageError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("label", help="label an augmented states file with the expert (Ray, resumable)",
                       description=__doc__)
    p.add_argument("--states", required=True, metavar="STATES", help="states file written by `labyrinth augment`")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset directory for the labelled shards")
    p.add_argument("--labelers", type=options.positive_int, metavar="N",
                   help="expert workers, one CPU each (default: this machine's cores; with --ray-address, the cluster's CPUs)")
    p.add_argument("--ray-address", metavar="ADDR", help="join this Ray cluster (default: start a local Ray)")
    p.add_argument("--chunk", type=options.positive_int, default=1000, metavar="K",
                   help="states per chunk: one worker call, one shard frame (default: 1000, at most 4096)")
    p.add_argument("--order", choices=("neighbours", "ids"), default="neighbours",
                   help="order within a chunk: a nearest-neighbour tour for warm starts (default), or by id")
    p.add_argument("--max-in-flight", type=options.positive_int, default=2, help="calls in flight per worker (default: 2)")
    p.add_argument("--stall-s", type=float, default=900.0, metavar="S",
                   help="stop when no chunk came back for S seconds with calls in flight (default: 900)")
    p.add_argument("--expert-config", metavar="FILE",
                   help="JSON file overriding ExpertConfig fields of the offline expert (labeler/config.py: offline)")
    p.add_argument("--layout", metavar="L", help="check that the states were made for this board")
    p.add_argument("--local", action="store_true", help="label in this process, without Ray (debugging)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    watch = p.add_argument_group("metrics for `labyrinth monitor` (optional)")
    watch.add_argument("--run-id", metavar="ID", help="publish labeller metrics under this run id on the router")
    net.add_transport(p)
    options.add_rig(p)
    p.set_defaults(handler=main)


def expert_config(path: str | None):
    """The offline expert (labeler.config.offline), overridden by the JSON file at ``path``."""
    from labeler.config import offline

    base = offline()
    if not path:
        return base
    try:
        raw = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UsageError(f"--expert-config {path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"--expert-config {path}: invalid JSON at line {exc.lineno} ({exc.msg})") from None
    return config.merge(base, raw, path)


def main(args: argparse.Namespace) -> int:
    from labeler.offline.labeling import OfflineConfig, OfflineError, label_states
    from labeler.worker import WorkerSpec

    states = statefile.open_states(args.states)
    if args.layout:
        states.check_board(options.load_layout(args))
    try:
        cfg = OfflineConfig(chunk=args.chunk, order=args.order, max_in_flight=args.max_in_flight, stall_s=args.stall_s)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    rig = options.rig_config(args)
    expert = expert_config(args.expert_config)
    spec = WorkerSpec(layout=states.header["layout"], dt=rig.dt, model=config.to_dict(rig.model),
                      expert=config.to_dict(expert))
    backend, workers = _backend(args, spec)
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` ends like Ctrl-C (after ray.init, which sets its own)
    view = _Progress(states.count, workers)
    try:
        with _metrics(args) as watch:
            result = label_states(states, backend, Path(args.out), cfg, expert=spec.expert,
                                  on_progress=lambda p: (view.update(p), watch and watch.update(p)))
        cpu_s = _worker_cpu_s(backend)
    except OfflineError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        view.close()
        print(f"labyrinth label: interrupted; {args.out} keeps every chunk written so far. "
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
        "out": str(args.out),
        "ray": getattr(backend, "address", None),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['labelled']} of {states.count} states labelled ({summary['fallback']} by the fallback, "
              f"{summary['failed']} failed) in {args.out}; this run {p.done} in {p.elapsed_s:.0f} s, "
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


def _backend(args: argparse.Namespace, spec):
    """The worker pool and its size: in-process workers with --local, else Ray actors."""
    if args.local:
        from labeler.dispatch import LocalBackend
        from labeler.worker import LabelWorker

        n = args.labelers or 1
        return LocalBackend({f"w{i}": LabelWorker(spec, name=f"w{i}") for i in range(n)}), n
    import os

    from deploy.ray_pool import RayBackend, init_ray

    local_cpus = args.labelers or os.cpu_count() or 1
    address = init_ray(address=args.ray_address, num_cpus=None if args.ray_address else local_cpus)
    import ray

    n = args.labelers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    joined = args.ray_address or os.environ.get("RAY_ADDRESS")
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


def _metrics(args: argparse.Namespace):
    """Labeller metrics on the router when --run-id is given (for `labyrinth monitor`), else nothing."""
    import contextlib

    if not args.run_id:
        return contextlib.nullcontext(None)
    from common import metrics as m
    from common.keys import Keys
    from common.transport import Bus

    @contextlib.contextmanager
    def watch():
        keys = Keys(net.run_id(args.run_id))
        with Bus.open(net.transport_config(args), keys, role="labeler", process=net.process_name("label")) as bus:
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
        from common import metrics as m

        labelled, fallback, failed = p.done - p.failed, p.fallback, p.failed
        for name, now, before in zip((m.LABELLED, m.FALLBACK, m.FAILED), (labelled, fallback, failed), self.last):
            if now > before:
                self.report.count(name, now - before)
        self.last = (labelled, fallback, failed)
        self.report.gauge(m.WORKERS, p.workers)
        self.report.gauge("labeler/progress", (p.resumed + p.done) / p.total if p.total else 1.0)
