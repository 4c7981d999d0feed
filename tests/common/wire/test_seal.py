"""The run's seal (common.wire.seal): only payloads its own processes sealed reach a service of a sealed run.

The outsider here is a plain Zenoh session that packs its msgpack by hand (the ``msgpack`` package alone, not the
project's wire code), as an attacker on the machine would; a second run with the same id is a bus with another key.
"""
from __future__ import annotations

import hashlib
import os
import stat
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from common import wire
from common.wire.keys import Keys
from common.wire.messages import Control, Weights
from common.wire.seal import RunKeyError, RunSeal, SealError, open_plain, unverified
from common.wire.transport import Bus, TransportConfig, TransportError, open_session
from tests.waiting import wait_until


def test_a_sealed_payload_opens_only_with_its_key_and_on_its_key():
    seal, other = RunSeal.generate(), RunSeal.generate()
    sealed = seal.seal("labyrinth/r/weights", b"payload")
    assert seal.open("labyrinth/r/weights", sealed) == b"payload"
    assert unverified(sealed) == b"payload"
    for opener, key, payload, reason in [
        (other, "labyrinth/r/weights", sealed, "forged"),                        # another run's key
        (seal, "labyrinth/r/control", sealed, "forged"),                         # replayed onto another key
        (seal, "labyrinth/r/weights", sealed[:-1] + b"X", "forged"),             # changed on the way
        (seal, "labyrinth/r/weights", b"\x83\xa4kind", "unsealed"),             # plain msgpack
    ]:
        with pytest.raises(SealError) as caught:
            opener.open(key, payload)
        assert caught.value.reason == reason
    with pytest.raises(SealError, match="--run-key") as caught:
        open_plain(sealed)
    assert caught.value.reason == "sealed"


def test_the_key_file_is_the_owners_alone_and_a_broken_one_says_how_to_fix_it(tmp_path):
    seal = RunSeal.generate()
    path = seal.save(tmp_path / "run.key")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert RunSeal.load(path).fingerprint == seal.fingerprint
    (tmp_path / "bad.key").write_text("not hex\n")
    with pytest.raises(RunKeyError, match="not a hex secret"):
        RunSeal.load(tmp_path / "bad.key")
    with pytest.raises(RunKeyError, match="copy RUN_DIR/run.key"):
        RunSeal.load(tmp_path / "missing.key")


def _plain_weights_payload(version: int) -> bytes:
    """A well-formed Weights message packed by hand: msgpack of {kind, v, body}, nothing of the project's."""
    model = b"\x00" * 64
    body = {"version": version, "sha256": hashlib.sha256(model).hexdigest(), "model": model, "board": "brio",
            "samples": 424242, "time": time.time(), "train_s": 0.0, "loss": 0.0}
    return msgpack.packb({"kind": "weights", "v": Weights.VERSION, "body": body}, use_bin_type=True)


def test_a_sealed_run_takes_its_own_messages_and_refuses_the_outsiders_and_the_second_runs(router, tmp_path):
    keys = Keys("sealed")
    seal = RunSeal.generate()
    key_file = seal.save(tmp_path / "run.key")
    intruder_key = RunSeal.generate().save(tmp_path / "intruder.key")
    got: list = []
    decoder = wire.Decoder(Weights, Control, where="test")
    with Bus.open(TransportConfig(connect=(router,), run_key=str(key_file)), keys, role="actor", process="a") as actor, \
            Bus.open(TransportConfig(connect=(router,), run_key=str(key_file)), keys, role="learner", process="l") as learner, \
            Bus.open(TransportConfig(connect=(router,), run_key=str(intruder_key)), keys, role="dagger", process="d2") as second:
        actor.subscribe(keys.weights, decoder, got.append)
        actor.subscribe(keys.control, decoder, got.append)
        outsider = open_session(TransportConfig(connect=(router,)))
        try:
            publisher = learner.publisher(keys.weights)
            wait_until(lambda: publisher.matching_status.matching, "the actor's subscription")
            outsider.put(keys.weights, _plain_weights_payload(99))                       # unsealed: refused
            second.put(second.publisher(keys.control), Control(command="stop", role="*", time=time.time()))  # forged
            outsider.put(keys.control, seal.seal(keys.weights, _plain_weights_payload(98)))  # replayed onto control
            model = b"\x01" * 64
            learner.put(publisher, Weights(version=1, sha256=hashlib.sha256(model).hexdigest(), model=model,
                                           board="brio", samples=1, time=time.time()))
            wait_until(lambda: got and decoder.rejected_total >= 3, "the genuine weights and three refusals")
        finally:
            outsider.close()
    assert [type(m).__name__ for m in got] == ["Weights"] and got[0].version == 1
    assert dict(decoder.rejected) == {"unsealed": 1, "forged": 2}


def test_a_process_without_the_key_refuses_sealed_payloads_and_says_where_the_key_is(router, tmp_path):
    keys = Keys("sealed2")
    key_file = RunSeal.generate().save(tmp_path / "run.key")
    got: list = []
    decoder = wire.Decoder(Control, where="test")
    with Bus.open(TransportConfig(connect=(router,)), keys, role="actor", process="a") as plain, \
            Bus.open(TransportConfig(connect=(router,), run_key=str(key_file)), keys, role="dagger", process="d") as dagger:
        plain.subscribe(keys.control, decoder, got.append)
        control = dagger.publisher(keys.control)
        wait_until(lambda: control.matching_status.matching, "the subscription")
        dagger.put(control, Control(command="stop", role="*", time=time.time()))
        wait_until(lambda: decoder.rejected_total == 1, "the refusal")
    assert got == [] and dict(decoder.rejected) == {"sealed": 1}


def test_a_second_process_of_the_same_name_in_a_run_is_refused(router):
    keys = Keys("names")
    with Bus.open(TransportConfig(connect=(router,)), keys, role="actor", process="rig-0"):
        with pytest.raises(TransportError, match="the actor rig-0 is already live"):
            Bus.open(TransportConfig(connect=(router,)), keys, role="actor", process="rig-0")
        Bus.open(TransportConfig(connect=(router,)), keys, role="actor", process="rig-1").close()
