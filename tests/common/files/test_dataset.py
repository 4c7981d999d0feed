import logging

import numpy as np
import pytest

from common.files import dataset
from common.files.dataset import Samples, ShardWriter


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
    assert "torn tail (an interrupted write" in caplog.text and "about 10 samples lost" in caplog.text


def _frame_offsets(data: bytes) -> list[int]:
    offsets, at = [], len(dataset.MAGIC)
    while at < len(data):
        offsets.append(at)
        length, _ = dataset._FRAME.unpack_from(data, at)
        at += dataset._FRAME.size + length
    return offsets


def test_a_frame_damaged_in_a_closed_shard_is_skipped_alone_and_counted(tmp_path, caplog):
    with ShardWriter(tmp_path) as w:
        for episode in range(4):
            w.append(_samples(10 + episode, episode))
    shard = w.paths[0]
    data = bytearray(shard.read_bytes())
    second = _frame_offsets(bytes(data))[2]  # header, episode 0, episode 1, ...
    data[second + 40] ^= 0xFF  # one flipped bit pattern inside episode 1's payload
    shard.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING):
        back = dataset.read([tmp_path])
    assert sorted(set(back.episode)) == [0, 2, 3] and len(back) == 10 + 12 + 13  # the frames after it are kept
    assert "corrupt frame (checksum mismatch with frames after it" in caplog.text
    assert "torn tail" not in caplog.text
    assert "about 11 samples lost" in caplog.text


def test_a_malformed_frame_is_skipped_alone(tmp_path, caplog):
    from common import codec

    good = _samples(5, 1).to_columns()
    bad = dict(good, step=np.array(["a"] * 5))
    header = {"schema": dataset.SCHEMA, "version": 2, "created": 0.0, "meta": {}}
    (tmp_path / "shard-000000.lds").write_bytes(dataset.MAGIC + b"".join(
        dataset._frame(codec.encode(x)) for x in (header, good, bad, good)))
    with caplog.at_level(logging.WARNING):
        back = dataset.read([tmp_path])
    assert len(back) == 10
    assert "frame 2 is malformed (samples frame: column step holds <U1, expected int32)" in caplog.text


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
    assert "torn tail" in caplog.text and "shard-000002" in caplog.text and "about 5 samples lost" in caplog.text


def test_not_a_shard_is_refused(tmp_path):
    (tmp_path / "bad.lds").write_bytes(b"hello world")
    with pytest.raises(dataset.DatasetError, match="bad magic"):
        dataset.read([tmp_path / "bad.lds"])
    with pytest.raises(dataset.DatasetError, match="no such file"):
        dataset.read([tmp_path / "missing"])


def test_unknown_source_is_refused():
    with pytest.raises(dataset.DatasetError, match="unknown source"):
        _samples(2, 0, source="elsewhere")


def test_per_row_provenance_round_trips(tmp_path):
    states = np.arange(18, dtype=float).reshape(3, 6)
    commands = np.array([[0.1, 0.2], [0.3, 0.4], [np.nan, np.nan]])
    rows = Samples.build(states, commands, episode=7, step=np.arange(3), source="online",
                         solver=["nmpc", "lmpc", "none"], status=["ok", "nmpc warm: Maximum_Iterations_Exceeded", "both failed"],
                         solve_ms=np.array([8.0, 30.5, 61.0]), warm=np.array([True, True, False]),
                         policy_version=2, state_id=np.array([10, 11, 12]))
    with ShardWriter(tmp_path) as w:
        w.append(rows)
    back = dataset.read([tmp_path])
    assert list(back.solver_names()) == ["nmpc", "lmpc", "none"]
    assert back.statuses[back.status[1]] == "nmpc warm: Maximum_Iterations_Exceeded"
    np.testing.assert_allclose(back.solve_ms, [8.0, 30.5, 61.0])
    assert list(back.warm) == [True, True, False] and list(back.state_id) == [10, 11, 12]
    assert list(back.trainable) == [True, True, False]  # the unlabelled state is kept, never trained on
    assert np.isnan(back.commands[2]).all()


