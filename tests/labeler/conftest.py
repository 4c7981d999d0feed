"""Experts built once per session (each build costs a few seconds)."""
from __future__ import annotations

import pytest

from actors.sim.config import RigConfig
from labeler.expert import Expert

DT = RigConfig().dt
"""The rig's control period: every MPC stage lasts one."""


@pytest.fixture(scope="session")
def brio_expert(brio_board):
    return Expert(brio_board, dt=DT)


@pytest.fixture(scope="session")
def test_expert(test_board):
    return Expert(test_board, dt=DT)
