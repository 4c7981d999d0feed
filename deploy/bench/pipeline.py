"""``labyrinth bench pipeline``: the online pipeline's plumbing, measured in one run.

* ``labels_per_s``, ``solver_labels_per_s``, ``efficiency`` (keyed by worker
  count): states of recorded baseline episodes on the board are streamed
  through a real Zenoh router to the labeller service and its Ray pool (batches
  of 8, at most 64 outstanding, consecutive states of an episode, so warm
  starts behave as online); ``labels_per_s`` is what comes back per wall
  second, ``solver_labels_per_s`` what the workers would give if they never
  waited (labels over their summed solve time, times the worker count), and
  ``efficiency`` their ratio;
* ``state_to_label_ms {median, p99}``: from publishing a batch of 8 states to
  receiving its labels, one batch at a time (one worker, warm starts);
  ``urgent_ms`` the same for single urgent states (what an expert's turn
  waits for); ``loaded_state_to_label_ms`` during the throughput run, with 64
  states outstanding (queueing included);
* ``weight_push_ms {median, max}``: from publishing a 2x1024 network to the
  moment a rig actor in another process drives with it (decoded, checked,
  swapped between two control steps);
* ``control_ms_swap`` / ``control_ms_steady`` ``{median, p99}``: that actor's
  control step (network plus rig) in the 100 ms after each swap, and outside;
* ``codec_us_per_batch``: encode plus validating decode of a 64-state batch.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import threading
import time

import numpy as np

from deploy import options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pipeline", help="throughput and latency of the online pipeline's plumbing", description=__doc__)
    options.add_layout(p)
    p.add_argument("--labelers", default="1,2", help="worker counts to measure, comma-separated (default: 1,2)")
    p.add_argument("--states", type=options.positive_int, default=400, help="states labelled per worker (default: 400)")
    p.add_argument("--pushes", type=options.positive_int, default=10, help="weight pushes to time (default: 10)")
    p.add_argument("--json", action="store_true", help="print JSON only")
    p.set_defaults(handler=main)


def _counts(text: str) -> list[int]:
    try:
        counts = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1:
        from deploy.errors import UsageError

        raise UsageError(f"--labelers {text!r}: give worker counts such as 1,2")
    return counts


def _stats(values, *keys) -> dict:
    v = np.asarray(values, float)
    out = {}
    for key in keys:
        out[key] = None if not len(v) else round(float(np.max(v) if key == "max" else np.percentile(v, {"median": 50, "p99": 99}[key])), 3)
    return out


def main(args: argparse.Namespace) -> int:
    from common.wire.keys import Keys
    from common.wire.transport import Bus, TransportConfig, open_session, router_config
    from deploy.net import free_port

    counts = _counts(args.labelers)
    board = options.load_layout(args)
    rig_cfg = options.rig_config(args)
    episodes = _episodes(board, rig_cfg, sum(counts) * args.states + 64)
    result: dict = {"layout": board.name, "labels_per_s": {}, "solver_labels_per_s": {}, "efficiency": {}}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    client = TransportConfig(connect=(endpoint,))
    from deploy.ray_pool import init_ray

    init_ray(address=None, num_cpus=max(counts))  # one Ray for every worker count (a later init is a no-op)
    try:
        result["codec_us_per_batch"] = _codec_us(episodes)
        for n in counts:
            keys = Keys(f"bench-labels-{n}")
            labels, latency = _label_throughput(n, args.states * n, episodes, board, rig_cfg, keys, client, Bus,
                                                latency_probe=(n == counts[0]))
            result["labels_per_s"][str(n)] = labels["labels_per_s"]
            result["solver_labels_per_s"][str(n)] = labels["solver_labels_per_s"]
            result["efficiency"][str(n)] = round(labels["labels_per_s"] / labels["solver_labels_per_s"], 3)
            if n == counts[0]:
                result["loaded_state_to_label_ms"] = _stats(latency["loaded"], "median", "p99")
                result["state_to_label_ms"] = _stats(latency["batch"], "median", "p99")
                result["urgent_ms"] = _stats(latency["urgent"], "median", "p99")
                result["latency_workers"] = n
        result.update(_weight_push(board.name, endpoint, args.pushes, args.layout))
    finally:
        router.close()
    print(json.dumps(result))
    return 0


def _episodes(board, rig_cfg, states: int) -> list[list]:
    """Consecutive baseline states with their steps and waypoints, episode by episode."""
    from actors.baseline import BaselineController
    from actors.sim.rig import SimRig

    rig = SimRig(board, rig_cfg)
    ctrl = BaselineController(board, rig_cfg.model)
    episodes, total, seed = [], 0, 0
    while total < states:
        obs = rig.reset(seed)
        rows = []
        while obs.running[0] and total + len(rows) < states:
            rows.append((obs.step, int(obs.waypoint[0]), obs.estimate[0].astype(np.float32)))
            obs = rig.step(ctrl.act_batch(obs.estimate, obs.waypoint, obs.step))
        episodes.append(rows)
        total += len(rows)
        seed += 1
    return episodes


def _batches(episodes, rig: str, batch: int = 8):
    from common.wire.messages import StateBatch

    seq, sid = 0, 0
    for e, rows in enumerate(episodes):
        for i in range(0, len(rows), batch):
            part = rows[i : i + batch]
            steps, wps, states = zip(*part)
            yield StateBatch(rig=rig, seq=seq, state_ids=np.arange(sid, sid + len(part)), episode=e + 1,
                             steps=np.asarray(steps, np.int32), waypoints=np.asarray(wps, np.int32),
                             states=np.stack(states), policy_version=0, time=0.0, urgent=False)
            seq += 1
            sid += len(part)


def _codec_us(episodes) -> float:
    from dataclasses import replace

    from common import wire
    from common.wire.messages import StateBatch

    batch = next(_batches(episodes, "rig-0", batch=64))
    batch = replace(batch, time=time.time())
    decoder = wire.Decoder(StateBatch)
    reps = 2000
    t0 = time.perf_counter()
    for _ in range(reps):
        decoder.decode(wire.encode(batch))
    return round((time.perf_counter() - t0) / reps * 1e6, 1)


def _label_throughput(n, states, episodes, board, rig_cfg, keys, client, Bus, *, latency_probe: bool):
    """Stream ``states`` through a labeller service with ``n`` Ray workers; labels/s and latencies."""
    from dataclasses import replace

    from common.wire import metrics as m
    from common import wire
    from common.wire.messages import LabelledBatch
    from deploy.ray_pool import RayBackend
    from labeler.dispatch import Dispatcher
    from labeler.service import LabelService

    spec = _spec(board, rig_cfg)
    backend = RayBackend(spec, n, prefix=f"b{n}w")
    backend.pids()  # every expert built before the clock starts
    got = {"rows": 0, "latency": [], "solve_ms": 0.0}
    done = threading.Event()
    cond = threading.Condition()
    try:
        with Bus.open(client, keys, role="labeler", process="bench-labeler") as service_bus, \
                Bus.open(client, keys, role="actor", process="bench-source") as source:
            report = m.Reporter(service_bus, interval_s=3600)
            service = LabelService(service_bus, Dispatcher(backend, max_in_flight=2), report)
            service.start()
            thread = threading.Thread(target=service.run, kwargs={"idle_exit_s": 0.2}, daemon=True)
            thread.start()

            def on_labels(msg: LabelledBatch) -> None:
                with cond:
                    got["rows"] += len(msg.states)
                    got["latency"].append((time.time() - msg.sent) * 1e3)
                    got["solve_ms"] += float(msg.solve_ms.sum())
                    cond.notify_all()
                    if got["rows"] >= states:
                        done.set()

            source.subscribe(keys.labels("rig-0"), wire.Decoder(LabelledBatch), on_labels)
            pub = source.publisher(keys.states("rig-0"))
            source.wait_for_subscribers(pub, what="the bench's labeller service")
            time.sleep(0.3)  # the labels subscription reaches the service's publisher
            sent = 0
            t0 = time.perf_counter()
            for batch in _batches(episodes, "rig-0"):
                if sent >= states:
                    break
                with cond:
                    while sent - got["rows"] + len(batch.states) > 64:
                        cond.wait(1.0)
                source.put(pub, replace(batch, time=time.time()))
                sent += len(batch.states)
            done.wait(timeout=300)
            wall = time.perf_counter() - t0
            with cond:
                rows, solve_ms = got["rows"], got["solve_ms"]
            latency = {"loaded": list(got["latency"]), "batch": [], "urgent": []}
            if latency_probe:  # one batch at a time: the pipeline's own latency, no queue
                probe = list(_batches(episodes[-1:], "rig-0", batch=8))[:30]
                single = list(_batches(episodes[-1:], "rig-0", batch=1))[:60]
                for kind, batches, urgent in (("batch", probe, False), ("urgent", single, True)):
                    for i, b in enumerate(batches):
                        with cond:
                            before = len(got["latency"])
                        source.put(pub, replace(b, seq=sent + 10_000 * (kind == "urgent") + i, episode=99 + urgent,
                                                state_ids=b.state_ids + 10**7, time=time.time(), urgent=urgent))
                        with cond:
                            cond.wait_for(lambda: len(got["latency"]) > before, timeout=5)
                            latency[kind].append(got["latency"][-1])
            service.stopping.set()
            thread.join(timeout=30)
    finally:
        backend.close()
    solver = rows / (solve_ms / 1e3 / n) if solve_ms else float("nan")
    return {"labels_per_s": round(rows / wall, 1), "solver_labels_per_s": round(solver, 1)}, latency


def _spec(board, rig_cfg):
    from common import config, layout as layouts
    from labeler.worker import WorkerSpec

    return WorkerSpec(layout=layouts.to_dict(board), dt=rig_cfg.dt, model=config.to_dict(rig_cfg.model))


def _weight_push(board_name: str, endpoint: str, pushes: int, layout_arg: str) -> dict:
    """Publish ``pushes`` 2x1024 networks to a rig actor in another process; its swap and control figures."""
    from common.files import modelfile
    from common.wire.keys import Keys
    from common.wire.messages import Weights
    from common.wire.transport import LOW, Bus, TransportConfig

    keys = Keys("bench-weights")
    probe = subprocess.Popen([sys.executable, "-m", "deploy.bench.swap_probe", endpoint, keys.run, layout_arg, str(pushes)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with Bus.open(TransportConfig(connect=(endpoint,)), keys, role="learner", process="bench-learner") as bus:
            pub = bus.publisher(keys.weights, priority=LOW)
            bus.wait_for_subscribers(pub, what="the swap probe")
            time.sleep(1.5)  # the probe's control loop is running
            rng = np.random.default_rng(0)
            for version in range(1, pushes + 1):
                from actors.rig_actor import initial_policy

                policy = initial_policy(board_name, half_extent=np.array([0.138, 0.115]), tilt_max=np.radians([9, 6]),
                                        seed=int(rng.integers(1 << 30)))
                policy = modelfile.PolicyWeights(**{**policy.__dict__, "meta": modelfile.ModelMeta(
                    board=board_name, dataset_size=version, policy_version=version)})
                data = modelfile.dumps(policy)
                bus.put(pub, Weights(version=version, sha256=hashlib.sha256(data).hexdigest(), model=data, board=board_name,
                                     samples=version, time=time.time()))
                time.sleep(0.6)
        out, err = probe.communicate(timeout=120)
    finally:
        if probe.poll() is None:
            probe.kill()
    if probe.returncode != 0:
        raise RuntimeError(f"swap probe failed: {err[-2000:]}")
    return json.loads(out.strip().splitlines()[-1])
