"""Command-line flags generated from config fields, and the typed options the commands pass on."""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

import pytest

from actors.sim import presets
from actors.sim.config import RigConfig
from common import config
from deploy.cli import build_parser
from deploy.commands.collect import CollectOptions
from deploy.commands.sim import SimOptions
from deploy.commands.train import TrainOptions
from deploy.options import RIG_FLAGS, ConfigFlags, RigOptions


def _scalar_fields(cls):
    return [f for f in dataclasses.fields(cls) if f.type in ("float", "int", "bool", "str", float, int, bool, str)]


def _other_value(default):
    if isinstance(default, int):
        return 0 if default == 1 else default + 1
    return round(default * 1.1, 6)


def test_every_scalar_rig_field_has_a_flag_that_sets_it():
    fields = _scalar_fields(RigConfig)
    assert len(fields) >= 14  # every field but the nested model
    defaults = RigConfig()
    argv = ["sim", "--layout", "test"]
    expected = {}
    for f in fields:
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            value = not default
            argv += [f"--{'' if value else 'no-'}{f.name.replace('_', '-')}"]
        else:
            value = _other_value(default)
            argv += [f"--{f.name.replace('_', '-')}", str(value)]
        expected[f.name] = value
    options = SimOptions.from_args(build_parser().parse_args(argv))
    cfg = options.rig.config()
    assert {name: getattr(cfg, name) for name in expected} == expected


