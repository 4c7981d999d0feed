"""``labyrinth bench fleet``: how many labels per second the online run carries when the expert is not the limit.

For each pool size N (``--labelers``), a Ray cluster of several nodes on this machine
(``ray.cluster_utils.Cluster``: a head and ``--nodes`` worker nodes, N logical CPUs between them) runs N stand-in
labellers (Ray's token authentication on, as on a shared network), each answering a state after ``--stand-in-ms`` asleep (:mod:`labeler.standin`; no CPU). The pool's
capacity is then N / service time. ``labyrinth dagger`` runs against it as a user starts it (its router, learner,
labeller service, a fleet of ``--rigs`` rigs and the evaluator, every part a process), for ``--seconds``; from its
``metrics.jsonl`` the bench reads, over the second half of the run (the pool warm):

* ``labels_per_s`` and ``of_capacity`` (the first over the pool's capacity: the target is 0.9 or more);
* ``busy_fraction``: the stand-ins' busy seconds over their wall seconds;
* ``states_per_s`` of the fleet, the rigs' ``wait_fraction`` (waiting for labels), the learner's
  ``stored_per_s`` (its intake) and ``backlog`` (pairs its last training took in; the increment when it keeps up);
* ``cpu_s_per_s`` of each role's process group: which part is at a core's worth (1.0) when the rate falls short.

Every figure depends on this machine and on what else runs on it: compare them within one run.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from deploy import options
from deploy.errors import UsageError
from learner.config import LearnerConfig

AUTO = "auto"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fleet", help="labels per second through the whole online run, stand-in labellers on a "
                                     "multi-node Ray cluster", description=__doc__)
    p.add_argument("--labelers", default="8,32,64", help="pool sizes, comma-separated (default: 8,32,64)")
    p.add_argument("--rigs", default=AUTO,
                   help="fleet sizes to run each pool with, comma-separated numbers or auto (the dagger's default: "
                        "each labeller's calls in flight and two more, plus two) (default: auto)")
    p.add_argument("--stand-in-ms", type=options.positive_float, default=20.0, metavar="MS",
                   help="each stand-in's service time per state (default: 20)")
    p.add_argument("--nodes", type=options.positive_int, default=4, help="Ray worker nodes (default: 4)")
    p.add_argument("--actors", type=options.positive_int, default=1,
                   help="actor processes the fleet is spread over (default: 1)")
    p.add_argument("--seconds", type=options.positive_float, default=90.0, help="each run's budget (default: 90)")
    p.add_argument("--increment", type=options.positive_int, default=LearnerConfig.increment_samples, metavar="N",
                   help="the learner's new pairs per retraining (default: the learner's, "
                        f"{LearnerConfig.increment_samples}); on a host of few cores a large one keeps the learner's "
                        "training, and the evaluator's episodes of each new version, from taking the CPU the rigs "
                        "step on, as a cluster's learner on a core (or GPU) of its own would")
    p.add_argument("--layout", default="test", help="the board (default: test)")
    p.add_argument("--keep", metavar="DIR", help="keep each run's directory under DIR (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print JSON only")
    p.set_defaults(handler=main)


def _sizes(text: str, what: str, *, auto: bool = False) -> list:
    out = []
    for part in (t.strip() for t in text.split(",") if t.strip()):
        if auto and part == AUTO:
            out.append(AUTO)
            continue
        try:
            value = int(part)
        except ValueError:
            value = 0
        if value < 1:
            raise UsageError(f"--{what} {text!r}: give sizes such as 8,32{',auto' if auto else ''}")
        out.append(value)
    if not out:
        raise UsageError(f"--{what} {text!r}: give at least one size")
    return out


def main(args: argparse.Namespace) -> int:
    from deploy.online_run import DaggerOptions, default_fleet

    pools = _sizes(args.labelers, "labelers")
    fleets = _sizes(args.rigs, "rigs", auto=True)
    rows = []
    for n in pools:
        for rigs in fleets:
            k = default_fleet(n, DaggerOptions.max_in_flight) if rigs == AUTO else rigs
            row = measure(n, k, args)
            rows.append(row)
            if not args.json:
                print(json.dumps(row), file=sys.stderr, flush=True)
    print(json.dumps({"stand_in_ms": args.stand_in_ms, "nodes": args.nodes, "seconds": args.seconds,
                      "increment": args.increment,
                      "cores": os.cpu_count(), "runs": rows}))
    return 0


def measure(n: int, rigs: int, args: argparse.Namespace) -> dict:
    """One run of ``labyrinth dagger`` with ``n`` stand-ins on a fresh cluster and ``rigs`` rigs."""
    from ray.cluster_utils import Cluster  # with Ray's token authentication on, as a cluster should run

    per_node = math.ceil(n / args.nodes)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    try:
        for _ in range(args.nodes):
            cluster.add_node(num_cpus=per_node)
        cluster.wait_for_nodes()
        with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
            run_dir = Path(args.keep) / f"n{n}-k{rigs}" if args.keep else Path(tmp) / "run"
            env = {**os.environ, "RAY_ADDRESS": cluster.address}  # the cluster's RAY_AUTH_MODE=token, its token file
            argv = [sys.executable, "-m", "deploy.cli", "dagger", "--layout", args.layout, "--labelers", str(n),
                    "--rigs", str(rigs), "--actors", str(args.actors), "--stand-in-ms", str(args.stand_in_ms),
                    "--increment", str(args.increment),
                    "--until-distance", "0",
                    "--budget-s", str(args.seconds), "--final-episodes", "0", "--eval-episodes", "1",
                    "--run-dir", str(run_dir), "--json", "--quiet", "--rss-every-s", "15"]
            started = time.monotonic()
            proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            cpu = CpuSampler(run_dir)
            out, err = cpu.follow(proc, timeout_s=args.seconds + 600)
            if proc.returncode not in (0, 130):
                raise RuntimeError(f"bench fleet: the dagger exited {proc.returncode}:\n{err[-2000:]}")
            summary = json.loads(out.strip().splitlines()[-1])
            figures = steady(run_dir / "metrics.jsonl")
            figures["cpu_s_per_s"] = cpu.rates(figures.pop("window", None))
    finally:
        cluster.shutdown()
    capacity = n / (args.stand_in_ms / 1e3)
    rate = figures.pop("labels_per_s")
    return {"labelers": n, "rigs": rigs, "actors": args.actors, "capacity_per_s": round(capacity, 1),
            "labels_per_s": None if rate is None else round(rate, 1),
            "of_capacity": None if rate is None else round(rate / capacity, 3), **figures,
            "reconciled": summary["reconciled"], "increments": len(summary["increments"]),
            "rss_mb": summary["rss_mb"][-1] if summary["rss_mb"] else None,
            "wall_s": round(time.monotonic() - started, 1)}


def steady(metrics_path: Path) -> dict:
    """The run's rates over the second half of the labeller's active time, from its metrics log."""
    reports: dict[str, list[tuple[float, dict]]] = {}
    for line in metrics_path.read_text().splitlines():
        record = json.loads(line)
        if record.get("type") == "metrics":
            reports.setdefault(record["role"], []).append((record["time"], record["values"]))
    labeller = reports.get("labeler", [])
    active = [(t, v) for t, v in labeller if v.get("labeler/labelled", 0) > 0]
    if len(active) < 4:
        return {"labels_per_s": None}
    t0, t1 = active[0][0], active[-1][0]
    half = [(t, v) for t, v in active if t >= t0 + (t1 - t0) / 2]
    (ta, a), (tb, b) = half[0], half[-1]
    span = tb - ta

    def rate(x: dict, y: dict, key: str) -> float:
        return (y.get(key, 0.0) - x.get(key, 0.0)) / span if span > 0 else float("nan")

    workers = max(1.0, b.get("labeler/workers", 1.0))
    out = {"window": (ta, tb), "labels_per_s": rate(a, b, "labeler/labelled") + rate(a, b, "labeler/failed"),
           "busy_fraction": round(rate(a, b, "labeler/busy_s") / workers, 3)}
    window = lambda role: [(t, v) for t, v in reports.get(role, []) if ta <= t <= tb]  # noqa: E731
    actor = window("actor")
    if len(actor) >= 2:
        (xa, va), (xb, vb) = actor[0], actor[-1]
        dt = xb - xa
        out["states_per_s"] = round((vb.get("actor/states_visited", 0) - va.get("actor/states_visited", 0)) / dt, 1)
        rigs = max(1.0, vb.get("actor/rigs", 1.0))
        out["wait_fraction"] = round((vb.get("actor/label_wait_s", 0) - va.get("actor/label_wait_s", 0)) / (dt * rigs), 3)
    learner = window("learner")
    if len(learner) >= 2:
        (xa, va), (xb, vb) = learner[0], learner[-1]
        out["stored_per_s"] = round((vb.get("learner/stored", 0) - va.get("learner/stored", 0)) / (xb - xa), 1)
        out["backlog"] = int(vb.get("learner/backlog", 0))
    return out


class CpuSampler:
    """CPU seconds of each role's processes (its process tree, from the run's pids.json), sampled every few seconds
    while the dagger runs."""

    def __init__(self, run_dir: Path, every_s: float = 3.0):
        self.run_dir, self.every_s = run_dir, every_s
        self.samples: list[tuple[float, dict[str, float]]] = []

    def follow(self, proc: subprocess.Popen, *, timeout_s: float) -> tuple[str, str]:
        import threading

        result: dict = {}
        reader = threading.Thread(target=lambda: result.update(zip(("out", "err"), proc.communicate(timeout=timeout_s))),
                                  daemon=True)
        reader.start()
        while reader.is_alive():
            self.samples.append((time.time(), self._cpu()))
            reader.join(self.every_s)
        return result.get("out", ""), result.get("err", "")

    def _cpu(self) -> dict[str, float]:
        from deploy.launch import process_tree, recorded_pids

        tick = os.sysconf("SC_CLK_TCK")
        out = {}
        for role, pid in recorded_pids(self.run_dir).items():
            total = 0.0
            for p in process_tree(pid):
                try:
                    fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
                    total += (int(fields[11]) + int(fields[12])) / tick
                except (OSError, IndexError, ValueError):
                    continue
            out[role] = total
        return out

    def rates(self, window: tuple[float, float] | None) -> dict[str, float]:
        """Role -> CPU seconds per second over ``window`` (unix times)."""
        if window is None:
            return {}
        inside = [(t, c) for t, c in self.samples if window[0] <= t <= window[1]]
        if len(inside) < 2:
            return {}
        (ta, a), (tb, b) = inside[0], inside[-1]
        return {role: round((b[role] - a[role]) / (tb - ta), 2) for role in b
                if role in a and b[role] >= a[role]}  # a role restarted in the window has no figure
