"""The fault drill on the ``test`` board: the actor, the labeller service, the learner, the router and a Ray worker
are each killed with SIGKILL in turn; every fault recovers, no batch is lost or stored twice, and the versions go
on rising past the learner's restart."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from deploy.drill import FAULTS
from deploy.launch import recorded_pids
from tests.processes import end_processes

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def drill(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("drill") / "run"
    run_id = f"drill-{os.getpid()}"
    argv = [sys.executable, "-m", "deploy.cli", "drill", "--layout", "test", "--labelers", "1", "--run-id", run_id,
            "--run-dir", str(run_dir), "--gap-s", "5", "--settle-s", "8", "--increment", "200", "--json", "--quiet"]
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=600,
                              env={**os.environ, "RAY_AUTH_MODE": "disabled"})
    finally:
        end_processes(f"--run-id {run_id}( |$)", groups=tuple(recorded_pids(run_dir).values()), grace_s=(10.0, 5.0))
    assert done.stdout.strip(), f"the drill printed nothing (exit {done.returncode}):\n{done.stderr[-3000:]}"
    return done.returncode, json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


def test_every_fault_is_injected_and_recovered(drill):
    code, out, err = drill
    rows = out["drill"]
    assert [r["fault"] for r in rows] == list(FAULTS), err[-3000:]
    assert all(r["error"] is None and r["recover_s"] is not None for r in rows), rows
    assert out["all_recovered"] and out["failure"] is None and code == 0, err[-3000:]
    restarted = {r["role"] for r in out["restarts"]}
    assert {"actor", "labeler", "learner", "router"} <= restarted


def test_nothing_is_lost_or_stored_twice(drill):
    _, out, _ = drill
    d = out["delivery"]
    assert d["batches_lost"] == 0 and d["batches_stored_twice"] == 0 and d["states_stored_twice"] == 0, d
    assert d["batches_sent"] == d["batches_stored"] > 0
    assert d["rows_in_ledger"] == d["rows_in_shards"]
    assert {"rig-0", "rig-0.1"} <= set(d["rigs"])  # the restarted actor is a rig of its own
    assert out["reconciled"]


def test_versions_keep_rising_past_the_learners_restart(drill):
    _, out, _ = drill
    versions = out["versions"]
    assert versions == sorted(versions) and len(set(versions)) == len(versions), versions
    learner = next(r for r in out["drill"] if r["fault"] == "learner")
    assert versions[-1] > learner["version_before"] >= 1  # the restarted learner published more, numbered on


def test_every_role_s_memory_is_sampled(drill):
    _, out, _ = drill
    assert out["rss_mb"] and {"learner", "labeler", "actor", "router"} <= set(out["rss_mb"][0])
