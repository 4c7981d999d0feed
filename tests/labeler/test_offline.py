"""The chunked offline labelling loop: every state once, resumable after an interrupt, a torn write or a lost worker."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common import config, layout as layouts
from common.files import dataset
from labeler.config import offline
from labeler.dispatch import LocalBackend, WorkerLost
from labeler.offline.labeling import (DirectoryLock, OfflineConfig, OfflineError, _batch, check, label_states,
                             neighbour_order, pending_chunks)
from labeler.worker import LabelWorker, WorkerSpec
from tests.labeler.conftest import DT
from tests.offline_data import small_states

N, CHUNK = 24, 6


def offline_uncompiled():
    """The offline expert on CasADi's virtual machine: the same plans (tests/labeler/test_compiled.py), without the
    minutes a clean machine spends compiling it (the fast lane's first run on a fresh clone took 5.5 minutes)."""
    expert = offline()
    return replace(expert, nmpc=replace(expert.nmpc, compiled=False))


@pytest.fixture(scope="module")
def spec(test_board):
    return WorkerSpec(layout=layouts.to_dict(test_board), dt=DT, expert=config.to_dict(offline_uncompiled()))


@pytest.fixture(scope="module")
def workers(spec):
    return {"w0": LabelWorker(spec, name="w0"), "w1": LabelWorker(spec, name="w1")}


@pytest.fixture
def states(tmp_path, test_board):
    return small_states(tmp_path / "s.states", test_board, n=N)


class Interrupting(LocalBackend):
    """Ctrl-C after ``after`` calls have come back."""

    def __init__(self, workers, after):
        super().__init__(workers)
        self.after = after

    def wait(self, handles, timeout):
        if self.after == 0:
            raise KeyboardInterrupt
        self.after -= 1
        return super().wait(handles, timeout)


class Losing(LocalBackend):
    """The first call of worker ``w0`` dies with its worker (and is counted)."""

    def __init__(self, workers):
        super().__init__(workers)
        self.lost = 0

    def wait(self, handles, timeout):
        for handle in sorted(handles):
            if handle in self._calls and self._calls[handle][0] == "w0" and not self.lost:
                self._calls.pop(handle)
                self.lost += 1
                return [(handle, WorkerLost("the node went away"))]
        return super().wait(handles, timeout)


def _ids(out):
    return np.sort(dataset.read([out]).state_id)


def test_the_tour_visits_every_state_once_each_next_the_nearest():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(40, 6))
    order = neighbour_order(points, np.ones(6))
    assert order[0] == 0 and sorted(order) == list(range(40))
    visited = {0}
    for a, b in zip(order, order[1:]):
        rest = [i for i in range(40) if i not in visited]
        d = ((points[rest] - points[a]) ** 2).sum(axis=1)
        assert b == rest[int(np.argmin(d))]
        visited.add(b)


def test_a_chunk_goes_to_its_worker_in_tour_order_as_one_episode(states):
    ids = np.arange(6, 12)
    batch = _batch(states, ids, OfflineConfig(chunk=CHUNK))
    chosen, _ = states.take(ids)
    order = neighbour_order(chosen, OfflineConfig().order_scale)
    np.testing.assert_array_equal(batch.state_ids, ids[order])
    np.testing.assert_array_equal(batch.states, chosen[order])
    np.testing.assert_array_equal(batch.steps, np.arange(6))  # consecutive steps: each warm-starts from the one before
    assert batch.episode == 6 and batch.seq == 1 and not batch.urgent
    by_id = _batch(states, ids, OfflineConfig(chunk=CHUNK, order="ids"))
    np.testing.assert_array_equal(by_id.state_ids, ids)


def test_pending_chunks_are_aligned_blocks_of_what_is_not_done():
    done = np.zeros(10, bool)
    done[[0, 1, 2, 5]] = True
    chunks = pending_chunks(10, done, 4)
    assert [c.tolist() for c in chunks] == [[3], [4, 6, 7], [8, 9]]


def test_every_state_is_labelled_once_and_the_shards_keep_provenance(tmp_path, states, workers, spec):
    out = tmp_path / "labels"
    seen = []
    result = label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK), expert=spec.expert,
                          on_progress=seen.append)
    assert result.check.ok and result.check.samples == N
    assert result.progress.done == N and result.progress.resumed == 0
    assert [p.done for p in seen] == [0, 6, 12, 18, 24]  # reported as chunks complete
    samples = dataset.read([out])
    np.testing.assert_array_equal(np.sort(samples.state_id), np.arange(N))
    order = np.argsort(samples.state_id)
    np.testing.assert_array_equal(samples.states[order], states.records["state"])
    np.testing.assert_array_equal(samples.waypoint[order], states.records["waypoint"])
    assert set(samples.solver_names()) <= {"nmpc", "lmpc"} and samples.warm.sum() >= N - N // CHUNK
    assert np.all(samples.source == dataset.SOURCES.index("offline"))
    assert samples.teacher_counts() == {workers["w0"].expert.teacher: N}  # the offline expert names itself
    meta = dataset.headers([out])[0]["meta"]
    assert meta["states_digest"] == states.digest and meta["expert"]["warm_shift"] is False
    again = label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK))
    assert again.progress.resumed == N and again.progress.done == 0 and again.check.ok


