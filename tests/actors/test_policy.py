import time

import numpy as np
import pytest
import torch

from common.roles import StepContext
from actors.policy import AUTO, PATHS, EXACT, IncrementalPath, NetworkController, forward_batch
from common import native
from common.files.modelfile import Architecture, ModelMeta
from learner.network import PolicyNet
from tests.actors.networks import torch_reference, untrained_policy


@pytest.fixture(scope="module")
def policy():
    return untrained_policy(3)


def _trajectory(policy, n=400, seed=0, step=0.05):
    """A smooth state sequence, like a control loop's, with one jump (an episode reset)."""
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0, step, (n, 6)), axis=0)
    walk[n // 2:] -= walk[n // 2]
    return (policy.mean + policy.std * walk).astype(np.float32)


_reference = torch_reference
AVAILABLE = [pytest.param(name, marks=pytest.mark.skipif(name == "c" and native.compiler() is None,
                                                          reason="the c path needs a C compiler"))
             for name in EXACT]


@pytest.mark.parametrize("name", AVAILABLE)
def test_exact_paths_match_the_torch_model(policy, name):
    states = _trajectory(policy)
    shuffled = np.random.default_rng(1).permutation(states)  # incoherent states: many sign flips
    evaluator = PATHS[name](policy)
    for seq in (states, shuffled, states):
        out = np.array([evaluator(s) for s in seq])
        np.testing.assert_allclose(out, _reference(policy, seq), atol=1e-5, rtol=0)


def test_incremental_path_does_not_drift_over_a_long_run(policy):
    states = np.concatenate([_trajectory(policy, 1500, seed) for seed in range(4)])
    evaluator = IncrementalPath(policy, refresh_every=10**9)  # never refreshed: updates alone
    out = np.array([evaluator(s) for s in states])
    np.testing.assert_allclose(out, _reference(policy, states), atol=1e-5, rtol=0)


def test_incremental_path_never_updates_more_than_max_flips_units_in_one_call(policy, monkeypatch):
    """The worst call is bounded: after a jump it answers densely and moves its map a few units a call."""
    evaluator = IncrementalPath(policy, max_flips=16)
    moved = []
    move = evaluator._move
    monkeypatch.setattr(evaluator, "_move", lambda units, active: (moved.append(len(units)), move(units, active)))
    states = _trajectory(policy, 400, step=0.005)  # a slow loop: a few flips a step, with a jump half-way
    out = np.array([evaluator(s) for s in states])
    np.testing.assert_allclose(out, _reference(policy, states), atol=1e-5, rtol=0)
    assert max(moved) <= 16
    assert 0 < evaluator.dense_calls < len(states) // 2  # the start and the jump caught up, then back on the map
    back_on_map = evaluator.dense_calls
    for s in states[-50:]:  # states it has seen: no dense call
        evaluator(s)
    assert evaluator.dense_calls == back_on_map


def test_controller_acts_and_batches(policy):
    ctrl = NetworkController(policy, inference="numpy")
    states = _trajectory(policy, 20)
    ctrl.reset(0)
    u = ctrl.act(states[0], StepContext(0, 0))
    assert u.shape == (2,) and u.dtype == np.float64
    np.testing.assert_allclose(ctrl.act_batch(states, np.zeros(20, int), 0), _reference(policy, states), atol=1e-5)
    np.testing.assert_allclose(forward_batch(policy, states), _reference(policy, states), atol=1e-5)
    with pytest.raises(ValueError, match="unknown inference path"):
        NetworkController(policy, inference="abacus")


def _slowed(make, seconds=2e-3):
    """An evaluator class like ``make`` that spends ``seconds`` more per call: far above any path's own time
    (with 0.2 ms, torch's median exceeded the margin once in a fresh clone's CI run)."""

    def build(policy):
        inner = make(policy)

        class Slow:
            name, keeps_state = inner.name, inner.keeps_state

            def __call__(self, state):
                end = time.perf_counter() + seconds
                while time.perf_counter() < end:
                    pass
                return inner(state)

        return Slow()

    return build


@pytest.mark.parametrize("fast", [p for p in AVAILABLE if p.values[0] in AUTO])
def test_auto_keeps_the_path_measured_fastest(policy, monkeypatch, fast):
    """Whichever path is fastest on the probe states is the one ``auto`` keeps."""
    import actors.policy as module

    for name in EXACT:
        if name != fast:
            monkeypatch.setitem(module.PATHS, name, _slowed(module.PATHS[name]))
    auto = NetworkController(policy, probe_states=_trajectory(policy, 100))
    assert auto.describe()["inference"] == fast


def test_auto_measures_no_torch_path_and_leaves_torch_unimported():
    """An actor's or an evaluator's network on ``auto`` never loads torch (0.1-0.4 GB a process), even when torch
    would have measured fastest; asked for by name, the torch path is there."""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from actors.rig_actor import initial_policy\n"
            "from actors.policy import NetworkController\n"
            "from common import layout\n"
            "b = layout.load('test')\n"
            "p = initial_policy(b.name, half_extent=b.half_extent, tilt_max=np.radians([9, 6]), seed=0)\n"
            "c = NetworkController(p, layout=b)\n"
            "print(c.describe()['inference'], 'torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True).stdout
    path, imported = out.split()
    assert path in AUTO and imported == "False"


def test_a_path_network_acts_on_its_inputs_from_the_estimate_and_the_waypoint():
    """The controller computes the path inputs itself, step by step and in batches, like the learner."""
    from common import layout as layouts
    from common.features import Features

    brio = layouts.load("brio")
    features = Features(brio, "path")
    rng = np.random.default_rng(0)
    at = rng.integers(0, 80, 50)
    states = np.concatenate([brio.waypoints[at] + rng.normal(0, 0.005, (50, 2)), rng.normal(0, 0.03, (50, 4))],
                            axis=1).astype(np.float32)
    x = features.batch(states, at)
    net = PolicyNet(Architecture(inputs=14, features="path"), x.mean(0), x.std(0)).initialize(torch.Generator().manual_seed(1))
    policy = net.to_weights(ModelMeta(board="brio", dataset_size=0))
    ctrl = NetworkController(policy, layout=brio, inference="numpy")
    out = np.array([ctrl.act(s, StepContext(0, int(w))) for s, w in zip(states, at)])
    np.testing.assert_allclose(out, _reference(policy, x), atol=1e-5, rtol=0)
    np.testing.assert_allclose(ctrl.act_batch(states, at, 0), _reference(policy, x), atol=1e-5, rtol=0)
    assert ctrl.describe()["features"] == "path"
    # The waypoint matters: the same state with another last waypoint sees another stretch of path.
    assert not np.allclose(ctrl.act(states[0], StepContext(0, int(at[0]))), ctrl.act(states[0], StepContext(0, int(at[0]) + 20)))
    # A board it does not know by name needs its layout.
    stranger = net.to_weights(ModelMeta(board="my-own-board", dataset_size=0))
    with pytest.raises(ValueError, match="not built in; pass its layout file"):
        NetworkController(stranger, inference="numpy")


def test_auto_times_a_path_network_on_a_control_loop_of_its_own_board():
    """``auto`` times the paths on the inputs of a ball rolling along the board's path: smooth, at the rig's
    rate, with the nearest holes switching as in a run (a random walk in input space hid the incremental path's
    catching up, and the actor kept a path twice as slow as the dense one on a real run's states)."""
    from common import layout as layouts
    from common.features import Features
    from actors.policy import control_loop_inputs

    brio = layouts.load("brio")
    features = Features(brio, "path")
    x = control_loop_inputs(features, brio, 400)
    assert x.shape == (400, features.dim) and np.all(np.isfinite(x))
    step = np.linalg.norm(np.diff(x[:, :2], axis=0), axis=1)
    assert np.all(step < 0.15 / 55 + 0.001)  # a ball's path at 0.15 m/s and 55 Hz, weaving 3 mm
    nearest_hole = x[:, 10:12] + x[:, :2]  # the nearest hole, back on the board
    assert len(np.unique(np.round(nearest_hole, 4), axis=0)) >= 3  # it switches along the way


def test_a_paths_cost_is_its_mean_time_without_the_slowest_percent():
    """The catching-up calls count (the mean, not the median), a preempted call does not."""
    from actors.policy import control_cost_us

    assert control_cost_us(np.r_[np.ones(60), np.full(40, 10.0)]) == pytest.approx((60 + 39 * 10) / 99)
    assert control_cost_us(np.r_[np.ones(99), 1000.0]) == pytest.approx(1.0)


@pytest.mark.parametrize("name", AVAILABLE)
def test_a_rehearsal_changes_no_command(policy, name):
    """A real-time loop rehearses the last state while it waits for the next frame: the commands that follow
    are those of a controller that never rehearsed, on every exact path (the incremental one keeps a map)."""
    states = _trajectory(policy, 60)
    plain, rehearsing = (NetworkController(policy, inference=name) for _ in range(2))
    context = StepContext(0, -1)
    for previous, state in zip(states, states[1:]):
        rehearsing.rehearsal(previous, context)()
        rehearsing.rehearsal(previous, context)()
        np.testing.assert_array_equal(rehearsing.act(state, context), plain.act(state, context))


@pytest.mark.parametrize("name", AVAILABLE)
def test_a_rehearsal_runs_the_network_unless_its_path_keeps_state(policy, name, monkeypatch):
    ctrl = NetworkController(policy, inference=name)
    calls = []
    evaluate = ctrl.path.__call__
    monkeypatch.setattr(ctrl, "path", type("Counted", (), {
        "keeps_state": ctrl.path.keeps_state, "__call__": lambda self, x: (calls.append(x), evaluate(x))[1]})())
    ctrl.rehearsal(_trajectory(policy, 1)[0], StepContext(0, -1))()
    assert len(calls) == (0 if PATHS[name](policy).keeps_state else 1)
