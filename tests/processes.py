"""Finding and ending the processes a test started: by what their command lines name, or by process group."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time


def naming(path) -> str:
    """An extended regex for a command line that names ``path`` or a file below it: a run's dagger (``--run-dir
    RUN_DIR``) and every role it started (``--settings RUN_DIR/config/NAME.json``, their only argument)."""
    return re.sub(r"([.^$*+?()\[\]{}|\\])", r"\\\1", str(path)) + "(/| |$)"


def running(pattern: str) -> list[str]:
    """``pgrep -af`` lines of the processes whose command line matches ``pattern`` (an extended regex)."""
    done = subprocess.run(["pgrep", "-af", "--", pattern], capture_output=True, text=True)
    return [line for line in done.stdout.splitlines() if "pgrep" not in line]


def wait_gone(pattern: str, timeout_s: float) -> list[str]:
    """Wait up to ``timeout_s`` for no process to match ``pattern``; what still matches then."""
    deadline = time.monotonic() + timeout_s
    while running(pattern) and time.monotonic() < deadline:
        time.sleep(0.2)
    return running(pattern)


def end_processes(pattern: str, *, groups: tuple[int, ...] = (), grace_s: tuple[float, float] = (15.0, 10.0)) -> None:
    """End the process ``groups`` and every process matching ``pattern``: SIGTERM, then SIGKILL to what is left
    after the first grace period, waiting the second for them to go."""
    for sig, grace in zip((signal.SIGTERM, signal.SIGKILL), grace_s):
        for pgid in groups:
            _killpg(pgid, sig)
        for line in running(pattern):
            try:
                os.kill(int(line.split()[0]), sig)
            except ProcessLookupError:
                pass
        if not wait_gone(pattern, grace):
            return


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
