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


def test_actor_flags_are_the_actor_config_fields(capsys):
    from actors.rig_actor import ActorConfig
    from deploy.commands.actor import ActorOptions

    text = _help(capsys, "actor")
    for f in dataclasses.fields(ActorConfig):
        assert f"--{f.name.replace('_', '-')}" in text and _doc(ActorConfig, f.name) in text
    args = build_parser().parse_args(["actor", "--run-id", "r", "--beta", "0.5", "--label-every", "3", "--realtime",
                                      "--deadline-ms", "40", "--seed", "7"])
    assert ActorOptions.from_args(args).actor == ActorConfig(beta=0.5, label_every=3, realtime=True, deadline_ms=40.0,
                                                             seed=7)
    ros = ActorOptions.from_args(build_parser().parse_args(["actor", "--run-id", "r", "--rig", "ros"]))
    assert ros.actor.realtime and ros.ros is not None  # a board cannot wait


def test_dagger_flags_are_the_run_and_actor_fields_over_the_runs_defaults(capsys):
    from deploy.commands.dagger import FLAGS, dagger_options
    from deploy.online_run import COMMAND_SET, DaggerOptions

    text = _help(capsys, "dagger")
    by_hand = {"layout", "restarts"}  # --layout is every command's; drill reads --restarts
    for f in dataclasses.fields(DaggerOptions):
        if f.name not in COMMAND_SET and f.name not in ("actor", "rig", "ros", "learner"):
            assert f"--{f.name.replace('_', '-')}" in text
            assert f.name in by_hand or _doc(DaggerOptions, f.name) in text
    assert set(FLAGS.dests) == {f.name for f in dataclasses.fields(DaggerOptions)} - set(COMMAND_SET) - by_hand - {
        "actor", "rig", "ros", "learner"}
    assert "--router-process" not in text and "--verbose" not in text  # set by the commands, not flags
    o = dagger_options(build_parser().parse_args(["dagger", "--layout", "test"]))
    assert (o.actor.beta, o.actor.beta_rounds, o.actor.label_every) == (1.0, 15, 2)  # the run's, not the actor's
    o = dagger_options(build_parser().parse_args(
        ["dagger", "--layout", "test", "--beta", "0", "--seed", "4", "--until-distance", "0", "--budget-s", "60",
         "--increments", "2", "--increment", "300", "--final-episodes", "0", "--threads", "3", "--surface", "0"]))
    assert (o.actor.beta, o.seed, o.until_distance, o.budget_s, o.increments) == (0.0, 4, None, 60.0, 2)
    assert (o.learner.increment_samples, o.final_table_episodes, o.learner_threads, o.rig.surface_deg) == (300, 0, 3, 0.0)
    assert o.recipe.beta == 0.0 and o.recipe.increment == 300


@pytest.mark.parametrize("argv, message", [
    (["dagger", "--beta", "1.5"], "--beta 1.5: actor: beta 1.5 and beta_decay 0.5 must lie in [0, 1]"),
    (["dagger", "--batch", "100"], "--batch 100: actor: need batch >= 1 and max_outstanding >= batch"),
    (["dagger", "--budget-s", "0"], "--budget-s 0.0: dagger: budget_s must be positive, got 0.0"),
    (["dagger", "--labelers", "0"], "--labelers 0: dagger: labelers must be at least 1, got 0"),
    (["dagger", "--fake-rig"], "--fake-rig: dagger: fake_rig stands in for a physical board"),
    (["actor", "--run-id", "r", "--label-every", "0"], "--label-every 0: actor: label_every must be at least 1"),
])
def test_a_refused_run_or_actor_value_names_its_flag(capsys, tmp_path, argv, message):
    assert main([*argv, "--layout", "test", "--run-dir", str(tmp_path / "r")] if argv[0] == "dagger" else argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # refused before anything starts


class _Recorder:
    """Stands in for the launcher: keeps each child's argv instead of starting it."""

    def __init__(self):
        self.started: dict[str, list[str]] = {}

    def start(self, role: str, *args: str, name: str | None = None):
        self.started[name or role] = [role, *args]


def test_each_role_reads_back_exactly_the_configs_dagger_hands_it(tmp_path):
    """dagger writes RUN_DIR/config/ROLE.json; the role's own options, parsed from its argv, are those configs."""
    from actors.ros.config import RosRigConfig
    from deploy.commands.actor import ActorOptions
    from deploy.commands.dagger import dagger_options
    from deploy.commands.fake_rig import FakeRigOptions
    from deploy.commands.labeler import LabelerOptions
    from deploy.commands.learner import LearnerOptions
    from deploy.online_run import OnlineRun

    rig_file = tmp_path / "rig.json"
    rig_file.write_text('{"model": {"damping": 0.31}, "timeout_s": 20}')
    o = dagger_options(build_parser().parse_args(
        ["dagger", "--layout", "test", "--run-dir", str(tmp_path / "run"), "--beta", "0.25", "--beta-rounds", "0",
         "--label-every", "3", "--deadline-ms", "45", "--label-timeout-s", "9", "--seed", "11", "--preset", "nominal",
         "--rig-config", str(rig_file), "--surface", "0.2", "--rig", "ros", "--ros-keys", "rmw_zenoh", "--ros-domain",
         "5", "--fake-rig", "--increment", "250", "--device", "cpu", "--max-in-flight", "3", "--threads", "2"]))
    run = OnlineRun(o)
    run.launcher = _Recorder()
    run._start_roles(("tcp/127.0.0.1:7447",))
    argv = run.launcher.started
    assert sorted(argv) == ["actor", "evaluator", "fake-rig", "labeler", "learner"]
    assert sorted(p.name for p in (tmp_path / "run" / "config").iterdir()) == [
        "actor.json", "evaluator.json", "fake-rig.json", "labeler.json", "learner.json"]
    parse = build_parser().parse_args
    actor = ActorOptions.from_args(parse(argv["actor"]))
    assert actor.actor == dataclasses.replace(o.actor, realtime=True)  # on a board, as the actor always is
    assert (actor.rig, actor.ros, actor.evaluate) == (o.rig, o.ros, None)
    assert o.rig.model.damping == 0.31 and o.rig.timeout_s == 20.0 and o.rig.surface_deg == 0.2
    assert o.ros == RosRigConfig(keys="rmw_zenoh", domain=5)
    evaluator = ActorOptions.from_args(parse(argv["evaluator"]))
    assert (evaluator.rig, evaluator.ros, evaluator.evaluate) == (o.rig, None, o.eval_episodes)  # the simulator
    assert LearnerOptions.from_args(parse(argv["learner"])).config == o.learner
    assert (o.learner.increment_samples, o.learner.train.device) == (250, "cpu")
    labeler = LabelerOptions.from_args(parse(argv["labeler"]))
    assert (labeler.rig, labeler.max_in_flight, labeler.labelers) == (o.rig, 3, o.labelers)
    fake = FakeRigOptions.from_args(parse(argv["fake-rig"]))
    assert (fake.rig, fake.ros, fake.seed) == (o.rig, o.ros, 11)
    assert "--beta" not in argv["actor"] and "--surface" not in argv["labeler"]  # settings travel in the file only