def test_a_version_1_shard_still_reads(tmp_path):
    from common import codec

    v1 = {"states": np.zeros((2, 6), np.float32), "commands": np.ones((2, 2), np.float32),
          "episode": np.zeros(2, np.int64), "step": np.arange(2, dtype=np.int32),
          "policy_version": np.full(2, -1, np.int32), "source": np.zeros(2, np.uint8),
          "solver": np.zeros(2, np.uint8), "solvers": ["baseline"]}
    header = {"schema": dataset.SCHEMA, "version": 1, "created": 0.0, "meta": {}}
    (tmp_path / "shard-000000.lds").write_bytes(
        dataset.MAGIC + dataset._frame(codec.encode(header)) + dataset._frame(codec.encode(v1)))
    back = dataset.read([tmp_path])
    assert len(back) == 2 and list(back.solver_names()) == ["baseline", "baseline"]
    assert [back.statuses[k] for k in back.status] == ["unknown", "unknown"] and np.isnan(back.solve_ms).all()


def test_each_row_names_its_teacher_through_concat_and_shards_and_a_version_2_shard_reads_unknown(tmp_path):
    from common import codec

    nominal = Samples.build(np.zeros((2, 6)), np.ones((2, 2)), episode=1, step=np.arange(2), source="online",
                            solver="nmpc", teacher="mpc@0123456789")
    privileged = Samples.build(np.zeros((3, 6)), np.ones((3, 2)), episode=2, step=np.arange(3), source="online",
                               solver="nmpc", teacher="mpc-privileged@0123456789")
    with ShardWriter(tmp_path / "new") as w:
        w.append(dataset.concat([nominal, privileged]))
    back = dataset.read([tmp_path / "new"])
    assert [back.teachers[k] for k in back.teacher] == ["mpc@0123456789"] * 2 + ["mpc-privileged@0123456789"] * 3
    v2 = {k: v for k, v in nominal.to_columns().items() if k not in ("teacher", "teachers")}
    header = {"schema": dataset.SCHEMA, "version": 2, "created": 0.0, "meta": {}}
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "shard-000000.lds").write_bytes(
        dataset.MAGIC + dataset._frame(codec.encode(header)) + dataset._frame(codec.encode(v2)))
    summary = dataset.summary([tmp_path / "new", tmp_path / "old"])
    assert summary["teachers"] == {"mpc@0123456789": 2, "mpc-privileged@0123456789": 3, "unknown": 2}


def test_a_frame_with_a_wrong_column_dtype_is_a_dataset_error():
    columns = _samples(3, 1).to_columns()
    columns["step"] = np.array(["a", "b", "c"])
    with pytest.raises(dataset.DatasetError, match="column step holds <U1, expected int32"):
        Samples.from_columns(columns)


def test_episode_ids_of_two_runs_never_collide_and_keep_the_seed():
    a = [dataset.episode_id("run-a", seed) for seed in range(100)]
    b = [dataset.episode_id("run-b", seed) for seed in range(100)]
    assert not set(a) & set(b)
    assert [dataset.episode_seed(e) for e in a] == list(range(100))
    with pytest.raises(ValueError, match="seed"):
        dataset.episode_id("run-a", -1)


def test_a_fleets_rigs_share_state_ids_but_not_states_and_a_repeat_is_counted(tmp_path):
    """Each rig of a fleet numbers its states from 0; the summary names a state by (episode, state id), so two rigs'
    state 0 are two states, and the same episode's state 0 stored twice is one repeat."""
    def rows(episode: int, ids) -> Samples:
        n = len(ids)
        return Samples.build(np.zeros((n, 6)), np.zeros((n, 2)), episode=episode, step=np.arange(n), source="online",
                             solver="nmpc", policy_version=0, state_id=np.asarray(ids))
    with ShardWriter(tmp_path) as w:
        w.append(rows(101, [0, 1, 2]))  # rig 0's episode
        w.append(rows(202, [0, 1, 2]))  # rig 1's episode, the same ids
        w.append(rows(202, [2]))        # rig 1's state 2 again
    info = dataset.summary([tmp_path])
    assert info["samples"] == 7 and info["unique_states"] == 6 and info["repeated_state_ids"] == 1
