"""The rig's ROS 2 messages on the wire: CDR checked against bytes derived by hand from the standard (here and in
tests/cyberrunner_wire.py, which knows nothing of the project's code), the encapsulation's padding, the type
hashes against an independent REP-2011 implementation and ROS's own hashes, the two key formats, rmw_zenoh's
attachment.

CDR (OMG DDS-XTypes, plain CDR as ROS 2 sends it): a 4-byte encapsulation header (0x00 0x01 for little endian,
0x00 0x00 for big endian, then two option bytes), then the fields in order, each aligned to its own size counted
from the end of the header. Six float64 fields therefore follow the header with no padding.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest

from common.ros import messages as rm
from common.ros.keys import Attachment, AttachmentSource, RosNames
from tests import cyberrunner_wire as wire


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
    (b"\x07\x07\x00\x00" + bytes(48), "not plain CDR"),
    (b"\x00\x07\x00\x00" + bytes(48), "not plain CDR.*CDR2_LE"),
    (b"\x00\x01\x00\x03" + bytes(2), "counts 3 bytes of padding"),
    (b"\x00\x01\x00\x00" + bytes(30), "do not decode"),
    (b"\x00\x01\x00\x00" + bytes(56), "do not decode"),  # a longer message: another type on this topic
])
def test_a_payload_that_is_not_a_state_says_so(payload, says):
    with pytest.raises(rm.RosPayloadError, match=says):
        rm.decode_state(payload)


def test_a_padded_reply_decodes_as_the_options_count_its_padding():
    """XTypes 7.6.3.1.2: the options' two lowest bits count the padding after the data; CycloneDDS sends a 1-byte
    response so (``00 01 00 03 01 00 00 00``). Unpadded, or padded to the alignment with options 0, it decodes
    too; padding beyond what the options count and the alignment allows does not."""
    assert wire.PADDED_RESET_REPLY == bytes.fromhex("0001000301000000")
    assert rm.decode(rm.RESET_RESPONSE, wire.PADDED_RESET_REPLY) == (1,)
    assert rm.decode(rm.RESET_RESPONSE, bytes.fromhex("0001000001")) == (1,)
    assert rm.decode(rm.RESET_RESPONSE, bytes.fromhex("0001000001000000")) == (1,)
    assert rm.decode(rm.RESET_REQUEST, bytes.fromhex("000100023200") + bytes(2)) == (50,)
    np.testing.assert_array_equal(rm.decode_state(b"\x00\x01\x00\x00" + struct.pack("<6d", *range(6))), range(6))
    with pytest.raises(rm.RosPayloadError, match="do not decode"):
        rm.decode(rm.RESET_RESPONSE, bytes.fromhex("000100000100000000000000"))


def test_a_state_estimate_sub_is_the_state_then_the_ball_image():
    """StateEstimateSub as upstream's estimator_sub sends it, packed by hand (tests/cyberrunner_wire.py): the
    state, then cv_bridge's 64x64 8UC3 image with a default header; 12,384 bytes with the CDR header."""
    state = np.array([0.01, -0.02, 0.3, -0.4, 0.05, -0.06])
    pixels = bytes(range(256)) * 48
    by_hand = wire.state_estimate_sub(state, pixels)
    assert len(by_hand) == 12_384
    np.testing.assert_array_equal(rm.decode_state(by_hand, rm.STATE_SUB), state)
    image = rm.decode_message(rm.STATE_SUB, by_hand).subimg
    assert (image.height, image.width, image.encoding, image.step) == (64, 64, "8UC3", 192)
    assert bytes(image.data) == pixels
    assert rm.encode_state(state, rm.STATE_SUB) == wire.state_estimate_sub(state)
    with pytest.raises(rm.RosPayloadError, match="do not decode"):  # a StateEstimate where a StateEstimateSub goes
        rm.decode_state(wire.state_estimate(state), rm.STATE_SUB)


@pytest.mark.parametrize("name", sorted(wire.KNOWN_HASHES))
def test_the_independent_hashing_gives_ros_own_hashes(name):
    """The test's REP-2011 implementation (tests/cyberrunner_wire.py) is checked against ROS 2's hashes of two
    messages and two services, so that its agreement with the project's below means something."""
    assert wire.rihs01(name) == wire.KNOWN_HASHES[name]


@pytest.mark.parametrize("ours, theirs", [(rm.STATE, wire.STATE), (rm.STATE_SUB, wire.STATE_SUB),
                                          (rm.COMMAND, wire.COMMAND), (rm.RESET, wire.RESET), (rm.IMAGE, wire.IMAGE)])
def test_type_hashes_follow_rep_2011(ours, theirs):
    assert ours.name == theirs
    assert ours.type_hash == wire.rihs01(theirs)
    assert ours.dds_name == wire.dds_name(theirs)


def test_the_bridge_maps_a_topic_to_its_path():
    names = RosNames()
    assert names.state_key == wire.data_key("bridge", 0, "/cyberrunner_state_estimation/estimate_subimg", wire.STATE_SUB)
    assert names.command_key == "cyberrunner_dynamixel/cmd"
    assert names.reset_key == "cyberrunner_dynamixel/reset"
    assert RosNames(namespace="/rig1/").command_key == "rig1/cyberrunner_dynamixel/cmd"
    assert not names.attached


def test_rmw_zenoh_keys_carry_domain_type_and_the_exact_hash():
    names = RosNames(keys="rmw_zenoh", domain=7)
    assert names.command_key == wire.data_key("rmw_zenoh", 7, "/cyberrunner_dynamixel/cmd", wire.COMMAND)
    assert names.state_key == wire.data_key("rmw_zenoh", 7, "/cyberrunner_state_estimation/estimate_subimg",
                                            wire.STATE_SUB)
    assert names.reset_key == wire.data_key("rmw_zenoh", 7, "/cyberrunner_dynamixel/reset", wire.RESET)
    old = RosNames(keys="rmw_zenoh", state_topic="stateEstimation", state_type="StateEstimate")
    assert old.state_key == wire.data_key("rmw_zenoh", 0, "/stateEstimation", wire.STATE)
    assert names.attached


def test_the_attachment_is_two_int64_and_the_gid_with_its_length():
    raw = Attachment(3, 1_700_000_000_123_456_789, bytes(range(16))).to_bytes()
    assert raw == wire.attachment(3, 1_700_000_000_123_456_789, bytes(range(16)))
    assert Attachment.parse(raw) == Attachment(3, 1_700_000_000_123_456_789, bytes(range(16)))
    assert Attachment.parse(b"\x01\x02") is None and Attachment.parse(None) is None
    source = AttachmentSource()
    first, second = Attachment.parse(source.next()), Attachment.parse(source.next())
    assert (first.sequence, second.sequence) == (1, 2) and first.gid == second.gid


@pytest.mark.parametrize("bad", [{"keys": "dds"}, {"state_topic": "a/*"}, {"domain": -1}, {"state_type": "Image"}])
def test_bad_names_are_refused(bad):
    with pytest.raises(ValueError, match="ros"):
        RosNames(**bad)