def test_an_interrupted_run_resumes_with_nothing_lost_or_twice(tmp_path, states, workers):
    out = tmp_path / "labels"
    with pytest.raises(KeyboardInterrupt):
        label_states(states, Interrupting(workers, after=2), out, OfflineConfig(chunk=CHUNK, max_in_flight=1))
    assert len(_ids(out)) == 2 * CHUNK  # the chunks that came back are in the shards
    result = label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=4))  # another chunk size, too
    assert result.progress.resumed == 2 * CHUNK and result.progress.done == N - 2 * CHUNK
    np.testing.assert_array_equal(_ids(out), np.arange(N))
    assert result.check.ok


def test_a_torn_last_frame_is_cut_off_and_its_states_labelled_again(tmp_path, states, workers):
    out = tmp_path / "labels"
    label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK))
    shard = next(out.glob("*.lds"))
    data = shard.read_bytes()
    shard.write_bytes(data[:-50])  # the crash came in the middle of writing the last chunk
    torn = check(out, states)
    assert torn.missing == CHUNK
    result = label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK))
    assert result.progress.done == CHUNK and result.check.ok
    np.testing.assert_array_equal(_ids(out), np.arange(N))
    assert dataset.truncate_torn_tail(shard) == 0  # the torn bytes are gone, not just skipped by readers


def test_a_lost_worker_call_is_labelled_again_elsewhere_once(tmp_path, states, workers):
    out = tmp_path / "labels"
    backend = Losing(workers)
    result = label_states(states, backend, out, OfflineConfig(chunk=CHUNK))
    assert backend.lost == 1 and result.resubmitted == 1
    assert result.check.ok


def test_labels_of_another_states_file_are_not_mixed_in(tmp_path, states, workers, test_board):
    out = tmp_path / "labels"
    label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK))
    other = small_states(tmp_path / "other.states", test_board, n=N, start=0.6)
    with pytest.raises(OfflineError, match="holds labels of another states file"):
        label_states(other, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK))


def test_labels_of_an_expert_with_other_settings_are_not_mixed_in(tmp_path, states, workers, spec):
    out = tmp_path / "labels"
    with pytest.raises(KeyboardInterrupt):
        label_states(states, Interrupting(workers, after=1), out, OfflineConfig(chunk=CHUNK, max_in_flight=1),
                     expert=spec.expert)
    other = dict(spec.expert, nmpc=dict(spec.expert["nmpc"], horizon=spec.expert["nmpc"]["horizon"] + 10))
    with pytest.raises(OfflineError, match=r"other settings \(nmpc.horizon differ\).*same --expert-config"):
        label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK), expert=other)
    assert len(_ids(out)) == CHUNK  # nothing lost
    result = label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK), expert=spec.expert)
    assert result.progress.resumed == CHUNK and result.check.ok


def test_a_second_run_on_the_same_directory_is_refused(tmp_path, states, workers):
    out = tmp_path / "labels"
    with DirectoryLock(out):
        with pytest.raises(OfflineError, match="another `labyrinth label` is writing here"):
            label_states(states, LocalBackend(workers), out)


def test_the_check_counts_a_repeated_state(tmp_path, states, workers):
    out = tmp_path / "labels"
    label_states(states, LocalBackend(workers), out, OfflineConfig(chunk=CHUNK))
    samples = dataset.read([out])
    with dataset.ShardWriter(out, prefix="labels", meta=dataset.headers([out])[0]["meta"]) as w:
        w.append(samples.take(np.arange(2)))
    result = check(out, states)
    assert not result.ok and result.duplicates == 2 and result.missing == 0
    with pytest.raises(OfflineError, match="2 state ids appear more than once"):
        label_states(states, LocalBackend(workers), out)


@pytest.mark.parametrize("field, value", [("chunk", 0), ("chunk", 5000), ("order", "random"), ("order_scale", (1.0,))])
def test_bad_settings_are_refused(field, value):
    with pytest.raises(ValueError, match="offline"):
        OfflineConfig(**{field: value})


def test_the_offline_expert_never_rejects_a_solve_for_its_wall_time():
    # On a loaded machine a solve descheduled past the closed loop's 200 ms fell back to the LMPC:
    # offline, the labels must not depend on the load.
    expert = offline()
    assert expert.nmpc.time_limit_s >= 10 and expert.lmpc.time_limit_s >= 10
    assert expert.warm_shift is False and expert.nmpc.compiled
