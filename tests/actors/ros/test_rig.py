"""The physical rig's loop against the fake CyberRunner, over a real Zenoh router on loopback: the loop closes
over CDR in both key formats and equals the simulator's episode; the watchdog, the refusals and the last zero."""
from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from actors.baseline import BaselineController
from actors.episode import run_episode
from actors.ros.fake_cyberrunner import FakeCyberRunner
from actors.policy import NetworkController
from actors.sim.presets import preset
from actors.sim.rig import SimRig
from actors.rig_actor import initial_policy
from actors.ros.config import RigError, RosRigConfig
from actors.ros.rig import RosRig
from common import layout as layouts
from common.roles import Controller
from common.ros.keys import Attachment
from common.ros.messages import encode_state
from tests.waiting import wait_until

RIG = preset("real")


def wait_for(condition, timeout_s: float = 5.0, what: str = "the condition") -> None:
    wait_until(condition, what, timeout_s=timeout_s, every_s=0.005)


def controller_named(name: str, board):
    if name == "baseline":
        return BaselineController(board, RIG.model)
    policy = initial_policy(board.name, half_extent=board.half_extent, tilt_max=RIG.model.tilt_max, seed=3)
    return NetworkController(policy, layout=board)


# Each controller and each key scheme once in the default run, the other two pairs in the second lane (2 s each).
@pytest.mark.parametrize("name, keys", [("baseline", "bridge"), ("network", "rmw_zenoh"),
                                        pytest.param("baseline", "rmw_zenoh", marks=pytest.mark.slow),
                                        pytest.param("network", "bridge", marks=pytest.mark.slow)])
def test_an_episode_through_the_fake_rig_equals_the_simulators(sessions, board, keys, name):
    # Lockstep answers once per command: a state refused as stale under load would end the episode; no staleness.
    # The watchdog counts wall-clock frames: on a loaded machine (a fresh clone compiling the expert) the lockstep
    # rig once took 5 of them to answer, the watchdog sent zero and the episode diverged. It has a test of its own
    # (below); here it waits as long as the episode.
    ros = RosRigConfig(keys=keys, settle_frames=1, lost_frames=50, reset_timeout_s=5.0, stale_ms=60_000.0,
                       watchdog_frames=100_000, origin_x_m=0.2, sign_y=-1.0, sign_alpha=-1.0)  # a frame unlike the project's
    ctl = controller_named(name, board)
    seed = 11  # the baseline reaches the goal in 1271 steps; the random network wanders until its timeout
    rig_cfg = RIG if name == "baseline" else dataclasses.replace(RIG, timeout_s=8.0)
    with FakeCyberRunner(sessions[1], board, rig_cfg, ros, seed=seed, clock="lockstep"), \
            RosRig(sessions[0], board, rig_cfg, ros) as rig:
        through_ros = run_episode(rig, ctl, seed, record=True)
        stats = rig.stats()
    on_sim = run_episode(SimRig(board, rig_cfg), ctl, seed, record=True)
    assert through_ros.status == on_sim.status
    assert through_ros.steps == on_sim.steps
    # The frame's round trip moves a state by ~1e-17; the network computes in float32, which can round that
    # differently (1e-7 of a command): float32's tolerance for it, float64's for the baseline.
    np.testing.assert_allclose(through_ros.estimates, on_sim.estimates, atol=1e-6 if name == "network" else 1e-12)
    assert stats["refused"] == {} and stats["bad_commands"] == 0 and stats["watchdog_stops"] == 0
    if name == "baseline":
        assert on_sim.status == "goal"


