"""The real rig's ROS 2 messages, declared once, and their CDR.

The CyberRunner packages (thomasbi1/cyberrunner, ``cyberrunner_interfaces``)
define the rig's interface; their ``.msg`` and ``.srv`` texts are copied here
field for field (comments left out), with those of the ROS types they use
(``sensor_msgs/Image``, ``std_msgs/Header``, ``builtin_interfaces/Time``).
`rosbags <https://gitlab.com/ternaris/rosbags>`_ builds the CDR codec and the
REP-2011 type hashes (``RIHS01_...``, which ``rmw_zenoh`` puts in its keys)
from those texts. The same texts are the schemas of the MCAP recordings
(:mod:`common.ros.mcap`), so that Foxglove and ``ros2 bag`` read them.

Two state messages exist upstream (``cyberrunner_state_estimation``):
StateEstimate, and StateEstimateSub (a StateEstimate and the 64x64 image of
the ball around it), which the ``estimator_sub`` node publishes and the
upstream training env reads. The rig needs the state only; the image is kept
in recordings, as it came.

::

    payload = encode_state(np.array([x_b, y_b, vx, vy, alpha, beta]))   # CDR with its 4-byte header
    state = decode_state(payload, STATE_SUB)                            # (6,) float64, or RosPayloadError

CDR is read as OMG DDS-XTypes 1.3 (7.6.3.1.2) has it: a 2-byte encapsulation
identifier (plain CDR, big or little endian; ROS 2 sends nothing else), then
2 option bytes whose two lowest bits count the padding bytes after the data,
which CycloneDDS sets (a 1-byte reply goes out as ``00 01 00 03 01 00 00
00``). A payload that is not the type's CDR (too short, another encoding,
padding that is not there, trailing bytes beyond the alignment) raises
:class:`RosPayloadError`, which says what was wrong.
"""
from __future__ import annotations

import struct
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
    """The ``.msg`` text (what the package declares)."""
    fields: tuple[str, ...]
    """The field names in order."""
    uses: tuple["RosType", ...] = ()
    """The message types its fields name, each once, those they name in turn included."""

    @property
    def dds_name(self) -> str:
        """The DDS type name that rmw_zenoh puts in keys (``package::msg::dds_::Type_``)."""
        return _dds_name(self.name)

    @property
    def type_hash(self) -> str:
        """The REP-2011 type hash (``RIHS01_`` and 64 hex digits) of this type."""
        return _message_hash(self)

    @property
    def schema(self) -> str:
        """The ``ros2msg`` schema of an MCAP channel: the definition, then each type it uses after a rule and
        ``MSG: package/Type``, as rosbag2 writes it."""
        if not self.uses:
            return self.definition
        parts = [self.definition.rstrip("\n")]
        for used in self.uses:
            package, _, short = used.name.split("/")
            parts.append(f"{'=' * 80}\nMSG: {package}/{short}\n{used.definition.rstrip()}")
        return "\n".join(parts) + "\n"


@dataclass(frozen=True)
class RosService:
    """A ROS 2 service type: its request and response messages."""

    name: str
    """The ROS name, ``package/srv/Type``."""
    request: RosType
    response: RosType

    @property
    def dds_name(self) -> str:
        return _dds_name(self.name)

    @property
    def type_hash(self) -> str:
        """REP-2011's hash of the service: a type of three fields (request, response and event messages), the
        event holding a ``service_msgs/ServiceEventInfo`` and up to one request and one response."""
        return _service_hash(self)


def _dds_name(name: str) -> str:
    package, kind, short = name.split("/")
    return f"{package}::{kind}::dds_::{short}_"


TIME = RosType("builtin_interfaces/msg/Time", "int32 sec\nuint32 nanosec\n", ("sec", "nanosec"))
HEADER = RosType("std_msgs/msg/Header", "builtin_interfaces/Time stamp\nstring frame_id\n", ("stamp", "frame_id"),
                 (TIME,))
IMAGE = RosType("sensor_msgs/msg/Image",
                "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                "uint32 step\nuint8[] data\n",
                ("header", "height", "width", "encoding", "is_bigendian", "step", "data"), (HEADER, TIME))
