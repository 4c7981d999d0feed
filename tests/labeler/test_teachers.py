"""A teacher's name tells apart experts whose labels differ (settings, model, period) and nothing else."""
from __future__ import annotations

import re
from dataclasses import replace

import pytest

from common import teachers
from common.dynamics import PlateModel
from labeler.config import ExpertConfig, NmpcConfig
from labeler.expert import settings


def _name(config=ExpertConfig(), model=PlateModel(), dt=1 / 55):
    return teachers.name(teachers.MPC, settings(config, model, dt))


def test_the_same_expert_is_one_teacher_and_any_change_of_what_its_labels_depend_on_is_another():
    assert re.fullmatch(r"mpc@[0-9a-f]{10}", _name())
    assert _name() == _name(ExpertConfig(), PlateModel(), 1 / 55)
    others = {_name(ExpertConfig(nmpc=NmpcConfig(hole_margin_m=0.004))), _name(model=PlateModel(damping=0.3)),
              _name(dt=1 / 50), _name(replace(ExpertConfig(), plan_delay_steps=0))}
    assert len(others) == 4 and _name() not in others


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="unknown expert kind"):
        teachers.name("lqr", {})


def test_corner_slowing_names_another_teacher_and_no_slowing_keeps_the_old_name():
    """``corner_speed`` 1 slows nothing, so experts without it keep the names their datasets carry (the reference's
    name is pinned in test_default_expert); any slowing is another teacher, and so is another ramp."""
    plain = settings(ExpertConfig(), PlateModel(), 1 / 55)
    assert "corner_speed" not in plain["expert"]["nmpc"] and "corner_ramp_m" not in plain["expert"]["nmpc"]
    assert _name(ExpertConfig(nmpc=NmpcConfig(corner_ramp_m=0.05, corner_ramp_after_m=0.0))) == _name()
    slowed = {_name(ExpertConfig(nmpc=NmpcConfig(corner_speed=s, corner_ramp_m=r, corner_ramp_after_m=a)))
              for s, r, a in ((0.5, 0.02, None), (0.5, 0.01, None), (0.3, 0.02, None), (0.5, 0.02, 0.0))}
    assert len(slowed) == 4 and _name() not in slowed
