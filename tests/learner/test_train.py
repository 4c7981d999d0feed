import csv

import numpy as np
import pytest
import torch

from common.files import modelfile
from common.files.dataset import Samples, concat
from learner.config import TrainConfig
from learner.network import PolicyNet
from learner.train import TrainingError, fit, split

SMALL = dict(hidden_units=32, epochs=20, batch_size=64, lr=3e-3, features="estimate")


def _linear_task(n: int = 900, episodes: int = 6) -> Samples:
    """Commands that are a fixed linear map of states far from zero mean and unit scale."""
    rng = np.random.default_rng(1)
    states = rng.normal(size=(n, 6)) * [0.05, 0.04, 0.03, 0.03, 0.05, 0.04] + [0.1, -0.05, 0, 0, 0.01, 0]
    commands = np.tanh(states[:, :2] * 20 - states[:, 2:4] * 10)
    per = n // episodes
    return concat([Samples.labelled(states[i * per:(i + 1) * per], commands[i * per:(i + 1) * per], i,
                                    np.arange(per), source="offline", solver="test") for i in range(episodes)])


def test_normalisation_is_computed_from_training_data_stored_and_applied(tmp_path):
    samples = _linear_task()
    result = fit(samples, TrainConfig(**dict(SMALL, epochs=1)), board="test", progress=False)
    train_idx, _ = split(samples, TrainConfig().validation_fraction, np.random.default_rng(0))
    np.testing.assert_allclose(result.policy.mean, samples.states[train_idx].mean(0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(result.policy.std, samples.states[train_idx].std(0), rtol=1e-4)
    path = modelfile.save(tmp_path / "m.safetensors", result.policy)
    back = modelfile.load(path)
    np.testing.assert_array_equal(back.mean, result.policy.mean)
    net = PolicyNet.from_weights(back)
    x = torch.from_numpy(samples.states[:5])
    manual = net.layers((x - torch.from_numpy(back.mean)) / torch.from_numpy(back.std))
    torch.testing.assert_close(net(x), manual)
    assert not torch.allclose(net(x), net.layers(x))  # the statistics matter


def test_training_learns_reports_validation_and_logs(tmp_path):
    samples = _linear_task()
    log = tmp_path / "loss.csv"
    result = fit(samples, TrainConfig(**SMALL), board="test", log_path=log, progress=False)
    rows = list(csv.DictReader(open(log)))
    assert len(rows) == 20 and set(rows[0]) == {"epoch", "learner/loss", "learner/val_loss", "learner/samples_per_s",
                                                "learner/epoch_s", "learner/train_s", "learner/val_s"}
    for row in rows:  # the epoch is its training pass and its validation pass; the rate counts both
        epoch_s, train_s, val_s = (float(row[f"learner/{k}"]) for k in ("epoch_s", "train_s", "val_s"))
        assert epoch_s == pytest.approx(train_s + val_s) and val_s > 0
        assert float(row["learner/samples_per_s"]) == pytest.approx(750 / epoch_s)  # 5 of 6 episodes train
    first, last = float(rows[0]["learner/loss"]), float(rows[-1]["learner/loss"])
    assert last < 0.2 * first
    assert np.isfinite(result.val_loss) and result.val_loss < 0.2 * float(rows[0]["learner/val_loss"])
    assert result.policy.meta.training["val_samples"] == 150  # one of six episodes held out
    assert result.policy.meta.dataset_size == len(samples) and result.policy.meta.board == "test"


def test_seeded_runs_are_identical_and_seeds_differ():
    samples = _linear_task(400, 4)
    cfg = TrainConfig(**dict(SMALL, epochs=2))
    a = fit(samples, cfg, board="test", progress=False).policy
    b = fit(samples, cfg, board="test", progress=False).policy
    c = fit(samples, TrainConfig(**dict(SMALL, epochs=2, seed=1)), board="test", progress=False).policy
    for wa, wb, wc in zip(a.weights, b.weights, c.weights):
        np.testing.assert_array_equal(wa, wb)
        assert not np.array_equal(wa, wc)


def test_fine_tuning_starts_from_earlier_weights_and_keeps_their_statistics():
    samples = _linear_task()
    cfg = TrainConfig(**SMALL)
    base = fit(samples, cfg, board="test", progress=False)
    shifted = concat([Samples.labelled(samples.states + 1.0, samples.commands, 99, samples.step,
                                       source="online", solver="test")])
    tuned = fit(shifted, TrainConfig(**dict(SMALL, epochs=1, lr=1e-5)), board="test", init=base.policy, progress=False)
    np.testing.assert_array_equal(tuned.policy.mean, base.policy.mean)
    assert tuned.policy.meta.policy_version == base.policy.meta.policy_version + 1
    drift = max(np.abs(a - b).max() for a, b in zip(tuned.policy.weights, base.policy.weights))
    assert 0 < drift < 0.01  # a small step from the earlier weights, not a fresh start
    with pytest.raises(ValueError, match="architecture"):
        fit(samples, TrainConfig(**dict(SMALL, hidden_units=16)), board="test", init=base.policy, progress=False)


def test_unlabelled_and_non_finite_rows_are_left_out():
    samples = _linear_task()
    commands, states = samples.commands.copy(), samples.states.copy()
    commands[:40] = np.nan  # states no solver could label
    states[40:45, 2] = np.inf  # a broken estimate
    broken = Samples.build(states, commands, episode=samples.episode, step=samples.step, source="offline",
                           solver=["none"] * 40 + ["test"] * (len(samples) - 40))
    result = fit(broken, TrainConfig(**dict(SMALL, epochs=2)), board="test", progress=False)
    assert np.isfinite(result.train_loss) and np.isfinite(result.val_loss)
    assert result.policy.meta.dataset_size == len(samples) - 45
    assert all(np.isfinite(w).all() for w in result.policy.weights)


def test_a_non_finite_loss_stops_training_with_what_to_change():
    samples = _linear_task()
    huge = Samples.labelled(samples.states, samples.commands * 1e25, samples.episode, samples.step,
                            source="offline", solver="test")  # finite in float32, its square is not
    with pytest.raises(TrainingError, match=r"non-finite training loss inf .*in epoch 0 .*lower lr \(now 0.003\)"):
        fit(huge, TrainConfig(**SMALL), board="test", progress=False)


def test_training_errors_say_what_to_change():
    samples = _linear_task()
    nothing = Samples.build(samples.states[:10], np.full((10, 2), np.nan), episode=0, step=np.arange(10),
                            source="offline", solver="none")
    with pytest.raises(TrainingError, match="no labelled samples.*collect with a labeller"):
        fit(nothing, TrainConfig(**SMALL), board="test", progress=False)
    with pytest.raises(TrainingError, match="unknown device 'gpu0'"):
        fit(samples, TrainConfig(**dict(SMALL, device="gpu0")), board="test", progress=False)


def test_renormalised_network_computes_the_same_function():
    from learner.network import renormalised

    samples = _linear_task()
    policy = fit(samples, TrainConfig(**dict(SMALL, epochs=2)), board="test", progress=False).policy
    moved = renormalised(policy, policy.mean + [0.05, -0.02, 0.01, 0, 0.02, 0], policy.std * [2, 0.5, 3, 1, 0.7, 1.5])
    x = torch.from_numpy(samples.states[:50])
    with torch.no_grad():
        torch.testing.assert_close(PolicyNet.from_weights(moved)(x), PolicyNet.from_weights(policy)(x), atol=1e-5, rtol=1e-4)
    assert not np.allclose(moved.mean, policy.mean)


def test_the_validation_pass_runs_in_bounded_chunks_and_gives_the_whole_set_s_loss():
    """Its activations are chunk x hidden floats: a pass over the whole set at once grows with the data."""
    from common.files.modelfile import Architecture
    from learner.train import EVAL_CHUNK, Trainer

    net = PolicyNet(Architecture(hidden=(32, 32)), np.zeros(6, np.float32), np.ones(6, np.float32))
    net.initialize(torch.Generator().manual_seed(0))
    trainer = Trainer(net, TrainConfig(**SMALL), device=torch.device("cpu"), generator=torch.Generator())
    states, commands = torch.randn(2 * EVAL_CHUNK + 100, 6), torch.randn(2 * EVAL_CHUNK + 100, 2)
    rows = []
    hook = net.register_forward_hook(lambda module, inputs, output: rows.append(len(inputs[0])))
    loss = trainer.evaluate(states, commands)
    hook.remove()
    assert max(rows) <= EVAL_CHUNK and sum(rows) == len(states)
    with torch.no_grad():
        whole = float(((net(states) - commands) ** 2).mean(dim=1).mean())
    assert loss == pytest.approx(whole, rel=1e-5)
