"""Fixtures of the physical rig's tests: the small board, and Zenoh sessions meeting at a router on loopback."""
from __future__ import annotations

import pytest

from common import layout as layouts
from common.wire.transport import TransportConfig, open_session, router_config
from deploy.net import free_port


@pytest.fixture(scope="module")
def board():
    return layouts.load("test")


@pytest.fixture(scope="module")
def sessions():
    """Three client sessions of one router (per test module): the rig's, the (fake or stock) rig's, a bystander's."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    opened = [open_session(TransportConfig(connect=(endpoint,))) for _ in range(3)]
    try:
        yield opened
    finally:
        for s in opened:
            s.close()
        router.close()
