"""Command-line flags generated from config fields, and the typed options the commands pass on."""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

import pytest

from actors.sim import presets
from actors.sim.config import RigConfig
from common import config
from deploy.cli import build_parser, main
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


def _labeler_options(tmp_path):
    from common.wire.transport import TransportConfig
    from deploy.commands.labeler import LabelerOptions

    rig = dataclasses.replace(presets.NOMINAL, timeout_s=12.5, surface_deg=0.3)
    return LabelerOptions(run_id="r1", layout="test", rig=rig, labelers=3, max_in_flight=4, stand_in_ms=20.0,
                          transport=TransportConfig(connect=("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"),
                                                    run_key=str(tmp_path / "run.key"), certs=None, passwords=False),
                          run_dir=str(tmp_path), incarnation=2, supervisor="labyrinth/r1/alive/dagger/d")


def _child(argv):
    """The parser of the command ``argv`` starts, and its parsed namespace."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return parser._subparsers._group_actions[0].choices[args.command], args


def test_the_settings_file_handed_to_a_child_holds_its_whole_options_exactly(tmp_path):
    from deploy.options import handed, write_settings

    o = _labeler_options(tmp_path)
    path = write_settings(tmp_path / "config" / "labeler.json", "labeler", o, verbose=2)
    command, args = _child(["labeler", "--settings", str(path)])  # no --run-id: the file holds it
    assert handed(command, args) == o and args.settings.verbose == 2
    assert isinstance(handed(command, args).transport.connect, tuple)


@pytest.mark.parametrize("flags", [["--labelers", "2"], ["--run-id", "r2"], ["--surface", "0"], ["--local"]])
def test_a_flag_beside_a_settings_file_is_refused_not_ignored(tmp_path, flags):
    from deploy.errors import UsageError
    from deploy.options import handed, write_settings

    path = write_settings(tmp_path / "labeler.json", "labeler", _labeler_options(tmp_path))
    command, args = _child(["labeler", "--settings", str(path), *flags])
    with pytest.raises(UsageError, match=f"--settings holds every setting of `labyrinth labeler`, so {flags[0]}"):
        handed(command, args)


def test_a_role_without_a_settings_file_needs_its_run_id(capsys):
    assert main(["labeler", "--local"]) == 2
    assert "--run-id ID is required" in capsys.readouterr().err


def test_an_actor_of_too_many_rigs_is_refused_in_one_line_by_flag_and_by_settings_file(tmp_path, capsys):
    """The bound on one process's rigs holds for a command line and for a launcher's settings file alike, as an
    error that says what to do (not a traceback)."""
    from common.wire.transport import TransportConfig
    from deploy.options import write_settings
    from deploy.roles import ActorOptions
    from actors.rig_actor import ActorConfig

    assert main(["actor", "--run-id", "r", "--layout", "test", "--rigs", "600"]) == 2
    assert "actor: error: actor: --rigs 600: one actor process drives at most 512 rigs" in capsys.readouterr().err
    handed = ActorOptions(run_id="r", layout="test", actor=ActorConfig(), rig=presets.NOMINAL, rigs=600,
                          transport=TransportConfig(connect=("tcp/127.0.0.1:7001",)))
    path = write_settings(tmp_path / "actor.json", "actor", handed)
    assert main(["actor", "--settings", str(path)]) == 2
    assert "one actor process drives at most 512 rigs" in capsys.readouterr().err


@pytest.mark.parametrize("content, message", [
    ('{"command": "labeler", "options": {"run_id": "r", "layout": "test", "rig": {}, "transport": {}, "labelers": 0}}',
     "labelers"),
    ('{"command": "labeler", "options": {"run_id": "r", "layout": "test", "rig": {"timeout": 5}, "transport": {}}}',
     "options.rig: unknown key 'timeout'"),
    ('{"command": "labeler", "options": {"run_id": "r", "layout": "test", "rig": {"timeout_s": 0}, "transport": {}}}',
     "timeout_s must be a positive number of seconds"),
    ('{"command": "labeler", "options": {"run_id": "r", "layout": "test", "rig": {}}}', "missing key 'transport'"),
    ('{"command": "labeler", "options": {"run_id": "r", "layout": "test", "rig": {}, "transport": {}, "gpus": 1}}',
     "options: unknown key 'gpus'"),
    ('{"command": "actor", "options": {}}', "written for `labyrinth actor`, not `labyrinth labeler`"),
    ('{"command": "labeler", "verbose": "lots", "options": {}}', "verbose must be a whole number >= 0"),
    ('{"rig": {"timeout_s": 5}}', 'expected a JSON object with "command" and "options"'),
    ('[1]', 'expected a JSON object with "command" and "options"'),
    ('{"command": ', "invalid JSON at line 1"),
])
def test_a_bad_settings_file_is_refused_naming_the_flag(tmp_path, capsys, content, message):
    path = tmp_path / "child.json"
    path.write_text(content)
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(["labeler", "--settings", str(path)])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "labeler: error: argument --settings: " in err and message in err
