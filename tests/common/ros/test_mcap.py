"""MCAP recordings of the rig's topics: bytes and times kept, ROS's own reader decodes them, bad files refused."""
from __future__ import annotations

import logging
import warnings

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from common.ros import mcap as ros_mcap
from common.ros.keys import RosNames
from common.ros.mcap import McapWriter, RosMcapError
from common.ros.messages import COMMAND, decode_command, decode_state, encode_command, encode_state

NAMES = RosNames(namespace="/rig1")
STATE = NAMES.state_kind  # StateEstimateSub, upstream's estimator_sub
STATE_TOPIC, COMMAND_TOPIC = ros_mcap.rig_topics(NAMES)
T0 = 1_760_000_000_000_000_000


def sample_messages(n: int = 40) -> list[ros_mcap.RosMessage]:
    """States and commands interleaved, 18 ms apart, with a NaN state and a payload that is not CDR among them."""
    out = []
    for i in range(n):
        state = np.array([0.1 + i * 1e-3, 0.05, 0.01 * i, -0.02, 0.001 * i, -0.003])
        if i == 7:
            state[0] = np.nan  # the estimator's "not seen"
        out.append(ros_mcap.RosMessage(STATE_TOPIC, T0 + i * 18_000_000, encode_state(state, STATE)))
        payload = b"\x07garbage" if i == 11 else encode_command(3.5 * i, -1.25 * i)
        out.append(ros_mcap.RosMessage(COMMAND_TOPIC, T0 + i * 18_000_000 + 2_000_000, payload))
    return out


def write(path, messages, topics=None, **kwargs):
    with McapWriter(path, topics or ros_mcap.rig_topics(NAMES), **kwargs) as out:
        for m in messages:
            out.write(m.topic, m.payload, log_time_ns=m.log_time_ns)
    return path


def test_write_then_read_gives_the_same_bytes_and_times_in_order(tmp_path):
    messages = sample_messages()
    path = write(tmp_path / "run.mcap", messages)
    assert list(ros_mcap.read(path, ros_mcap.rig_topics(NAMES))) == messages
    only_states = list(ros_mcap.read(path, {STATE_TOPIC: STATE}))
    assert only_states == [m for m in messages if m.topic == STATE_TOPIC]


def test_the_file_is_a_ros2_recording_that_the_ros_reader_decodes(tmp_path):
    """mcap-ros2-support (ROS's own MCAP reader for Python: its decoder, and read_ros2_messages, deprecated in its
    favour) parses the .msg schemas and decodes every message to the values written."""
    messages = sample_messages(10)
    path = write(tmp_path / "run.mcap", messages)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = list(reader.iter_decoded_messages())
    assert len(decoded) == len(messages)
    for (schema, channel, message, ros), sent in zip(decoded, messages):
        kind = STATE if sent.topic == STATE_TOPIC else COMMAND
        assert (schema.name, schema.encoding, schema.data.decode()) == (kind.name, "ros2msg", kind.schema)
        assert (channel.topic, channel.message_encoding) == (sent.topic, "cdr")
        assert message.log_time == sent.log_time_ns and message.data == sent.payload
        fields = ros.state if kind is STATE else ros
        values = [getattr(fields, f) for f in (STATE.uses[0] if kind is STATE else kind).fields]
        ours = decode_state(sent.payload, STATE) if kind is STATE else decode_command(sent.payload)
        np.testing.assert_array_equal(values, ours)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    states = list(read_ros2_messages(str(path), topics=[STATE_TOPIC]))
    assert [m.log_time_ns for m in states] == [m.log_time_ns for m in messages if m.topic == STATE_TOPIC]
    state = states[3].ros_msg.state
    assert (states[3].ros_msg.subimg.width, states[3].ros_msg.subimg.encoding) == (64, "8UC3")  # the image kept
    assert (state.x_b, state.y_b, state.x_b_dot, state.y_b_dot, state.alpha, state.beta) == pytest.approx(
        (0.103, 0.05, 0.03, -0.02, 0.003, -0.003))


def test_rig_states_keeps_the_unseen_frames_and_leaves_out_what_is_not_a_state(tmp_path, caplog):
    messages = sample_messages(12)
    messages.insert(4, ros_mcap.RosMessage(STATE_TOPIC, T0 + 1, b"\x00\x01\x00\x00short"))
    path = write(tmp_path / "run.mcap", messages)
    with caplog.at_level(logging.WARNING, logger="common.ros.mcap"):
        states = ros_mcap.rig_states(path, NAMES)
    assert states.shape == (12, 6)
    assert np.isnan(states[7, 0]) and np.isfinite(np.delete(states, 7, axis=0)).all()
    assert states[3, 0] == pytest.approx(0.103)
    assert "1 of 13 messages on /rig1/cyberrunner_state_estimation/estimate_subimg left out" in caplog.text


def test_a_file_that_is_not_mcap_is_refused_saying_what_it_is(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_text('{"schema": "labyrinth-recording"}')
    with pytest.raises(RosMcapError, match=r"run.mcap: not an MCAP file \(it starts with b'\{\"schema'.*labyrinth record"):
        ros_mcap.read(path, ros_mcap.rig_topics(NAMES))
    path.write_bytes(b"")
    with pytest.raises(RosMcapError, match=r"not an MCAP file \(it starts with b''"):
        ros_mcap.read(path, ros_mcap.rig_topics(NAMES))
    with pytest.raises(RosMcapError, match="no such file"):
        ros_mcap.read(tmp_path / "absent.mcap", ros_mcap.rig_topics(NAMES))


def test_a_file_without_the_rigs_topics_names_what_it_holds_and_the_flags_to_pass(tmp_path):
    path = write(tmp_path / "run.mcap", sample_messages(3))
    other = RosNames()  # no namespace: /cyberrunner_state_estimation/estimate_subimg is not in the file
    with pytest.raises(RosMcapError) as caught:
        ros_mcap.read(path, ros_mcap.rig_topics(other))
    text = str(caught.value)
    assert "no channel of topic /cyberrunner_state_estimation/estimate_subimg" in text
    assert f"{STATE_TOPIC} ({STATE.name})" in text and f"{COMMAND_TOPIC} ({COMMAND.name})" in text
    assert "--ros-state-topic" in text and "--ros-namespace" in text


def test_a_topic_of_another_type_is_refused(tmp_path):
    path = write(tmp_path / "run.mcap", [ros_mcap.RosMessage(STATE_TOPIC, T0, encode_command(1, 2))],
                 topics={STATE_TOPIC: COMMAND})
    with pytest.raises(RosMcapError, match=f"{STATE_TOPIC} carries {COMMAND.name}, not {STATE.name}"):
        ros_mcap.read(path, {STATE_TOPIC: STATE})


def test_a_recording_cut_short_is_read_as_far_as_it_goes(tmp_path, caplog):
    """A killed recorder leaves no summary: the complete chunks are still read, with a warning."""
    messages = sample_messages(200)
    path = write(tmp_path / "run.mcap", messages, chunk_size=512)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with caplog.at_level(logging.WARNING, logger="common.ros.mcap"):
        got = list(ros_mcap.read(cut, ros_mcap.rig_topics(NAMES)))
    assert 100 < len(got) < len(messages) and got == messages[: len(got)]
    assert "the file ends early" in caplog.text
