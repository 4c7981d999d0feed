"""The mixture of experts in the loop: one region equals its single network, borders have hysteresis,
the policy file round-trips and refuses corruption."""
from __future__ import annotations

import numpy as np
import pytest

from actors.episode import run_episode
from actors.mixture import MixtureController
from actors.policy import NetworkController
from actors.sim.rig import SimRig
from actors.rig_actor import initial_policy
from common.files import mixture, modelfile, regions
from common.files.modelfile import ModelFileError
from common.roles import StepContext


@pytest.fixture(scope="module")
def models(test_board, tmp_path_factory):
    out = tmp_path_factory.mktemp("moe")
    paths = []
    for seed in (1, 2):
        p = initial_policy(test_board.name, half_extent=test_board.half_extent, tilt_max=np.radians([9, 6]), seed=seed)
        paths.append(modelfile.save(out / f"m{seed}.safetensors", p))
    return paths


def _mixture(test_board, spans_models):
    raw = {"board": test_board.name, "regions": [{"name": f"r{i}", "waypoints": list(s), "model": str(m)}
                                                  for i, (s, m) in enumerate(spans_models)]}
    return mixture.build(regions.from_dict(raw, board=test_board.name, waypoints=len(test_board.waypoints)))


@pytest.mark.slow  # the second lane: keeps the default run near 3 minutes
def test_a_one_region_mixture_drives_exactly_like_its_network(test_board, models):
    moe = _mixture(test_board, [((0, len(test_board.waypoints)), models[0])])
    rig = SimRig(test_board)
    single = run_episode(rig, NetworkController(modelfile.load(models[0]), inference="numpy"), 5, record=True)
    mixed = run_episode(rig, MixtureController(moe, test_board, inference="numpy"), 5, record=True)
    np.testing.assert_array_equal(mixed.trajectory, single.trajectory)
    assert mixed.status == single.status and mixed.steps == single.steps


def test_the_border_has_hysteresis(test_board, models):
    moe = _mixture(test_board, [((0, 3), models[0]), ((3, len(test_board.waypoints)), models[1])])
    ctrl = MixtureController(moe, test_board, inference="numpy", hysteresis_m=0.01)
    g = ctrl.geometry
    border = g.cumulative[3]

    def at(arc, waypoint):
        s = np.zeros(6)
        s[:2] = g.point_at(np.array([arc]))[0]
        return ctrl.select(s, StepContext(0, waypoint, 0))

    ctrl.reset(0)
    assert at(border - 0.02, 2) == 0
    for offset in (0.004, -0.004, 0.008, -0.006, 0.009):  # noise around the border: no flicker
        assert at(border + offset, 2) == 0
    assert ctrl.switches == 0
    assert at(border + 0.012, 3) == 1  # clearly past it
    for offset in (-0.004, 0.003, -0.009):
        assert at(border + offset, 3) == 1
    assert at(border - 0.02, 3) == 0 and ctrl.switches == 2


def test_only_the_active_expert_runs(test_board, models):
    moe = _mixture(test_board, [((0, 3), models[0]), ((3, len(test_board.waypoints)), models[1])])
    ctrl = MixtureController(moe, test_board, inference="numpy")
    calls = [0, 0]
    for i, e in enumerate(ctrl.experts):
        original = e.act
        e.act = lambda s, c, i=i, original=original: (calls.__setitem__(i, calls[i] + 1), original(s, c))[1]
    s = np.zeros(6)
    s[:2] = test_board.waypoints[0]
    ctrl.reset(0)
    for _ in range(10):
        ctrl.act(s, StepContext(0, 0, 0))
    assert calls == [10, 0]