def test_the_watchdog_stops_the_motors_when_the_state_stream_stops(sessions, board):
    ros = RosRigConfig(settle_frames=3, watchdog_frames=3, lost_frames=20, reset_timeout_s=5.0)
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=5, clock="realtime") as fake, \
            RosRig(sessions[0], board, RIG, ros) as rig:
        obs = rig.reset(5)
        for _ in range(5):
            obs = rig.step(np.array([0.5, -0.5]))
        assert obs.running[0]
        fake.pause()
        paused = time.monotonic()
        obs = rig.step(np.array([0.5, -0.5]))  # waits for a state that never comes: the fall, after lost_frames
        ended = time.monotonic()
        zeros = [t for t, v in fake.commands if t > paused and not v.any()]
        assert zeros, "no zero velocity reached the rig after its state stream stopped"
        assert zeros[0] - paused < (ros.watchdog_frames + 8) * RIG.dt  # well before the step gave up (20 frames)
        assert zeros[0] < ended
        assert rig.watchdog_stops == 1
        assert str(obs.status[0]) == "fell"


def test_zero_velocity_is_the_last_command_on_close(sessions, board):
    ros = RosRigConfig(settle_frames=2, reset_timeout_s=5.0)
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=6, clock="realtime") as fake:
        rig = RosRig(sessions[0], board, RIG, ros)
        try:
            rig.reset(6)
            for _ in range(4):
                rig.step(np.array([1.0, 1.0]))
            wait_for(lambda: any(v.any() for _, v in fake.commands), what="a non-zero command at the rig")
        finally:
            rig.close()
        wait_for(lambda: fake.commands and not fake.commands[-1][1].any(), what="the last command zero")
        n = len(fake.commands)
        time.sleep(10 * RIG.dt)  # nothing may come after the close: not the watchdog, not a late command
        assert len(fake.commands) == n


def test_a_non_finite_command_sends_zero_and_is_counted(sessions, board):
    ros = RosRigConfig(settle_frames=2, reset_timeout_s=5.0)
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=7, clock="realtime") as fake, \
            RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(7)
        rig.step(np.array([1.0, 1.0]))
        before = len(fake.commands)
        rig.step(np.array([np.nan, 1.0]))
        wait_for(lambda: len(fake.commands) > before, what="the command after the NaN")
        assert not fake.commands[before][1].any()
        assert rig.bad_commands == 1


def test_commands_are_clamped_to_the_rate_limit_and_scaled(sessions, board):
    ros = RosRigConfig(settle_frames=2, reset_timeout_s=5.0, command_scale=0.5, vel_limit=1e6)
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=8, clock="realtime") as fake, \
            RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(8)
        before = len(fake.commands)
        rig.step(np.array([100.0, -0.1]))
        wait_for(lambda: len(fake.commands) > before, what="the command")
        np.testing.assert_allclose(fake.commands[before][1], 0.5 * ros.gains * [RIG.model.rate_max, -0.1])


def test_dry_run_sends_only_zero(sessions, board):
    ros = RosRigConfig(settle_frames=2, reset_timeout_s=5.0, command_scale=0.0)
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=9, clock="realtime") as fake, \
            RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(9)
        for _ in range(5):
            rig.step(np.array([1.0, -1.0]))
        wait_for(lambda: len(fake.commands) >= 5, what="five commands")
        assert not any(v.any() for _, v in fake.commands)


@pytest.mark.parametrize("warm_ms", [4.0, 0.0])
def test_the_step_rehearses_only_as_the_frame_comes_near(sessions, board, warm_ms):
    """With warm_ms, a step sleeps until warm_ms before its frame is due (a period after the last frame), then
    rehearses until the frame comes; with 0 it sleeps until the frame and never rehearses."""
    ros = RosRigConfig(settle_frames=2, reset_timeout_s=5.0, warm_ms=warm_ms)
    steps = []
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=10, clock="realtime"), \
            RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(10)
        for _ in range(30):
            last, calls = rig._used.received, []
            rig.step(np.zeros(2), rehearse=lambda: calls.append(time.monotonic()))
            steps.append((last, calls, rig._used.received))
    if warm_ms == 0:
        assert not any(calls for _, calls, _ in steps)
        return
    rehearsed = [(last, calls, came) for last, calls, came in steps if calls]
    assert len(rehearsed) >= len(steps) // 3, f"only {len(rehearsed)} of {len(steps)} steps rehearsed"
    for last, calls, came in rehearsed:
        assert calls[0] >= last + RIG.dt - warm_ms * 1e-3 - 1e-4, "rehearsed before the frame came near"
        assert calls[-1] <= came + 0.005, "went on rehearsing after the frame came"
        assert calls[-1] <= last + RIG.dt + warm_ms * 1e-3, "went on rehearsing past warm_ms after the frame's time"


