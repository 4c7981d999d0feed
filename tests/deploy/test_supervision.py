"""A role watches its supervisor's liveliness token: it stops when the token is gone for good, not when it goes
for a moment (a router restarting), and not while it is there."""
from __future__ import annotations

import threading
import time

from common.wire.transport import TransportConfig, open_session, router_config
from deploy import supervision
from deploy.net import free_port


def _wait(event: threading.Event, timeout_s: float) -> bool:
    return event.wait(timeout_s)


def test_a_token_gone_for_a_moment_is_forgiven_and_one_gone_for_good_stops_the_role():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    role = open_session(TransportConfig(connect=(endpoint,)))
    supervisor = open_session(TransportConfig(connect=(endpoint,)))
    key = f"test/alive/dagger/{free_port()}"
    stop = threading.Event()
    try:
        token = supervisor.liveliness().declare_token(key)
        with supervision.watch(role, key, stop, grace_s=5.0, lost_s=1.5):
            time.sleep(0.5)
            token.undeclare()  # gone for a moment ...
            time.sleep(0.5)
            token = supervisor.liveliness().declare_token(key)  # ... and back, as after a router restart
            assert not _wait(stop, 2.5), "the role stopped although its supervisor came back"
            token.undeclare()
            gone = time.monotonic()
            assert _wait(stop, 5.0), "the role ran on with its supervisor gone"
            assert 1.2 < time.monotonic() - gone < 4.0
    finally:
        supervisor.close()
        role.close()
        router.close()


def test_a_supervisor_never_seen_counts_as_gone_after_the_grace():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    stop = threading.Event()
    try:
        with supervision.watch(router, f"test/alive/nobody/{free_port()}", stop, grace_s=0.5):
            assert _wait(stop, 3.0)
    finally:
        router.close()
