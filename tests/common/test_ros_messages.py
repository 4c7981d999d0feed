"""The rig's ROS 2 messages on the wire: CDR checked against bytes derived by hand from the standard, the two
key formats, rmw_zenoh's attachment.

CDR (OMG DDS-XTypes, plain CDR as ROS 2 sends it): a 4-byte encapsulation header (0x00 0x01 for little endian,
0x00 0x00 for big endian, then two option bytes), then the fields in order, each aligned to its own size counted
from the end of the header. Six float64 fields therefore follow the header with no padding.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest

from common import ros_messages as rm
from common.ros_keys import Attachment, AttachmentSource, RosNames


def test_a_state_estimate_is_the_header_and_six_little_endian_doubles():
    state = np.array([0.1, -0.2, 0.003, -0.004, 0.05, -0.06])
    by_hand = b"\x00\x01\x00\x00" + struct.pack("<6d", *state)
    assert rm.encode_state(state) == by_hand
    np.testing.assert_array_equal(rm.decode_state(by_hand), state)


def test_a_big_endian_sample_decodes_too():
    by_hand = b"\x00\x00\x00\x00" + struct.pack(">6d", 1, 2, 3, 4, 5, 6)
    np.testing.assert_array_equal(rm.decode_state(by_hand), [1, 2, 3, 4, 5, 6])


def test_commands_and_the_reset_service_by_hand():
    assert rm.encode_command(12.5, -200.0) == b"\x00\x01\x00\x00" + struct.pack("<2d", 12.5, -200.0)
    assert rm.encode(rm.RESET_REQUEST, (50,)) == b"\x00\x01\x00\x00" + struct.pack("<H", 50)
    assert rm.encode(rm.RESET_RESPONSE, (1,)) == b"\x00\x01\x00\x00" + struct.pack("<b", 1)
    assert rm.decode(rm.RESET_RESPONSE, b"\x00\x01\x00\x00\x01") == (1,)


def test_the_ball_not_seen_keeps_its_nan():
    assert np.isnan(rm.decode_state(rm.encode_state(np.full(6, np.nan)))).all()


@pytest.mark.parametrize("payload, says", [
    (b"", "not CDR"),
    (b"\x07\x07\x00\x00" + bytes(48), "not CDR"),
    (b"\x00\x01\x00\x00" + bytes(30), "do not decode"),
    (b"\x00\x01\x00\x00" + bytes(56), "do not decode"),  # a longer message: another type on this topic
])
def test_a_payload_that_is_not_a_state_says_so(payload, says):
    with pytest.raises(rm.RosPayloadError, match=says):
        rm.decode_state(payload)


def test_type_hashes_follow_rep_2011():
    # std_msgs/msg/String's hash as rmw_zenoh's documentation shows it in a key: the hashing we rely on.
    from rosbags.typesys import Stores, get_typestore

    assert get_typestore(Stores.ROS2_JAZZY).hash_rihs01("std_msgs/msg/String") == \
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    assert rm.STATE.type_hash.startswith("RIHS01_") and len(rm.STATE.type_hash) == 7 + 64
    assert rm.STATE.type_hash != rm.COMMAND.type_hash
    assert rm.COMMAND.dds_name == "cyberrunner_interfaces::msg::dds_::DynamixelVel_"


def test_the_bridge_maps_a_topic_to_its_path():
    names = RosNames()
    assert names.state_key == "cyberrunner_state_estimation/estimate"
    assert names.command_key == "cyberrunner_dynamixel/cmd"
    assert names.reset_key == "cyberrunner_dynamixel/reset"
    assert RosNames(namespace="/rig1/").command_key == "rig1/cyberrunner_dynamixel/cmd"
    assert not names.attached


def test_rmw_zenoh_keys_carry_domain_type_and_hash():
    names = RosNames(keys="rmw_zenoh", domain=7)
    assert names.command_key == f"7/cyberrunner_dynamixel/cmd/cyberrunner_interfaces::msg::dds_::DynamixelVel_/{rm.COMMAND.type_hash}"
    assert names.state_key == "7/cyberrunner_state_estimation/estimate/cyberrunner_interfaces::msg::dds_::StateEstimate_/*"
    assert names.reset_key.startswith("7/cyberrunner_dynamixel/reset/cyberrunner_interfaces::srv::dds_::DynamixelReset_/")
    assert names.attached


def test_the_attachment_is_two_int64_and_the_gid_with_its_length():
    raw = Attachment(3, 1_700_000_000_123_456_789, bytes(range(16))).to_bytes()
    assert raw == struct.pack("<qq", 3, 1_700_000_000_123_456_789) + b"\x10" + bytes(range(16))
    assert Attachment.parse(raw) == Attachment(3, 1_700_000_000_123_456_789, bytes(range(16)))
    assert Attachment.parse(b"\x01\x02") is None and Attachment.parse(None) is None
    source = AttachmentSource()
    first, second = Attachment.parse(source.next()), Attachment.parse(source.next())
    assert (first.sequence, second.sequence) == (1, 2) and first.gid == second.gid


@pytest.mark.parametrize("bad", [{"keys": "dds"}, {"state_topic": "a/*"}, {"domain": -1}])
def test_bad_names_are_refused(bad):
    with pytest.raises(ValueError, match="ros"):
        RosNames(**bad)
