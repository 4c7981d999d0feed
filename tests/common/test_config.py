"""Frozen-dataclass configs: defaults, then a JSON file, then overrides; anything else refused by name."""
from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest

from common import config
from common.config import ConfigError


@dataclass(frozen=True)
class Inner:
    """A nested block."""

    gain: float = 1.0
    """A number."""
    steps: int = 3
    """A count."""


@dataclass(frozen=True)
class Outer:
    """A config with one of each kind of field."""

    rate: float = 0.5
    """A rate (1/s)."""
    count: int = 2
    """How many."""
    name: str = "a"
    """A name."""
    on: bool = False
    """A switch."""
    inner: Inner = field(default_factory=Inner)
    """A nested block."""

    def __post_init__(self):
        if self.count < 0:
            raise ValueError(f"outer: count must be >= 0, got {self.count}")


def test_defaults_then_file_then_overrides(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"rate": 2, "inner": {"steps": 7}}))
    loaded = config.load(Outer, path)
    assert loaded == Outer(rate=2.0, inner=Inner(steps=7))
    assert isinstance(loaded.rate, float)  # a JSON integer where a float is expected becomes a float
    merged = config.merge(loaded, {"name": "b", "inner": {"gain": 0.5}}, "command line")
    assert merged == Outer(rate=2.0, name="b", inner=Inner(gain=0.5, steps=7))
    assert config.load(Outer, None) == Outer()
    assert config.from_dict(Outer, {"on": True}) == Outer(on=True)


def test_to_dict_round_trips():
    value = Outer(rate=3.0, inner=Inner(gain=2.0))
    assert config.to_dict(value) == {"rate": 3.0, "count": 2, "name": "a", "on": False, "inner": {"gain": 2.0, "steps": 3}}
    assert config.from_dict(Outer, config.to_dict(value)) == value


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"speed": 1.0}, "here: unknown key 'speed'; known keys are ['count', 'inner', 'name', 'on', 'rate']"),
        ({"inner": {"gian": 1.0}}, "here.inner: unknown key 'gian'; known keys are ['gain', 'steps']"),
        ({"rate": "fast"}, "here.rate: expected a number, got 'fast'"),
        ({"rate": True}, "here.rate: expected a number, got True"),
        ({"count": 2.5}, "here.count: expected an integer, got 2.5"),
        ({"count": False}, "here.count: expected an integer, got False"),
        ({"on": 1}, "here.on: expected true or false, got 1"),
        ({"name": 3}, "here.name: expected a string, got 3"),
        ({"inner": 4}, "here.inner: expected a JSON object, got int"),
        ({"count": -1}, "outer: count must be >= 0, got -1"),
    ],
)
def test_bad_values_are_refused_by_name(raw, message):
    with pytest.raises(ConfigError) as info:
        config.from_dict(Outer, raw, "here")
    assert str(info.value) == message


def test_a_config_that_is_not_an_object_is_refused():
    with pytest.raises(ConfigError, match="here: expected a JSON object, got list"):
        config.from_dict(Outer, [1, 2], "here")


def test_bad_files_are_refused_with_the_path(tmp_path):
    with pytest.raises(ConfigError, match=r"config .*missing.json: no such file"):
        config.load(Outer, tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"rate": 1,\n "count": }')
    with pytest.raises(ConfigError, match=r"config .*bad.json: invalid JSON at line 2"):
        config.load(Outer, bad)


def test_nan_and_binary_files_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="here.rate: expected a number, got nan"):
        config.from_dict(Outer, {"rate": float("nan")}, "here")
    binary = tmp_path / "c.json"
    binary.write_bytes(b"\x00\xff\xfe{")
    with pytest.raises(ConfigError, match=r"not a text file \(byte 1 is not UTF-8\); pass a JSON file of config fields"):
        config.load(Outer, binary)


def test_field_docs_are_the_doc_lines_under_the_fields():
    assert config.field_docs(Outer) == {"rate": "A rate (1/s).", "count": "How many.", "name": "A name.",
                                        "on": "A switch.", "inner": "A nested block."}
    from labeler.config import NmpcConfig

    docs = config.field_docs(NmpcConfig)
    assert docs["weight_rate"].startswith("Weight of the tilt-rate command, per stage (high: the actuators lag")
    assert "\n" not in docs["weight_rate"]  # a doc over two lines comes back as one


@dataclass(frozen=True)
class Typed:
    """Fields a JSON file gives as null or as a list."""

    limit: float | None = None
    """A bound, or none."""
    scales: tuple[float, ...] = (1.0, 2.0)
    """Any number of scales."""
    pair: tuple[int, str] = (1, "a")
    """Exactly two values."""


def test_optional_and_tuple_fields_read_back_as_written():
    value = Typed(limit=2.5, scales=(0.5, 3.0, 4.0), pair=(7, "b"))
    raw = json.loads(json.dumps(config.to_dict(value)))  # tuples travel as JSON lists
    assert config.from_dict(Typed, raw) == value
    assert config.from_dict(Typed, {"limit": None, "scales": [1, 2]}) == Typed(limit=None, scales=(1.0, 2.0))
    assert isinstance(config.from_dict(Typed, {"limit": 3}).limit, float)


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"limit": "high"}, "here.limit: expected a number, got 'high'"),
        ({"scales": 1.0}, "here.scales: expected a list, got 1.0"),
        ({"scales": [1.0, "x"]}, "here.scales[1]: expected a number, got 'x'"),
        ({"pair": [1]}, "here.pair: expected a list of 2 values, got [1]"),
        ({"pair": [1, 2]}, "here.pair[1]: expected a string, got 2"),
    ],
)
def test_bad_optional_and_tuple_values_are_refused_by_name(raw, message):
    with pytest.raises(ConfigError) as info:
        config.from_dict(Typed, raw, "here")
    assert str(info.value) == message
