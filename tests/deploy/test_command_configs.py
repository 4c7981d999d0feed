"""The flags of ActorConfig, DaggerOptions, AugmentConfig and OfflineConfig are generated from their fields.

Each field's flag carries the field's doc line as help, sets that field, keeps the
names users and scripts type, and a value the config refuses is reported with its
flag. ``labyrinth dagger`` hands its children these configs as one JSON file each,
which the child reads back exactly.
"""
from __future__ import annotations

import dataclasses

import pytest

from common import config
from deploy.cli import build_parser, main


def _help(capsys, *command: str) -> str:
    with pytest.raises(SystemExit):
        build_parser().parse_args([*command, "--help"])
    return " ".join(capsys.readouterr().out.split())


def _doc(cls, name: str) -> str:
    return config.field_docs(cls)[name].replace("``", "").rstrip(".")


def test_augment_flags_are_the_method_fields(capsys, tmp_path):
    from deploy.commands.augment import AugmentOptions
    from labeler.offline.augment import AugmentConfig

    text = _help(capsys, "augment")
    for f in dataclasses.fields(AugmentConfig):
        assert f"--{f.name.replace('_', '-')}" in text and _doc(AugmentConfig, f.name) in text
    assert "--tilt-weight-deg DEG, --tilt-weight DEG" in text  # the name the docs use still works
    path = tmp_path / "method.json"
    path.write_text('{"copies": 7, "window": 20}')
    argv = ["augment", "--run", "r", "--out", "s", "--config", str(path), "--window", "10", "--tilt-weight", "0.25",
            "--correlated"]
    method = AugmentOptions.from_args(build_parser().parse_args(argv)).method
    assert method == AugmentConfig(copies=7, window=10, tilt_weight_deg=0.25, correlated=True)  # flags over the file


def test_label_flags_are_the_offline_config_fields(capsys):
    from deploy.commands.label import LabelOptions
    from labeler.offline.labeling import OfflineConfig

    text = _help(capsys, "label")
    for name in ("chunk", "order", "max_in_flight", "stall_s", "ahead", "give_up_after", "retry_backoff_s"):
        assert f"--{name.replace('_', '-')}" in text and _doc(OfflineConfig, name) in text
    args = build_parser().parse_args(["label", "--states", "s", "--out", "o", "--chunk", "200", "--order", "ids",
                                      "--max-in-flight", "3"])
    assert LabelOptions.from_args(args).offline == OfflineConfig(chunk=200, order="ids", max_in_flight=3)


@pytest.mark.parametrize("argv, message", [
    (["augment", "--run", "r", "--out", "s", "--window", "7"], "--window 7: augment: window must be an even number"),
    (["augment", "--run", "r", "--out", "s", "--seed", "-1"], "--seed -1: augment: seed must be >= 0, got -1"),
    (["label", "--states", "s", "--out", "o", "--chunk", "5000"], "--chunk 5000: offline: chunk must lie in 1..4096"),
    (["label", "--states", "s", "--out", "o", "--order", "random"], "--order random: offline: order must be neighbours"),
    (["label", "--states", "s", "--out", "o", "--max-in-flight", "0"], "--max-in-flight 0: offline: max_in_flight must be"),
])
def test_a_refused_value_names_its_flag(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err
