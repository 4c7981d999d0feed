"""Wire messages: round trips, and the one decoder's rejections, each counted by reason."""
from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from common import codec, wire
from common.wire.keys import Keys, check_name, parse_alive
from common.wire.messages import MESSAGES, Control, EvalResult, LabelledBatch, Metrics, StateBatch, Wanted, Weights


def states(n: int = 3, **changes) -> StateBatch:
    values = dict(rig="rig-0", seq=4, state_ids=np.arange(10, 10 + n), episode=7, steps=np.arange(n, dtype=np.int32),
                  waypoints=np.ones(n, np.int32), states=np.zeros((n, 6), np.float32), policy_version=2,
                  time=time.time(), urgent=False)
    values.update(changes)
    return StateBatch(**values)


def labels(n: int = 2, **changes) -> LabelledBatch:
    values = dict(rig="rig-0", seq=4, episode=7, worker="w0", teacher="mpc@0123456789", state_ids=np.arange(n), steps=np.arange(n, dtype=np.int32),
                  waypoints=np.zeros(n, np.int32), states=np.zeros((n, 6), np.float32), commands=np.zeros((n, 2), np.float32), solvers=("nmpc",) * n,
                  statuses=("ok",) * n, solve_ms=np.ones(n, np.float32), warm=np.zeros(n, bool), policy_version=1,
                  sent=1.0, time=2.0, urgent=False)
    values.update(changes)
    return LabelledBatch(**values)


def test_every_message_round_trips():
    samples = [
        states(),
        labels(),
        Weights(version=3, sha256="a" * 64, model=b"\x00" * 100, board="brio", samples=3000, time=1.0, train_s=4.5,
                loss=0.02),
        Metrics(role="actor", process="rig-0", lineage="rig-0", time=1.0, values={"actor/states_per_s": 80.5}, final=False),
        EvalResult(version=2, samples=2000, seeds=np.arange(3), distances=np.array([0.5, 1.0, 0.2]),
                   statuses=("fell", "goal", "timeout"), control_ms=0.05, time=1.0),
        Control(command="stop", role="*", time=1.0),
        Wanted(rig="rig-0", seqs=np.array([3, 7, 8]), time=1.0),
    ]
    assert {type(s) for s in samples} == set(MESSAGES)
    decoder = wire.Decoder()
    for message in samples:
        back = decoder.decode(wire.encode(message))
        assert type(back) is type(message)
        for name, value in vars(message).items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(getattr(back, name), value)
            else:
                assert getattr(back, name) == value, name
    assert decoder.rejected_total == 0


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"\x00\xff garbage", "malformed"),
        (codec.encode([1, 2, 3]), "malformed"),
        (codec.encode({"kind": "telemetry", "v": 1, "body": {}}), "unknown-kind"),
        (codec.encode({"kind": "states", "v": 2, "body": {}}), "version"),
        (wire.encode(labels()), "unexpected-kind"),
    ],
)
def test_bad_envelopes_are_rejected_by_reason(payload, reason):
    decoder = wire.Decoder(StateBatch)
    assert decoder.decode(payload, "labyrinth/r/states/rig-0") is None
    assert decoder.rejected == {reason: 1}


def _body(message) -> dict:
    return codec.decode(wire.encode(message))["body"]


@pytest.mark.parametrize(
    "change, reason, hint",
    [
        (lambda b: b.pop("episode"), "schema", "missing fields ['episode']"),
        (lambda b: b.update(extra=1), "schema", "unknown fields ['extra']"),
        (lambda b: b.update(seq="seven"), "schema", "seq must be an integer"),
        (lambda b: b.update(seq=-1), "schema", "outside"),
        (lambda b: b.update(states=np.zeros((3, 5), np.float32)), "schema", "expected ('n', 6)"),
        (lambda b: b.update(states=np.zeros((3, 6), np.float64)), "schema", "dtype <f4"),
        (lambda b: b.update(steps=np.zeros(4, np.int32)), "schema", "rows"),
        (lambda b: b.update(rig="a/b"), "schema", "does not match"),
        (lambda b: b.update(time=float("nan")), "non-finite", "time"),
        (lambda b: b.update(states=np.full((3, 6), np.inf, np.float32)), "non-finite", "states"),
    ],
)
def test_bad_fields_are_rejected_with_what_is_wrong(change, reason, hint, caplog):
    body = _body(states())
    change(body)
    decoder = wire.Decoder(StateBatch)
    with caplog.at_level(logging.WARNING):
        assert decoder.decode(codec.encode({"kind": "states", "v": 1, "body": body})) is None
    assert decoder.rejected == {reason: 1}
    assert hint in caplog.text


