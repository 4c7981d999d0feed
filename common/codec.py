"""The one binary codec: msgpack, with numpy arrays as dtype + shape + bytes.

Every payload that leaves a process (dataset shards now, wire messages later)
goes through :func:`encode` and :func:`decode`. Arrays travel as a msgpack
extension holding ``[dtype, shape, bytes]``; only plain numeric, boolean and
fixed-width string dtypes are accepted, so decoding never runs code (no
pickle, no object arrays).
"""
from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 1
"""Version of the encoding itself; payload schemas carry their own versions."""

_ARRAY_EXT = 1
_SAFE_KINDS = frozenset("biufSU")  # bool, int, uint, float, bytes, unicode


class CodecError(ValueError):
    """A payload that is not valid msgpack or holds an array that cannot be decoded safely."""


def encode(obj: Any) -> bytes:
    """Bytes for ``obj``: dicts, lists, str, numbers, bytes and numpy arrays, nested."""
    return msgpack.packb(obj, default=_pack_array, use_bin_type=True)


def decode(data: bytes) -> Any:
    """The object :func:`encode` produced; arrays come back as read-only numpy arrays."""
    try:
        return msgpack.unpackb(data, ext_hook=_unpack_array, raw=False, strict_map_key=True)
    except CodecError:
        raise
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError, TypeError) as exc:
        raise CodecError(f"not a valid msgpack payload ({exc})") from None


def _pack_array(obj: Any) -> msgpack.ExtType:
    if isinstance(obj, np.generic):
        obj = np.asarray(obj)
    if not isinstance(obj, np.ndarray):
        raise TypeError(f"codec: cannot encode {type(obj).__name__}; use dicts, lists, numbers, str, bytes or arrays")
    if obj.dtype.kind not in _SAFE_KINDS:
        raise TypeError(f"codec: arrays of dtype {obj.dtype} are not encodable; use a numeric or fixed-width string dtype")
    array = np.ascontiguousarray(obj)
    body = msgpack.packb([array.dtype.str, list(array.shape), array.tobytes()], use_bin_type=True)
    return msgpack.ExtType(_ARRAY_EXT, body)


def _unpack_array(code: int, body: bytes) -> np.ndarray:
    if code != _ARRAY_EXT:
        raise CodecError(f"unknown msgpack extension type {code}; this build knows only arrays ({_ARRAY_EXT})")
    try:
        dtype_str, shape, raw = msgpack.unpackb(body, raw=False)
        dtype = np.dtype(dtype_str)
    except Exception as exc:  # noqa: BLE001 - any failure here means a malformed array
        raise CodecError(f"malformed array extension ({exc})") from None
    if dtype.kind not in _SAFE_KINDS:
        raise CodecError(f"array dtype {dtype} is not allowed (only numeric and fixed-width strings)")
    shape = tuple(int(s) for s in shape)
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if expected != len(raw):
        raise CodecError(f"array of dtype {dtype} and shape {shape} needs {expected} bytes, payload has {len(raw)}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape)