def test_without_a_frame_the_rehearsals_stop_warm_ms_past_its_time(sessions, board):
    ros = RosRigConfig(settle_frames=2, reset_timeout_s=5.0, warm_ms=3.0, lost_frames=6, watchdog_frames=3)
    calls = []
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=13, clock="realtime") as fake, \
            RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(13)
        rig.step(np.zeros(2))
        fake.pause()
        last = rig._used.received
        obs = rig.step(np.zeros(2), rehearse=lambda: calls.append(time.monotonic()))  # no frame: the fall
    assert str(obs.status[0]) == "fell"
    due = last + RIG.dt
    assert calls, "no rehearsal while the frame was awaited"
    assert calls[0] >= due - 3e-3 - 1e-4 and calls[-1] <= due + 3e-3, "rehearsed outside warm_ms of the frame's time"


def test_a_rehearsal_that_fails_leaves_the_step_and_the_next_ones_alone(sessions, board):
    ros = RosRigConfig(settle_frames=2, reset_timeout_s=5.0, warm_ms=4.0)
    calls = []

    def broken():
        calls.append(1)
        raise RuntimeError("a rehearsal that breaks")

    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=12, clock="realtime"), \
            RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(12)
        for _ in range(10):
            obs = rig.step(np.zeros(2), rehearse=broken)
            assert obs.running[0]
    assert len(calls) == 1


def test_stale_nan_off_board_and_malformed_states_are_refused_and_counted(sessions, board):
    ros = RosRigConfig(keys="rmw_zenoh", reset="none", settle_frames=1, reset_timeout_s=5.0)
    names = ros.names
    good = ros.to_rig(np.array([*board.start, 0.0, 0.0, 0.0, 0.0]))
    now_ns = time.time_ns()
    sent = [
        (b"\x00\x01\x00\x00garbage", now_ns),                                          # malformed
        (encode_state(np.where(np.arange(6) == 2, np.nan, good), names.state_kind), now_ns),  # NaN velocity
        (encode_state(good + np.array([1.0, 0, 0, 0, 0, 0]), names.state_kind), now_ns),  # 1 m off the board
        (encode_state(good, names.state_kind), now_ns - 2_000_000_000),  # 2 s old
        (encode_state(good, names.state_kind), None),  # good: what the reset keeps
    ]
    with RosRig(sessions[0], board, RIG, ros) as rig:
        # The reset takes the newest state after its start, one at a time: each state goes once the reset has
        # begun and the one before it has been judged, so none is passed over.
        begun = threading.Event()
        arrivals_now = rig._arrivals_now

        def mark():
            begun.set()
            return arrivals_now()

        rig._arrivals_now = mark
        publisher = sessions[2].declare_publisher(names.state_key)
        try:
            wait_for(lambda: publisher.matching_status.matching, what="the rig's subscription")
            def publish():
                assert begun.wait(5), "the reset never began"
                for judged, (payload, stamp) in enumerate(sent, 1):
                    attachment = Attachment(1, stamp if stamp is not None else time.time_ns(), bytes(16)).to_bytes()
                    publisher.put(payload, attachment=attachment)
                    if judged < len(sent):
                        wait_for(lambda: sum(rig.refused.values()) == judged, what=f"state {judged} refused")

            thread = threading.Thread(target=publish, daemon=True)
            thread.start()
            obs = rig.reset(0)
            thread.join(timeout=5)  # its last put may still hold the publisher when the sample has arrived
        finally:
            publisher.undeclare()
        np.testing.assert_allclose(obs.estimate[0, :2], board.start)
        assert rig.refused == {"malformed": 1, "non-finite": 1, "off-board": 1, "stale": 1}


def test_a_reset_service_that_does_not_answer_says_what_to_check(sessions, board):
    ros = RosRigConfig(reset="service", reset_timeout_s=0.5, reset_service="nobody/serves/this")
    with RosRig(sessions[0], board, RIG, ros) as rig:
        with pytest.raises(RigError, match="no reply from the reset service on nobody/serves/this.*--ros-reset key"):
            rig.reset(0)


def test_no_ball_after_the_reset_says_where_it_listened(sessions, board):
    ros = RosRigConfig(reset="none", reset_timeout_s=0.3, state_topic="silent/estimate")
    with RosRig(sessions[0], board, RIG, ros) as rig:
        with pytest.raises(RigError, match="no ball seen on silent/estimate"):
            rig.reset(0)


def test_config_refuses_what_would_drive_wrongly():
    with pytest.raises(ValueError, match="sign_x must be"):
        RosRigConfig(sign_x=2.0)
    with pytest.raises(ValueError, match="command_scale"):
        RosRigConfig(command_scale=1.5)
    with pytest.raises(ValueError, match="reset"):
        RosRigConfig(reset="magic")
    ros = RosRigConfig(origin_x_m=0.1, sign_x=-1.0, sign_beta=-1.0)
    state = np.array([0.01, -0.02, 0.3, 0.4, 0.05, 0.06])
    np.testing.assert_allclose(ros.to_project(ros.to_rig(state)), state)
    np.testing.assert_allclose(ros.command_of(ros.velocities([0.3, -0.2])), [0.3, -0.2])


class Push(Controller):
    """Tilts one way for ever: on brio the ball drops into the hole beside the start in 17 steps."""

    def reset(self, seed):
        pass

    def act(self, state, context):
        return np.array([1.5, 0.0])


@pytest.mark.parametrize("lost_frames", [30])
def test_the_ball_lost_by_the_estimator_ends_the_episode_as_a_fall(sessions, lost_frames):
    brio = layouts.load("brio")
    ros = RosRigConfig(settle_frames=1, lost_frames=lost_frames, reset_timeout_s=5.0, stale_ms=60_000.0)
    with FakeCyberRunner(sessions[1], brio, RIG, ros, seed=11, clock="lockstep"), \
            RosRig(sessions[0], brio, RIG, ros) as rig:
        result = run_episode(rig, Push(), 11)
        unseen = rig.unseen
    on_sim = run_episode(SimRig(brio, RIG), Push(), 11)
    assert on_sim.status == result.status == "fell"
    assert result.steps == on_sim.steps
    assert unseen == 1  # the NaN of the fall; then silence (lockstep sends no more) until lost_frames have passed


def test_full_collections_wait_for_the_reset_and_the_interpreter_gets_its_settings_back(sessions, board):
    """During an episode the full garbage collection (up to 81 ms measured: four frames) is held off; the rig
    collects and freezes at each reset instead, with the motors stopped; closing it restores gc's settings."""
    import gc

    from actors.ros.collector import HELD_OFF

    before = gc.get_threshold()
    ros = RosRigConfig(settle_frames=1, reset_timeout_s=5.0, stale_ms=60_000.0, watchdog_frames=100_000)
    with FakeCyberRunner(sessions[1], board, RIG, ros, seed=3, clock="lockstep"), \
            RosRig(sessions[0], board, RIG, ros) as rig:
        rig.reset(3)
        assert gc.get_threshold() == (before[0], before[1], HELD_OFF) and gc.get_freeze_count() > 0
        rig.step(np.zeros(2))
        rig.reset(4)
        assert rig.stats()["full_collections"] == 2
    assert gc.get_threshold() == before and gc.get_freeze_count() == 0
