"""Encoding messages for the wire, and the one validating decoder every subscriber uses.

A payload is msgpack ``{"kind": KIND, "v": VERSION, "body": {...}}`` through
:mod:`common.codec` (arrays as dtype + shape + bytes; nothing is unpickled or
executed). :class:`Decoder` turns a payload back into a message or rejects it:
malformed msgpack, an unknown kind, a kind this subscriber does not take, a
schema version it does not know, a missing or mistyped field, a wrong shape or
dtype, a non-finite number. Each rejection is counted by reason, logged once
per reason, and the subscriber carries on with the next payload.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
from collections import Counter
from typing import Any

from common import codec
from common.messages import MESSAGES
from common.schema import SchemaError, check_body

log = logging.getLogger(__name__)

_BY_KIND = {m.KIND: m for m in MESSAGES}


def encode(message: Any) -> bytes:
    """The payload for a message of :mod:`common.messages`."""
    cls = type(message)
    if _BY_KIND.get(getattr(cls, "KIND", None)) is not cls:
        raise TypeError(f"wire: {cls.__name__} is not a message of common.messages")
    body = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)}
    for name, value in body.items():
        if isinstance(value, tuple):
            body[name] = list(value)
    return codec.encode({"kind": cls.KIND, "v": cls.VERSION, "body": body})


class Decoder:
    """Decodes and validates the payloads of one subscriber (of the given message types)."""

    def __init__(self, *accepts: type, where: str = "subscriber"):
        self.accepts = {m.KIND: m for m in (accepts or MESSAGES)}
        self.where = where
        self.rejected: Counter = Counter()
        """Rejections by reason: malformed, unknown-kind, unexpected-kind, version, schema, non-finite."""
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
        try:
            raw = codec.decode(bytes(payload))
        except codec.CodecError as exc:
            raise _Reject("malformed", f"not a labyrinth message ({exc})") from None
        if not isinstance(raw, dict) or set(raw) != {"kind", "v", "body"}:
            raise _Reject("malformed", "not a labyrinth message (expected a map with kind, v and body)")
        kind = raw["kind"]
        cls = _BY_KIND.get(kind) if isinstance(kind, str) else None
        if cls is None:
            raise _Reject("unknown-kind", f"unknown message kind {kind!r}; known kinds are {sorted(_BY_KIND)}")
        if kind not in self.accepts:
            raise _Reject("unexpected-kind", f"a {kind!r} message where {sorted(self.accepts)} are expected")
        if raw["v"] != cls.VERSION:
            raise _Reject(
                "version",
                f"{kind} schema version {raw['v']!r}, this build speaks version {cls.VERSION}; "
                "run the same labyrinth-dagger version on every machine",
            )
        sizes = {"n:range": cls.ROWS} if hasattr(cls, "ROWS") else {}
        message = cls(**check_body(cls, raw["body"], sizes))
        validate = getattr(message, "validate", None)
        if validate is not None:
            try:
                validate()
            except ValueError as exc:
                raise _Reject("schema", f"{kind}: {exc}") from None
        return message

    def _reject(self, reason: str, detail: str, key: str) -> None:
        with self._lock:
            self.rejected[reason] += 1
            first = self.rejected[reason] == 1
        if first:
            log.warning("%s: rejected a payload on %s (%s): %s; further rejections of this kind are counted, not logged",
                        self.where, key or "?", reason, detail)


class _Reject(Exception):
    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
