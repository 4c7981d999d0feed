"""The rig presets: nominal is the old rig, real sets every realism knob, with its source."""
from __future__ import annotations

import ast
import dataclasses
import inspect

import pytest

from actors.sim import config as rig_config, presets
from actors.sim.config import RigConfig


def test_nominal_is_the_default_config():
    assert presets.NOMINAL == RigConfig()


def test_real_changes_only_documented_fields_and_differs_from_nominal_in_each():
    fields = {f.name for f in dataclasses.fields(RigConfig)}
    assert set(presets.REAL_VALUES) <= fields
    for name, value in presets.REAL_VALUES.items():
        assert getattr(presets.REAL, name) == value != getattr(presets.NOMINAL, name), name
    # The model the planner and filter get is the same in both.
    assert presets.REAL.model == presets.NOMINAL.model


def test_every_real_value_names_its_source():
    for name in presets.REAL_VALUES:
        source = presets.REAL_SOURCES.get(name, "")
        assert source.startswith(("source:", "calibrated:")), f"{name}: {source!r}"
        if source.startswith("calibrated:"):
            assert "tools/calibrate_rig.py" in source, f"{name} does not name its calibration run"


def test_every_rig_config_field_has_a_doc_line():
    tree = ast.parse(inspect.getsource(rig_config))
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "RigConfig")
    body = cls.body
    documented = {
        body[i].target.id
        for i in range(len(body) - 1)
        if isinstance(body[i], ast.AnnAssign) and isinstance(body[i + 1], ast.Expr) and isinstance(body[i + 1].value, ast.Constant)
    }
    assert {f.name for f in dataclasses.fields(RigConfig)} == documented


def test_unknown_preset_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="nominal"):
        presets.preset("harder")


@pytest.mark.parametrize("field, value, message", [
    ("mismatch_gain", 1.2, "must lie in \\[0, 1\\)"),
    ("tilt_latency_s", 0.05, "exceeds one control period"),
    ("frame_drop_prob", 1.0, "must lie in \\[0, 1\\)"),
    ("backlash_deg", -0.1, "must be >= 0"),
    ("surface_dent_radius_m", 0.0, "must be > 0"),
])
def test_bad_knob_values_are_refused(field, value, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(presets.REAL, **{field: value})