def test_rig_flags_show_the_fields_doc_line_and_default(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sim", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    docs = config.field_docs(RigConfig)
    for f in _scalar_fields(RigConfig):
        flag = f"--{f.name.replace('_', '-')}"
        assert flag in text
        doc = " ".join(docs[f.name].replace("``", "").rstrip(".").split())
        # The defaults shown are those of the preset the flags override (real, unless --preset says otherwise).
        assert f"{doc} (default: {getattr(presets.REAL, f.name)} in the real preset)" in text
    assert "--surface-deg DEG, --surface DEG" in text and "--timeout-s S, --timeout S" in text


@dataclass(frozen=True)
class _Grown(RigConfig):
    """The rig with a field added later (as a realism feature would)."""

    mpc_latency_ms: float = 0.0
    """Extra delay before a plan may be used (ms)."""


def test_a_field_added_to_the_config_gets_its_flag():
    flags = ConfigFlags(_Grown)
    parser = argparse.ArgumentParser()
    flags.add(parser)
    help_text = " ".join(parser.format_help().split())
    assert "--mpc-latency-ms MS Extra delay before a plan may be used (ms) (default: 0.0)" in help_text
    assert "--timeout-s S Episode length limit (s) (default: 90.0)" in help_text  # inherited fields keep their docs
    args = parser.parse_args(["--mpc-latency-ms", "12.5", "--substeps", "12"])
    assert flags.overrides(args) == {"mpc_latency_ms": 12.5, "substeps": 12}


def test_a_flag_a_command_defines_by_hand_is_left_to_it():
    parser = argparse.ArgumentParser()
    parser.add_argument("--timeout-s", help="the command's own")
    flags = ConfigFlags(RigConfig)
    flags.add(parser)  # no conflict
    assert "timeout_s" not in flags.dests and "surface_deg" in flags.dests


def test_flags_override_the_file_which_overrides_the_defaults(tmp_path):
    path = tmp_path / "rig.json"
    path.write_text('{"timeout_s": 5.0, "surface_deg": 0.3}')
    args = build_parser().parse_args(["sim", "--rig-config", str(path), "--surface", "0"])
    rig = RigOptions.from_args(args)
    assert rig == RigOptions(file=str(path), overrides=(("surface_deg", 0.0),))
    assert (rig.config().timeout_s, rig.config().surface_deg) == (5.0, 0.0)
    assert RIG_FLAGS.overrides(build_parser().parse_args(["sim"])) == {}  # unset flags override nothing


def test_train_flags_are_the_train_config_fields(tmp_path):
    args = build_parser().parse_args(["train", "--data", "d", "--out", str(tmp_path / "m.safetensors"), "--batch", "64",
                                      "--hidden-units", "32", "--weight-decay", "0.01", "--seed", "3"])
    cfg = TrainOptions.from_args(args).config
    assert (cfg.batch_size, cfg.hidden_units, cfg.weight_decay, cfg.seed, cfg.epochs) == (64, 32, 0.01, 3, 300)


def test_options_are_frozen_values_with_the_controller_of_each_role():
    args = build_parser().parse_args(["collect", "--controller", "mpc", "--driver", "nn", "--model", "m.safetensors",
                                      "--out", "d", "--run", "r7", "--episodes", "4", "--seed", "10"])
    options = CollectOptions.from_args(args)
    assert (options.labeller.name, options.driver.name, options.driver.model) == ("mpc", "nn", "m.safetensors")
    assert list(options.episodes.seeds) == [10, 11, 12, 13] and options.run == "r7"
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.run = "other"
    default = CollectOptions.from_args(build_parser().parse_args(["collect", "--out", "d"]))
    assert default.driver == default.labeller and default.run.startswith("collect-")


@dataclass(frozen=True)
class _Knobs:
    """A config with an optional field, one the command sets itself, and a check."""

    limit_ms: float | None = None
    """How long to wait (default: as long as it takes)."""
    count: int = 2
    """How many, at least 1."""
    loud: bool = False
    """Say more."""
    where: str = "here"
    """Set by the command, not a flag."""

    def __post_init__(self):
        if self.count < 1:
            raise ValueError(f"knobs: count must be at least 1, got {self.count}")


def test_an_optional_field_gets_a_flag_of_its_type_and_a_skipped_field_none():
    flags = ConfigFlags(_Knobs, skip=("where",))
    parser = argparse.ArgumentParser()
    flags.add(parser)
    help_text = " ".join(parser.format_help().split())
    assert "--limit-ms MS How long to wait (default: as long as it takes) --count N" in help_text  # no "(default: None)"
    assert "--where" not in help_text
    args = parser.parse_args(["--limit-ms", "40", "--no-loud"])
    assert flags.overrides(args) == {"limit_ms": 40.0, "loud": False}
    assert flags.apply(flags.overrides(args)) == _Knobs(limit_ms=40.0)
    with pytest.raises(SystemExit):
        parser.parse_args(["--limit-ms", "soon"])  # argparse: "argument --limit-ms: invalid float value"
    with pytest.raises(ValueError, match="unknown, skipped or nested fields"):
        ConfigFlags(_Knobs, skip=("wehre",))


def test_a_value_the_config_refuses_is_reported_with_its_flag():
    flags = ConfigFlags(_Knobs)
    parser = argparse.ArgumentParser()
    flags.add(parser)
    with pytest.raises(config.ConfigError) as info:
        flags.apply(flags.overrides(parser.parse_args(["--count", "0", "--loud"])))
    assert str(info.value) == "--count 0: knobs: count must be at least 1, got 0"
    assert flags.given("loud", False) == "--no-loud"
    with pytest.raises(config.ConfigError, match="^--count 1.5: command line.count: expected an integer"):
        flags.apply({"count": 1.5})


def test_plain_dests_take_the_defaults_a_command_sets():
    flags = ConfigFlags(_Knobs, dest_prefix="")
    parser = argparse.ArgumentParser()
    flags.add(parser)
    parser.set_defaults(count=5)  # as `labyrinth drill` does on dagger's flags
    assert flags.overrides(parser.parse_args([])) == {"count": 5}


def _handed_parser():
    from actors.ros.config import RosRigConfig
    from deploy.options import RosOptions, add_settings

    parser = argparse.ArgumentParser(prog="child")
    add_settings(parser, rig=RigConfig, ros=RosRigConfig)
    RigOptions.add(parser)
    RosOptions.add(parser)
    return parser


def test_the_settings_file_handed_to_a_child_holds_its_configs_exactly(tmp_path):
    from actors.ros.config import RosRigConfig
    from deploy.options import RosOptions, handed, write_settings

    rig = dataclasses.replace(presets.NOMINAL, timeout_s=12.5, surface_deg=0.3)
    ros = RosRigConfig(keys="rmw_zenoh", domain=7, sign_x=-1.0)
    path = write_settings(tmp_path / "config" / "child.json", rig=rig, ros=ros)
    args = _handed_parser().parse_args(["--settings", str(path)])  # with no --preset: the real one, replaced
    assert handed(args) == {"rig": rig, "ros": ros}
    assert RigOptions.from_args(args).config() == rig and RosOptions.from_args(args).config() == ros
    again = _handed_parser().parse_args(["--settings", str(path), "--surface", "0", "--ros-domain", "3"])  # flags win
    assert RigOptions.from_args(again).config() == dataclasses.replace(rig, surface_deg=0.0)
    assert RosOptions.from_args(again).config().domain == 3


@pytest.mark.parametrize("content, message", [
    ('{"rig": {"timeout_s": 5}, "actor": {}}', "unknown section 'actor'; this command reads ['rig', 'ros']"),
    ('{"rig": {"timeout": 5}}', "rig: unknown key 'timeout'"),
    ('{"rig": {"timeout_s": 0}}', "rig: timeout_s must be a positive number of seconds"),
    ('[1]', "expected a JSON object of configs by name, got list"),
    ('{"rig": ', "invalid JSON at line 1"),
])
def test_a_bad_settings_file_is_refused_naming_the_flag(tmp_path, capsys, content, message):
    path = tmp_path / "child.json"
    path.write_text(content)
    with pytest.raises(SystemExit) as info:
        _handed_parser().parse_args(["--settings", str(path)])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "child: error: argument --settings: " in err and message in err
