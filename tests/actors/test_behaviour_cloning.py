"""End to end on the test board: labelled states, a network trained on them, driven in the sim.

Two labellers: the baseline controller (fast) and the MPC expert (slow-marked). The collection
noise (0.5 rad/s on the executed command, never on the label) shows the network how to recover.
"""
import argparse

import numpy as np
import pytest
import torch

from actors.baseline import BaselineController
from actors.collect import collect
from actors.episode import run_episode
from actors.policy import NetworkController
from actors.rig import SimRig
from actors.rig_config import RigConfig
from common import dataset
from common.modelfile import ModelMeta
from learner.config import TrainConfig
from learner.network import PolicyNet
from learner.train import fit


def _mpc_expert(board, model):
    """The expert as the ``mpc`` controller, planning with no computation delay (labels, not a rig run)."""
    from deploy import controllers

    return controllers.make("mpc", board, RigConfig(model=model), argparse.Namespace(mpc_timing="ideal"))


LABELLERS = {
    "baseline": (lambda board, model: BaselineController(board, model), 6, 3000),
    "mpc": (_mpc_expert, 3, 1200),
}


@pytest.fixture(scope="module", params=["baseline", pytest.param("mpc", marks=pytest.mark.slow)])
def cloned(request, test_board, tmp_path_factory):
    make, episodes, minimum = LABELLERS[request.param]
    out = tmp_path_factory.mktemp("bc")
    rig = SimRig(test_board, RigConfig(timeout_s=25.0))
    expert = make(test_board, rig.config.model)
    with dataset.ShardWriter(out, meta={"board": "test"}) as writer:
        stats = collect(rig, driver=expert, labeller=expert, seeds=range(episodes), writer=writer, noise=0.5,
                        rng=np.random.default_rng(0))
    samples = dataset.read([out])
    assert stats.samples == len(samples) > minimum and set(samples.solver_names()) == {expert.name}
    config = TrainConfig(epochs=15, batch_size=128, seed=0)
    trained = fit(samples, config, board="test", progress=False).policy
    # the same network before training: the statistics fit stored, the initialisation it drew
    untrained = PolicyNet.from_weights(trained).initialize(torch.Generator().manual_seed(config.seed)).to_weights(
        ModelMeta(board="test", dataset_size=0))
    return rig, trained, untrained


def _distance(rig, policy, seeds):
    controller = NetworkController(policy, inference="numpy")
    return np.mean([run_episode(rig, controller, seed).distance for seed in seeds])


def test_cloned_network_drives_clearly_better_than_untrained(cloned):
    rig, trained, untrained = cloned
    seeds = range(100, 102)  # episodes the training never saw
    before, after = _distance(rig, untrained, seeds), _distance(rig, trained, seeds)
    assert after > before + 0.3, f"distance {before:.2f} untrained -> {after:.2f} trained"
    assert after > 0.8
