"""The compiled C path: the same network as the others, reading only the weights of the units that fire."""
import numpy as np
import pytest
import torch

from actors import native_policy
from actors.policy import NetworkController
from common import native
from common.files.modelfile import Architecture, ModelMeta
from learner.network import PolicyNet
from tests.actors.networks import torch_reference, untrained_policy

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="no C compiler on this machine")


@pytest.fixture(scope="module")
def policy():
    return untrained_policy(5)


def _states(policy, n=200):
    rng = np.random.default_rng(2)
    return (policy.mean + policy.std * rng.normal(0, 1, (n, 6))).astype(np.float32)


_reference = torch_reference


def test_the_rows_of_units_that_do_not_fire_are_never_read(policy):
    """Poison the weights of every unit that is off for one state: its command is still exact."""
    evaluator = native_policy.CPath(policy)
    state = _states(policy, 1)[0]
    expected = _reference(policy, state[None])[0]
    w0, b0 = evaluator._keep[0], evaluator._keep[len(evaluator._keep) // 2]  # (in, out) first layer, its bias
    off = (state @ w0 + b0) <= 0
    assert 0.2 < off.mean() < 0.8
    second = evaluator._keep[1]  # (in, out): a unit's outgoing weights are a row
    second[off] = np.nan
    np.testing.assert_allclose(evaluator(state), expected, atol=1e-5, rtol=0)


def test_without_a_compiler_auto_keeps_numpy_and_naming_c_is_a_clear_error(policy, monkeypatch):
    monkeypatch.setattr(native_policy, "_kernel", lambda: None)
    auto = NetworkController(policy, probe_states=_states(policy, 60))
    assert auto.describe()["inference"] != "c"
    with pytest.raises(native_policy.Unavailable, match="needs a C compiler"):
        NetworkController(policy, inference="c")


def test_a_library_is_compiled_once_per_source(tmp_path, monkeypatch):
    source = "int twice(int x) { return 2 * x; }\n"
    first = native.shared_library(source, stem="t", flags=("-O1",), directory=tmp_path)
    assert first is not None and first.exists()

    def no_compiler(*args, **kwargs):
        raise AssertionError("compiled again")

    monkeypatch.setattr(native.subprocess, "run", no_compiler)
    assert native.shared_library(source, stem="t", flags=("-O1",), directory=tmp_path) == first


def test_a_non_finite_state_gives_a_non_finite_command(policy):
    """The rig's watchdog stops the motors on a non-finite command: the kernel must not turn NaN into a number."""
    evaluator = native_policy.CPath(policy)
    state = _states(policy, 1)[0].copy()
    state[2] = np.nan
    assert not np.isfinite(evaluator(state)).any()


@pytest.mark.parametrize("hidden", [(64,), (256, 128, 64)])
def test_networks_of_other_depths_match_the_torch_model(hidden):
    mean, std = np.zeros(6, np.float32), np.full(6, 0.05, np.float32)
    net = PolicyNet(Architecture(hidden=hidden), mean, std).initialize(torch.Generator().manual_seed(7))
    policy = net.to_weights(ModelMeta(board="test", dataset_size=0))
    states = _states(policy, 100)
    out = np.array([native_policy.CPath(policy)(s) for s in states])
    np.testing.assert_allclose(out, _reference(policy, states), atol=1e-5, rtol=0)
