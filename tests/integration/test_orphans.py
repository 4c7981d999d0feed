"""A role whose supervisor is gone does not run on: ``labyrinth dagger`` killed with SIGKILL (its embedded router
with it), every role it started stops by itself within seconds. A failed test once left a learner, a labeller
service with its Ray cluster and two actors running for 20 minutes this way."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from deploy.launch import recorded_pids
from tests.processes import end_processes, naming, running, wait_gone
from tests.waiting import wait_until

pytestmark = pytest.mark.integration
ROLES = {"learner", "labeler", "actor", "evaluator"}


def test_every_role_stops_when_its_dagger_is_killed(tmp_path):
    run_id = f"orphans-{os.getpid()}"
    run_dir = tmp_path / "run"
    pattern = naming(run_dir)  # the dagger (--run-dir) and its roles (--settings RUN_DIR/config/...)
    argv = [sys.executable, "-m", "deploy.cli", "dagger", "--layout", "test", "--labelers", "1", "--budget-s", "300",
            "--run-id", run_id, "--run-dir", str(run_dir), "--quiet"]
    dagger = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env={**os.environ, "RAY_AUTH_MODE": "disabled"})
    try:
        def every_role_reported() -> bool:
            assert dagger.poll() is None, "the dagger ended before its roles were up"
            metrics = run_dir / "metrics.jsonl"
            lines = metrics.read_text().splitlines() if metrics.exists() else []
            return {json.loads(line).get("role") for line in lines if line.strip()} >= ROLES

        wait_until(every_role_reported, f"every role ({', '.join(sorted(ROLES))}) to report", timeout_s=120, every_s=0.5)
        children = recorded_pids(run_dir)
        assert len(running(pattern)) >= 4
        os.kill(dagger.pid, signal.SIGKILL)
        dagger.wait(timeout=10)
        killed = time.monotonic()
        left = wait_gone(pattern, 30.0)
        gone_after = time.monotonic() - killed
        assert left == [], f"still running {gone_after:.0f} s after their dagger was killed: {left}"
    finally:
        if dagger.poll() is None:
            dagger.kill()
        end_processes(pattern, groups=tuple(recorded_pids(run_dir).values()), grace_s=(5.0, 5.0))
    assert set(children) >= {"learner", "labeler", "actor"}
