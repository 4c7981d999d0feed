"""The ``nominal`` preset reproduces the simulator of commit b32da96, within float tolerance on any CPU.

``golden_nominal.json`` holds episodes written by b32da96's own simulator
(``python -m tests.actors.golden``; see its docstring): baseline episodes on
``test`` and ``brio``, the MPC in its ideal timing and in its realistic timing
under a fake clock, and a vectorised rig of 8 balls. Each must end the same
(status, steps, waypoint) with states and commands within
``golden.TOLERANCE``; the comparison is broken on purpose below.
"""
from __future__ import annotations

import dataclasses
import json

import pytest

from actors.sim import presets
from tests.actors import golden


@pytest.fixture(scope="module")
def recorded():
    return json.loads(golden.GOLDEN.read_text())["cases"]


def _check(got: dict, recorded: dict) -> None:
    for name, runs in got.items():
        runs, want = (runs, recorded[name]) if isinstance(runs, list) else ([runs], [recorded[name]])
        assert len(runs) == len(want)
        for run, rec in zip(runs, want):
            assert golden.differences(run, rec) == [], f"{name} seed {rec['seed']}"


@pytest.mark.parametrize("case", [c for c in golden.CASES if not c[2].startswith("mpc")], ids=lambda c: c[0])
def test_nominal_reproduces_the_recorded_baseline_episodes(recorded, case):
    _check(golden.compute(lambda: presets.NOMINAL, cases=(case,), vector=False), recorded)


def test_nominal_reproduces_the_recorded_vectorised_rig(recorded):
    _check(golden.compute(lambda: presets.NOMINAL, cases=(), vector=True), recorded)


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c in golden.CASES if c[2].startswith("mpc")], ids=lambda c: c[0])
def test_nominal_reproduces_the_recorded_mpc_episodes(recorded, case):
    _check(golden.compute(lambda: presets.NOMINAL, cases=(case,), vector=False), recorded)


def test_the_real_preset_changes_the_episodes(recorded):
    """The comparison tells the presets apart."""
    case = golden.CASES[0]
    real = golden.compute(lambda: presets.REAL, cases=(case,), vector=False)[case[0]]
    assert all(golden.differences(run, rec) for run, rec in zip(real, recorded[case[0]]))


def test_a_physics_change_of_a_millionth_is_caught_and_float_noise_is_not(recorded):
    """Gravity one part in a million off fails the comparison; the same episode moved by 1e-12 passes."""
    case = golden.CASES[0]
    model = dataclasses.replace(presets.NOMINAL.model, gravity=presets.NOMINAL.model.gravity * (1 + 1e-6))
    off = dataclasses.replace(presets.NOMINAL, model=model)
    changed = golden.compute(lambda: off, cases=(case,), vector=False)[case[0]]
    for run, rec in zip(changed, recorded[case[0]]):
        assert any(d.startswith("state differs") for d in golden.differences(run, rec)), run["seed"]
    rec = recorded[case[0]][0]
    noisy = dict(rec, rows=[[v + 1e-12 for v in row] for row in rec["rows"]])
    assert golden.differences(noisy, rec) == []
    assert golden.differences(dict(rec, rows=[[float("nan")] + row[1:] for row in rec["rows"]]), rec)
