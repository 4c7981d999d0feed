"""Shared fixtures: boards by name, the reference boards when ../shared is present."""
from __future__ import annotations

from pathlib import Path

import pytest

from common import layout

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "layouts"


def reference_layout(name: str) -> Path:
    """Path of a measured reference board; skips the test when ../shared is absent."""
    path = REFERENCE / f"{name}.json"
    if not path.exists():
        pytest.skip(f"reference board {path} not present (needs ../shared/reference)")
    return path


@pytest.fixture(scope="session")
def test_board():
    return layout.load("test")


@pytest.fixture(scope="session")
def brio_board():
    return layout.load("brio")
