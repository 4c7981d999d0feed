"""The ``nominal`` preset reproduces the simulator of commit b32da96 bit for bit.

The digests in ``golden_nominal.json`` were recorded at b32da96, before any of
issue 9's realism existed (``python -m tests.actors.golden``): baseline
episodes on ``test`` and ``brio``, the MPC in its ideal timing and in its
realistic timing under a fake clock, and a vectorised rig of 8 balls.
"""
from __future__ import annotations

import json

import pytest

from actors import presets
from tests.actors import golden


@pytest.fixture(scope="module")
def recorded():
    return json.loads(golden.GOLDEN.read_text())


@pytest.mark.parametrize("case", [c for c in golden.CASES if not c[2].startswith("mpc")], ids=lambda c: c[0])
def test_nominal_reproduces_the_recorded_baseline_episodes(recorded, case):
    assert golden.compute(lambda: presets.NOMINAL, cases=(case,), vector=False) == {case[0]: recorded[case[0]]}


def test_nominal_reproduces_the_recorded_vectorised_rig(recorded):
    name = golden.VECTOR_CASE[0]
    assert golden.compute(lambda: presets.NOMINAL, cases=(), vector=True) == {name: recorded[name]}


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c in golden.CASES if c[2].startswith("mpc")], ids=lambda c: c[0])
def test_nominal_reproduces_the_recorded_mpc_episodes(recorded, case):
    assert golden.compute(lambda: presets.NOMINAL, cases=(case,), vector=False) == {case[0]: recorded[case[0]]}


def test_the_real_preset_changes_the_episodes(recorded):
    """The digests do tell the presets apart (the comparison above can fail)."""
    case = golden.CASES[0]
    real = golden.compute(lambda: presets.REAL, cases=(case,), vector=False)[case[0]]
    assert [r["sha256"] for r in real] != [r["sha256"] for r in recorded[case[0]]]
