"""Record and replay the rig's topics over a real Zenoh router: a replayed run's states make an actor send the
recorded commands again, in order; the two commands' command lines; their refusals."""
from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
import time

import numpy as np
import pytest
import zenoh

from actors.sim import presets
from actors.episode import run_episode
from actors.ros.fake_cyberrunner import FakeCyberRunner
from actors.policy import NetworkController
from actors.rig_actor import initial_policy
from actors.ros.config import RosRigConfig
from actors.ros.rig import RosRig
from common.ros import mcap as ros_mcap
from common.roles import StepContext
from common.ros.keys import Attachment
from common.ros.messages import COMMAND, STATE_SUB as STATE, decode_command, decode_state, encode_command, encode_state
from common.wire.transport import Bus, TransportConfig, open_session, router_config
from deploy.cli import main
from deploy.net import free_port
from deploy.ros_bag import Recorder, replay

TIMEOUT_S = 10.0
PATIENT = {"transport": {"link": {"tx": {"queue": {"congestion_control": {"drop": {"wait_before_drop": 1_000_000}}}}}}}
"""The rig's commands go out with CongestionControl.DROP, which gives up on a full queue after 1 ms: on a loaded
test machine a hop could drop one before the recorder has it. Here every hop waits up to 1 s."""


@dataclasses.dataclass(frozen=True)
class Net:
    endpoint: str
    config_file: str

    @property
    def flags(self) -> list[str]:
        return ["--connect", self.endpoint, "--zenoh-config", self.config_file]


@pytest.fixture
def net(tmp_path):
    config = tmp_path / "zenoh.json5"
    config.write_text(json.dumps(PATIENT))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(dataclasses.replace(router_config(endpoint), config_file=str(config)))
    try:
        yield Net(endpoint, str(config))
    finally:
        router.close()


def client(stack: contextlib.ExitStack, net: Net) -> zenoh.Session:
    session = open_session(TransportConfig(connect=(net.endpoint,), config_file=net.config_file))
    stack.callback(session.close)
    return session


def wait_for_match(entity, timeout_s: float) -> bool:
    """Whether a subscriber (a queryable, for a querier) matches ``entity`` within ``timeout_s``."""
    until = time.monotonic() + timeout_s
    return Bus.wait_for_subscribers(entity, give_up=lambda: time.monotonic() >= until)


def matched(entity, what: str) -> None:
    try:
        assert wait_for_match(entity, TIMEOUT_S), f"nothing matched {what} ({entity.key_expr}) in {TIMEOUT_S} s"
    finally:
        entity.undeclare()