STATE = RosType(f"{PACKAGE}/msg/StateEstimate",
                "float64 x_b\nfloat64 y_b\nfloat64 x_b_dot\nfloat64 y_b_dot\nfloat64 alpha\nfloat64 beta\n",
                ("x_b", "y_b", "x_b_dot", "y_b_dot", "alpha", "beta"))
"""Ball position and velocity (m, m/s, measured from the board's centre) and the two tilts (rad). The estimator
publishes NaN for ``x_b`` when it does not see the ball."""
STATE_SUB = RosType(f"{PACKAGE}/msg/StateEstimateSub", "StateEstimate state\nsensor_msgs/Image subimg\n",
                    ("state", "subimg"), (STATE, IMAGE, HEADER, TIME))
"""A StateEstimate and the 64x64 image of the ball (``estimator_sub`` on ``cyberrunner_state_estimation/estimate_subimg``)."""
COMMAND = RosType(f"{PACKAGE}/msg/DynamixelVel", "float64 vel_1\nfloat64 vel_2\n", ("vel_1", "vel_2"))
"""``cyberrunner_dynamixel/cmd``: the two servos' moving speeds (the Dynamixel's units, cast to int by the driver)."""
RESET_REQUEST = RosType(f"{PACKAGE}/srv/DynamixelReset_Request", "uint16 max_temp\n", ("max_temp",))
"""``cyberrunner_dynamixel/reset``'s request: re-initialise the servos (the reload mechanism puts the ball back)."""
RESET_RESPONSE = RosType(f"{PACKAGE}/srv/DynamixelReset_Response", "int8 success\n", ("success",))
RESET = RosService(f"{PACKAGE}/srv/DynamixelReset", RESET_REQUEST, RESET_RESPONSE)
SERVICE_EVENT_INFO = RosType("service_msgs/msg/ServiceEventInfo",
                             "uint8 event_type\nbuiltin_interfaces/Time stamp\nuint8[16] client_gid\nint64 sequence_number\n",
                             ("event_type", "stamp", "client_gid", "sequence_number"), (TIME,))
"""Part of every service's hash (rosbags' own copy has ``char[16]``; ROS 2 has ``uint8[16]``, and only that gives
ROS's hashes of services)."""
STATE_TYPES = {"StateEstimateSub": STATE_SUB, "StateEstimate": STATE}
"""The estimator's message, by its short name (``--ros-state-type``)."""
TYPES = (TIME, HEADER, IMAGE, STATE, STATE_SUB, COMMAND, RESET_REQUEST, RESET_RESPONSE)

CDR_LE = b"\x00\x01\x00\x00"
"""The encapsulation header of little-endian plain CDR without padding, what ROS 2 sends."""
CDR_BE = b"\x00\x00\x00\x00"
PLAIN_CDR = {0x0000: "big-endian", 0x0001: "little-endian"}
"""The encapsulation identifiers of plain CDR (XTypes 7.6.3.1.2), the only one ROS 2's messages use."""
OTHER_ENCODINGS = {0x0002: "PL_CDR_BE", 0x0003: "PL_CDR_LE", 0x0006: "CDR2_BE", 0x0007: "CDR2_LE",
                   0x0008: "D_CDR2_BE", 0x0009: "D_CDR2_LE", 0x000A: "PL_CDR2_BE", 0x000B: "PL_CDR2_LE"}
