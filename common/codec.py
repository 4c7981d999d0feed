"""The one binary codec: msgpack, with numpy arrays as dtype + shape + bytes.

Every payload that leaves a process (dataset shards, wire messages) goes
through :func:`encode` and :func:`decode`. Arrays travel as a msgpack
extension holding ``[dtype, shape, bytes]``; only plain numeric, boolean and
fixed-width string dtypes are accepted, so decoding never runs code (no
pickle, no object arrays), and an array is a view of the payload's bytes,
never allocated from its declared shape.

A decoder of untrusted payloads (:mod:`common.wire`) passes :class:`Limits`.
Before msgpack builds anything, the payload's size is checked, then its
structure is walked without building it (lists and maps: their lengths, how
deep they nest, how many objects there are in all), and msgpack refuses any
string, bytes or array longer than the limits while it builds; so what a
payload can make a decoder allocate is a small multiple of its own size.
"""
from __future__ import annotations

import functools
import math
import re
import sys
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 1
"""Version of the encoding itself; payload schemas carry their own versions."""

_ARRAY_EXT = 1
_SAFE_KINDS = frozenset("biufSU")  # bool, int, uint, float, bytes, unicode
_DTYPE = re.compile(r"[<>|=][biufSU][0-9]{1,6}")
"""How :func:`encode` writes a safe dtype (``numpy.dtype.str``: ``<f4``, ``|b1``, ``<U12``)."""
_MAX_NDIM = 32


class CodecError(ValueError):
    """A payload that is not valid msgpack, holds an array that cannot be decoded safely, or exceeds a limit."""

    def __init__(self, detail: str, reason: str = "malformed"):
        super().__init__(detail)
        self.reason = reason
        """Short category for counting: ``malformed``, ``too-large`` or ``too-deep``."""


@dataclass(frozen=True)
class Limits:
    """The most :func:`decode` accepts of an untrusted payload."""

    max_bytes: int
    """Bytes of the whole payload; also of each bytes value and each array's bytes."""
    max_str: int = 1 << 16
    """Bytes of one string."""
    max_items: int = 1 << 16
    """Items of one list, or entries of one map."""
    max_objects: int = 1 << 16
    """Objects in the whole payload (every list, map, key and value)."""
    max_depth: int = 8
    """Nesting of lists and maps (a payload that is one flat list has depth 1)."""
    max_elements: int = 1 << 24
    """Elements of one array (the product of its shape)."""


_ARRAY_BODY = Limits(max_bytes=sys.maxsize, max_items=_MAX_NDIM, max_objects=_MAX_NDIM + 4, max_depth=2)
"""An array extension is ``[dtype, [sizes...], bytes]``."""


def encode(obj: Any) -> bytes:
    """Bytes for ``obj``: dicts, lists, str, numbers, bytes and numpy arrays, nested."""
    return msgpack.packb(obj, default=_pack_array, use_bin_type=True)


def decode(data: bytes, limits: Limits | None = None) -> Any:
    """The object :func:`encode` produced; arrays come back as read-only numpy arrays.

    With ``limits``, a payload beyond any of them raises :class:`CodecError` (reason ``too-large`` or
    ``too-deep``) before the part that is over is allocated.
    """
    options: dict = {}
    if limits is not None:
        _check_structure(data, limits)
        options = dict(max_str_len=limits.max_str, max_bin_len=limits.max_bytes, max_ext_len=limits.max_bytes)
    try:
        return msgpack.unpackb(data, ext_hook=functools.partial(_unpack_array, limits=limits), raw=False,
                               strict_map_key=True, **options)
    except CodecError:
        raise
    except msgpack.StackError:
        raise CodecError("lists and maps nested deeper than msgpack's own limit", "too-deep") from None
    except (msgpack.ExtraData, msgpack.FormatError, ValueError, TypeError) as exc:
        # msgpack says "N exceeds max_str_len(M)" (and so on) of a declared length over a limit
        reason = "too-large" if "exceeds max_" in str(exc) else "malformed"
        raise CodecError(f"not a valid msgpack payload ({exc})", reason) from None


def _check_structure(data: bytes, limits: Limits) -> None:
    """Walk the lists and maps of ``data`` without building anything (strings, bytes and arrays are skipped)."""
    if len(data) > limits.max_bytes:
        raise CodecError(f"payload of {len(data)} bytes exceeds the bound of {limits.max_bytes}", "too-large")
    unpacker = msgpack.Unpacker(max_buffer_size=max(len(data), 1))
    unpacker.feed(data)
    unread = [1]  # objects still to read in each open list or map, the payload itself first
    objects = 0
    try:
        while unread:
            if not unread[-1]:
                unread.pop()
                continue
            unread[-1] -= 1
            objects += 1
            if objects > limits.max_objects:
                raise CodecError(f"payload holds more than {limits.max_objects} objects", "too-large")
            head = data[unpacker.tell()] if unpacker.tell() < len(data) else None
            if head is not None and (0x90 <= head <= 0x9F or head in (0xDC, 0xDD)):
                items, pairs = unpacker.read_array_header(), 1
            elif head is not None and (0x80 <= head <= 0x8F or head in (0xDE, 0xDF)):
                items, pairs = unpacker.read_map_header(), 2
            else:
                unpacker.skip()
                continue
            if items > limits.max_items:
                raise CodecError(f"a list or map of {items} items, over the bound of {limits.max_items}", "too-large")
            if len(unread) > limits.max_depth:
                raise CodecError(f"lists and maps nested deeper than {limits.max_depth} levels", "too-deep")
            unread.append(pairs * items)
    except CodecError:
        raise
    except (msgpack.UnpackException, ValueError) as exc:
        raise CodecError(f"not a valid msgpack payload ({type(exc).__name__}: {exc})") from None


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


def _unpack_array(code: int, body: bytes, limits: Limits | None) -> np.ndarray:
    if code != _ARRAY_EXT:
        raise CodecError(f"unknown msgpack extension type {code}; this build knows only arrays ({_ARRAY_EXT})")
    try:
        _check_structure(body, _ARRAY_BODY)
        dtype_str, shape, raw = msgpack.unpackb(body, raw=False)
    except Exception as exc:  # noqa: BLE001 - any failure here means a malformed array
        raise CodecError(f"malformed array extension ({exc})") from None
    if not isinstance(dtype_str, str) or not _DTYPE.fullmatch(dtype_str):
        raise CodecError(f"array dtype {str(dtype_str)[:40]!r} is not allowed (only numeric and fixed-width strings)")
    try:
        dtype = np.dtype(dtype_str)
    except TypeError:
        raise CodecError(f"array dtype {dtype_str!r} is not a numpy dtype") from None
    if dtype.kind not in _SAFE_KINDS or dtype.itemsize == 0:
        raise CodecError(f"array dtype {dtype} is not allowed (only numeric and fixed-width strings)")
    if not (isinstance(shape, list) and all(type(s) is int and s >= 0 for s in shape) and isinstance(raw, bytes)):
        raise CodecError(f"malformed array extension (shape must be at most {_MAX_NDIM} sizes >= 0, data bytes)")
    elements = math.prod(shape)
    if limits is not None and elements > limits.max_elements:
        raise CodecError(f"array of shape {tuple(shape)} has {elements} elements, over the bound of "
                         f"{limits.max_elements}", "too-large")
    if elements * dtype.itemsize != len(raw):
        raise CodecError(f"array of dtype {dtype} and shape {tuple(shape)} needs {elements * dtype.itemsize} bytes, "
                         f"payload has {len(raw)}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape)
