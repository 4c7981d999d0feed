import msgpack
import numpy as np
import pytest

from common import codec


def test_round_trip_keeps_dtype_shape_and_values():
    message = {"v": 1, "name": "x", "arrays": [np.arange(6, dtype=np.float32).reshape(2, 3), np.array([1, -2], np.int64)],
               "flag": np.array([True, False]), "empty": np.zeros((0, 6), np.float64), "raw": b"\x00\x01"}
    back = codec.decode(codec.encode(message))
    assert back["name"] == "x" and back["raw"] == b"\x00\x01"
    for a, b in zip(message["arrays"], back["arrays"]):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    assert back["empty"].shape == (0, 6)
    assert back["flag"].dtype == bool


def test_object_arrays_are_refused():
    with pytest.raises(TypeError, match="not encodable"):
        codec.encode({"a": np.array([object()], dtype=object)})


def test_malformed_payloads_are_refused():
    with pytest.raises(codec.CodecError):
        codec.decode(b"\xc1")  # a byte msgpack never uses
    body = msgpack.packb(["<f4", [4], b"\x00" * 8], use_bin_type=True)  # 4 floats need 16 bytes
    with pytest.raises(codec.CodecError, match="needs 16 bytes"):
        codec.decode(msgpack.packb(msgpack.ExtType(1, body)))
    body = msgpack.packb(["|O", [1], b"\x00" * 8], use_bin_type=True)
    with pytest.raises(codec.CodecError, match="not allowed"):
        codec.decode(msgpack.packb(msgpack.ExtType(1, body)))
    with pytest.raises(codec.CodecError, match="unknown msgpack extension"):
        codec.decode(msgpack.packb(msgpack.ExtType(9, b"")))
