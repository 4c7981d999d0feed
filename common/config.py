"""Frozen-dataclass configs: defaults, then a JSON file, then command-line overrides.

Nested dataclasses map to nested JSON objects. Unknown keys and values of the
wrong type are refused with a message naming the key and the accepted fields.
Each field carries a doc line (the string literal under it), which
:func:`field_docs` reads, so that flags generated from the fields can show it.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import math
import textwrap
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override does not fit the config's fields."""


def from_dict(cls: type[T], raw: dict, where: str = "config") -> T:
    """Build ``cls`` from a (possibly partial) dict over its defaults."""
    return merge(cls(), raw, where)


def merge(config: T, raw: dict, where: str = "config") -> T:
    """A copy of ``config`` with the values in ``raw`` (nested dicts for nested configs)."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a JSON object, got {type(raw).__name__}")
    fields = {f.name: f for f in dataclasses.fields(config)}
    hints = typing.get_type_hints(type(config))
    changes: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in fields:
            raise ConfigError(f"{where}: unknown key {key!r}; known keys are {sorted(fields)}")
        changes[key] = _field_value(getattr(config, key), value, hints.get(key, type(getattr(config, key))),
                                    f"{where}.{key}")
    try:
        return dataclasses.replace(config, **changes)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def build(cls: type[T], raw: dict, where: str = "config") -> T:
    """Build ``cls`` from ``raw`` where some fields have no default (a command's whole options, handed in a file):
    each field without a default must be in ``raw``; the others take their defaults when left out."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a JSON object, got {type(raw).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; known keys are {sorted(fields)}")
    required = [name for name, f in fields.items()
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [name for name in required if name not in raw]
    if missing:
        raise ConfigError(f"{where}: missing key {missing[0]!r} (every one of {required} must be given)")
    hints = typing.get_type_hints(cls)
    values = {key: _field_value(None, value, hints[key], f"{where}.{key}") for key, value in raw.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _field_value(current: Any, value: Any, kind: Any, where: str) -> Any:
    """``value`` from JSON for a field typed ``kind`` whose value is now ``current``: a nested config is merged
    over ``current`` (or built, where there is none), anything else coerced to ``kind``."""
    if dataclasses.is_dataclass(current):
        return merge(current, value, where)
    nested = _config_class(kind)
    if nested is not None and value is not None:
        return build(nested, value, where)
    return _coerce(value, kind, where)


def _config_class(kind: Any) -> type | None:
    """The dataclass a field typed ``kind`` holds (``X`` or ``X | None``), or None."""
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        return kind
    rest = [a for a in typing.get_args(kind) if a is not type(None)]
    if len(rest) == 1 and isinstance(rest[0], type) and dataclasses.is_dataclass(rest[0]):
        return rest[0]
    return None


def load(cls: type[T], path: str | Path | None, base: T | None = None) -> T:
    """``base`` (default: the defaults of ``cls``), overridden by the JSON file at ``path`` if given."""
    base = cls() if base is None else base
    if path is None:
        return base
    return merge(base, read_json(path), str(path))


def read_json(path: str | Path, what: str = "config") -> Any:
    """The JSON in the file at ``path``; what keeps it from being read is a :class:`ConfigError` naming the file (as
    ``what``: the flag that gave it, say)."""
    path = Path(path)
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{what} {path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {path}: is a directory; pass a JSON file") from None
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot read the file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{what} {path}: not a text file (byte {exc.start} is not UTF-8); pass a JSON file of config fields"
        ) from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{what} {path}: invalid JSON at line {exc.lineno} ({exc.msg})") from None


def to_dict(config: Any) -> dict:
    """The config as plain JSON-able data."""
    return dataclasses.asdict(config)


@functools.lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """The doc line of each field of the dataclass ``cls`` (the string literal under it), by name.

    Fields inherited from dataclass bases keep their base's doc unless redefined. Fields
    without one are left out; a doc string over several lines is joined into one.
    """
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is not cls and dataclasses.is_dataclass(klass):
            docs.update(field_docs(klass))
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # no source (e.g. a class built at run time)
        return docs
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _coerce(value: Any, kind: Any, where: str) -> Any:
    args = typing.get_args(kind)
    if type(None) in args:  # ``X | None``: null, or an X
        if value is None:
            return None
        rest = tuple(a for a in args if a is not type(None))
        kind = rest[0] if len(rest) == 1 else kind
    if typing.get_origin(kind) is tuple:  # ``tuple[X, ...]`` or ``tuple[X, Y]``: a JSON list
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        items = typing.get_args(kind)
        kinds = [items[0]] * len(value) if len(items) == 2 and items[1] is Ellipsis else list(items)
        if len(kinds) != len(value):
            raise ConfigError(f"{where}: expected a list of {len(kinds)} values, got {value!r}")
        return tuple(_coerce(v, k, f"{where}[{i}]") for i, (v, k) in enumerate(zip(value, kinds)))
    if kind in (float, "float"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if kind in (int, "int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if kind in (bool, "bool"):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if kind in (str, "str") and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return value
