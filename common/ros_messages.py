"""The real rig's ROS 2 messages, declared once, and their CDR.

The CyberRunner packages (``cyberrunner_interfaces``) define the rig's
interface; their ``.msg`` and ``.srv`` texts are copied here field for field,
and `rosbags <https://gitlab.com/ternaris/rosbags>`_ builds the CDR codec and
the REP-2011 type hashes (``RIHS01_...``, which ``rmw_zenoh`` puts in its
keys) from those texts. The same texts are the schemas of the MCAP
recordings (:mod:`common.ros_mcap`), so that Foxglove and ``ros2 bag`` read
them.

::

    payload = encode_state(np.array([x_b, y_b, vx, vy, alpha, beta]))   # CDR with its 4-byte header
    state = decode_state(payload)                                       # (6,) float64, or RosPayloadError

A payload that is not the type's CDR (too short, a wrong encapsulation
header, trailing bytes beyond the alignment padding) raises
:class:`RosPayloadError`, which says what was wrong.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

PACKAGE = "cyberrunner_interfaces"


@dataclass(frozen=True)
class RosType:
    """One ROS 2 message type of the rig's interface."""

    name: str
    """The ROS name, ``package/msg/Type``."""
    definition: str
    """The ``.msg`` text (what the rig's package declares)."""
    fields: tuple[str, ...]
    """The field names in order."""

    @property
    def dds_name(self) -> str:
        """The DDS type name that rmw_zenoh puts in keys (``package::msg::dds_::Type_``)."""
        package, kind, short = self.name.split("/")
        return f"{package}::{kind}::dds_::{short}_"

    @property
    def type_hash(self) -> str:
        """The REP-2011 type hash (``RIHS01_`` and 64 hex digits) of this type."""
        return _store().hash_rihs01(_stored_name(self))


STATE = RosType(f"{PACKAGE}/msg/StateEstimate",
                "float64 x_b\nfloat64 y_b\nfloat64 x_b_dot\nfloat64 y_b_dot\nfloat64 alpha\nfloat64 beta\n",
                ("x_b", "y_b", "x_b_dot", "y_b_dot", "alpha", "beta"))
"""``cyberrunner_state_estimation/estimate``: ball position and velocity (m, m/s, board frame) and the two tilts (rad).
The estimator publishes NaN for ``x_b`` when it does not see the ball."""
COMMAND = RosType(f"{PACKAGE}/msg/DynamixelVel", "float64 vel_1\nfloat64 vel_2\n", ("vel_1", "vel_2"))
"""``cyberrunner_dynamixel/cmd``: the two servos' moving speeds (the Dynamixel's units, cast to int by the driver)."""
RESET_REQUEST = RosType(f"{PACKAGE}/srv/DynamixelReset_Request", "uint16 max_temp\n", ("max_temp",))
"""``cyberrunner_dynamixel/reset``'s request: re-initialise the servos (the reload mechanism puts the ball back)."""
RESET_RESPONSE = RosType(f"{PACKAGE}/srv/DynamixelReset_Response", "int8 success\n", ("success",))
RESET_SERVICE = "cyberrunner_interfaces::srv::dds_::DynamixelReset_"
"""The service's DDS type name (its type hash is left to a wildcard: rosbags hashes messages, not services)."""
TYPES = (STATE, COMMAND, RESET_REQUEST, RESET_RESPONSE)

CDR_LE = b"\x00\x01\x00\x00"
"""The encapsulation header of little-endian plain CDR, what ROS 2 sends."""
CDR_BE = b"\x00\x00\x00\x00"


class RosPayloadError(ValueError):
    """A payload on a rig key that is not the CDR of its message type."""


@cache
def _store():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # on first use: most commands never need it

    store = get_typestore(Stores.EMPTY)
    for t in TYPES:
        store.register(get_types_from_msg(t.definition, t.name))
    return store


@cache
def _stored_name(kind: RosType) -> str:
    """The name rosbags keeps ``kind`` under (it files a service's parts as ``package/srv/msg/Type``)."""
    from rosbags.typesys import get_types_from_msg

    (name,) = get_types_from_msg(kind.definition, kind.name)
    return name


def encode(kind: RosType, values) -> bytes:
    """The CDR (little-endian, with its header) of a message of ``kind`` with these field values."""
    store, name = _store(), _stored_name(kind)
    return bytes(store.serialize_cdr(store.types[name](*values), name))


def decode(kind: RosType, payload: bytes) -> tuple:
    """The field values of a CDR message of ``kind``; RosPayloadError if it is not one."""
    if len(payload) < 4 or payload[:4] not in (CDR_LE, CDR_BE):
        head = payload[:4].hex() or "nothing"
        raise RosPayloadError(f"{kind.name}: not CDR (encapsulation header {head}, expected 00010000 or 00000000)")
    try:
        message = _store().deserialize_cdr(payload, _stored_name(kind))
    except Exception as exc:  # noqa: BLE001 - rosbags raises struct and assertion errors on bad bytes
        raise RosPayloadError(f"{kind.name}: {len(payload)} bytes do not decode ({type(exc).__name__}: {exc})") from None
    return tuple(getattr(message, f) for f in kind.fields)


def encode_state(state: np.ndarray) -> bytes:
    """A StateEstimate from (x_b, y_b, x_b_dot, y_b_dot, alpha, beta) in the rig's frame."""
    return encode(STATE, (float(v) for v in np.asarray(state, dtype=float).reshape(6)))


def decode_state(payload: bytes) -> np.ndarray:
    """(6,) float64 from a StateEstimate payload (NaN kept: the estimator's way of saying the ball is not seen)."""
    return np.array(decode(STATE, payload), dtype=float)


def encode_command(vel_1: float, vel_2: float) -> bytes:
    return encode(COMMAND, (float(vel_1), float(vel_2)))


def decode_command(payload: bytes) -> np.ndarray:
    """(2,) float64: vel_1, vel_2."""
    return np.array(decode(COMMAND, payload), dtype=float)
