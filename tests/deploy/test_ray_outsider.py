"""A local Ray started by the project refuses an outsider's code: its ports listen on every interface, so only
Ray's token authentication stands between the machine's network and a run.

The run's Ray is started by ``deploy.ray_pool.init_ray`` in a child process with a fresh ``HOME`` and no ``RAY_*``
variable, as on a new machine. The outsider is plain ``ray`` with none of the project's code, in another child
with a ``HOME`` of its own, joining the address the run's Ray reports (the machine's address, not loopback,
where the machine has one). Its task would write a file; the test asserts the file never appears. The same
task from the run's own user (its ``HOME``, so its token) must run, or the test would pass on a Ray that runs
nothing.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.processes import end_processes

ROOT = Path(__file__).resolve().parents[2]

RUN = """
import sys
from deploy.ray_pool import init_ray
print(init_ray(address=None, num_cpus=1), flush=True)
sys.stdin.read()  # until the test closes it
import ray
ray.shutdown()
"""

OUTSIDER = """
import sys, ray
address, marker = sys.argv[1], sys.argv[2]
ray.init(address=address, log_to_driver=False)
@ray.remote(num_cpus=0)
def plant(path):
    open(path, "w").write("ran")
    return True
print("ran", ray.get(plant.remote(marker), timeout=60), flush=True)
"""


def _env(home: Path, tmp: Path, **extra: str) -> dict:
    home.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    return dict(env, HOME=str(home), TMPDIR=str(tmp), PYTHONUNBUFFERED="1", **extra)


def _attempt(env: dict, address: str, marker: Path) -> subprocess.CompletedProcess | None:
    """The outsider's script against ``address``; None when it was still trying after its time."""
    try:
        return subprocess.run([sys.executable, "-c", OUTSIDER, address, str(marker)], env=env, capture_output=True,
                              text=True, timeout=90, cwd="/")
    except subprocess.TimeoutExpired:
        return None


@pytest.mark.integration
def test_an_outsider_cannot_run_code_on_a_local_ray(tmp_path):
    tmp = Path(tempfile.mkdtemp(prefix="lbo", dir="/tmp"))  # Ray's socket paths must stay under 108 bytes
    run = subprocess.Popen([sys.executable, "-c", RUN], cwd=ROOT, env=_env(tmp_path / "run-home", tmp),
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = run.stdout.readline().strip()
        assert ":" in line, run.stderr.read()[-3000:] if run.poll() is not None else line
        address = line
        outsiders = {
            "its own token": _env(tmp_path / "outsider-a", tmp, RAY_AUTH_MODE="token",
                                  RAY_AUTH_TOKEN="0123456789abcdef" * 4),
            "no authentication": _env(tmp_path / "outsider-b", tmp, RAY_AUTH_MODE="disabled"),
        }
        for name, env in outsiders.items():
            marker = tmp_path / f"planted-{name.replace(' ', '-')}"
            done = _attempt(env, address, marker)
            assert not marker.exists(), f"an outsider with {name} ran code on the run's Ray"
            assert done is None or "ran True" not in done.stdout
        insider = tmp_path / "planted-by-the-runs-user"
        done = _attempt(_env(tmp_path / "run-home", tmp), address, insider)
        assert done is not None and insider.exists(), (done.stderr[-3000:] if done else "timed out")
    finally:
        run.stdin.close()
        try:
            run.wait(timeout=60)
        except subprocess.TimeoutExpired:
            run.kill()
        end_processes(str(tmp), grace_s=(10.0, 10.0))
        shutil.rmtree(tmp, ignore_errors=True)


def test_role_processes_start_with_token_authentication_unless_told(tmp_path, monkeypatch):
    """A role imports Ray before its pool starts one, and a Ray before 2.59 reads no token mode by default."""
    from deploy.launch import Launcher

    monkeypatch.delenv("RAY_AUTH_MODE", raising=False)
    assert Launcher(tmp_path / "a").env["RAY_AUTH_MODE"] == "token"
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    assert Launcher(tmp_path / "b").env["RAY_AUTH_MODE"] == "disabled"  # the user's own choice stands
