"""Offline labelling on a multi-node Ray cluster on this machine: a head and two nodes.

The scenario runs in its own interpreter (``python -m tests.integration.test_label_cluster OUT``)
so that its ``ray.init`` never meets a Ray session another test holds. It labels a small states
file with one worker per node, removes the node of one worker while that worker has chunks in
flight, and lets the run finish; the cluster is shut down in a ``finally``. The test then checks
the scenario's report and the shards: labelling spread over both nodes, the removed node's
chunks were labelled again on the other, and every state is in the shards exactly once.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

N, CHUNK = 360, 12


def node_of_each(backend) -> dict[str, str]:
    """Each worker's Ray node id, as the worker itself sees it."""
    return {name: backend.ray.get(actor.node.remote()) for name, actor in backend.actors.items()}


def scenario(out: Path) -> dict:
    """Run the cluster, label, remove a node mid-run; the figures the test checks."""
    import ray
    from ray.cluster_utils import Cluster

    from common import config, layout as layouts
    from deploy.ray_pool import RayBackend
    from labeler.config import offline
    from labeler.offline.labeling import OfflineConfig, label_states
    from labeler.worker import WorkerSpec
    from tests.offline_data import DT, small_states

    board = layouts.load("test")
    states = small_states(out / "s.states", board, n=N)
    spec = WorkerSpec(layout=layouts.to_dict(board), dt=DT, expert=config.to_dict(offline()))
    store = 80 * 1024 * 1024
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "object_store_memory": store,
                                                            "include_dashboard": False})
    try:
        nodes = [cluster.add_node(num_cpus=2, object_store_memory=store) for _ in range(2)]
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False)
        backend = RayBackend(spec, 2, prefix="w")
        placed = node_of_each(backend)
        by_id = {n.node_id: n for n in nodes}
        events: dict = {"before": [], "after": [], "removed": None}
        victim = sorted(placed)[1]
        lock = threading.Lock()

        def on_labels(labels) -> None:
            with lock:
                phase = "after" if events["removed"] else "before"
                events[phase].append(labels.worker)
                workers_seen = set(events["before"])
                if events["removed"] is None and len(events["before"]) >= 4 and workers_seen == set(placed):
                    cluster.remove_node(by_id[placed[victim]])  # the victim has chunks in flight
                    events["removed"] = time.monotonic()

        result = label_states(states, backend, out / "labels", OfflineConfig(chunk=CHUNK, max_in_flight=2, stall_s=900),
                              expert=spec.expert, on_labels=on_labels)
        after = node_of_each(backend)
        survivor = next(node for name, node in placed.items() if name != victim)
        report = {
            "placed_on_distinct_nodes": len(set(placed.values())) == 2,
            "before": events["before"], "after": events["after"], "removed": events["removed"] is not None,
            "victim": victim, "victim_now_on_survivor": after[victim] == survivor,
            "after_on_survivor": bool(events["after"]) and all(after[w] == survivor for w in events["after"]),
            "alive_nodes": sum(1 for n in ray.nodes() if n["Alive"] and n["Resources"].get("CPU", 0) > 0),
            "resubmitted": result.resubmitted, "check_ok": result.check.ok, "samples": result.check.samples,
            "duplicates": result.check.duplicates, "missing": result.check.missing,
        }
        backend.close()
        return report
    finally:
        ray.shutdown()
        cluster.shutdown()


@pytest.mark.integration
@pytest.mark.timeout(1800)  # three Ray nodes on this machine: minutes, more on a slow one
def test_labelling_spreads_over_two_nodes_and_survives_losing_one(tmp_path):
    env = dict(os.environ, RAY_AUTH_MODE="disabled", PYTHONUNBUFFERED="1")
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "-m", "tests.integration.test_label_cluster", str(tmp_path)], cwd=root, env=env,
                          capture_output=True, text=True, timeout=1700)
    assert proc.returncode == 0, proc.stderr[-4000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["placed_on_distinct_nodes"], report
    assert report["removed"] and report["alive_nodes"] == 1
    assert set(report["before"]) == {"w0", "w1"}  # both nodes labelled before one went away
    assert report["resubmitted"] >= 1  # the chunks in flight on the lost node were submitted again ...
    # ... and labelled on the other node: by the survivor's worker, or by the victim restarted there (which one
    # depends on how fast the victim comes back; on a loaded machine its chunks go to the survivor's worker).
    assert report["victim_now_on_survivor"] and report["after_on_survivor"], report
    assert report["check_ok"] and report["samples"] == N and report["duplicates"] == 0 and report["missing"] == 0

    from common.files import dataset

    ids = np.sort(dataset.read([tmp_path / "labels"]).state_id)
    np.testing.assert_array_equal(ids, np.arange(N))


if __name__ == "__main__":
    print(json.dumps(scenario(Path(sys.argv[1]))))
