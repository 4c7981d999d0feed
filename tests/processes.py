"""Finding and ending the processes a test started: by what their command lines name, or by process group."""
from __future__ import annotations

import os
import signal
import subprocess


def running(pattern: str) -> list[str]:
    """``pgrep -af`` lines of the processes whose command line matches ``pattern`` (an extended regex)."""
    done = subprocess.run(["pgrep", "-af", "--", pattern], capture_output=True, text=True)
    return [line for line in done.stdout.splitlines() if "pgrep" not in line]


def stop_group(proc: subprocess.Popen, grace_s: float) -> None:
    """Ask ``proc``'s process group to end (SIGTERM), and kill the group after ``grace_s`` (its other members
    too, should the leader have gone first)."""
    _killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        pass
    _killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)


def _killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass
