"""The rig against a stock CyberRunner written from the public definitions (tests/independent_rig.py, whose wire
knows nothing of the project's): the ball found at the start in upstream's centre frame and a corner frame
refused, the padded reset reply taken, rmw_zenoh's tokens as its design has them, another type hash said in one
line, and zero velocity at once on a state that cannot be used."""
from __future__ import annotations

import dataclasses
import re
import threading
import time

import numpy as np
import pytest

from actors.ros.config import RigError, RosRigConfig
from actors.ros.rig import RosRig
from actors.sim.presets import preset
from common import layout as layouts
from tests import cyberrunner_wire as wire
from tests.independent_rig import VEL_LIMIT, IndependentCyberRunner
from tests.waiting import wait_until

RIG = preset("real")


@pytest.mark.parametrize("keys", ["bridge", "rmw_zenoh"])
def test_the_ball_is_found_at_the_start_with_the_default_frame(sessions, board, keys):
    """The defaults read upstream's estimator as it measures (from the board's centre); the reset service's
    padded reply is taken; a few steps drive with commands in range."""
    # a loaded machine must not end the episode (or stop it) while the ten steps run: no watchdog, no fall
    ros = RosRigConfig(keys=keys, settle_frames=5, reset_timeout_s=10.0, lost_frames=1000, watchdog_frames=1000,
                       stale_ms=60_000.0)
    with IndependentCyberRunner(sessions[1], board, RIG, keys=keys, seed=3) as stock:
        with RosRig(sessions[0], board, RIG, ros) as rig:
            obs = rig.reset(3)
            assert len(stock.resets) == 1 and stock.resets[0][1] == ros.reset_max_temp
            np.testing.assert_allclose(obs.estimate[0, :2], stock.starts[-1], atol=0.005)
            assert np.linalg.norm(obs.estimate[0, :2] - board.start) < ros.start_tolerance_m
            for _ in range(10):
                obs = rig.step(np.array([0.8, -0.8]))
        # the ten steps' commands and the zero of close(): wait while the stock rig still listens (closing it
        # first dropped the zero still in flight, in 4 of 8 runs)
        wait_until(lambda: len(stock.commands) >= 11, "the ten commands and the last zero at the stock rig", timeout_s=5)
    vels = np.array([c.vel for c in stock.commands])
    assert np.isfinite(vels).all() and np.abs(vels).max() <= VEL_LIMIT and np.abs(vels).max() > 0
    assert stock.commands[-1].zero and all(c.header == wire.LE for c in stock.commands)


@pytest.mark.parametrize("layout, says", [("cyberrunner_hard", r"the ball is 1[78]\d mm from the start of cyberrunner-hard"),
                                          ("test", "the ball was seen off the board")])
def test_a_corner_frame_is_refused_in_one_line_that_says_the_fix(sessions, layout, says):
    """The old default (origin at a corner: 0.138, 0.1155) sees the ball at the start 180 mm away (on the small
    test board, off the board): no episode, and the error names the frame the stock estimator uses."""
    board = layouts.load(layout)
    ros = RosRigConfig(origin_x_m=0.138, origin_y_m=0.1155, settle_frames=3, reset_timeout_s=2.0)
    with IndependentCyberRunner(sessions[1], board, RIG, seed=4) as stock, RosRig(sessions[0], board, RIG, ros) as rig:
        with pytest.raises(RigError) as caught:
            rig.reset(4)
        assert not rig._engaged
    text = str(caught.value)
    assert "\n" not in text
    assert re.search(says, text) and "--ros-origin-x-m 0 --ros-origin-y-m 0" in text
    assert not any(not c.zero for c in stock.commands)  # it never drove


def test_a_state_that_cannot_be_used_sends_zero_at_once(sessions, board):
    """With the watchdog and the fall out of reach, only the refusal can stop the motors: a malformed state
    while driving is answered with zero velocity before the next state comes."""
    ros = RosRigConfig(reset="none", settle_frames=2, reset_timeout_s=10.0, watchdog_frames=100_000, lost_frames=10_000,
                       stale_ms=60_000.0)
    start = np.array([*board.start, 0, 0, 0, 0])
    commands, arrived = [], threading.Condition()

    def on_command(sample):
        with arrived:
            commands.append(wire.command_of(sample.payload.to_bytes()))
            arrived.notify_all()

    listener = sessions[1].declare_subscriber(wire.data_key("bridge", 0, "/cyberrunner_dynamixel/cmd", wire.COMMAND),
                                              on_command)
    states = sessions[1].declare_publisher(wire.data_key("bridge", 0, "/cyberrunner_state_estimation/estimate_subimg",
                                                         wire.STATE_SUB))
    try:
        with RosRig(sessions[0], board, RIG, ros) as rig:
            wait_until(lambda: states.matching_status.matching, "the rig's subscription", timeout_s=5)
            feeding = threading.Event()
            feeding.set()

            def camera():
                while feeding.is_set():
                    states.put(wire.state_estimate_sub(start))
                    time.sleep(0.018)

            thread = threading.Thread(target=camera, daemon=True)
            thread.start()
            rig.reset(0)
            driving = [rig.step(np.array([1.0, -1.0])) for _ in range(3)]
            feeding.clear()
            thread.join()
            with arrived:
                sent = len(commands)
            assert any(np.any(c) for c in commands[:sent]) and all(o.running[0] for o in driving)
            stepping = threading.Thread(target=rig.step, args=(np.array([1.0, -1.0]),), daemon=True)
            stepping.start()  # its command goes out, then it waits for a state
            with arrived:
                assert arrived.wait_for(lambda: len(commands) > sent, timeout=5)
                assert np.any(commands[-1])
                before = len(commands)
            states.put(b"\x00\x01\x00\x00" + bytes(20))  # not a StateEstimateSub
            with arrived:
                assert arrived.wait_for(lambda: len(commands) > before, timeout=5), "no zero after a refused state"
                assert not np.any(commands[before])
            assert rig.refused == {"malformed": 1}
            states.put(wire.state_estimate_sub(start))  # the step goes on with the next state
            stepping.join(timeout=5)
    finally:
        listener.undeclare()
        states.undeclare()


def test_the_rigs_liveliness_tokens_are_rmw_zenohs(sessions, board):
    """The node, its subscription, publisher and service client, each as design.md's token format has it
    (tests/cyberrunner_wire.py's TOKEN and token(), built from the design, not from the project's code)."""
    ros = RosRigConfig(keys="rmw_zenoh", domain=5, settle_frames=2, reset_timeout_s=10.0, lost_frames=1000,
                       stale_ms=60_000.0)
    with IndependentCyberRunner(sessions[1], board, RIG, keys="rmw_zenoh", domain=5, seed=6) as stock:
        zid = str(sessions[0].info.zid())
        mine = lambda: {t for t in stock.seen_tokens if f"/{zid}/" in t}  # noqa: E731
        with RosRig(sessions[0], board, RIG, ros) as rig:
            wait_until(lambda: len(mine()) == 4, "the rig's four tokens", timeout_s=5)
            tokens = mine()
            rig.reset(6)
            rig.step(np.zeros(2))
            assert rig.node.mismatches == []
        wait_until(lambda: not mine(), "the tokens gone with the rig", timeout_s=5)
        for key in tokens:
            assert wire.TOKEN.match(key), key
        by_kind = {wire.TOKEN.match(t).group("kind"): wire.TOKEN.match(t) for t in tokens}
        node_id = int(by_kind["NN"].group("nid"))
        assert by_kind["NN"].group("eid") == str(node_id)
        expected = {
            "MS": ("/cyberrunner_state_estimation/estimate_subimg", wire.STATE_SUB, "::,1:,:,:,,"),
            "MP": ("/cyberrunner_dynamixel/cmd", wire.COMMAND, "::,1:,:,:,,"),
            "SC": ("/cyberrunner_dynamixel/reset", wire.RESET, "::,10:,:,:,,"),
        }
        assert wire.token(5, zid, node_id, node_id, "NN", "/", "labyrinth_rig") in tokens
        for kind, (name, type_name, qos) in expected.items():
            eid = int(by_kind[kind].group("eid"))
            assert wire.token(5, zid, node_id, eid, kind, "/", "labyrinth_rig", name, type_name, qos) in tokens
    assert len({int(m.group("eid")) for m in by_kind.values()}) == 4  # one id each
    attachments = [c.attachment for c in stock.commands]
    sequences = [wire.parse_attachment(a)[0] for a in attachments]
    assert sequences == sorted(sequences) and len(set(wire.parse_attachment(a)[2] for a in attachments)) == 1


@pytest.mark.parametrize("tokens", [True, False], ids=["from-its-token", "from-its-key"])
def test_a_publisher_with_another_type_hash_is_refused_in_one_line(sessions, board, tokens):
    """A stock rig built from another cyberrunner_interfaces (another hash for the same names): nothing it
    publishes is taken, and the reset's error says why, in one line, from its token or else from its key."""
    other = "RIHS01_" + "ab" * 32
    ros = RosRigConfig(keys="rmw_zenoh", reset="none", settle_frames=2, reset_timeout_s=1.5)
    with IndependentCyberRunner(sessions[1], board, RIG, keys="rmw_zenoh", seed=7, tokens=tokens,
                                state_hash=other) as stock, RosRig(sessions[0], board, RIG, ros) as rig:
        stock.start()
        with pytest.raises(RigError) as caught:
            rig.reset(7)
        assert stock.published > 0
        lines = rig.node.mismatches
    text = str(caught.value)
    assert "\n" not in text and len(lines) == 1 and lines[0] in text
    assert f"/cyberrunner_state_estimation/estimate_subimg as cyberrunner_interfaces::msg::dds_::StateEstimateSub_ {other}" \
        in text
    assert f"not cyberrunner_interfaces::msg::dds_::StateEstimateSub_ {wire.rihs01(wire.STATE_SUB)}" in text
    assert ("node /cyberrunner_state_estimation" if tokens else "a publisher") in text


def test_the_other_upstream_estimator_is_read_when_named(sessions, board):
    """Upstream's ``estimator`` node: StateEstimate on stateEstimation, with --ros-state-topic and --ros-state-type."""
    ros = RosRigConfig(keys="rmw_zenoh", state_topic="stateEstimation", state_type="StateEstimate", settle_frames=3,
                       reset_timeout_s=10.0)
    with IndependentCyberRunner(sessions[1], board, RIG, keys="rmw_zenoh", state_type="StateEstimate", seed=8) as stock, \
            RosRig(sessions[0], board, dataclasses.replace(RIG), ros) as rig:
        obs = rig.reset(8)
    np.testing.assert_allclose(obs.estimate[0, :2], stock.starts[-1], atol=0.005)


def test_halt_stops_the_board_at_once_and_keeps_it_stopped(sessions, board):
    """What the actor calls as soon as it is told to stop, before its last labels are in: zero now, from another
    thread, and every command after it zero (the watchdog out of reach, so only the halt can do it)."""
    ros = RosRigConfig(settle_frames=3, reset_timeout_s=10.0, watchdog_frames=100_000, lost_frames=1000,
                       stale_ms=60_000.0)
    with IndependentCyberRunner(sessions[1], board, RIG, seed=9) as stock, RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(9)
        for _ in range(3):
            rig.step(np.array([1.0, 1.0]))
        wait_until(lambda: len(stock.commands) >= 3 and not stock.commands[-1].zero, "the commands", timeout_s=5)
        halted = time.monotonic()
        threading.Thread(target=rig.halt).start()
        wait_until(lambda: stock.first_zero_after(halted) is not None, "the halt's zero", timeout_s=5)
        rig.step(np.array([1.0, 1.0]))
        rig.step(np.array([-1.0, 1.0]))
        wait_until(lambda: len([c for c in stock.commands if c.at > halted]) >= 3, "the steps' commands", timeout_s=5)
        assert all(c.zero for c in stock.commands if c.at > halted)
