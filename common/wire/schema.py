"""Field specifications for wire messages, and the checks a decoder runs on them.

A wire message (:mod:`common.wire.messages`) is a frozen dataclass whose fields
carry one :class:`Spec` each in their metadata::

    @dataclass(frozen=True)
    class StateBatch:
        KIND: ClassVar[str] = "states"
        VERSION: ClassVar[int] = 1
        seq: int = integer(minimum=0)
        states: np.ndarray = array(np.float32, ("n", 6))

A spec turns a decoded msgpack value into the field's value or raises
:class:`SchemaError` saying which field is wrong and why. Array shapes may
name a symbol (``"n"``): every field that names it must agree on its size.

A change to a message's fields is a new ``VERSION``: a decoder refuses a
payload of any other version (``version``, saying to run one build
everywhere), since a body must hold exactly the fields of its class. New
fields go last, with a ``default`` so that the code that builds messages
keeps building them.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class SchemaError(ValueError):
    """A message body that does not fit its schema."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
        """Short category for counting: ``schema`` or ``non-finite``."""


@dataclass(frozen=True)
class Spec:
    """How one field is checked."""

    def check(self, name: str, value: Any, sizes: dict) -> Any:
        raise NotImplementedError


@dataclass(frozen=True)
class Integer(Spec):
    minimum: int | None = None
    maximum: int | None = None

    def check(self, name, value, sizes):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SchemaError("schema", f"field {name} must be an integer, got {type(value).__name__}")
        if (self.minimum is not None and value < self.minimum) or (self.maximum is not None and value > self.maximum):
            raise SchemaError("schema", f"field {name} = {value} is outside [{self.minimum}, {self.maximum}]")
        return value


