"""Encoding messages for the wire, and the one validating decoder every subscriber uses.

A payload is msgpack ``{"kind": KIND, "v": VERSION, "body": {...}}`` through
:mod:`common.codec` (arrays as dtype + shape + bytes; nothing is unpickled or
executed). :class:`Decoder` turns a payload back into a message or rejects it:
malformed msgpack, an unknown kind, a kind this subscriber does not take, a
schema version it does not know, a missing or mistyped field, a wrong shape or
dtype, a non-finite number, or a payload over its bounds: larger than
:data:`MAX_PAYLOAD_BYTES` of the kinds it takes, or with a string, list, map,
array or nesting beyond :data:`LIMITS` (both checked before msgpack allocates
what the payload declares). Each rejection is counted by reason, logged once
per reason, and the subscriber carries on with the next payload; nothing it is
sent makes ``decode`` raise.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
from collections import Counter
from typing import Any

from common import codec
from common.wire.messages import MESSAGES, Control, EvalResult, LabelledBatch, Metrics, StateBatch, Wanted, Weights
from common.wire.schema import SchemaError, check_body

log = logging.getLogger(__name__)

_BY_KIND = {m.KIND: m for m in MESSAGES}
_MODEL_BYTES = Weights.__dataclass_fields__["model"].metadata["spec"].max_bytes

MAX_PAYLOAD_BYTES: dict[str, int] = {
    StateBatch.KIND: 1 << 20,
    LabelledBatch.KIND: 1 << 24,
    Weights.KIND: _MODEL_BYTES + (1 << 20),
    Metrics.KIND: 1 << 21,  # a fleet of 512 rigs: 4 figures each
    EvalResult.KIND: 1 << 20,
    Control.KIND: 1 << 16,
    Wanted.KIND: 1 << 16,  # 1024 numbers: 8 kB
}
"""The largest payload of each kind (bytes). A decoder refuses a payload over the largest bound of the kinds it
takes before unpacking it, and one over its own kind's bound once unpacked. Each is several times the largest
legitimate message: 4096 rows of states are 0.17 MB, of labels 0.27 MB (2.4 MB with 512-character statuses), a
2 x 1024 network's weights 4.3 MB; weights are bounded by their model field's own bound (Weights.model) plus 1 MiB."""

LIMITS = codec.Limits(max_bytes=max(MAX_PAYLOAD_BYTES.values()), max_str=1 << 16, max_items=1 << 13,
                      max_objects=1 << 14, max_depth=4, max_elements=1 << 20)
"""The bounds on the parts of a payload (``max_bytes`` is each decoder's own), each at least twice what a message
holds: three levels of nesting (envelope, body, a list or map field), 4096 (common.wire.messages.MAX_ROWS) items per
list and 512 per map, about 8,300 objects in all (4096 rows of labels), strings of 4096 characters, arrays of
4096 x 6 elements."""
_DETAIL_CHARS = 400


def encode(message: Any) -> bytes:
    """The payload for a message of :mod:`common.wire.messages`."""
    cls = type(message)
    if _BY_KIND.get(getattr(cls, "KIND", None)) is not cls:
        raise TypeError(f"wire: {cls.__name__} is not a message of common.wire.messages")
    body = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)}
    for name, value in body.items():
        if isinstance(value, tuple):
            body[name] = list(value)
    return codec.encode({"kind": cls.KIND, "v": cls.VERSION, "body": body})


class Decoder:
    """Decodes and validates the payloads of one subscriber (of the given message types)."""

    def __init__(self, *accepts: type, where: str = "subscriber", max_bytes: int | None = None):
        self.accepts = {m.KIND: m for m in (accepts or MESSAGES)}
        self.where = where
        self.max_bytes = {kind: max_bytes or MAX_PAYLOAD_BYTES[kind] for kind in self.accepts}
        """The largest payload of each kind it takes (``max_bytes`` for all of them, or MAX_PAYLOAD_BYTES)."""
        self.limits = dataclasses.replace(LIMITS, max_bytes=max(self.max_bytes.values()))
        self.rejected: Counter = Counter()
        """Rejections by reason: malformed, too-large, too-deep, unknown-kind, unexpected-kind, version, schema,
        non-finite, and the seal's unsealed, forged and sealed (:mod:`common.wire.seal`)."""
        self._lock = threading.Lock()

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def decode(self, payload: bytes, key: str = "") -> Any | None:
        """The message, or None after counting and (once per reason) logging why it was rejected."""
        try:
            return self._decode(payload)
        except _Reject as exc:
            self._reject(exc.reason, str(exc), key)
        except SchemaError as exc:
            self._reject(exc.reason, str(exc), key)
        return None

    def _decode(self, payload: bytes) -> Any:
        payload = bytes(payload)
        try:
            raw = codec.decode(payload, self.limits)
        except codec.CodecError as exc:
            raise _Reject(exc.reason, f"not a labyrinth message ({exc})") from None
        if not isinstance(raw, dict) or set(raw) != {"kind", "v", "body"}:
            raise _Reject("malformed", "not a labyrinth message (expected a map with kind, v and body)")
        kind = raw["kind"]
        cls = _BY_KIND.get(kind) if isinstance(kind, str) else None
        if cls is None:
            raise _Reject("unknown-kind", f"unknown message kind {kind!r}; known kinds are {sorted(_BY_KIND)}")
        if kind not in self.accepts:
            raise _Reject("unexpected-kind", f"a {kind!r} message where {sorted(self.accepts)} are expected")
        version = raw["v"]
        if type(version) is not int or version != cls.VERSION:
            raise _Reject(
                "version",
                f"{kind} schema version {version!r}, this build speaks version {cls.VERSION}; "
                "run the same labyrinth-dagger version on every machine",
            )
        if len(payload) > self.max_bytes[kind]:
            raise _Reject("too-large", f"a {kind} payload of {len(payload)} bytes, over its bound of "
                                       f"{self.max_bytes[kind]} (common.wire.MAX_PAYLOAD_BYTES)")
        sizes = {"n:range": cls.ROWS} if hasattr(cls, "ROWS") else {}
        message = cls(**check_body(cls, raw["body"], sizes))
        validate = getattr(message, "validate", None)
        if validate is not None:
            try:
                validate()
            except ValueError as exc:
                raise _Reject("schema", f"{kind}: {exc}") from None
        return message

    def reject(self, reason: str, detail: str, key: str = "") -> None:
        """Count (and, once per reason, log) a payload refused before decoding (the bus's seal refused it)."""
        self._reject(reason, detail, key)

    def _reject(self, reason: str, detail: str, key: str) -> None:
        with self._lock:
            self.rejected[reason] += 1
            first = self.rejected[reason] == 1
        if first:
            if len(detail) > _DETAIL_CHARS:
                detail = detail[:_DETAIL_CHARS] + "..."
            log.warning("%s: rejected a payload on %s (%s): %s; further rejections of this kind are counted, not logged",
                        self.where, key or "?", reason, detail)


class _Reject(Exception):
    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
