"""``labyrinth router``: loopback as before; off loopback only with TLS and the cluster's certificates."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from common.wire.keys import Keys
from common.wire.transport import Bus, TransportConfig, TransportError, open_session
from deploy import certs as cluster_certs
from deploy.cli import main
from deploy.commands.router import check_exposure, is_loopback
from deploy.net import free_port
from tests.processes import stop_group

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("endpoint,loopback", [
    ("tcp/127.0.0.1:7447", True), ("tls/localhost:7447", True), ("tcp/[::1]:7447", True),
    ("tcp/127.0.0.1:7447#iface=lo", True), ("tcp/0.0.0.0:7447", False), ("tls/192.168.1.10:7447", False),
    ("tcp/head.lan:7447", False), ("tcp/[::]:7447", False),
])
def test_what_counts_as_loopback(endpoint, loopback):
    assert is_loopback(endpoint) is loopback


@pytest.mark.parametrize("argv,says", [
    (["--listen", "tcp/0.0.0.0:{port}"], "listens off loopback without authentication"),
    (["--listen", "tls/0.0.0.0:{port}"], "needs the cluster's certificates: make them with `labyrinth certs"),
])
def test_the_router_will_not_listen_off_loopback_without_certificates(argv, says, capsys, monkeypatch):
    monkeypatch.delenv("LABYRINTH_CERTS", raising=False)
    port = free_port()
    assert main(["router", *(a.format(port=port) for a in argv)]) == 2
    assert says in capsys.readouterr().err


def test_off_loopback_tcp_is_allowed_with_passwords_where_tls_cannot_be_had_or_when_insecure(tmp_path):
    cfg = TransportConfig(mode="router", connect=(), listen=("tcp/0.0.0.0:7447",), certs=str(tmp_path), passwords=True)
    check_exposure(cfg, insecure=False)
    check_exposure(TransportConfig(mode="router", connect=(), listen=("tcp/0.0.0.0:7447",), passwords=False),
                   insecure=True)


def test_a_router_started_with_certificates_admits_only_sessions_that_show_them(tmp_path, capsys):
    certs = tmp_path / "certs"
    cluster_certs.make(certs)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint, "--certs", str(certs)],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              start_new_session=True)
    try:
        line = router.stdout.readline()  # printed once it listens; EOF if it failed
        assert "mutual TLS with" in line and "access control: the roles'" in line, line + router.stdout.read()
        with Bus.open(TransportConfig(connect=(endpoint,), certs=str(certs)), Keys("cli"), role="learner",
                      process="learner"):
            pass
        with pytest.raises(TransportError, match="refuses a session without the cluster's certificates"):
            open_session(TransportConfig(connect=(endpoint.replace("tls/", "tcp/"),)))
        # A command's --certs flag and its default identity (monitor) reach the router too.
        assert main(["monitor", "--connect", endpoint, "--certs", str(certs), "--run-id", "cli", "--once",
                     "--stale-s", "0.5"]) == 0
    finally:
        stop_group(router, grace_s=10)
    assert router.returncode == 0