PADDING_MASK = 0x3
"""The options' bits that count the padding bytes after the data."""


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
def _service_store(service: RosService):
    """A store holding ``service`` under REP-2011's names (``package/srv/Type_Request`` ...; rosbags files a
    service's parts under ``package/srv/msg/``), to hash it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from rosbags.typesys.base import Nodetype

    store = get_typestore(Stores.EMPTY)
    for t in (TIME, SERVICE_EVENT_INFO):
        store.register(get_types_from_msg(t.definition, t.name))
    package, _, short = service.name.split("/")
    request, response, event = (f"{package}/srv/{short}_{part}" for part in ("Request", "Response", "Event"))
    parts = {}
    for name, kind in ((request, service.request), (response, service.response)):
        (fields,) = get_types_from_msg(kind.definition, f"{package}/msg/{short}").values()
        parts[name] = fields
    parts[event] = ([], [("info", (Nodetype.NAME, SERVICE_EVENT_INFO.name)),
                         ("request", (Nodetype.SEQUENCE, ((Nodetype.NAME, request), 1))),
                         ("response", (Nodetype.SEQUENCE, ((Nodetype.NAME, response), 1)))])
    parts[service.name] = ([], [("request_message", (Nodetype.NAME, request)),
                                ("response_message", (Nodetype.NAME, response)),
                                ("event_message", (Nodetype.NAME, event))])
    store.register(parts)
    return store


@cache
def _message_hash(kind: RosType) -> str:
    return _store().hash_rihs01(_stored_name(kind))


@cache
def _service_hash(service: RosService) -> str:
    return _service_store(service).hash_rihs01(service.name)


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


def _data(kind: RosType, payload: bytes) -> bytes:
    """The payload with its padding (as the options count it) left out and its options cleared."""
    if len(payload) < 4:
        raise RosPayloadError(f"{kind.name}: {len(payload)} bytes, not CDR (a CDR message has a 4-byte header)")
    identifier, options = struct.unpack(">HH", payload[:4])
    if identifier not in PLAIN_CDR:
        encoding = OTHER_ENCODINGS.get(identifier, "an unknown encoding")
        raise RosPayloadError(f"{kind.name}: not plain CDR (encapsulation {payload[:2].hex()}: {encoding}; ROS 2 "
                              "sends 0001 or 0000)")
    padding = options & PADDING_MASK
    if len(payload) - 4 < padding:
        raise RosPayloadError(f"{kind.name}: the header counts {padding} bytes of padding, the message has "
                              f"{len(payload) - 4} after it")
    return payload[:2] + b"\x00\x00" + payload[4:len(payload) - padding]


def decode_message(kind: RosType, payload: bytes):
    """The message (rosbags' object) of a CDR payload of ``kind``; RosPayloadError if it is not one."""
    data = _data(kind, bytes(payload))
    try:
        return _store().deserialize_cdr(data, _stored_name(kind))
    except Exception as exc:  # noqa: BLE001 - rosbags raises struct and assertion errors on bad bytes
        raise RosPayloadError(f"{kind.name}: {len(payload)} bytes do not decode ({type(exc).__name__}: {exc})") from None


def decode(kind: RosType, payload: bytes) -> tuple:
    """The field values of a CDR message of ``kind``; RosPayloadError if it is not one."""
    message = decode_message(kind, payload)
    return tuple(getattr(message, f) for f in kind.fields)


BLANK_IMAGE = (64, 64, 3)
"""The ball's image that upstream sends: 64x64, three 8-bit channels (``8UC3``), all zero when no ball is seen."""


def encode_state(state: np.ndarray, kind: RosType = STATE, image: np.ndarray | None = None) -> bytes:
    """A StateEstimate (or a StateEstimateSub with ``image``, blank by default) from (x_b, y_b, x_b_dot,
    y_b_dot, alpha, beta) in the rig's frame."""
    values = [float(v) for v in np.asarray(state, dtype=float).reshape(6)]
    if kind is STATE:
        return encode(STATE, values)
    if kind is not STATE_SUB:
        raise ValueError(f"encode_state: {kind.name} is not a state message")
    store = _store()
    pixels = np.zeros(BLANK_IMAGE, np.uint8) if image is None else np.ascontiguousarray(image, dtype=np.uint8)
    height, width = pixels.shape[:2]
    channels = pixels.shape[2] if pixels.ndim == 3 else 1
    types = store.types
    subimg = types[IMAGE.name](types[HEADER.name](types[TIME.name](0, 0), ""), height, width, f"8UC{channels}", 0,
                               width * channels, pixels.reshape(-1))
    message = types[STATE_SUB.name](types[STATE.name](*values), subimg)
    return bytes(store.serialize_cdr(message, STATE_SUB.name))


def decode_state(payload: bytes, kind: RosType = STATE) -> np.ndarray:
    """(6,) float64 from a StateEstimate or StateEstimateSub payload (NaN kept: the estimator's way of saying the
    ball is not seen)."""
    message = decode_message(kind, payload)
    state = message.state if kind is STATE_SUB else message
    return np.array([getattr(state, f) for f in STATE.fields], dtype=float)


def encode_command(vel_1: float, vel_2: float) -> bytes:
    return encode(COMMAND, (float(vel_1), float(vel_2)))


def decode_command(payload: bytes) -> np.ndarray:
    """(2,) float64: vel_1, vel_2."""
    return np.array(decode(COMMAND, payload), dtype=float)