def test_weights_of_the_previous_schema_are_refused_saying_to_run_one_version(caplog):
    """Version 1 had no train_s and loss: a learner of an older build is refused by name, not half read."""
    old = _body(Weights(version=3, sha256="a" * 64, model=b"\x00", board="brio", samples=30, time=1.0))
    del old["train_s"], old["loss"]
    decoder = wire.Decoder(Weights, where="actor weights")
    with caplog.at_level(logging.WARNING):
        assert decoder.decode(codec.encode({"kind": "weights", "v": 1, "body": old})) is None
    assert decoder.rejected == {"version": 1}
    assert "weights schema version 1, this build speaks version 2; run the same labyrinth-dagger version" in caplog.text
    built = Weights(version=3, sha256="a" * 64, model=b"\x00", board="brio", samples=30, time=1.0)
    assert (built.train_s, built.loss) == (0.0, 0.0)  # callers that do not know them still build a message


def test_labels_may_be_nan_exactly_where_no_solver_answered():
    decoder = wire.Decoder(LabelledBatch)
    ok = labels(2, commands=np.array([[0.1, 0.2], [np.nan, np.nan]], np.float32), solvers=("nmpc", "none"))
    assert decoder.decode(wire.encode(ok)) is not None
    assert decoder.decode(wire.encode(labels(2, commands=np.full((2, 2), np.nan, np.float32)))) is None
    assert decoder.decode(wire.encode(labels(2, solvers=("nmpc", "none")))) is None
    assert decoder.decode(wire.encode(labels(2, solvers=("nmpc", "guess")))) is None
    assert decoder.rejected == {"schema": 3}


def test_a_rejection_is_logged_once_per_reason_and_counted_every_time(caplog):
    decoder = wire.Decoder(StateBatch)
    with caplog.at_level(logging.WARNING):
        for _ in range(5):
            decoder.decode(b"junk")
    assert decoder.rejected["malformed"] == 5
    assert caplog.text.count("rejected a payload") == 1


def test_encode_refuses_what_is_not_a_message():
    with pytest.raises(TypeError, match="not a message"):
        wire.encode({"kind": "states"})


def test_keys_live_under_the_run_and_refuse_unsafe_names():
    keys = Keys("run-1")
    assert keys.states("rig-0") == "labyrinth/run-1/states/rig-0"
    assert keys.all_labels == "labyrinth/run-1/labels/*"
    every = (keys.states("rig-0"), keys.all_states, keys.labels("rig-0"), keys.all_labels, keys.weights, keys.weights_latest,
             keys.eval, keys.metrics("actor", "rig-0"), keys.all_metrics, keys.control, keys.alive("actor", "rig-0"),
             keys.all_alive)
    assert all(k.startswith("labyrinth/run-1/") for k in every) and len(set(every)) == len(every)
    assert parse_alive(keys.alive("actor", "rig-0")) == ("actor", "rig-0")
    for bad in ("a/b", "x*", "", "has space", "q?"):
        with pytest.raises(ValueError, match="cannot be part of a key"):
            check_name(bad, "run id")
    with pytest.raises(ValueError):
        Keys("run/1")


@pytest.mark.parametrize("seqs, hint", [(np.array([3, -1]), "seqs must be >= 0"),
                                        (np.zeros(0, np.int64), "rows"),
                                        (np.arange(1025), "rows")])
def test_a_wanted_naming_no_batch_or_a_negative_one_or_too_many_is_refused(seqs, hint, caplog):
    body = _body(Wanted(rig="rig-0", seqs=np.array([1]), time=1.0))
    body["seqs"] = seqs
    decoder = wire.Decoder(Wanted)
    with caplog.at_level(logging.WARNING):
        assert decoder.decode(codec.encode({"kind": "wanted", "v": 1, "body": body})) is None
    assert decoder.rejected == {"schema": 1}
    assert hint in caplog.text
