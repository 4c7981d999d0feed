"""The README's first safe run, as processes, against a stock CyberRunner written from the public definitions
(tests/independent_rig.py: estimator_sub's StateEstimateSub from the board's centre, cyberrunner_dynamixel with
CycloneDDS's padded reset reply, nothing of the project's wire code): ``record``, ``eval --ros-command-scale 0``,
``eval``, ``dagger --rig ros``; the ball found at the start; every command in range; the recording read back by
rosbags with the .msg texts of upstream; and zero velocity at the rig on each way of stopping (SIGTERM, SIGINT,
SIGHUP, an exception, the end of a run), each timed from the stop to the zero's arrival, in ms and frames."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from actors.rig_actor import initial_policy
from actors.sim.presets import preset
from common import layout as layouts
from common.files import modelfile
from common.wire.transport import TransportConfig, open_session, router_config
from deploy.launch import recorded_pids
from deploy.net import free_port
from tests import cyberrunner_wire as wire
from tests.independent_rig import FRAME_S, VEL_LIMIT, IndependentCyberRunner
from tests.processes import end_processes, naming
from tests.waiting import wait_until

pytestmark = pytest.mark.integration

ENV = {**os.environ, "RAY_AUTH_MODE": "disabled"}
STARTS_AT = re.compile(r"rig: episode \(seed \d+\) starts at \[(-?[0-9.e-]+), (-?[0-9.e-]+)\]")
RAISE_AFTER_30 = """
import sys
import actors.policy as policy
act, calls = policy.NetworkController.act, [0]
def failing(self, state, context):
    calls[0] += 1
    if calls[0] > 30:
        raise RuntimeError("a controller that fails mid-episode (the test's)")
    return act(self, state, context)
policy.NetworkController.act = failing
from deploy.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    board = layouts.load("test")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    session = open_session(TransportConfig(connect=(endpoint,)))
    model = tmp_path_factory.mktemp("model") / "m.safetensors"
    modelfile.save(model, initial_policy(board.name, half_extent=board.half_extent,
                                         tilt_max=preset("real").model.tilt_max, seed=5))
    try:
        with IndependentCyberRunner(session, board, preset("real"), seed=100) as rig:
            rig.endpoint, rig.model, rig.board = endpoint, model, board
            yield rig
    finally:
        session.close()
        router.close()