class ReplayedActor:
    """What the rig actor does with each state it hears, without a RosRig: the controller's command for the
    state (in the project's frame, clamped and mapped to servo speeds as RosRig does), published from the
    subscriber's callback before the next state is taken; a ball not seen gets none."""

    def __init__(self, session: zenoh.Session, ros: RosRigConfig, controller, rate_max: float):
        self.ros, self.controller, self.rate_max = ros, controller, rate_max
        self.publisher = session.declare_publisher(ros.names.command_key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.subscriber = session.declare_subscriber(ros.names.state_key, self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        rig_state = decode_state(sample.payload.to_bytes(), self.ros.state_kind)
        if np.isnan(rig_state[:2]).any():
            return
        command = self.controller.act(self.ros.to_project(rig_state), StepContext(0, 0))
        self.publisher.put(encode_command(*self.ros.velocities(np.clip(command, -self.rate_max, self.rate_max))))


def commands(path, ros: RosRigConfig) -> np.ndarray:
    topic = ros.names.topic(ros.command_topic)
    return np.array([decode_command(m.payload) for m in ros_mcap.read(path, {topic: COMMAND})]).reshape(-1, 2)


def test_a_replayed_run_makes_the_actor_send_the_recorded_commands_in_order(net, tmp_path, test_board):
    """A network drives the fake CyberRunner (lockstep) through a RosRig while the recorder listens; the
    recording's states, replayed into an actor without a rig, make it send the same commands again.

    The network (random weights, inputs the estimate alone) is a pure function of the state, as the replay
    needs. The rig's commands are one per step, and its zero velocity at the episode's end and at close (a
    rig that never drove sends no stop before its first reset). Its steps acted on consecutive recorded
    states from the reset's on."""
    rig_config = dataclasses.replace(presets.preset("real"), timeout_s=1.0)
    ros = RosRigConfig(settle_frames=1, watchdog_frames=10_000, stale_ms=60_000.0)
    names = ros.names
    state_topic, command_topic = ros_mcap.rig_topics(names)
    policy = initial_policy(test_board.name, half_extent=test_board.half_extent, tilt_max=rig_config.model.tilt_max, seed=3)
    controller = NetworkController(policy, inference="numpy")
    first, second = tmp_path / "run.mcap", tmp_path / "replayed.mcap"

    with contextlib.ExitStack() as stack:
        recorder = stack.enter_context(Recorder(client(stack, net), names, first))
        probe = client(stack, net)
        matched(probe.declare_publisher(names.state_key), "the recorder's states")
        matched(probe.declare_publisher(names.command_key), "the recorder's commands")
        fake = stack.enter_context(FakeCyberRunner(client(stack, net), test_board, rig_config, ros, seed=4,
                                                   clock="lockstep"))
        rig_session = client(stack, net)
        matched(rig_session.declare_querier(names.reset_key), "the fake rig's reset service")
        with RosRig(rig_session, test_board, rig_config, ros) as rig:
            result = run_episode(rig, controller, seed=4, record=True)
        steps = result.steps
        assert steps >= 20 and result.status in ("timeout", "fell", "goal")
        assert recorder.wait_for({state_topic: steps + 1, command_topic: steps + 2}, TIMEOUT_S), recorder.counts
        fake.close()
    recorded = commands(first, ros)
    assert len(recorded) == steps + 2 and not recorded[[-2, -1]].any()  # the rig's stops after the steps
    assert np.abs(recorded[:steps]).max() > 1.0  # the network drives: not all zero

    states = [decode_state(m.payload, STATE) for m in ros_mcap.read(first, {state_topic: STATE})]
    seen = np.array([ros.to_project(s) for s in states if np.isfinite(s[:2]).all()])
    k = int(np.argmin(np.abs(seen[:2] - result.estimates[0]).sum(axis=1)))  # the first state the rig acted on
    np.testing.assert_array_equal(seen[k:k + steps], result.estimates)  # and the next ones, as recorded
    with contextlib.ExitStack() as stack:
        recorder = stack.enter_context(Recorder(client(stack, net), names, second))
        matched(client(stack, net).declare_publisher(names.command_key), "the second recorder's commands")
        actor = ReplayedActor(client(stack, net), ros, controller, rig_config.model.rate_max)
        assert wait_for_match(actor.publisher, TIMEOUT_S)  # its state subscriber, declared first, is known too
        published = replay(client(stack, net), first, names, rate=20.0, wait_s=TIMEOUT_S)
        assert published == {state_topic: len(states)}
        assert recorder.wait_for({state_topic: len(states), command_topic: len(seen)}, TIMEOUT_S), recorder.counts
    again = commands(second, ros)
    assert len(again) == len(seen)
    np.testing.assert_allclose(again[k:k + steps], recorded[:steps], rtol=1e-12, atol=1e-12)
    replayed_states = [m.payload for m in ros_mcap.read(second, {state_topic: STATE})]
    assert replayed_states == [m.payload for m in ros_mcap.read(first, {state_topic: STATE})]


def test_record_and_replay_on_the_command_line_with_rmw_zenoh_keys(net, tmp_path, capsys):
    """``labyrinth record --duration`` writes what a rig publishes; ``labyrinth replay --topics all`` puts it
    back, with rmw_zenoh's attachment on every sample."""
    ros = RosRigConfig(keys="rmw_zenoh", domain=3, namespace="/rig1")
    names = ros.names
    flags = [*net.flags, "--ros-keys", "rmw_zenoh", "--ros-domain", "3", "--ros-namespace", "/rig1"]
    path = tmp_path / "rig.mcap"
    sent = [encode_state([0.14 + 0.001 * i, 0.1, 0.0, 0.0, 0.0, 0.0], STATE) for i in range(5)]
    with contextlib.ExitStack() as stack:
        session = client(stack, net)
        states = session.declare_publisher(names.state_key)
        cmds = session.declare_publisher(names.command_key)

        def rig():  # publishes once the recorder listens
            if wait_for_match(states, TIMEOUT_S) and wait_for_match(cmds, TIMEOUT_S):
                for payload in sent:
                    states.put(payload)
                    cmds.put(encode_command(10.0, -10.0))

        thread = threading.Thread(target=rig)
        thread.start()
        code = main(["record", "--out", str(path), "--duration", "2", *flags])
        thread.join(TIMEOUT_S)
    out = json.loads(capsys.readouterr().out)
    state_topic, command_topic = "/rig1/cyberrunner_state_estimation/estimate_subimg", "/rig1/cyberrunner_dynamixel/cmd"
    assert code == 0 and out == {"out": str(path), "messages": {state_topic: 5, command_topic: 5}}

    heard: dict[str, list] = {"state": [], "command": []}
    arrived = threading.Condition()

    def hear(kind, sample):
        with arrived:
            heard[kind].append((sample.payload.to_bytes(), Attachment.parse(sample.attachment)))
            arrived.notify_all()

    with contextlib.ExitStack() as stack:
        session = client(stack, net)
        for kind, key in (("state", names.state_key), ("command", names.command_key)):
            stack.callback(session.declare_subscriber(key, lambda s, kind=kind: hear(kind, s)).undeclare)
        matched(client(stack, net).declare_publisher(names.command_key), "the listener's commands")
        code = main(["replay", str(path), "--topics", "all", "--rate", "50", "--wait", str(TIMEOUT_S), *flags])
        assert code == 0
        printed = json.loads(capsys.readouterr().out)
        assert printed["published"] == {state_topic: 5, command_topic: 5} and printed["stopped"] is False
        with arrived:
            assert arrived.wait_for(lambda: len(heard["state"]) == len(heard["command"]) == 5, TIMEOUT_S), heard
    assert [payload for payload, _ in heard["state"]] == sent
    attachments = [a for _, a in heard["state"]]
    assert all(a is not None for a in attachments) and [a.sequence for a in attachments] == [1, 2, 3, 4, 5]
    assert len(heard["command"]) == 5 and all(a is not None for _, a in heard["command"])


def test_replay_keeps_the_recorded_spacing_divided_by_the_rate(net, tmp_path):
    names = RosRigConfig().names
    path = tmp_path / "spaced.mcap"
    with ros_mcap.McapWriter(path, ros_mcap.rig_topics(names)) as out:
        for i in range(5):  # 100 ms apart: 400 ms from the first to the last
            out.write(names.topic(names.state_topic), encode_state(np.full(6, i), STATE), log_time_ns=10**18 + i * 10**8)
    arrivals, all_in = [], threading.Event()

    def on_state(sample):
        arrivals.append(time.monotonic())
        if len(arrivals) == 5:
            all_in.set()

    with contextlib.ExitStack() as stack:
        session = client(stack, net)
        stack.callback(session.declare_subscriber(names.state_key, on_state).undeclare)
        published = replay(client(stack, net), path, names, rate=2.0, wait_s=TIMEOUT_S)
        assert sum(published.values()) == 5 and all_in.wait(TIMEOUT_S)
    # 400 ms over a rate of 2: the first arrival may come late on a fresh route (a CI run measured 189.98 ms), and
    # a span at or above the recorded 400 ms would be a replay that ignored the rate
    assert 0.15 <= arrivals[-1] - arrivals[0] < 0.38


def test_replay_refuses_a_file_that_is_not_a_recording_and_a_missing_subscriber(net, tmp_path, capsys):
    bad = tmp_path / "run.mcap"
    bad.write_text("not a recording")
    assert main(["replay", str(bad), *net.flags, "--wait", "0"]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    good = tmp_path / "good.mcap"
    names = RosRigConfig().names
    with ros_mcap.McapWriter(good, ros_mcap.rig_topics(names)) as out:
        out.write(names.topic(names.state_topic), encode_state(np.zeros(6), STATE))
    assert main(["replay", str(good), *net.flags, "--wait", "0.3"]) == 2
    err = capsys.readouterr().err
    assert "nobody subscribes to cyberrunner_state_estimation/estimate_subimg after 0.3 s" in err and "--wait 0" in err
    assert main(["replay", str(good), *net.flags, "--wait", "0", "--topics", "all",
                 "--ros-command-topic", "other/cmd"]) == 2
    assert "no channel of topic /other/cmd" in capsys.readouterr().err
