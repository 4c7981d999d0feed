"""The flags of ActorConfig, DaggerOptions, AugmentConfig and OfflineConfig are generated from their fields.

Each field's flag carries the field's doc line as help, sets that field, keeps the
names users and scripts type, and a value the config refuses is reported with its
flag. ``labyrinth dagger`` hands its children these configs as one JSON file each,
which the child reads back exactly.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common import config, layout as layouts
from common.files import modelfile
from actors.rig_actor import initial_policy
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
        if f.name not in COMMAND_SET and f.name not in ("actor", "rig", "ros", "learner", "expert"):
            assert f"--{f.name.replace('_', '-')}" in text
            assert f.name in by_hand or _doc(DaggerOptions, f.name) in text
    assert set(FLAGS.dests) == {f.name for f in dataclasses.fields(DaggerOptions)} - set(COMMAND_SET) - by_hand - {
        "actor", "rig", "ros", "learner", "expert"}
    assert "--expert-config FILE" in text  # the expert is a file, as `labyrinth label`'s
    assert "--router-process" not in text and "--verbose" not in text  # set by the commands, not flags
    o = dagger_options(build_parser().parse_args(["dagger", "--layout", "test"]))
    assert (o.actor.beta, o.actor.beta_rounds, o.actor.label_every) == (1.0, 15, 2)  # the run's, not the actor's
    o = dagger_options(build_parser().parse_args(
        ["dagger", "--layout", "test", "--beta", "0", "--seed", "4", "--until-distance", "0", "--budget-s", "60",
         "--increments", "2", "--increment", "300", "--final-episodes", "0", "--threads", "3", "--surface", "0"]))
    assert (o.actor.beta, o.seed, o.until_distance, o.budget_s, o.increments) == (0.0, 4, None, 60.0, 2)
    assert (o.learner.increment_samples, o.final_episodes, o.learner_threads, o.rig.surface_deg) == (300, 0, 3, 0.0)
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


class _Popen:
    """Stands in for subprocess.Popen in the launcher: keeps each child's argv instead of starting it."""

    started: list[list[str]] = []

    def __init__(self, argv, **_):
        _Popen.started.append(list(argv))
        self.pid, self.returncode = 2**30 + len(_Popen.started), None  # above Linux's pid_max: no process's

    def poll(self):
        return self.returncode

    def wait(self, timeout=None):
        self.returncode = -9
        return self.returncode


def _launched(monkeypatch, o, connect=("tcp/127.0.0.1:7447",)):
    """Each child's argv, by its stem, as the real launcher starts them for the run ``o``."""
    from deploy import launch
    from deploy.online_run import OnlineRun

    monkeypatch.setattr(launch.subprocess, "Popen", _Popen)
    _Popen.started = []
    run = OnlineRun(o)
    run._run_key = str(o.run_dir / "run.key")
    run._start_roles(connect)
    return {c.stem: c.argv for c in run.launcher.children}, run


