"""The held-out evaluator: every new version on fixed seeds, past the first three only while each episode so far
reached the goal (a version that fell is no candidate for the run's end, and more episodes would take CPU)."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from actors import held_out
from actors.held_out import SCREEN_EPISODES, HeldOutEvaluator, eval_seeds
from common.rig import FELL, GOAL
from common.wire import metrics as m
from common.wire.keys import Keys
from tests.buses import Network


@pytest.mark.parametrize("falls_on, episodes", [(None, 6), (1, SCREEN_EPISODES), (4, 5)])
def test_a_version_is_driven_on_every_seed_only_while_it_reaches_the_goal(monkeypatch, falls_on, episodes):
    seeds = eval_seeds(6)
    driven = []

    def episode(rig, controller, seed):  # noqa: ARG001
        driven.append(seed)
        fell = falls_on is not None and seed == seeds[falls_on]
        return SimpleNamespace(seed=seed, status=FELL if fell else GOAL, distance=0.5 if fell else 1.0,
                               control_ms=[0.05])

    monkeypatch.setattr(held_out, "run_episode", episode)
    slot = SimpleNamespace(version=3, current=object())
    with Network() as net:
        bus = net.bus(Keys("held"), role="evaluator", process="eval-t")
        evaluator = HeldOutEvaluator(bus, rig=None, slot=slot, seeds=seeds, reporter=m.Reporter(bus, interval_s=3600))
        result = evaluator.evaluate()
    assert driven == seeds[:episodes] and list(result.seeds) == seeds[:episodes]
    assert result.success_rate == (1.0 if falls_on is None else (episodes - 1) / episodes)
