"""Fuzzing the one validating decoder (common.wire.Decoder) with Hypothesis.

Whatever a subscriber is sent, ``decode`` returns a message or None, counts exactly one rejection when it
returns None, and never raises; and bad input of every sort (random bytes, every prefix of a valid frame,
msgpack of the wrong shape, NaN and inf, wrong versions, giant declared arrays, deep nesting, oversized parts)
is rejected. Run with ``-s`` to see how many inputs each message kind was tried with.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import tracemalloc
from collections import Counter, defaultdict

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common import codec, features, wire
from common.files import modelfile
from common.wire.messages import MAX_ROWS, MAX_WANTED, EvalResult, LabelledBatch, Metrics, StateBatch, Wanted, Weights
from common.wire.schema import Array, Numbers, Real
from tests.common.wire.wire_samples import BY_KIND, KINDS, bad_payloads, body, envelope, example, raw_array

FUZZ = settings(max_examples=100, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])

TRIED: Counter = Counter()
"""Inputs decoded, per message kind."""
REASONS: dict[str, Counter] = defaultdict(Counter)
"""Rejections, per message kind and reason."""
DECODERS = {kind: wire.Decoder(BY_KIND[kind], where=f"fuzz {kind}") for kind in KINDS}


@pytest.fixture(scope="module", autouse=True)
def tally():
    yield
    print(f"\nfuzzed the decoder with {sum(TRIED.values())} inputs, per kind: {dict(TRIED)}")
    for kind in KINDS:
        print(f"  {kind}: {dict(REASONS[kind])}")


def decode(kind: str, payload: bytes):
    """Decode with the subscriber of ``kind``: a message, or None with exactly one rejection counted."""
    decoder = DECODERS[kind]
    before = Counter(decoder.rejected)
    TRIED[kind] += 1
    message = decoder.decode(payload, f"fuzz/{kind}")
    counted = decoder.rejected - before
    assert sum(counted.values()) == (message is None), f"{counted} rejections counted for one payload"
    REASONS[kind].update(counted)
    return message, next(iter(counted), None)


def rejected(kind: str, payload: bytes, *reasons: str) -> str:
    message, reason = decode(kind, payload)
    assert message is None, f"accepted {message}"
    assert not reasons or reason in reasons, f"rejected as {reason}, expected {reasons}"
    return reason


kinds = pytest.mark.parametrize("kind", KINDS)
CODEC = ("malformed", "too-large", "too-deep")
"""How a value that is not even a valid array (or is too big) is rejected, wherever it sits."""

SAFE_DTYPES = ["<f4", "<f8", "<f2", "<i8", "<i4", "|i1", "<u2", "|u1", "|b1", "<U3", "|S2", ">f4"]
SCALARS = (st.none() | st.booleans() | st.integers(-(1 << 63), (1 << 64) - 1) | st.floats() | st.text(max_size=12)
           | st.binary(max_size=24)
           | hnp.arrays(st.sampled_from(SAFE_DTYPES), hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4))
           | st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=24))
           | st.builds(raw_array, st.text(max_size=6) | st.sampled_from(SAFE_DTYPES),
                       st.lists(st.integers(0, (1 << 64) - 1), max_size=4), st.binary(max_size=24)))
OBJECTS = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                       | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=16)
"""Anything msgpack can carry: scalars, arrays (true, or lying about themselves), lists and maps of them."""


def fields(kind: str) -> list[dataclasses.Field]:
    return list(dataclasses.fields(BY_KIND[kind]))


# -- garbage ---------------------------------------------------------------------------------------------------


@kinds
@FUZZ
@given(payload=st.binary(max_size=2048))
def test_random_bytes_are_rejected(kind, payload):
    rejected(kind, payload)


@kinds
def test_every_prefix_of_a_valid_frame_is_rejected(kind):
    payload = wire.encode(example(kind))
    assert decode(kind, payload)[0] is not None
    for end in range(len(payload)):
        rejected(kind, payload[:end], "malformed")


@kinds
@FUZZ
@given(data=st.data())
def test_a_valid_frame_with_bytes_changed_is_a_message_or_one_rejection(kind, data):
    payload = bytearray(wire.encode(example(kind)))
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(payload) - 1))
        edit = data.draw(st.sampled_from(["set", "insert", "delete"]))
        if edit == "set":
            payload[at] = data.draw(st.integers(0, 255))
        elif edit == "insert":
            payload[at:at] = data.draw(st.binary(min_size=1, max_size=8))
        else:
            del payload[at:at + data.draw(st.integers(1, 8))]
    message, _ = decode(kind, bytes(payload))
    assert message is None or type(message) is BY_KIND[kind]


# -- valid msgpack, wrong shape ----------------------------------------------------------------------------------


@kinds
@FUZZ
@given(obj=OBJECTS)
def test_any_msgpack_object_is_rejected(kind, obj):
    rejected(kind, codec.encode(obj))


@kinds
@FUZZ
@given(kind_value=st.sampled_from(KINDS) | OBJECTS, v=OBJECTS, payload_body=OBJECTS)
def test_an_envelope_of_anything_is_rejected(kind, kind_value, v, payload_body):
    rejected(kind, envelope(kind_value, payload_body, v))


@kinds
@FUZZ
@given(data=st.data())
def test_a_field_replaced_by_anything_is_a_message_or_one_rejection(kind, data):
    spoilt = body(kind)
    name = data.draw(st.sampled_from([f.name for f in fields(kind)]))
    spoilt[name] = data.draw(OBJECTS)
    decode(kind, envelope(kind, spoilt))


@kinds
@FUZZ
@given(data=st.data())
def test_fields_missing_or_extra_are_rejected(kind, data):
    spoilt = body(kind)
    for name in data.draw(st.sets(st.sampled_from(sorted(spoilt)), min_size=1)):
        del spoilt[name]
    unknown = st.text(max_size=8).filter(lambda name: name not in BY_KIND[kind].__dataclass_fields__)
    spoilt.update(data.draw(st.dictionaries(unknown, OBJECTS, max_size=3)))
    rejected(kind, envelope(kind, spoilt), "schema", *CODEC)


@kinds
@FUZZ
@given(v=OBJECTS)
def test_wrong_schema_versions_are_rejected(kind, v):
    assume(not (type(v) is int and v == BY_KIND[kind].VERSION))
    rejected(kind, envelope(kind, body(kind), v), "version", *CODEC)


# -- non-finite numbers ------------------------------------------------------------------------------------------


def _float_fields(kind: str) -> list[str]:
    out = []
    for f in fields(kind):
        spec = f.metadata["spec"]
        if isinstance(spec, (Real, Numbers)) or (isinstance(spec, Array) and np.dtype(spec.dtype).kind == "f"):
            out.append(f.name)
    return out


NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf]) | st.integers(1, (1 << 52) - 1).map(
    lambda bits: float(np.array([0xFFF0_0000_0000_0000 | bits], np.uint64).view(np.float64)[0]))
"""NaN and infinities, and NaNs with a payload (of either sign)."""


@kinds
@FUZZ
@given(data=st.data(), bad=NON_FINITE)
def test_nan_and_inf_anywhere_are_rejected(kind, data, bad):
    spoilt = body(kind)
    name = data.draw(st.sampled_from(_float_fields(kind)))
    value = spoilt[name]
    if isinstance(value, np.ndarray):
        flat = value.reshape(-1)  # into a finite element: labels are NaN where no solver answered
        flat[data.draw(st.sampled_from(np.flatnonzero(np.isfinite(flat)).tolist()))] = bad
    elif isinstance(value, dict):
        value[data.draw(st.sampled_from(sorted(value)) | st.text(max_size=20))] = bad
    else:
        spoilt[name] = bad
    # labels carry NaN commands where no solver answered: there, NaN in one command of a row is a schema error
    rejected(kind, envelope(kind, spoilt), "non-finite", *(("schema",) if kind == LabelledBatch.KIND else ()))


def test_float32_nan_payloads_in_states_are_rejected():
    spoilt = body(StateBatch.KIND)
    spoilt["states"].view(np.uint32)[0, 0] = 0x7FC0_0001  # a NaN with a payload
    rejected(StateBatch.KIND, envelope(StateBatch.KIND, spoilt), "non-finite")


# -- huge, deep and wide -----------------------------------------------------------------------------------------

HUGE_SHAPES = st.lists(st.integers(0, (1 << 64) - 1), min_size=1, max_size=6).filter(lambda s: math.prod(s) > 1 << 20)


@kinds
@FUZZ
@given(data=st.data(), dtype=st.sampled_from(SAFE_DTYPES), shape=HUGE_SHAPES, raw=st.binary(max_size=64))
def test_arrays_declaring_a_huge_shape_are_rejected_unallocated(kind, data, dtype, shape, raw):
    spoilt = body(kind)
    arrays = [f.name for f in fields(kind) if isinstance(f.metadata["spec"], Array)]
    spoilt[data.draw(st.sampled_from(arrays or sorted(spoilt)))] = raw_array(dtype, shape, raw)
    rejected(kind, envelope(kind, spoilt), "too-large")


@kinds
@FUZZ
@given(data=st.data(), dtype=st.sampled_from(SAFE_DTYPES),
       shape=st.lists(st.integers(0, 40), max_size=3), raw=st.binary(max_size=256))
def test_arrays_whose_bytes_disagree_with_dtype_and_shape_are_rejected(kind, data, dtype, shape, raw):
    size = math.prod(shape) * np.dtype(dtype).itemsize
    if size == len(raw):
        raw += b"\x00"
    spoilt = body(kind)
    spoilt[data.draw(st.sampled_from(sorted(spoilt)))] = raw_array(dtype, shape, raw)
    rejected(kind, envelope(kind, spoilt), "malformed")


@kinds
@FUZZ
@given(data=st.data(), levels=st.integers(3, 2000), as_map=st.booleans())
def test_deep_nesting_is_rejected(kind, data, levels, as_map):
    nested = (b"\x81\xa1a" if as_map else b"\x91") * levels + b"\x90"  # msgpack itself packs only ~500 levels
    sentinel = b"nested lists or maps go here"
    spoilt = body(kind)
    spoilt[data.draw(st.sampled_from(sorted(spoilt)))] = sentinel
    payload = envelope(kind, spoilt).replace(msgpack.packb(sentinel), nested)
    rejected(kind, payload, "too-deep")


@kinds
def test_each_bound_is_counted_by_its_reason(kind):
    for name, (payload, reason) in bad_payloads(kind, DECODERS[kind].max_bytes[kind]).items():
        assert rejected(kind, payload) == reason, name


def test_a_payload_over_its_own_kinds_bound_is_refused_where_weights_are_taken_too():
    decoder = wire.Decoder(where="fuzz all")  # takes weights: 129 MiB before unpacking, then each kind's own bound
    payload = envelope("states", {**body("states"), "time": b"\x00" * wire.MAX_PAYLOAD_BYTES["states"]})
    assert decoder.decode(payload) is None and decoder.rejected == {"too-large": 1}


# -- legitimate messages still pass ------------------------------------------------------------------------------


def _largest(kind: str):
    """The largest message of ``kind`` the pipeline sends: MAX_ROWS rows, names at their longest."""
    n, name = MAX_ROWS, "r" * 64
    rows = dict(state_ids=np.arange(n), steps=np.zeros(n, np.int32), waypoints=np.zeros(n, np.int32),
                states=np.zeros((n, 6), np.float32))
    if kind == StateBatch.KIND:
        return example(kind, rig=name, **rows)
    if kind == LabelledBatch.KIND:
        return example(kind, rig=name, worker=name, commands=np.zeros((n, 2), np.float32), solvers=("nmpc",) * n,
                       statuses=("x" * 512,) * n, solve_ms=np.zeros(n, np.float32), warm=np.zeros(n, bool), **rows)
    if kind == Weights.KIND:
        arch = modelfile.Architecture(inputs=features.dim(features.PATH), features=features.PATH)  # 2 x 1024
        policy = modelfile.random_policy(arch, np.zeros(arch.inputs, np.float32), np.ones(arch.inputs, np.float32),
                                         modelfile.ModelMeta(board="brio", dataset_size=0), np.random.default_rng(0))
        model = modelfile.dumps(policy)
        return example(kind, model=model, sha256=hashlib.sha256(model).hexdigest())
    if kind == Metrics.KIND:
        values = {f"labeler/worker/{name}/m{i:04d}": 1.5 for i in range(4096)}  # a fleet of 512 rigs: 4 figures each
        return example(kind, role=name, process=name, values=values)
    if kind == EvalResult.KIND:
        return example(kind, seeds=np.arange(1000), distances=np.zeros(1000), statuses=("timeout",) * 1000)
    if kind == Wanted.KIND:
        return example(kind, rig=name, seqs=np.arange(MAX_WANTED) + 2**40)
    return example(kind, role=name)


@kinds
def test_the_largest_legitimate_message_of_each_kind_decodes_well_within_its_bounds(kind):
    payload = wire.encode(_largest(kind))
    assert len(payload) * 3 < wire.MAX_PAYLOAD_BYTES[kind]
    message, _ = decode(kind, payload)
    assert type(message) is BY_KIND[kind]


# -- memory ------------------------------------------------------------------------------------------------------


def _nested_empty_lists(size: int) -> bytes:
    """About ``size`` bytes of lists of 127 empty lists: each byte would be a list object of 56 bytes."""
    inner = b"\xdc\x00\x7f" + b"\x90" * 127
    n = size // len(inner)
    return b"\xdc" + n.to_bytes(2, "big") + inner * n


def _over_the_size_bound() -> bytes:
    """8 MiB for a subscriber of states (1 MiB at most): unpacked, it would be an 8 MiB bytes object."""
    return envelope("states", {**body("states"), "time": b"\x00" * (8 << 20)})


@pytest.mark.parametrize("what, payload, allowed", [
    ("an array of 2^80 doubles",
     lambda: envelope("states", {**body("states"), "states": raw_array("<f8", [1 << 40] * 2, b"")}), 1 << 20),
    ("bytes declared 4 GB", lambda: b"\x83\xa4kind\xc6\xff\xff\xff\xff", 1 << 20),
    ("a list declared 4 G items", lambda: b"\x83\xa4kind\xdd\xff\xff\xff\xff", 1 << 20),
    ("a map declared 4 G entries", lambda: b"\x83\xa4kind\xdf\xff\xff\xff\xff", 1 << 20),
    ("8 MiB, over the size bound", _over_the_size_bound, 1 << 20),
    ("1 MiB of empty lists", lambda: _nested_empty_lists(1 << 20), 3 << 20),  # walked once (a copy), never built
])
def test_what_a_payload_declares_is_not_allocated(what, payload, allowed):
    payload = payload()
    decoder = wire.Decoder(StateBatch, where="fuzz memory")
    decoder.decode(b"\x00")  # warm up (the first rejection logs)
    tracemalloc.start()
    try:
        assert decoder.decode(payload) is None
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert decoder.rejected_total == 2
    assert peak < allowed, f"{what}: decoding a {len(payload)}-byte payload allocated {peak} bytes"
