"""The default expert (labeler.config.online(), issue 34) and the files of deploy/experts/: the commands run the
default without ``--expert-config``, and a file names the same expert whatever the default is."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from common import config
from deploy.options import expert_config, online_expert_config
from labeler.config import OFFLINE_PLAN_AHEAD_STEPS, OFFLINE_TIME_LIMIT_S, ExpertConfig, NmpcConfig, offline, online

EXPERTS = Path(__file__).resolve().parents[2] / "deploy" / "experts"


def _on(expert: ExpertConfig, blasfeo: str) -> ExpertConfig:
    return replace(expert, nmpc=replace(expert.nmpc, blasfeo=blasfeo))


def test_the_commands_run_the_default_expert_without_a_file():
    assert online_expert_config(None) == online()
    assert online().nmpc.blasfeo == "auto" and online().nmpc.compiled
    assert expert_config(None) == offline(online())


def test_the_default_is_the_fast_expert_on_the_best_build_the_host_has():
    assert online_expert_config(str(EXPERTS / "fast.json")) == _on(online(), "casadi")
    assert online_expert_config(str(EXPERTS / "fast-haswell.json")) == _on(online(), "haswell")


def test_the_reference_file_is_the_expert_before_issue_34_online_and_offline():
    reference = str(EXPERTS / "reference.json")
    assert online_expert_config(reference) == ExpertConfig()
    before = ExpertConfig(nmpc=NmpcConfig(compiled=True, time_limit_s=OFFLINE_TIME_LIMIT_S),  # offline() of aeb845d
                          lmpc=replace(ExpertConfig().lmpc, time_limit_s=OFFLINE_TIME_LIMIT_S), warm_shift=False,
                          plan_delay_steps=0, plan_ahead_steps=OFFLINE_PLAN_AHEAD_STEPS)
    assert offline() == before
    assert expert_config(reference) == before


def test_a_partial_file_changes_the_reference_not_the_default(tmp_path):
    path = tmp_path / "margin.json"
    path.write_text('{"nmpc": {"hole_margin_m": 0.005}}')
    got = online_expert_config(str(path))
    assert got == replace(ExpertConfig(), nmpc=replace(ExpertConfig().nmpc, hole_margin_m=0.005))
    assert config.to_dict(got) != config.to_dict(online())


def test_the_corners_file_is_the_default_slowed_at_corners():
    """``corners.json`` (issue 36): the default expert with its reference slowed to 0.7 at a right-angle corner,
    over 1 cm before and after it; nothing else differs."""
    corners = online_expert_config(str(EXPERTS / "corners.json"))
    assert corners == replace(online(), nmpc=replace(online().nmpc, corner_speed=0.7, corner_ramp_m=0.01))
    assert corners.nmpc.corner_ramp_after_m is None  # the same ramp after the corner as before it
