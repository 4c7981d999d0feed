"""The Ray commands as a new user runs them: no ``RAY_*`` variable, a fresh ``HOME``, and beside a Ray of someone else's.

Each command runs in its own interpreter with that environment, so nothing a
test or the developer's shell set beforehand can hide what a fresh machine
does. ``TMPDIR`` points Ray's session directory (and its file naming the last
cluster started) at the test's own folder, so the Rays here never meet
another test's; every process whose command line names that folder must be
gone when the test ends.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from common import layout as layouts
from deploy.net import free_port
from labeler import compiled
from tests.offline_data import small_states
from tests.processes import end_processes, stop_group, wait_gone
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def fresh(tmp_path):
    """A scrubbed environment and a short private temp dir (Ray's socket paths must stay under 108 bytes)."""
    tmp = Path(tempfile.mkdtemp(prefix="lbr", dir="/tmp"))
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(HOME=str(home), TMPDIR=str(tmp), PYTHONUNBUFFERED="1")
    # the compiled expert's cache stays the suite's own: a new one costs minutes of C compiling, not what is tested here
    env.setdefault(compiled.CACHE_ENV, str(compiled.cache_dir().parent))
    try:
        yield env, tmp
    finally:
        end_processes(str(tmp), grace_s=(10.0, 10.0))
        shutil.rmtree(tmp, ignore_errors=True)




def _labyrinth(env: dict, *args: str, timeout: float = 600) -> dict:
    done = subprocess.run([sys.executable, "-m", "deploy.cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _no_ray_left(tmp: Path) -> list[str]:
    """Ray's processes end with the command that started them (give them a few seconds)."""
    return wait_gone(str(tmp), 20.0)


@pytest.fixture(scope="module")
def states_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("states") / "s.states"
    small_states(path, layouts.load("test"), n=40)
    return path


@pytest.mark.integration
def test_label_and_bench_label_run_on_a_fresh_machine(fresh, states_file, tmp_path):
    env, tmp = fresh
    summary = _labyrinth(env, "label", "--states", str(states_file), "--out", str(tmp_path / "labels"),
                         "--labelers", "1", "--chunk", "20", "--json")
    assert summary["check"]["ok"] and summary["check"]["samples"] == 40 and summary["labelled"] + summary["failed"] == 40
    assert summary["ray"]
    assert _no_ray_left(tmp) == []
    bench = _labyrinth(env, "bench", "label", "--layout", "test", "--states", str(states_file), "--labelers", "1",
                       "--chunk", "20", "--chunks", "1", "--json")
    assert bench["states"] == 20 and bench["labels_per_s_per_core"]["1"] > 0
    assert _no_ray_left(tmp) == []


@pytest.mark.integration
def test_bench_pipeline_runs_on_a_fresh_machine(fresh):
    env, tmp = fresh
    bench = _labyrinth(env, "bench", "pipeline", "--layout", "test", "--labelers", "1", "--states", "24",
                       "--pushes", "2", "--json")
    assert bench["labels_per_s"]["1"] > 0 and bench["weight_push_ms"]["median"] > 0
    assert _no_ray_left(tmp) == []


@pytest.mark.integration
def test_label_beside_a_running_ray_starts_its_own_and_leaves_the_other_alone(fresh, states_file, tmp_path):
    """Ray's own default would join the cluster `ray start` left in the session directory: label must not."""
    env, tmp = fresh
    port = free_port()
    other_env = dict(env, RAY_AUTH_MODE="disabled")  # a cluster that label could join, were it to look for one
    ray_bin = Path(sys.executable).with_name("ray")
    other = subprocess.Popen([str(ray_bin), "start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                              "--disable-usage-stats", "--block"],
                             env=other_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        marker = tmp / "ray" / "ray_current_cluster"
        wait_until(lambda: marker.exists() or other.poll() is not None, "the other Ray to write its address",
                   timeout_s=120, every_s=0.5)
        assert marker.exists(), other.stdout.read().decode(errors="replace")[-2000:]
        other_address = marker.read_text().strip()
        assert other_address.endswith(f":{port}")

        summary = _labyrinth(env, "label", "--states", str(states_file), "--out", str(tmp_path / "labels"),
                             "--labelers", "1", "--chunk", "20", "--json")
        assert summary["check"]["ok"] and summary["check"]["samples"] == 40
        assert summary["ray"] and summary["ray"] != other_address

        assert other.poll() is None, "the other Ray went down"
        probe = subprocess.run(
            [sys.executable, "-c", "import ray; ray.init(address=%r, log_to_driver=False); "
             "print(int(ray.cluster_resources().get('CPU', 0))); ray.shutdown()" % other_address],
            cwd=ROOT, env=other_env, capture_output=True, text=True, timeout=120)
        assert probe.returncode == 0, probe.stderr[-2000:]
        assert probe.stdout.strip().splitlines()[-1] == "1"  # still the one node of one CPU it was
    finally:
        stop_group(other, 30.0)
