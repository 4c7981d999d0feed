"""Shared fixtures: boards by name, and a Zenoh router on a free loopback port.

The test process builds experts of the reference (``ExpertConfig()``, on the casadi wheel's BLASFEO) and of the
default (``labeler.config.online()``, ``"blasfeo": "auto"``), and one process runs on one BLASFEO: the default's
``auto`` is pinned to the casadi wheel's build here, in its child processes and in the Rays it starts. The AVX2
build, and what ``auto`` picks unpinned, are tested in child processes of their own (tests/labeler/test_kernels.py).
"""
from __future__ import annotations

import os

import pytest

from common import layout
from labeler.kernels import AUTO_ENV

os.environ[AUTO_ENV] = "casadi"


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
