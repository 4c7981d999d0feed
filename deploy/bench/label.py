"""``labyrinth bench label``: offline labelling speed on a real augmented set, by worker count.

Takes whole chunks (``--chunks`` of ``--chunk`` states) spread along the path of an
augmented set, so that warm starts behave as in the real job, and labels them
with ``labyrinth label``'s own loop (labeler/offline/labeling.py) on a local Ray pool of
each worker count of ``--labelers``. The set is ``--states FILE``, or the tube
of ``--run RUN``, or (default) the tube of an expert run recorded now.

Prints JSON: ``labels_per_s_per_core`` (keyed by worker count: labels per wall
second of the pool, over the workers; the expert builds are not timed),
``labels_per_cpu_s`` (labels per CPU second of the workers' processes: what a
core gives when the machine is shared), ``scaling_efficiency`` (2 workers
against 2 x 1), ``fallback_fraction``, ``failed_fraction``, ``warm_fraction``,
``compiled`` (whether every worker ran the compiled problem) and ``projected_s_960700`` (the real rig's set, keyed by core count, at the
per-core rate of the most workers measured). ``--baseline`` also labels the
same states the way ``labyrinth label`` would have without this work: the
default expert (time-shifted warm starts, virtual machine), states in id order.
``--reference FILE`` (an ``--expert-config`` file, e.g. ``deploy/experts/reference.json``) also labels
the same chunks with that expert, one worker, in the same sitting: its figures under ``reference``, and
``labels``, the difference of the two experts' commands state by state (rad/s, the larger axis; the
labels of the first worker count measured), median, p99 and max, as ``bench mpc --reference`` gives.
"""
from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from common import config
from common.files import statefile
from common.solvers import LMPC, NONE
from deploy import options
from deploy.bench.mpc import command_differences
from deploy.errors import UsageError

log = logging.getLogger(__name__)

REAL_RIG_STATES = 960_700
CORES = (2, 16, 64)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("label", help="offline labelling speed on a real augmented set (JSON)", description=__doc__)
    options.add_layout(p)
    p.add_argument("--labelers", default="1,2", help="worker counts to measure, comma-separated (default: 1,2)")
    p.add_argument("--states", metavar="STATES", help="an augmented states file to take the chunks from")
    p.add_argument("--run", metavar="RUN", help="a recorded expert run to augment (default: record one now)")
    p.add_argument("--chunk", type=options.positive_int, default=1000, help="states per chunk (default: 1000)")
    p.add_argument("--chunks", type=options.positive_int, default=4,
                   help="chunks to label per worker count, spread along the path (default: 4)")
    p.add_argument("--expert-config", metavar="FILE",
                   help="JSON file overriding ExpertConfig fields of the offline expert, as `labyrinth label --expert-config`")
    p.add_argument("--baseline", action="store_true", help="also label the chunks as before this work (one worker)")
    p.add_argument("--reference", metavar="FILE",
                   help="also label the chunks with this expert (an --expert-config file, one worker) and compare the labels")
    p.add_argument("--json", action="store_true", help="print JSON only")
    p.set_defaults(handler=main)


def _counts(text: str) -> list[int]:
    try:
        counts = sorted({int(v) for v in text.split(",") if v.strip()})
    except ValueError:
        counts = []
    if not counts or counts[0] < 1:
        raise UsageError(f"--labelers {text!r}: give worker counts such as 1,2")
    return counts


def main(args: argparse.Namespace) -> int:
    from deploy.options import expert_config
    from deploy.ray_pool import init_ray
    from labeler.config import ExpertConfig

    counts = _counts(args.labelers)
    expert = expert_config(args.expert_config)
    rig = options.rig_config(args)
    with tempfile.TemporaryDirectory(prefix="bench-label-") as tmp:
        source = _source(args, Path(tmp), rig)
        sample = _sample(source, Path(tmp) / "sample.states", args.chunk, args.chunks)
        init_ray(address=None, num_cpus=max(counts))
        result: dict = {"layout": source.layout.name, "states": sample.count, "chunk": args.chunk,
                        "source_states": source.count, "horizon": expert.nmpc.horizon, "labels_per_s_per_core": {}, "labels_per_cpu_s": {}}
        runs = {}
        for n in counts:
            runs[n] = _measure(sample, expert, rig, n, Path(tmp) / f"labels-{n}", args.chunk, "neighbours")
            result["labels_per_s_per_core"][str(n)] = round(runs[n]["per_core"], 1)
            result["labels_per_cpu_s"][str(n)] = round(runs[n]["per_cpu_s"], 1)
        if 1 in runs and 2 in runs:
            result["scaling_efficiency"] = round(runs[2]["rate"] / (2 * runs[1]["rate"]), 3)
        everything = [r for r in runs.values()]
        total = sum(r["states"] for r in everything)
        result["fallback_fraction"] = round(sum(r["fallback"] for r in everything) / total, 4)
        result["failed_fraction"] = round(sum(r["failed"] for r in everything) / total, 4)
        result["warm_fraction"] = round(float(np.mean(np.concatenate([r["warm"] for r in everything]))), 4)
        result["compiled"] = runs[counts[0]]["compiled"]
        per_core = runs[counts[-1]]["per_core"]
        result["projected_s_960700"] = {str(c): round(REAL_RIG_STATES / (per_core * c), 1) for c in CORES}
        if args.baseline:
            base = _measure(sample, ExpertConfig(), rig, 1, Path(tmp) / "labels-baseline", args.chunk, "ids")
            result["baseline"] = {"labels_per_s_per_core": round(base["per_core"], 1),
                                  "labels_per_cpu_s": round(base["per_cpu_s"], 1),
                                  "fallback_fraction": round(base["fallback"] / base["states"], 4),
                                  "failed_fraction": round(base["failed"] / base["states"], 4)}
        if args.reference:
            ref = _measure(sample, expert_config(args.reference), rig, 1, Path(tmp) / "labels-reference", args.chunk,
                           "neighbours")
            result["reference"] = {"horizon": ref["horizon"], "labels_per_s_per_core": round(ref["per_core"], 1),
                                   "labels_per_cpu_s": round(ref["per_cpu_s"], 1),
                                   "fallback_fraction": round(ref["fallback"] / ref["states"], 4),
                                   "failed_fraction": round(ref["failed"] / ref["states"], 4),
                                   "warm_fraction": round(float(np.mean(ref["warm"])), 4)}
            result["labels"] = command_differences(*_by_state(runs[counts[0]]["samples"], ref["samples"]))
    print(json.dumps(result))
    return 0


