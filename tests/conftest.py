"""Shared fixtures: boards by name, and a Zenoh router on a free loopback port."""
from __future__ import annotations

import pytest

from common import layout


@pytest.fixture(scope="session")
def test_board():
    return layout.load("test")


@pytest.fixture(scope="session")
def brio_board():
    return layout.load("brio")


@pytest.fixture()
def router():
    """The endpoint of a Zenoh router on a free loopback port (a Python session in router mode), closed after."""
    from common.wire.transport import open_session, router_config
    from deploy.net import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(router_config(endpoint))
    try:
        yield endpoint
    finally:
        session.close()
