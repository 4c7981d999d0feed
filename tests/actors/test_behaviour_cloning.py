"""End to end on the test board: labelled states, a network trained on them, driven in the sim.

Two teachers: the baseline controller (fast: it drives and labels its own states) and the MPC
expert (slow-marked: the closed-loop MPC drives, the expert labels exactly each visited state).
The collection noise (0.5 rad/s on the executed command, never on the label) shows the network
how to recover.
"""
import numpy as np
import pytest
import torch

from actors.baseline import BaselineController
from actors.collect import ControllerLabeller, collect
from actors.episode import run_episode
from actors.policy import NetworkController
from actors.sim.rig import SimRig
from actors.sim.config import RigConfig
from common.files import dataset
from common.files.modelfile import ModelMeta
from learner.config import TrainConfig
from learner.network import PolicyNet
from learner.train import fit


def _baseline(board, rig):
    driver = BaselineController(board, rig.model)
    return driver, ControllerLabeller(driver), {"baseline"}


def _mpc(board, rig):
    """The closed-loop MPC drives with no computation delay; the expert labels (as ``collect --controller mpc``)."""
    from deploy import controllers

    options = controllers.ControllerOptions(name="mpc", mpc_timing="ideal")
    return controllers.make(options, board, rig), controllers.make_labeller(options, board, rig), {"nmpc", "lmpc"}


TEACHERS = {"baseline": (_baseline, 6, 3000), "mpc": (_mpc, 3, 1200)}


@pytest.fixture(scope="module", params=["baseline", pytest.param("mpc", marks=pytest.mark.slow)])
def cloned(request, test_board, tmp_path_factory):
    make, episodes, minimum = TEACHERS[request.param]
    out = tmp_path_factory.mktemp("bc")
    rig = SimRig(test_board, RigConfig(timeout_s=25.0))
    driver, labeller, solvers = make(test_board, rig.config)
    with dataset.ShardWriter(out, meta={"board": "test"}) as writer:
        stats = collect(rig, driver=driver, labeller=labeller, seeds=range(episodes), writer=writer, run="bc", noise=0.5,
                        rng=np.random.default_rng(0))
    samples = dataset.read([out])
    assert stats.samples == len(samples) > minimum and set(samples.solver_names()) <= solvers
    assert samples.trainable.all()
    config = TrainConfig(epochs=15, batch_size=128, seed=0)
    trained = fit(samples, config, board="test", progress=False).policy
    # the same network before training: the statistics fit stored, the initialisation it drew
    untrained = PolicyNet.from_weights(trained).initialize(torch.Generator().manual_seed(config.seed)).to_weights(
        ModelMeta(board="test", dataset_size=0))
    return rig, trained, untrained


def _distance(rig, policy, seeds):
    controller = NetworkController(policy, inference="numpy")
    return np.mean([run_episode(rig, controller, seed).distance for seed in seeds])


@pytest.mark.slow  # the second lane: keeps the default run near 3 minutes
def test_cloned_network_drives_clearly_better_than_untrained(cloned):
    rig, trained, untrained = cloned
    seeds = range(100, 102)  # episodes the training never saw
    before, after = _distance(rig, untrained, seeds), _distance(rig, trained, seeds)
    assert after > before + 0.3, f"distance {before:.2f} untrained -> {after:.2f} trained"
    assert after > 0.8
