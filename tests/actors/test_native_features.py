"""The compiled path inputs equal ``Features.one`` on every built-in board, at every waypoint.

They were equal bit for bit on the development machine; the test holds them within 1e-6 m, far under any
input's meaning (a wrong segment or hole is millimetres off), so that another compiler's rounding on a user's
CPU does not fail it."""
from __future__ import annotations

import numpy as np
import pytest

from actors import native_features
from actors.native_features import CompiledPathInputs, compiled_inputs
import torch

from actors.policy import NetworkController
from common import layout as layouts, native
from common.features import Features
from common.files.modelfile import Architecture, ModelMeta
from learner.network import PolicyNet

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="no C compiler on this machine")


@pytest.mark.parametrize("name", ["path", "relative"])
@pytest.mark.parametrize("board", layouts.builtin_boards())
def test_the_compiled_inputs_equal_the_python_ones(board, name):
    lay = layouts.load(board)
    features = Features(lay, name)
    compiled = CompiledPathInputs(features)
    rng = np.random.default_rng(7)
    n = len(lay.waypoints)
    for k in range(1500):
        state = np.array([*rng.uniform(-1.1, 1.1, 2) * lay.half_extent, *rng.normal(0, 0.1, 4)])  # off the board too
        if k % 3 == 0:  # on the path, where the projection and the holes matter
            state[:2] = lay.waypoints[rng.integers(n)] + rng.normal(0, 0.004, 2)
        if k % 7 == 0:  # on a border of the holes' grid
            state[0] = features._grid_origin[0] + 0.01 * rng.integers(1, 20)
        waypoint = int(rng.integers(-1, n + 2))
        np.testing.assert_allclose(compiled(state, waypoint), features.one(state, waypoint), rtol=0, atol=1e-6,
                                      err_msg=f"{board} {name}: state {state.tolist()}, waypoint {waypoint}")


def test_the_controller_uses_them_and_keeps_python_without_a_compiler(monkeypatch):
    lay = layouts.load("test")
    features = Features(lay, "path")
    net = PolicyNet(Architecture(inputs=features.dim, features="path"), np.zeros(features.dim, np.float32),
                    np.ones(features.dim, np.float32)).initialize(torch.Generator().manual_seed(0))
    policy = net.to_weights(ModelMeta(board="test", dataset_size=0))
    assert NetworkController(policy, layout=lay, inference="numpy").describe()["inputs"] == "c"
    monkeypatch.setattr(native_features, "_kernel", lambda: None)
    assert NetworkController(policy, layout=lay, inference="numpy").describe()["inputs"] == "python"
    estimate = Features(None, "estimate")
    assert compiled_inputs(estimate) == estimate.one  # nothing to compile for the 6-d input set
