"""``labyrinth monitor``: a live table of every process of a run (or of all runs), from their metrics.

Each process publishes its figures once a second and holds a liveliness
token; the monitor shows the newest figures per process and marks a process
``gone`` when its token disappears (or it has been silent for ``--stale-s``).
``--jsonl FILE`` also appends every report to FILE. With ``--run-key``
(RUN_DIR/run.key) it shows only reports sealed by that run's processes;
without it, it reads sealed reports unchecked (it only looks: nothing it
reads steers anything).
"""
from __future__ import annotations

import argparse
import json
import threading
import time
from dataclasses import dataclass, field

from common.wire import metrics as m
from common import wire
from common.wire.keys import ROOT, check_name
from common.wire.messages import Metrics
from common.wire.seal import RunSeal, SealError, unverified
from common.wire.transport import open_session
from deploy import net
from deploy.errors import UsageError

COLUMNS = {
    "actor": [(m.RIGS, "rigs", "{:.0f}"), (m.STATES_PER_S, "states/s", "{:.0f}"), (m.LABEL_WAIT_S, "label wait s", "{:.0f}"), (m.CONTROL_MS + "_median", "control ms", "{:.3f}"),
              (m.CONTROL_MS + "_p99", "p99", "{:.3f}"), (m.EPISODES, "episodes", "{:.0f}"), (m.GOALS, "goals", "{:.0f}"),
              (m.FALLS, "falls", "{:.0f}"), (m.POLICY_VERSION, "version", "{:.0f}"),
              (m.POLICY_LAG_S, "lag s", "{:.2f}"), (m.OUTSTANDING, "outstanding", "{:.0f}"),
              # the real rig's loop (shown when the actor drives one: --rig ros)
              (m.STATE_AGE_MS + "_median", "state age ms", "{:.1f}"), (m.STATE_AGE_MS + "_p99", "p99", "{:.1f}"),
              (m.SEND_MS + "_p99", "send p99 ms", "{:.3f}"), (m.FRAMES_MISSED, "frames missed", "{:.0f}"),
              (m.STATES_REFUSED, "refused", "{:.0f}"), (m.WATCHDOG_STOPS, "watchdog stops", "{:.0f}")],
    "evaluator": [(m.EVAL_VERSION, "version", "{:.0f}"), (m.EVAL_DISTANCE, "distance", "{:.3f}"),
                  (m.EVAL_SUCCESS, "success", "{:.0%}")],
    "labeler": [(m.LABELS_PER_S, "labels/s", "{:.0f}"), (m.BUSY_WORKERS, "busy workers", "{:.1f}"),
                (m.OCCUPIED_WORKERS, "occupied", "{:.1f}"), (m.SOLVE_MS + "_median", "solve ms", "{:.1f}"),
                (m.SOLVE_MS + "_p90", "p90", "{:.1f}"), (m.FALLBACK, "fallback", "{:.0f}"), (m.FAILED, "failed", "{:.0f}"),
                (m.IN_FLIGHT, "in flight", "{:.0f}"), (m.QUEUE, "queue", "{:.0f}"), (m.WORKERS, "workers", "{:.0f}")],
    "learner": [(m.DATASET_SIZE, "dataset", "{:.0f}"), (m.INCREMENTS, "increments", "{:.0f}"), (m.LOSS, "loss", "{:.4g}"),
                (m.TRAIN_S, "train s", "{:.1f}"), (m.SINCE_TRAINING, "since training", "{:.0f}"),
                (m.BACKLOG, "backlog", "{:.0f}")],
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help="live table of a run's processes and their metrics", description=__doc__)
    p.add_argument("--run-id", metavar="ID", help="watch this run only (default: every run on the router)")
    p.add_argument("--jsonl", metavar="FILE", help="also append every report to FILE (one JSON object a line)")
    p.add_argument("--stale-s", type=float, default=3.0, help="silent this long counts as gone (default: 3)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--once", action="store_true", help="collect for --stale-s seconds, print one table, exit")
    net.add_transport(p)
    p.set_defaults(handler=main)


@dataclass
class Board:
    """The newest report of every process, and which are gone."""

    reports: dict = field(default_factory=dict)
    """(run, process) -> (role, values, received monotonic time)."""
    gone: set = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def update(self, run: str, msg: Metrics) -> None:
        with self.lock:
            self.reports[(run, msg.process)] = (msg.role, msg.values, time.monotonic())
            if msg.final:  # its last report before it exits
                self.gone.add((run, msg.process))

    def leave(self, run: str, process: str) -> None:
        with self.lock:
            self.gone.add((run, process))

    def join(self, run: str, process: str) -> None:
        with self.lock:
            self.gone.discard((run, process))

    def rows(self, stale_s: float) -> list[tuple]:
        now = time.monotonic()
        with self.lock:
            out = []
            for (run, process), (role, values, seen) in sorted(self.reports.items()):
                gone = (run, process) in self.gone or now - seen > stale_s
                out.append((run, role, process, values, now - seen, gone))
            return out