def test_a_rehearsal_runs_the_driving_expert_and_moves_no_border(test_board, models):
    moe = _mixture(test_board, [((0, 3), models[0]), ((3, len(test_board.waypoints)), models[1])])
    ctrl = MixtureController(moe, test_board, inference="numpy", hysteresis_m=0.01)
    s = np.zeros(6)
    s[:2] = test_board.waypoints[0]
    ctrl.reset(0)
    assert ctrl.rehearsal(s, StepContext(0, 0, 0)) is None  # no expert drives yet: choosing one would move the state
    ctrl.act(s, StepContext(0, 0, 0))
    calls = [0, 0]
    for i, e in enumerate(ctrl.experts):
        e.path = type("Counted", (), {"keeps_state": False, "__call__": lambda self, x, i=i, f=e.path: (
            calls.__setitem__(i, calls[i] + 1), f(x))[1]})()
    far = s.copy()
    far[:2] = test_board.waypoints[-1]  # in the other region: an act there would switch
    ctrl.rehearsal(far, StepContext(0, 0, 0))()
    assert calls == [1, 0] and ctrl.region == 0 and ctrl.switches == 0


def test_the_policy_file_round_trips_and_refuses_corruption(test_board, models, tmp_path):
    moe = _mixture(test_board, [((0, 3), models[0]), ((3, 6), models[1]), ((6, len(test_board.waypoints)), models[0])])
    assert len(moe.experts) == 2 and moe.expert_of_region == (0, 1, 0)  # one copy of a network used twice
    path = mixture.save(tmp_path / "moe.safetensors", moe)
    back = mixture.load_policy(path, board=test_board.name)
    assert back.expert_of_region == (0, 1, 0)
    np.testing.assert_array_equal(back.experts[1].weights[0], moe.experts[1].weights[0])
    assert isinstance(mixture.load_policy(models[0]), modelfile.PolicyWeights)
    data = bytearray(path.read_bytes())
    data[-100] ^= 0xFF
    (tmp_path / "bad.safetensors").write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="checksum"):
        mixture.load_policy(tmp_path / "bad.safetensors")
    with pytest.raises(ModelFileError, match="made for board"):
        mixture.load_policy(path, board="brio")


def test_a_region_whose_model_is_for_another_board_is_refused(test_board, tmp_path):
    other = modelfile.save(tmp_path / "brio.safetensors",
                           initial_policy("brio", half_extent=test_board.half_extent, tilt_max=np.radians([9, 6]), seed=0))
    with pytest.raises(regions.RegionError, match="region 'r0'.*trained on board 'brio'"):
        _mixture(test_board, [((0, len(test_board.waypoints)), other)])


def test_choosing_the_region_from_the_waypoint_picks_what_the_projection_picks(brio_board, tmp_path):
    board, n = brio_board, len(brio_board.waypoints)
    net = modelfile.save(tmp_path / "b.safetensors", initial_policy(board.name, half_extent=board.half_extent,
                                                                   tilt_max=np.radians([9, 6]), seed=1))
    moe = _mixture(board, [((0, 20), net), ((20, 50), net), ((50, n), net)])
    fast = MixtureController(moe, board, inference="numpy", hysteresis_m=0.01)
    slow = MixtureController(moe, board, inference="numpy", hysteresis_m=0.01)
    slow.shortcut[:] = -1  # every step projected
    assert (fast.shortcut >= 0).any() and (fast.shortcut < 0).any()  # both ways are exercised below
    rng = np.random.default_rng(3)
    g = fast.geometry
    for ctrl in (fast, slow):
        ctrl.reset(0)
    for arc in np.concatenate([np.linspace(0, g.length, 3000), np.linspace(g.length, 0, 3000)]):
        s = np.zeros(6)
        s[:2] = g.point_at(np.array([arc]))[0] + rng.normal(0, 0.004, 2)
        waypoint = int(np.searchsorted(g.cumulative, arc, side="right") - 1) - int(rng.integers(-1, 4))
        context = StepContext(0, min(max(waypoint, 0), n - 1), 0)  # the ball anywhere in its window, behind or ahead
        assert fast.select(s, context) == slow.select(s, context), arc
    assert fast.switches == slow.switches >= 4