@dataclass(frozen=True)
class Real(Spec):
    minimum: float | None = None
    maximum: float | None = None

    def check(self, name, value, sizes):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SchemaError("schema", f"field {name} must be a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise SchemaError("non-finite", f"field {name} is {value}; only finite numbers are accepted")
        if (self.minimum is not None and value < self.minimum) or (self.maximum is not None and value > self.maximum):
            raise SchemaError("schema", f"field {name} = {value} is outside [{self.minimum}, {self.maximum}]")
        return value


@dataclass(frozen=True)
class Flag(Spec):
    def check(self, name, value, sizes):
        if not isinstance(value, bool):
            raise SchemaError("schema", f"field {name} must be true or false, got {type(value).__name__}")
        return value


@dataclass(frozen=True)
class Text(Spec):
    pattern: str | None = None
    choices: tuple[str, ...] | None = None
    max_length: int = 4096

    def check(self, name, value, sizes):
        if not isinstance(value, str) or len(value) > self.max_length:
            raise SchemaError("schema", f"field {name} must be a string of at most {self.max_length} characters")
        if self.choices is not None and value not in self.choices:
            raise SchemaError("schema", f"field {name} = {value!r} is not one of {self.choices}")
        if self.pattern is not None and not re.fullmatch(self.pattern, value):
            raise SchemaError("schema", f"field {name} = {value!r} does not match {self.pattern}")
        return value


@dataclass(frozen=True)
class Blob(Spec):
    max_bytes: int = 1 << 26

    def check(self, name, value, sizes):
        if not isinstance(value, bytes) or len(value) > self.max_bytes:
            raise SchemaError("schema", f"field {name} must be bytes, at most {self.max_bytes}")
        return value


@dataclass(frozen=True)
class TextList(Spec):
    """A list of strings, one per row (``length`` a size symbol) or of any length."""

    length: str | None = None
    choices: tuple[str, ...] | None = None
    max_length: int = 512

    def check(self, name, value, sizes):
        if not isinstance(value, list) or not all(isinstance(v, str) and len(v) <= self.max_length for v in value):
            raise SchemaError("schema", f"field {name} must be a list of strings")
        if self.length is not None:
            _bind(sizes, self.length, len(value), name)
        if self.choices is not None:
            bad = sorted(set(value) - set(self.choices))
            if bad:
                raise SchemaError("schema", f"field {name} holds {bad}, not among {self.choices}")
        return tuple(value)


@dataclass(frozen=True)
class Numbers(Spec):
    """A map from names to finite numbers (metrics)."""

    max_items: int = 4096
    """A fleet of 512 rigs reports 5 figures each besides its own few dozen (512 refused a fleet of 130 rigs'
    reports: the run's summary then held its counts of a minute before)."""

    def check(self, name, value, sizes):
        if not isinstance(value, dict) or len(value) > self.max_items:
            raise SchemaError("schema", f"field {name} must be a map of at most {self.max_items} names to numbers")
        out = {}
        for key, number in value.items():
            if not isinstance(key, str) or isinstance(number, bool) or not isinstance(number, (int, float)):
                raise SchemaError("schema", f"field {name}[{key!r}] must map a name to a number")
            if not math.isfinite(number):
                raise SchemaError("non-finite", f"field {name}[{key!r}] is {number}; only finite numbers are accepted")
            out[key] = number
        return out


@dataclass(frozen=True)
class Array(Spec):
    """A numpy array of one dtype and shape (ints or size symbols); finite unless ``allow_nan``."""

    dtype: str
    shape: tuple
    allow_nan: bool = False

    def check(self, name, value, sizes):
        if not isinstance(value, np.ndarray):
            raise SchemaError("schema", f"field {name} must be an array, got {type(value).__name__}")
        if value.dtype != np.dtype(self.dtype):
            raise SchemaError("schema", f"field {name} must have dtype {self.dtype}, got {value.dtype}")
        if value.ndim != len(self.shape):
            raise SchemaError("schema", f"field {name} must have {len(self.shape)} dimensions, got shape {value.shape}")
        for dim, want in zip(value.shape, self.shape):
            if isinstance(want, str):
                _bind(sizes, want, dim, name)
            elif dim != want:
                raise SchemaError("schema", f"field {name} has shape {value.shape}, expected {self.shape}")
        if value.dtype.kind == "f" and not self.allow_nan and not np.all(np.isfinite(value)):
            raise SchemaError("non-finite", f"field {name} holds non-finite numbers")
        return value


def _bind(sizes: dict, symbol: str, size: int, name: str) -> None:
    low, high = sizes.get(f"{symbol}:range", (0, 1 << 20))
    if symbol in sizes and sizes[symbol] != size:
        raise SchemaError("schema", f"field {name} has {size} rows, other fields have {sizes[symbol]}")
    if not low <= size <= high:
        raise SchemaError("schema", f"field {name} has {size} rows, expected {low} to {high}")
    sizes[symbol] = size


def spec(s: Spec, doc: str = "", *, default: Any = dataclasses.MISSING):
    """A dataclass field checked by ``s`` (``doc`` is its one-line meaning), optionally with a ``default`` for
    those who build the message (the wire always carries every field)."""
    return field(default=default, metadata={"spec": s, "doc": doc})


def integer(minimum: int | None = None, maximum: int | None = None, doc: str = ""):
    return spec(Integer(minimum, maximum), doc)


def real(minimum: float | None = None, maximum: float | None = None, doc: str = "", *,
         default: Any = dataclasses.MISSING):
    return spec(Real(minimum, maximum), doc, default=default)


def flag(doc: str = ""):
    return spec(Flag(), doc)


def text(pattern: str | None = None, choices: tuple[str, ...] | None = None, doc: str = ""):
    return spec(Text(pattern, choices), doc)


def array(dtype, shape: tuple, *, allow_nan: bool = False, doc: str = ""):
    return spec(Array(np.dtype(dtype).str, tuple(shape), allow_nan), doc)


def check_body(cls: type, body: Any, sizes: dict | None = None) -> dict:
    """The field values of ``cls`` from a decoded body, each checked by its spec."""
    if not isinstance(body, dict):
        raise SchemaError("schema", f"{cls.__name__} body must be a map, got {type(body).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    missing = sorted(set(fields) - set(body))
    extra = sorted(set(body) - set(fields))
    if missing or extra:
        raise SchemaError("schema", f"{cls.__name__} body: missing fields {missing}, unknown fields {extra}")
    sizes = dict(sizes or {})
    return {name: f.metadata["spec"].check(name, body[name], sizes) for name, f in fields.items()}