def render(board: Board, stale_s: float):
    from rich.table import Table

    table = Table(title="labyrinth runs", expand=False)
    for name in ("run", "role", "process", "status", "figures"):
        table.add_column(name)
    for run, role, process, values, age, gone in board.rows(stale_s):
        figures = []
        for key, label, fmt in COLUMNS.get(role, []):
            if key in values:
                figures.append(f"{label} {fmt.format(values[key])}")
        for key in (m.REJECTED, m.DROPPED, m.GAPS):
            if values.get(key):
                figures.append(f"{key} {values[key]:.0f}")
        status = "[red]gone[/red]" if gone else f"[green]up[/green] {age:.1f} s"
        table.add_row(run, role, process, status, ", ".join(figures))
        for rig, line in rig_lines(values):
            table.add_row("", "", f"  {rig}", "", line)
    return table


RIG_ROWS = 8
"""A fleet of up to this many rigs gets a row a rig in the monitor; a larger one, one row of their spread."""


def rig_lines(values: dict) -> list[tuple[str, str]]:
    """Where each rig of an actor's fleet spends its time: states a second and its share waiting for labels, a row
    a rig (the slowest and the fastest, and the spread, for a fleet of more than ``RIG_ROWS``)."""
    rigs = m.rig_figures(values, ("states_per_s", "wait_fraction"))

    def line(f: dict[str, float]) -> str:
        parts = []
        if "states_per_s" in f:
            parts.append(f"states/s {f['states_per_s']:.1f}")
        if "wait_fraction" in f:
            parts.append(f"waiting {f['wait_fraction']:.0%}")
        return ", ".join(parts)

    if len(rigs) <= RIG_ROWS:
        return [(rig, line(f)) for rig, f in sorted(rigs.items())]
    rates = sorted(f.get("states_per_s", 0.0) for f in rigs.values())
    waits = sorted(f.get("wait_fraction", 0.0) for f in rigs.values())
    return [(f"{len(rigs)} rigs", f"states/s {rates[0]:.1f}-{rates[-1]:.1f} (median {rates[len(rates) // 2]:.1f}), "
                                   f"waiting {waits[0]:.0%}-{waits[-1]:.0%}")]


def main(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live

    run = args.run_id
    if run is not None:
        try:
            check_name(run, "run id")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    prefix = f"{ROOT}/{run or '*'}"
    board = Board()
    decoder = wire.Decoder(Metrics, where="monitor")
    jsonl = open(args.jsonl, "a") if args.jsonl else None
    lock = threading.Lock()

    cfg = net.transport_config(args)
    seal = RunSeal.load(cfg.run_key) if cfg.run_key else None

    def on_metrics(sample) -> None:
        key = str(sample.key_expr)
        try:
            payload = seal.open(key, sample.payload.to_bytes()) if seal else unverified(sample.payload.to_bytes())
        except SealError as exc:
            decoder.reject(exc.reason, str(exc), key)
            return
        msg = decoder.decode(payload, key)
        if msg is None:
            return
        run_of = key.split("/")[1]
        board.update(run_of, msg)
        if jsonl is not None:
            with lock:
                jsonl.write(json.dumps({"run": run_of, "role": msg.role, "process": msg.process, "time": msg.time,
                                        "final": msg.final, "values": msg.values}) + "\n")
                jsonl.flush()

    def on_alive(sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) == 5:
            (board.leave if str(sample.kind) == "SampleKind.DELETE" else board.join)(parts[1], parts[4])

    session = open_session(cfg)
    subscribers = []
    console = Console()
    try:
        subscribers.append(session.declare_subscriber(f"{prefix}/metrics/**", on_metrics))
        subscribers.append(session.liveliness().declare_subscriber(f"{prefix}/alive/**", on_alive, history=True))
        if args.once:
            time.sleep(args.stale_s)
            console.print(render(board, args.stale_s))
            return 0
        stop = threading.Event()
        net.stop_on_signals(stop)
        end = time.monotonic() + args.duration if args.duration else None
        with Live(render(board, args.stale_s), console=console, refresh_per_second=2) as live:
            while not stop.wait(0.5) and (end is None or time.monotonic() < end):
                live.update(render(board, args.stale_s))
    finally:
        for s in subscribers:
            s.undeclare()
        session.close()
        if jsonl is not None:
            jsonl.close()
    if decoder.rejected_total:
        console.print(f"monitor: rejected {decoder.rejected_total} malformed reports ({dict(decoder.rejected)})")
    return 0
