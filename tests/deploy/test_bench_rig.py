"""``labyrinth bench rig``: the real-time loop through the fake rig, its parts timed, its figures consistent."""
from __future__ import annotations

import json

import numpy as np
import pytest

from actors.policy import NetworkController
from actors.rig_actor import initial_policy
from common import layout as layouts
from common.roles import StepContext
from deploy import cli
from deploy.bench.rig import act_timed


def test_the_timed_step_is_the_controllers_step():
    board = layouts.load("brio")
    controller = NetworkController(initial_policy("brio", half_extent=board.half_extent,
                                                  tilt_max=np.array([0.1, 0.1]), seed=1), layout=board)
    rng = np.random.default_rng(0)
    for waypoint in range(0, 20, 4):
        state = np.array([*rng.uniform(-0.1, 0.1, 2), *rng.normal(0, 0.05, 4)])
        context = StepContext(waypoint, waypoint)
        u, inputs_s, network_s = act_timed(controller, state, context)
        np.testing.assert_array_equal(u, controller.act(state, context))
        assert u.dtype == np.float64 and inputs_s > 0 and network_s > 0


@pytest.mark.slow
def test_bench_rig_drives_the_fake_rig_at_the_cameras_rate(capsys):
    assert cli.main(["bench", "rig", "--layout", "test", "--seconds", "4", "--warm-ms", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["warm_ms"] == 2.0 and out["steps"] > 100
    assert out["steps_per_s"] < 60  # the camera's 55 Hz sets the pace, not the loop
    assert out["frames_missed"] <= 0.05 * out["frames"]
    for figures in (out, out["back_to_back"]):
        control, inputs, inference = figures["control_us"], figures["inputs_us"], figures["inference_us"]
        assert control["n"] == inputs["n"] == inference["n"] == out["steps"]
        assert max(inputs["median"], inference["median"]) <= control["median"]
    assert out["frames"] == out["steps"] + out["frames_missed"]
    assert out["state_age_ms"]["n"] >= out["steps"]
