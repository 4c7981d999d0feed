"""Wire payloads for the decoder's tests: one valid message of each kind, and bad payloads of each sort."""
from __future__ import annotations

import hashlib

import msgpack
import numpy as np

from common import codec, wire
from common.wire.messages import MESSAGES, Control, EvalResult, LabelledBatch, Metrics, StateBatch, Wanted, Weights

N = 3
"""Rows of the examples."""
KINDS = [m.KIND for m in MESSAGES]
BY_KIND = {m.KIND: m for m in MESSAGES}


def example(kind: str, **changes):
    """A small valid message of ``kind`` (fields overridden by ``changes``)."""
    n = N
    values = {
        StateBatch.KIND: dict(rig="rig-x", seq=4, state_ids=np.arange(10, 10 + n), episode=7,
                              steps=np.arange(n, dtype=np.int32), waypoints=np.ones(n, np.int32),
                              states=np.linspace(-0.1, 0.1, 6 * n, dtype=np.float32).reshape(n, 6), policy_version=2,
                              time=1.0e9, urgent=False),
        LabelledBatch.KIND: dict(rig="rig-x", seq=4, episode=7, worker="w0", teacher="mpc@0123456789", state_ids=np.arange(n),
                                 steps=np.arange(n, dtype=np.int32), waypoints=np.zeros(n, np.int32),
                                 states=np.zeros((n, 6), np.float32),
                                 commands=np.array([[0.1, 0.2]] * (n - 1) + [[np.nan, np.nan]], np.float32),
                                 solvers=("nmpc",) * (n - 1) + ("none",), statuses=("ok",) * (n - 1) + ("failed",),
                                 solve_ms=np.ones(n, np.float32), warm=np.zeros(n, bool), policy_version=1, sent=1.0,
                                 time=2.0, urgent=False),
        Weights.KIND: dict(version=3, sha256=hashlib.sha256(b"\x01" * 64).hexdigest(), model=b"\x01" * 64,
                           board="brio", samples=3000, time=1.0, train_s=2.5, loss=0.01),
        Metrics.KIND: dict(role="actor", process="rig-x", lineage="rig-x", time=1.0, values={"actor/states_per_s": 80.5, "gaps": 0},
                           final=False),
        EvalResult.KIND: dict(version=2, samples=2000, seeds=np.arange(n), distances=np.linspace(0.2, 1.0, n),
                              statuses=("fell", "goal", "timeout")[:n], control_ms=0.05, time=1.0),
        Control.KIND: dict(command="stop", role="*", time=1.0),
        Wanted.KIND: dict(rig="rig-x", seqs=np.arange(5, 5 + n), time=1.0),
    }[kind]
    values.update(changes)
    return BY_KIND[kind](**values)


def body(kind: str) -> dict:
    """The msgpack body of :func:`example` as a plain dict, arrays writable, ready to be spoilt."""
    decoded = codec.decode(wire.encode(example(kind)))["body"]
    return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in decoded.items()}


OWN_VERSION = object()
"""The version of the envelope's kind (1 for a kind that does not exist)."""


def envelope(kind, body, v=OWN_VERSION) -> bytes:
    """A payload of ``body`` under the envelope ``kind`` and version ``v``, whatever they are."""
    if v is OWN_VERSION:
        v = BY_KIND[kind].VERSION if isinstance(kind, str) and kind in BY_KIND else 1
    return codec.encode({"kind": kind, "v": v, "body": body})


def raw_array(dtype: str, shape: list, data: bytes) -> msgpack.ExtType:
    """An array extension that says what the caller wants, true or not."""
    return msgpack.ExtType(1, msgpack.packb([dtype, shape, data], use_bin_type=True))


def deep(levels: int) -> list:
    """A list nested ``levels`` deep."""
    value: list = []
    for _ in range(levels - 1):
        value = [value]
    return value


def bad_payloads(kind: str, max_bytes: int) -> dict[str, tuple[bytes, str]]:
    """Bad payloads of each sort, by name, with the reason the decoder of a subscriber of ``kind`` (taking at most
    ``max_bytes``) must count."""
    valid = wire.encode(example(kind))
    version = BY_KIND[kind].VERSION
    other = KINDS[(KINDS.index(kind) + 1) % len(KINDS)]
    spoilt = body(kind)
    payloads = {
        "random bytes": (b"\xc1" + bytes(np.random.default_rng(0).integers(0, 256, 300, dtype=np.uint8)), "malformed"),
        "truncated": (valid[: len(valid) // 2], "malformed"),
        "not a map": (codec.encode([1, 2, 3]), "malformed"),
        "unknown kind": (envelope("telemetry", spoilt), "unknown-kind"),
        "another kind": (wire.encode(example(other)), "unexpected-kind"),
        "a later version": (envelope(kind, spoilt, v=version + 1), "version"),
        "an earlier version": (envelope(kind, spoilt, v=version - 1), "version"),
        "version '1'": (envelope(kind, spoilt, v="1"), "version"),
        "version [1, 1]": (envelope(kind, spoilt, v=np.ones(2, np.int64)), "version"),
        "unknown field": (envelope(kind, {**spoilt, "extra": 1}), "schema"),
        "nan time": (envelope(kind, {**spoilt, "time": float("nan")}), "non-finite"),
        "huge array": (envelope(kind, {**spoilt, "time": raw_array("<f8", [1 << 40] * 2, b"")}), "too-large"),
        "deep": (envelope(kind, {**spoilt, "time": deep(50)}), "too-deep"),
        "many objects": (envelope(kind, {**spoilt, "time": [[0] * 4000] * 5}), "too-large"),
        "long string": (envelope(kind, {**spoilt, "time": "x" * 70_000}), "too-large"),
        "bytes declared 4 GB": (b"\x83\xa4kind\xc6\xff\xff\xff\xff", "malformed"),
        "list declared 4 G items": (b"\x83\xa4kind\xdd\xff\xff\xff\xff", "too-large"),
    }
    if max_bytes < 1 << 25:  # a weights subscriber takes 129 MiB; too much to send in a test
        payloads["over the size bound"] = (envelope(kind, {**spoilt, "time": b"\x00" * max_bytes}), "too-large")
    return payloads
