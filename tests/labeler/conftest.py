"""Experts built once per session (each build costs a few seconds)."""
from __future__ import annotations

import pytest

from labeler.expert import Expert


@pytest.fixture(scope="session")
def brio_expert(brio_board):
    return Expert(brio_board)


@pytest.fixture(scope="session")
def test_expert(test_board):
    return Expert(test_board)
