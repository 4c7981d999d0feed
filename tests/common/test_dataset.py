import logging

import numpy as np
import pytest

from common import dataset
from common.dataset import Samples, ShardWriter


def _samples(n: int, episode: int, solver: str = "baseline", source: str = "offline") -> Samples:
    rng = np.random.default_rng(episode)
    return Samples.labelled(rng.normal(size=(n, 6)), rng.normal(size=(n, 2)), episode, np.arange(n),
                            source=source, solver=solver, policy_version=3)


def test_round_trip_with_metadata(tmp_path):
    with ShardWriter(tmp_path, meta={"board": "test"}) as w:
        w.append(_samples(5, 1))
        w.append(_samples(4, 2, solver="mpc", source="online"))
    back = dataset.read([tmp_path])
    assert len(back) == 9
    assert list(back.episode) == [1] * 5 + [2] * 4
    assert list(back.solver_names()) == ["baseline"] * 5 + ["mpc"] * 4
    assert [dataset.SOURCES[i] for i in back.source] == ["offline"] * 5 + ["online"] * 4
    assert np.all(back.policy_version == 3) and list(back.step[:5]) == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(back.states[:5], _samples(5, 1).states)
    assert dataset.headers([tmp_path])[0]["meta"] == {"board": "test"}


def test_shards_roll_over_and_are_never_overwritten(tmp_path):
    with ShardWriter(tmp_path, shard_samples=8) as w:
        for episode in range(4):
            w.append(_samples(5, episode))  # 10 samples per shard: rolls after every second append
    with ShardWriter(tmp_path, shard_samples=8) as w:
        w.append(_samples(3, 9))
    names = sorted(p.name for p in tmp_path.glob("*.lds"))
    assert names == ["shard-000000.lds", "shard-000001.lds", "shard-000002.lds"]
    assert len(dataset.read([tmp_path])) == 23


def test_torn_tail_is_skipped_with_a_warning(tmp_path, caplog):
    with ShardWriter(tmp_path) as w:
        for episode in range(3):
            w.append(_samples(10, episode))
    shard = w.paths[0]
    data = shard.read_bytes()
    shard.write_bytes(data[:-50])  # the last frame is cut short
    with caplog.at_level(logging.WARNING):
        back = dataset.read([tmp_path])
    assert len(back) == 20 and set(back.episode) == {0, 1}
    assert "torn tail" in caplog.text


class _Crash(Exception):
    pass


def test_interrupted_write_loses_only_the_shard_being_written(tmp_path, caplog):
    w = ShardWriter(tmp_path, shard_samples=10)
    for episode in range(4):  # two complete shards of two frames each
        w.append(_samples(5, episode))
    w.append(_samples(5, 4))  # the third shard, being written, has one frame
    real = w._file

    class Torn:
        """A file whose write dies half way, as in a crash or power loss."""

        def write(self, data):
            real.write(data[: len(data) // 2])
            real.flush()
            raise _Crash

    w._file = Torn()
    with pytest.raises(_Crash):
        w.append(_samples(5, 5))
    real.close()
    with caplog.at_level(logging.WARNING):
        back = dataset.read([tmp_path])
    assert sorted(set(back.episode)) == [0, 1, 2, 3, 4]  # only the frame being written is lost
    assert "torn tail" in caplog.text and "shard-000002" in caplog.text


def test_not_a_shard_is_refused(tmp_path):
    (tmp_path / "bad.lds").write_bytes(b"hello world")
    with pytest.raises(dataset.DatasetError, match="bad magic"):
        dataset.read([tmp_path / "bad.lds"])
    with pytest.raises(dataset.DatasetError, match="no such file"):
        dataset.read([tmp_path / "missing"])


def test_unknown_source_is_refused():
    with pytest.raises(dataset.DatasetError, match="unknown source"):
        _samples(2, 0, source="elsewhere")