def labyrinth(*args: str, script: str | None = None) -> subprocess.Popen:
    head = [sys.executable, "-c", script] if script else [sys.executable, "-m", "deploy.cli"]
    return subprocess.Popen([*head, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def eval_args(stock, out, *extra: str) -> list[str]:
    return ["-v", "eval", "--rig", "ros", "--connect", stock.endpoint, "--controllers", f"nn:{stock.model}",
            "--layout", "test", "--out", str(out), "--ros-settle-frames", "10", *extra]


def since(stock, t: float):
    return [c for c in list(stock.commands) if c.at > t]


def assert_in_range(commands) -> None:
    vels = np.array([c.vel for c in commands])
    assert np.isfinite(vels).all() and np.abs(vels).max() <= VEL_LIMIT, np.abs(vels).max()
    assert all(c.header == wire.LE for c in commands)


def zero_after(stock, t: float, what: str) -> float:
    """ms from ``t`` to the first zero command after it, which must also be the last command (printed in frames
    too, for docs/rig.md)."""
    wait_until(lambda: stock.first_zero_after(t) is not None, f"zero velocity after {what}", timeout_s=15)
    time.sleep(0.3)  # anything still on its way arrives: nothing may follow the zero but zeros
    after = since(stock, t)
    assert after and all(c.zero for c in after[after.index(stock.first_zero_after(t)):]), f"{what}: not zero last"
    ms = (stock.first_zero_after(t).at - t) * 1e3
    print(f"\nSTOP {what}: zero velocity {ms:.1f} ms ({ms / 1e3 / FRAME_S:.2f} frames) after it")
    return ms


def read_with_rosbags(path):
    """Every message of the recording, decoded by rosbags with upstream's .msg texts (not the project's)."""
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    for name, text in wire.MSG_TEXT.items():
        store.register(get_types_from_msg(text, name))
    reader = McapReader(path)
    reader.open()
    try:
        by_topic = {}
        for connection, _, raw in reader.messages(reader.connections):
            by_topic.setdefault(connection.topic, []).append(store.deserialize_cdr(raw, connection.msgtype))
        return {c.topic: c.msgtype for c in reader.connections}, by_topic
    finally:
        reader.close()


def test_the_readmes_first_safe_run_against_a_stock_cyberrunner(stock, tmp_path):
    # 1. what arrives
    first = tmp_path / "first.mcap"
    done = labyrinth("record", "--connect", stock.endpoint, "--out", str(first), "--duration", "2")
    out, err = done.communicate(timeout=60)
    assert done.returncode == 0, err
    counts = json.loads(out.strip().splitlines()[-1])["messages"]
    assert counts["/cyberrunner_state_estimation/estimate_subimg"] > 30, counts

    # 2. the dry run, recorded: the ball at the start, only zero sent
    second = tmp_path / "dry.mcap"
    recorder = labyrinth("record", "--connect", stock.endpoint, "--out", str(second))
    wait_until(lambda: stock.listened_to(), "the recorder's subscription", timeout_s=30)
    began = time.monotonic()
    dry = labyrinth(*eval_args(stock, tmp_path / "dry", "--runs", "1", "--timeout", "2", "--ros-command-scale", "0"))
    out, err = dry.communicate(timeout=120)
    assert dry.returncode == 0, err[-3000:]
    recorder.send_signal(signal.SIGINT)
    rec_out, rec_err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, rec_err
    sent = since(stock, began)
    assert len(sent) > 50 and all(c.zero for c in sent)
    (x, y), = [tuple(map(float, m.groups())) for m in STARTS_AT.finditer(err)]
    np.testing.assert_allclose([x, y], stock.starts[-1], atol=0.005)
    assert np.hypot(*(np.array([x, y]) - stock.board.start)) < 0.03
    print(f"\nSTART: the ball seen at ({x:.4f}, {y:.4f}) m, the stock rig put it at "
          f"{np.round(stock.starts[-1], 4).tolist()}, the board's start {stock.board.start.tolist()}")

    # the recording, read by an independent reader: every message decoded
    recorded = json.loads(rec_out.strip().splitlines()[-1])["messages"]
    types, messages = read_with_rosbags(second)
    assert types == {"/cyberrunner_state_estimation/estimate_subimg": wire.STATE_SUB, "/cyberrunner_dynamixel/cmd": wire.COMMAND}
    assert {t: len(m) for t, m in messages.items()} == recorded
    states = messages["/cyberrunner_state_estimation/estimate_subimg"]
    assert all(s.subimg.width == 64 and s.subimg.encoding == "8UC3" and len(s.subimg.data) == 64 * 64 * 3 for s in states)
    assert any(np.isfinite(s.state.x_b) for s in states)
    commands = messages["/cyberrunner_dynamixel/cmd"]
    assert len(commands) > 50 and all((c.vel_1, c.vel_2) == (0.0, 0.0) for c in commands)
    print(f"\nMCAP: rosbags decoded all {sum(recorded.values())} messages ({recorded})")

    # 3. driving: every command in range, zero at the end of the run
    began = time.monotonic()
    drive = labyrinth(*eval_args(stock, tmp_path / "drive", "--runs", "1", "--timeout", "3"))
    out, err = drive.communicate(timeout=120)
    assert drive.returncode == 0, err[-3000:]
    sent = since(stock, began)
    assert_in_range(sent)
    assert sum(not c.zero for c in sent) > 20 and sent[-1].zero
    last_drive = max(c.at for c in sent if not c.zero)
    zero_after(stock, last_drive, "eval's end of a run (from its last command)")

    # 4. online DAgger on the board
    run_id, run_dir = f"first-{os.getpid()}", tmp_path / "run"
    began = time.monotonic()
    dagger = labyrinth("dagger", "--rig", "ros", "--connect", stock.endpoint, "--layout", "test",
                       "--ros-settle-frames", "10", "--increments", "1", "--increment", "100", "--until-distance", "0",
                       "--labelers", "1", "--eval-episodes", "1", "--final-episodes", "0", "--budget-s", "150",
                       "--run-id", run_id, "--run-dir", str(run_dir), "--json", "--quiet")
    try:
        out, err = dagger.communicate(timeout=400)
    finally:
        if dagger.poll() is None:
            dagger.kill()
        end_processes(naming(run_dir), groups=tuple(recorded_pids(run_dir).values()), grace_s=(10.0, 5.0))
    assert dagger.returncode == 0, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["failure"] is None and summary["counts"]["stored"] > 0, summary["counts"]
    print(f"\nDAGGER: {summary['end']}, {summary['wall_s']:.0f} s, counts {summary['counts']}")
    sent = since(stock, began)
    assert_in_range(sent)
    assert sum(not c.zero for c in sent) > 50 and sent[-1].zero
    zero_after(stock, max(c.at for c in sent if not c.zero), "dagger's end of the run (from its last command)")


@pytest.mark.parametrize("way", ["SIGTERM", "SIGINT", "SIGHUP", "exception"])
def test_eval_sends_zero_on_each_way_of_stopping(stock, tmp_path, way):
    began = time.monotonic()
    args = eval_args(stock, tmp_path / "eval", "--runs", "3", "--timeout", "30")
    proc = labyrinth(*args, script=RAISE_AFTER_30 if way == "exception" else None)
    try:
        def driving() -> bool:
            assert proc.poll() is None or way == "exception", proc.stderr.read()
            return sum(not c.zero for c in since(stock, began)) >= 20

        wait_until(driving, "20 commands from eval", timeout_s=90, every_s=0.01)
        if way == "exception":
            proc.wait(timeout=30)
            stopped = max(c.at for c in since(stock, began) if not c.zero)
        else:
            stopped = time.monotonic()
            proc.send_signal(getattr(signal, way))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    ms = zero_after(stock, stopped, f"eval, {way}" + (" (from its last command)" if way == "exception" else ""))
    assert ms < 5000
    expected = {"SIGTERM": 128 + 15, "SIGHUP": 128 + 1, "SIGINT": 130, "exception": 1}[way]
    assert proc.returncode == expected, err[-2000:]
    assert_in_range(since(stock, began))
    if way == "exception":
        assert "a controller that fails mid-episode" in err


def test_dagger_on_the_board_sends_zero_on_sighup(stock, tmp_path):
    """A closed terminal: dagger stops its roles in order, and the rig actor's last command is zero."""
    run_id, run_dir = f"hup-{os.getpid()}", tmp_path / "run"
    began = time.monotonic()
    dagger = labyrinth("dagger", "--rig", "ros", "--connect", stock.endpoint, "--layout", "test",
                       "--ros-settle-frames", "10", "--increments", "50", "--labelers", "1", "--eval-episodes", "1",
                       "--final-episodes", "0", "--budget-s", "300", "--run-id", run_id, "--run-dir", str(run_dir),
                       "--json", "--quiet")
    try:
        wait_until(lambda: sum(not c.zero for c in since(stock, began)) >= 50, "the rig actor driving", timeout_s=240,
                   every_s=0.02)
        stopped = time.monotonic()
        dagger.send_signal(signal.SIGHUP)
        out, err = dagger.communicate(timeout=240)
    finally:
        if dagger.poll() is None:
            dagger.kill()
        end_processes(naming(run_dir), groups=tuple(recorded_pids(run_dir).values()), grace_s=(10.0, 5.0))
    zero_after(stock, stopped, "dagger, SIGHUP")
    assert dagger.returncode == 130, err[-2000:]
    assert "interrupted (SIGHUP)" in err or "SIGHUP" in out
    assert_in_range(since(stock, began))
