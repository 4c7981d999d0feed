"""deploy/cluster.sh and deploy/cluster.yaml: token auth on, explicit CPUs, the TLS router on the head.

The script runs against stand-in ``ray`` and ``labyrinth`` executables that record how they were
called, so nothing here starts a cluster.
"""
from __future__ import annotations

import os
import stat
import subprocess
from pathlib import Path

import pytest
import yaml

from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "cluster.sh"


@pytest.fixture
def fake(tmp_path):
    """A project checkout whose .venv/bin holds recording stand-ins; HOME and state inside tmp_path."""
    bin_dir = tmp_path / "checkout" / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    log = tmp_path / "calls.log"
    for name in ("ray", "labyrinth"):
        exe = bin_dir / name
        certs = " LABYRINTH_CERTS=${LABYRINTH_CERTS:-} LABYRINTH_IDENTITY=${LABYRINTH_IDENTITY:-}" if name == "labyrinth" else ""
        exe.write_text(f'#!/usr/bin/env bash\necho "{name} RAY_AUTH_MODE=$RAY_AUTH_MODE RAY_ADDRESS=${{RAY_ADDRESS:-}}{certs} $*"'
                       f' >> {log}\n')
        exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    home = tmp_path / "home"
    home.mkdir()
    env = dict(os.environ, LABYRINTH=str(tmp_path / "checkout"), HOME=str(home), XDG_STATE_HOME=str(tmp_path / "state"))
    env.pop("RAY_AUTH_TOKEN", None)
    return env, log, home


def _run(env, *args):
    return subprocess.run(["bash", str(SCRIPT), *args], env=env, capture_output=True, text=True, timeout=30)


def _calls(log: Path, wanted: int = 1) -> list[str]:
    """The commands the fakes logged, once there are ``wanted`` (the router starts in the background)."""
    lines = lambda: log.read_text().splitlines() if log.exists() else []  # noqa: E731
    wait_until(lambda: len(lines()) >= wanted, f"{wanted} commands in {log}", timeout_s=10, every_s=0.05)
    return lines()


def test_the_head_starts_ray_with_token_auth_and_explicit_cpus_and_the_router(fake, tmp_path):
    env, log, _ = fake
    done = _run(env, "head", "--num-cpus", "12")
    assert done.returncode == 0, done.stderr
    calls = _calls(log, 4)
    assert "ray RAY_AUTH_MODE=token RAY_ADDRESS= get-auth-token --generate" in calls
    start = next(c for c in calls if " start --head" in c)
    assert "RAY_AUTH_MODE=token" in start and "--num-cpus=12" in start and "--port=6379" in start
    certs = tmp_path / "state" / "labyrinth-cluster" / "certs"
    ip = (tmp_path / "state" / "labyrinth-cluster" / "head_ip").read_text().strip()
    assert any(c.startswith("labyrinth ") and f"certs --out {certs} --host {ip} --host" in c for c in calls)
    assert any(c.startswith("labyrinth ") and f"router --listen tls/0.0.0.0:7447 --certs {certs}" in c for c in calls)
    assert "scp" in done.stdout  # tells the user how the workers get the token


def test_a_worker_without_the_token_is_refused_and_with_it_joins(fake):
    env, log, home = fake
    done = _run(env, "worker", "10.0.0.1")
    assert done.returncode == 2 and "no Ray token here" in done.stderr and not log.exists()
    (home / ".ray").mkdir()
    (home / ".ray" / "auth_token").write_text("secret")
    done = _run(env, "worker", "10.0.0.1", "--num-cpus", "3")
    assert done.returncode == 0, done.stderr
    assert _calls(log) == ["ray RAY_AUTH_MODE=token RAY_ADDRESS= start --address=10.0.0.1:6379 --num-cpus=3"]


def test_label_and_dagger_run_against_the_cluster(fake, tmp_path):
    env, log, _ = fake
    (tmp_path / "state" / "labyrinth-cluster").mkdir(parents=True)
    (tmp_path / "state" / "labyrinth-cluster" / "head_ip").write_text("10.0.0.1\n")
    assert _run(env, "label", "s.states", "data/offline", "--chunk", "500").returncode == 0
    assert _run(env, "dagger", "--layout", "brio").returncode == 0
    label, dagger = _calls(log, 2)
    certs = tmp_path / "state" / "labyrinth-cluster" / "certs"
    assert "label --states s.states --out data/offline --ray-address 10.0.0.1:6379" in label and "--chunk 500" in label
    assert "--connect tls/10.0.0.1:7447" in label and "RAY_AUTH_MODE=token" in label
    assert f"LABYRINTH_CERTS={certs} LABYRINTH_IDENTITY= label" in label  # the labeller shows its role's certificate
    assert (f"RAY_ADDRESS=10.0.0.1:6379 LABYRINTH_CERTS={certs} LABYRINTH_IDENTITY=dagger dagger "
            "--connect tls/10.0.0.1:7447 --layout brio") in dagger


def test_label_without_its_arguments_says_what_it_needs(fake):
    env, _, _ = fake
    done = _run(env, "label", "only-one")
    assert done.returncode == 2 and "label needs STATES DIR" in done.stderr


def test_the_launcher_config_is_a_valid_local_cluster_with_token_auth():
    config = yaml.safe_load((ROOT / "deploy" / "cluster.yaml").read_text())
    assert config["provider"]["type"] == "local"
    assert config["provider"]["head_ip"] and len(config["provider"]["worker_ips"]) >= 1
    for key in ("head_start_ray_commands", "worker_start_ray_commands"):
        start = next(c for c in config[key] if " start " in c)
        assert "RAY_AUTH_MODE=token" in start and "--num-cpus=" in start
    head = " ".join(config["head_start_ray_commands"])
    assert "labyrinth certs --out ~/.local/state/labyrinth-cluster/certs --host" in head
    assert "labyrinth router --listen tls/0.0.0.0:7447 --certs ~/.local/state/labyrinth-cluster/certs" in head
    assert "~/.ray/auth_token" in config["file_mounts"]
    from ray.autoscaler._private.util import prepare_config, validate_config

    validate_config(prepare_config(config))