def test_each_role_reads_back_exactly_the_options_dagger_hands_it(tmp_path, monkeypatch):
    """dagger writes RUN_DIR/config/NAME.json, the child's whole options; the child's argv is that file alone, and
    the options it parses from it are those dagger built."""
    from actors.ros.config import RosRigConfig
    from deploy.commands.dagger import dagger_options
    from deploy.options import SETTINGS_FLAG, handed

    rig_file = tmp_path / "rig.json"
    rig_file.write_text('{"model": {"damping": 0.31}, "timeout_s": 20}')
    expert_file = tmp_path / "expert.json"
    expert_file.write_text('{"nmpc": {"horizon": 38, "warm_solver": "sqp"}}')
    board = layouts.load("test")
    modelfile.save(tmp_path / "start.safetensors", initial_policy(board.name, half_extent=board.half_extent,
                                                                   tilt_max=np.radians([9, 6]), seed=0))
    o = dagger_options(build_parser().parse_args(
        ["-vv", "dagger", "--layout", "test", "--run-dir", str(tmp_path / "run"), "--beta", "0.25", "--beta-rounds", "0",
         "--label-every", "3", "--deadline-ms", "45", "--label-timeout-s", "9", "--seed", "11", "--preset", "nominal",
         "--rig-config", str(rig_file), "--surface", "0.2", "--rig", "ros", "--ros-keys", "rmw_zenoh", "--ros-domain",
         "5", "--fake-rig", "--increment", "250", "--device", "cpu", "--max-in-flight", "3", "--threads", "2",
         "--init", str(tmp_path / "start.safetensors"), "--expert-config", str(expert_file)]))
    argv, run = _launched(monkeypatch, o)
    assert sorted(argv) == ["actor", "evaluator", "fake-rig", "labeler", "learner"]
    assert sorted(p.name for p in (tmp_path / "run" / "config").iterdir()) == [
        "actor.json", "evaluator.json", "fake-rig.json", "labeler.json", "learner.json"]
    for stem, child in argv.items():  # python -m deploy.cli COMMAND --settings FILE: no other flag
        assert child[3:] == [child[3], SETTINGS_FLAG, str(tmp_path / "run" / "config" / f"{stem}.json")]

    def parsed(stem):
        parser = build_parser()
        args = parser.parse_args(argv[stem][3:])
        assert args.settings.verbose == 2  # the log level travels in the file too
        command = parser._subparsers._group_actions[0].choices[args.command]
        return handed(command, args)

    actor = parsed("actor")
    assert actor.actor == dataclasses.replace(o.actor, realtime=True)  # on a board, as the actor always is
    assert (actor.rig, actor.ros, actor.evaluate, actor.init, actor.rigs) == (o.rig, o.ros, None, o.init, 1)
    assert actor.transport.connect == ("tcp/127.0.0.1:7447",) and actor.transport.run_key == run._run_key
    assert actor.supervisor == run.keys.alive("dagger", run.process) and actor.run_id == o.run_id
    assert o.rig.model.damping == 0.31 and o.rig.timeout_s == 20.0 and o.rig.surface_deg == 0.2
    assert o.ros == RosRigConfig(keys="rmw_zenoh", domain=5)
    evaluator = parsed("evaluator")
    assert (evaluator.rig, evaluator.ros, evaluator.evaluate) == (o.rig, None, o.eval_episodes)  # the simulator
    learner = parsed("learner")
    assert (learner.config, learner.threads, learner.run_dir, learner.init) == (o.learner, 2, str(o.run_dir), o.init)
    assert (o.learner.increment_samples, o.learner.train.device) == (250, "cpu")
    labeler = parsed("labeler")
    assert (labeler.rig, labeler.max_in_flight, labeler.labelers) == (o.rig, 3, o.labelers)
    assert labeler.expert == o.expert and (o.expert.nmpc.horizon, o.expert.nmpc.warm_solver) == (38, "sqp")
    from deploy.commands.labeler import worker_spec
    from labeler.config import ExpertConfig

    assert config.from_dict(ExpertConfig, worker_spec(labeler).expert) == o.expert  # what each worker is built with
    fake = parsed("fake-rig")
    assert (fake.rig, fake.ros, fake.seed) == (o.rig, o.ros, 11)


def test_a_fleets_actors_each_get_a_file_and_a_restart_its_next_incarnation(tmp_path, monkeypatch):
    from deploy.commands.dagger import dagger_options

    o = dagger_options(build_parser().parse_args(
        ["dagger", "--layout", "test", "--run-dir", str(tmp_path / "run"), "--rigs", "5", "--actors", "2"]))
    argv, run = _launched(monkeypatch, o)
    assert sorted(argv) == ["actor", "actor-2", "evaluator", "labeler", "learner"]
    actors = [c for c in run.launcher.children if c.role == "actor"]
    assert [(c.options.name, c.options.rigs) for c in actors] == [("rig0", 3), ("rig1", 2)]
    second = run.launcher.restart(actors[1], run._restart_options(actors[1]))
    assert (second.stem, second.options.incarnation, second.options.name) == ("actor-2", 1, "rig1")
    assert second.argv[-1] == str(tmp_path / "run" / "config" / "actor-2.1.json")
    learner = next(c for c in run.launcher.children if c.role == "learner")
    again = run.launcher.restart(learner, run._restart_options(learner))
    assert again.options.resume == str(o.run_dir) and again.argv[-1].endswith("learner.1.json")
    assert again.options == dataclasses.replace(learner.options, resume=str(o.run_dir))


@pytest.mark.parametrize("labelers, rigs", [(1, 6), (2, 10), (8, 34)])
def test_the_default_fleet_gives_each_labeller_two_rigs_beyond_its_calls_in_flight(tmp_path, monkeypatch, labelers,
                                                                                  rigs):
    """Two rigs a worker beyond its calls in flight: their states wait while the calls run and go together in the
    worker's next call (each Ray call costs the worker CPU whatever it carries); the calls' own rigs alone kept two
    labellers 0.875 busy (docs/results.md)."""
    from deploy.commands.dagger import dagger_options

    o = dagger_options(build_parser().parse_args(
        ["dagger", "--layout", "test", "--run-dir", str(tmp_path / "run"), "--labelers", str(labelers)]))
    _, run = _launched(monkeypatch, o)
    actor = next(c for c in run.launcher.children if c.role == "actor")
    assert actor.options.rigs == rigs
    many = dagger_options(build_parser().parse_args(
        ["dagger", "--layout", "test", "--run-dir", str(tmp_path / "many"), "--labelers", str(labelers),
         "--max-in-flight", "3"]))
    assert many.fleet == rigs + labelers  # one more call in flight a worker: one more rig a worker
