"""What ``labyrinth dagger`` records of each published version comes from the Weights message of the run's own
learner: a payload on the weights key that is no valid Weights message is counted, not recorded, and so is a valid
one that is stale, whose bytes are not their checksum, that is no network of the run's board and architecture,
or that claims more samples than the learner's ledger holds (issue 32: forged weights ended a run)."""
from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest

from common.files import modelfile
from common import wire
from common.wire.keys import Keys
from common.wire.loopback import Loopback
from common.wire.messages import Weights
from deploy.online_run import DaggerOptions, OnlineRun
from learner.resume import Ledger
from tests.waiting import wait_until
from tests.common.wire.wire_samples import body, envelope


def network(version: int, samples: int, *, board: str = "brio", hidden=(1024, 1024), features: str = "path") -> bytes:
    arch = modelfile.Architecture(inputs=14 if features == "path" else 6, hidden=hidden, features=features)
    meta = modelfile.ModelMeta(board=board, dataset_size=samples, policy_version=version)
    policy = modelfile.random_policy(arch, np.zeros(arch.inputs), np.ones(arch.inputs), meta, np.random.default_rng(version))
    return modelfile.dumps(policy)


def weights(version: int, samples: int, at: float, model: bytes | None = None, **changes) -> Weights:
    model = network(version, samples) if model is None else model
    fields = dict(version=version, sha256=hashlib.sha256(model).hexdigest(), model=model, board="brio",
                  samples=samples, time=at, train_s=3.456, loss=0.0125)
    fields.update(changes)
    return Weights(**fields)


def watched(run: OnlineRun, keys: Keys, messages: list) -> tuple[list, int]:
    net = Loopback()
    with net.bus(keys, role="dagger", process="dagger") as bus, net.bus(keys, role="learner", process="l") as learner:
        bus.subscribe(keys.weights, wire.Decoder(Weights, where="dagger weights"), run._on_weights)  # as execute()
        publisher = learner.publisher(keys.weights)
        for message in messages:
            publisher.put(message) if isinstance(message, bytes) else learner.put(publisher, message)
        judged = len([m for m in messages if not isinstance(m, bytes)])
        wait_until(lambda: len(run.watch.weights) + sum(run.weights_refused.values()) >= judged,
                   "every weights message judged")
        rejected = bus.rejected
    run._jsonl.close()
    run._lock_file.close()
    return run.watch.weights, rejected


def test_a_versions_row_holds_the_figures_its_weights_message_carries(tmp_path):
    keys = Keys("watch")
    run = OnlineRun(DaggerOptions(run_dir=tmp_path, run_id=keys.run))
    real = weights(2, 2000, run.watch.started + 5.0)
    rows, rejected = watched(run, keys, [b"\xc1 garbage", envelope("weights", body("weights"), v=1), real])
    row = {"version": 2, "samples": 2000, "wall_s": 5.0, "train_s": 3.46, "loss": 0.0125}
    assert rows == [row]
    assert rejected == 2
    assert [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()] == [
        dict(row, type="weights")]


FORGERIES = {
    "stale": lambda at: weights(1, 1000, at),
    "again": lambda at: weights(2, 2000, at),
    "checksum": lambda at: weights(3, 3000, at, sha256="0" * 64),
    "board": lambda at: weights(3, 3000, at, model=network(3, 3000, board="test")),
    "architecture": lambda at: weights(3, 3000, at, model=network(3, 3000, hidden=(64, 64))),
    "inputs": lambda at: weights(3, 3000, at, model=network(3, 3000, features="estimate")),
    "claims": lambda at: weights(3, 424242, at, model=network(3, 3000)),
    "ledger": lambda at: weights(3, 9000, at, model=network(3, 9000)),
}


@pytest.mark.parametrize("kind", sorted(FORGERIES))
def test_forged_weights_are_not_increments(tmp_path, kind):
    keys = Keys("watch")
    ledger = Ledger(tmp_path / "data")  # the learner stored 3000 rows
    for seq in range(3):
        ledger.append("rig-0", seq, 1000)
    ledger.close()
    run = OnlineRun(DaggerOptions(run_dir=tmp_path, run_id=keys.run))
    at = run.watch.started + 5.0
    rows, _ = watched(run, keys, [weights(2, 2000, at), FORGERIES[kind](at)])
    assert [r["version"] for r in rows] == [2], f"a forged {kind} message was counted as an increment"
    assert sum(run.weights_refused.values()) == 1
    # the next real version still counts
    run2 = OnlineRun(DaggerOptions(run_dir=tmp_path, run_id=keys.run))
    rows, _ = watched(run2, keys, [weights(2, 2000, at), FORGERIES[kind](at), weights(3, 3000, at)])
    assert [r["version"] for r in rows] == [2, 3]


def test_the_summary_names_what_does_not_add_up():
    from deploy.online_run import reconcile
    from deploy.run_summary import Counts

    counts = Counts(states_sent=100, labelled=90, failed=2, dropped=8, undelivered=0, stored=92, expired=0)
    checked = dict(rows_in_shards=92, batches_lost=0, batches_stored_twice=0, states_stored_twice=0)
    assert reconcile(counts, checked) == []
    assert reconcile(dataclasses.replace(counts, stored=91), checked) == ["stored 91 != labelled 90 + failed 2 = 92",
                                                            "stored 91 != 92 rows in the shards"]
    assert reconcile(dataclasses.replace(counts, labelled=80), dict(checked, rows_in_shards=82))[0] == \
        "states_sent 100 != labelled 80 + failed 2 + dropped 8 + undelivered 0 = 90"
    assert reconcile(counts, dict(checked, batches_lost=1)) == [
        "batches_lost 1 (the ledger and the shards, batch by batch)"]
    assert reconcile(dataclasses.replace(counts, stored=50), checked, totals_hold=False) == []
    # states the actor wrote off that the ledger holds were late, not lost
    assert reconcile(dataclasses.replace(counts, expired=24), checked) == []
    assert reconcile(dataclasses.replace(counts, expired=24), dict(checked, batches_lost=3)) == [
        "batches_lost 3 (the ledger and the shards, batch by batch); the actor wrote off 24 states as lost in transit"]


def test_a_run_of_k_increments_ends_on_version_k_evaluated_not_on_the_newest():
    """With the learner ahead of the evaluator, versions K+1, K+2 ... come before version K's evaluation: the run
    ends when K's is in (or after the wait), not when the newest's is."""
    from deploy.online_run import increments_done

    rows = [{"version": v, "wall_s": 10.0 * v} for v in (1, 2, 3, 4)]
    assert not increments_done(rows[:2], {1: "e", 2: "e"}, 3, elapsed=100.0)  # only two published
    assert not increments_done(rows, {1: "e", 2: "e"}, 3, elapsed=40.0)  # v3 not evaluated yet, v4 newer
    assert increments_done(rows, {1: "e", 2: "e", 3: "e"}, 3, elapsed=40.0)  # v3's in; v4's need not be
    assert increments_done(rows, {1: "e"}, 3, elapsed=30.0 + 61.0)  # v3 waited for long enough
    assert not increments_done(rows, {1: "e"}, 3, elapsed=30.0 + 59.0)
