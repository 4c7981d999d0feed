"""Shared fixtures: boards by name."""
from __future__ import annotations

import pytest

from common import layout


@pytest.fixture(scope="session")
def test_board():
    return layout.load("test")


@pytest.fixture(scope="session")
def brio_board():
    return layout.load("brio")
