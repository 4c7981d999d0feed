"""Online DAgger on a board over ROS 2: ``labyrinth dagger --rig ros --fake-rig`` runs every role as a process,
the rig actor driving the fake CyberRunner in real time (CDR on the rig's own keys), for three increments; the
counts reconcile as on the simulator."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from deploy.launch import recorded_pids
from tests.processes import end_processes, naming

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("keys", ["rmw_zenoh"])
def test_dagger_on_the_fake_rig_over_ros_reconciles(tmp_path, keys):
    run_id = f"ros-{os.getpid()}"
    run_dir = tmp_path / "run"
    argv = [sys.executable, "-m", "deploy.cli", "dagger", "--layout", "test", "--rig", "ros", "--fake-rig",
            "--ros-keys", keys, "--ros-settle-frames", "5", "--increments", "3", "--increment", "100",
            "--until-distance", "0", "--labelers", "1", "--eval-episodes", "1", "--final-episodes", "0",
            "--budget-s", "400", "--run-id", run_id, "--run-dir", str(run_dir), "--json", "--quiet"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "RAY_AUTH_MODE": "disabled"})
    try:
        out, err = proc.communicate(timeout=540)
    finally:
        if proc.poll() is None:
            proc.kill()
        end_processes(naming(run_dir), groups=tuple(recorded_pids(run_dir).values()), grace_s=(10.0, 5.0))
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    c = summary["counts"]
    assert summary["failure"] is None, summary["failure"]
    assert len(summary["increments"]) >= 3
    assert summary["reconciled"], summary["disagree"]  # which count disagreed, in words
    assert c["stored"] == c["labelled"] + c["failed"] > 0
    assert c["gaps"] == 0 and c["rejected"] == 0, c
    assert summary["delivery"]["batches_lost"] == 0, summary["delivery"]  # written off (expired) is not lost
    versions = summary["actor_versions"]
    assert versions == sorted(versions) and versions[-1] >= 3  # swapped in without stopping
    actor_log = (run_dir / "logs" / "actor.log").read_text()
    assert ("ros rig: states on 0/cyberrunner_state_estimation/estimate_subimg/"
            "cyberrunner_interfaces::msg::dds_::StateEstimateSub_/RIHS01_") in actor_log