def _by_state(samples, reference):
    """The two label sets' commands, row for row by state id."""
    ours, theirs = np.argsort(samples.state_id, kind="stable"), np.argsort(reference.state_id, kind="stable")
    if not np.array_equal(samples.state_id[ours], reference.state_id[theirs]):
        raise UsageError("bench label: the reference labelled other states than the expert")
    return samples.commands[ours].astype(float), reference.commands[theirs].astype(float)


def _source(args: argparse.Namespace, tmp: Path, rig) -> statefile.StateFile:
    """The augmented set: --states, else the tube of --run, else of an expert run recorded now."""
    if args.states:
        return statefile.open_states(args.states)
    from common import layout as layouts
    from common.files import recording
    from common.files.recording import pick_episode
    from labeler.offline.augment import AugmentConfig, augment

    if args.run:
        run = recording.load(args.run)
        board = layouts.load(run.layout)
        where = args.run
    else:
        board = options.load_layout(args)
        run = _record_expert_run(board, rig)
        where = f"an expert run on {board.name}"
    episode = pick_episode(run, None, where)
    tube = augment(episode.estimates, board, AugmentConfig())
    path = tmp / "tube.states"
    statefile.write(path, board, tube.states, tube.waypoints, tube.path, {"method": config.to_dict(AugmentConfig())})
    return statefile.open_states(path)


def _record_expert_run(board, rig_cfg):
    from actors.episode import run_episode
    from actors.sim.rig import SimRig
    from common.files import recording
    from labeler.expert import Expert
    from labeler.policy import MpcPolicy

    log.info("bench label: recording an expert run on %s (seed 0, ideal timing)", board.name)
    policy = MpcPolicy(Expert(board, rig_cfg.model, dt=rig_cfg.dt), timing="ideal")
    episode = run_episode(SimRig(board, rig_cfg), policy, 0, record=True)
    return recording.Recording(board.name, (episode.recorded(),))


def _sample(source: statefile.StateFile, path: Path, chunk: int, chunks: int) -> statefile.StateFile:
    """``chunks`` whole chunks of ``source``, spread evenly along its path, as a states file of their own."""
    blocks = source.count // chunk
    if blocks < chunks:
        raise UsageError(f"bench label: the set holds {source.count} states, fewer than {chunks} chunks of {chunk}")
    picks = np.linspace(0, blocks - 1, chunks + 2)[1:-1].round().astype(int)
    ids = np.concatenate([np.arange(b * chunk, (b + 1) * chunk) for b in picks])
    records = source.records[ids]
    path_index = records["path"] - records["path"].min()
    statefile.write(path, source.layout, records["state"], records["waypoint"], path_index.astype(np.int32), source.meta)
    return statefile.open_states(path)


def _measure(states: statefile.StateFile, expert, rig, workers: int, out: Path, chunk: int, order: str) -> dict:
    """Label ``states`` with ``workers`` fresh Ray workers; figures of the labelling alone (workers built first)."""
    from common.files import dataset
    from deploy.ray_pool import RayBackend
    from labeler.offline.labeling import OfflineConfig, label_states
    from labeler.worker import WorkerSpec

    spec = WorkerSpec(layout=states.header["layout"], dt=rig.dt, model=config.to_dict(rig.model),
                      expert=config.to_dict(expert))
    backend = RayBackend(spec, workers, prefix=f"bench{workers}-w")
    try:
        backend.pids()  # every worker is up and has built its expert
        compiled = all(s.get("compiled", False) for s in backend.stats().values())
        t0 = time.perf_counter()
        result = label_states(states, backend, out, OfflineConfig(chunk=chunk, order=order), expert=spec.expert)
        wall = time.perf_counter() - t0
        cpu = sum(s.get("cpu_s", 0.0) for s in backend.stats().values())
    finally:
        backend.close()
    samples = dataset.read([out])
    solvers = samples.solver_names()
    if not result.check.ok:
        raise UsageError(f"bench label: the check failed ({result.check})")
    n = len(samples)
    return {"states": n, "rate": n / wall, "per_core": n / wall / workers, "per_cpu_s": n / cpu if cpu else float("nan"),
            "fallback": int((solvers == LMPC).sum()), "failed": int((solvers == NONE).sum()),
            "warm": samples.warm, "compiled": compiled, "samples": samples, "horizon": expert.nmpc.horizon}
