"""A stock CyberRunner's wire, written for the tests from the public definitions alone, not from the project's code.

Nothing here imports the project's ROS modules (common/ros_*, actors/ros_*): a check that shares the code's
belief agrees with it whatever it gets wrong. The sources:

- the messages: thomasbi1/cyberrunner ``cyberrunner_interfaces/msg/*.msg`` and ``srv/DynamixelReset.srv``;
  ``sensor_msgs/Image``, ``std_msgs/Header`` and ``builtin_interfaces/Time`` of ROS 2 (common_interfaces,
  rcl_interfaces); ``service_msgs/ServiceEventInfo`` (``uint8[16] client_gid``);
- CDR: OMG DDS-XTypes 1.3, plain CDR (XCDR1): a 2-byte encapsulation identifier (0x0001 little endian), 2
  option bytes whose lowest two bits count the padding after the data (7.6.3.1.2), then the fields in order,
  each aligned to its size counted from the end of the header; a string is a uint32 length counting its NUL,
  then its bytes and the NUL; a sequence a uint32 count, then its elements;
- type hashes: REP-2011's RIHS01 (rosidl_generator_type_description): SHA-256 of the JSON of the type's
  description (its name and fields, then every type it refers to, sorted by name, default values left out),
  written with ``", "`` and ``": "``; a service is a type of three fields, ``request_message``,
  ``response_message`` and ``event_message``, its event holding ``info`` (ServiceEventInfo) and up to one
  request and one response. Checked here against ROS's own hashes of std_msgs/String, sensor_msgs/Image,
  example_interfaces/srv/AddTwoInts (rmw_zenoh's design.md shows it in a key) and rcl_interfaces/srv/GetParameters;
- keys and tokens: ros2/rmw_zenoh ``docs/design.md`` ("Topic and Service name mapping to Zenoh key
  expressions", "Graph Cache") and ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``; the attachment: design.md,
  "Publishers" (int64 sequence, int64 ns timestamp, a length byte 16, the 16-byte GID, little endian);
- the bridge: zenoh-plugin-ros2dds maps ``/a/b`` to ``a/b``, the payloads are the DDS CDR, header included.
"""
from __future__ import annotations

import hashlib
import json
import re
import struct

# -- the messages: field lists as the .msg texts declare them ------------------------------------------------
# each field: (name, base type, nested type name or "", array) with array None, ("fixed", n), ("bounded", n) or
# ("unbounded",)
TIME = "builtin_interfaces/msg/Time"
HEADER = "std_msgs/msg/Header"
IMAGE = "sensor_msgs/msg/Image"
STATE = "cyberrunner_interfaces/msg/StateEstimate"
STATE_SUB = "cyberrunner_interfaces/msg/StateEstimateSub"
COMMAND = "cyberrunner_interfaces/msg/DynamixelVel"
RESET = "cyberrunner_interfaces/srv/DynamixelReset"
EVENT_INFO = "service_msgs/msg/ServiceEventInfo"

MSG_TEXT = {
    STATE: "float64 x_b\nfloat64 y_b\nfloat64 x_b_dot\nfloat64 y_b_dot\nfloat64 alpha\nfloat64 beta\n",
    STATE_SUB: "StateEstimate state\nsensor_msgs/Image subimg",
    COMMAND: "# Velocity commands for the dynamixels  TODO: refactor\n\nfloat64 vel_1\nfloat64 vel_2\n",
    IMAGE: "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
           "uint32 step\nuint8[] data\n",
    HEADER: "builtin_interfaces/Time stamp\nstring frame_id\n",
    TIME: "int32 sec\nuint32 nanosec\n",
}
"""The .msg texts, as upstream has them (StateEstimateSub.msg ends without a newline)."""
SRV_TEXT = {RESET: "uint16 max_temp\n---\nint8 success\n"}
EXTRA_TEXT = {
    EVENT_INFO: "uint8 event_type\nbuiltin_interfaces/Time stamp\nuint8[16] client_gid\nint64 sequence_number\n",
    "std_msgs/msg/String": "string data\n",
    "rcl_interfaces/msg/ParameterValue": "uint8 type\nbool bool_value\nint64 integer_value\nfloat64 double_value\n"
                                         "string string_value\nbyte[] byte_array_value\nbool[] bool_array_value\n"
                                         "int64[] integer_array_value\nfloat64[] double_array_value\n"
                                         "string[] string_array_value\n",
}
KNOWN_HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    IMAGE: "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "example_interfaces/srv/AddTwoInts": "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a",
    "rcl_interfaces/srv/GetParameters": "RIHS01_bf9803d5c74cf989a5de3e0c2e99444599a627c7ff75f97b8c05b01003675cbc",
}
"""ROS 2 Jazzy's own hashes of four types, to check the hashing below by."""
KNOWN_SERVICES = {"example_interfaces/srv/AddTwoInts": "int64 a\nint64 b\n---\nint64 sum\n",
                  "rcl_interfaces/srv/GetParameters": "string[] names\n---\nParameterValue[] values\n"}

TYPE_IDS = {"nested": 1, "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7, "int64": 8,
            "uint64": 9, "float32": 10, "float64": 11, "char": 13, "bool": 15, "byte": 16, "string": 17}
"""rosidl's FieldType ids; an array adds 48, a bounded sequence 96, an unbounded one 144."""


def parse_msg(text: str, package: str) -> list[tuple]:
    """The fields of a .msg text: (name, base, nested type, array)."""
    fields = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line:
            continue  # blank, comment or constant
        kind, name = line.split()[:2]
        array = None
        m = re.fullmatch(r"(.+)\[(<=)?(\d*)\]", kind)
        if m:
            kind = m.group(1)
            array = ("unbounded",) if not m.group(3) else (("bounded" if m.group(2) else "fixed"), int(m.group(3)))
        if kind in TYPE_IDS:
            fields.append((name, kind, "", array))
        else:
            pkg, short = kind.split("/") if "/" in kind else (package, kind)
            fields.append((name, "nested", f"{pkg}/msg/{short}", array))
    return fields


def _field_json(field: tuple) -> dict:
    name, base, nested, array = field
    offset, capacity = 0, 0
    if array is not None:
        offset = {"fixed": 48, "bounded": 96, "unbounded": 144}[array[0]]
        capacity = array[1] if len(array) > 1 else 0
    return {"name": name, "type": {"type_id": TYPE_IDS[base] + offset, "capacity": capacity, "string_capacity": 0,
                                   "nested_type_name": nested}}


def type_table() -> dict[str, list[tuple]]:
    """Every message type above, and the parts of every service, by REP-2011's names."""
    table = {}
    for name, text in {**MSG_TEXT, **EXTRA_TEXT}.items():
        table[name] = parse_msg(text, name.split("/")[0])
    for name, text in {**SRV_TEXT, **KNOWN_SERVICES}.items():
        package = name.split("/")[0]
        request, response = (f"{name}_{part}" for part in ("Request", "Response"))
        req_text, resp_text = re.split(r"^---\s*$", text, maxsplit=1, flags=re.M)
        table[request] = parse_msg(req_text, package)
        table[response] = parse_msg(resp_text, package)
        table[f"{name}_Event"] = [("info", "nested", EVENT_INFO, None), ("request", "nested", request, ("bounded", 1)),
                                  ("response", "nested", response, ("bounded", 1))]
        table[name] = [("request_message", "nested", request, None), ("response_message", "nested", response, None),
                       ("event_message", "nested", f"{name}_Event", None)]
    return table


def rihs01(name: str) -> str:
    """REP-2011's hash of the message or service ``name``."""
    table = type_table()
    referenced: dict[str, list[tuple]] = {}

    def walk(n: str) -> None:
        for field in table[n]:
            nested = field[2]
            if nested and nested not in referenced:
                referenced[nested] = table[nested]
                walk(nested)

    walk(name)
    described = {"type_description": {"type_name": name, "fields": [_field_json(f) for f in table[name]]},
                 "referenced_type_descriptions": [{"type_name": n, "fields": [_field_json(f) for f in referenced[n]]}
                                                  for n in sorted(referenced)]}
    text = json.dumps(described, separators=(", ", ": "))
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()


def dds_name(name: str) -> str:
    package, kind, short = name.split("/")
    return f"{package}::{kind}::dds_::{short}_"


# -- keys ---------------------------------------------------------------------------------------------------------
def data_key(keys: str, domain: int, ros_name: str, type_name: str) -> str:
    """A topic's or service's key: the bridge's path, or rmw_zenoh's ``<domain>/<name>/<DDS type>/<hash>``."""
    path = ros_name.strip("/")
    return path if keys == "bridge" else f"{domain}/{path}/{dds_name(type_name)}/{rihs01(type_name)}"


TOKEN = re.compile(r"^@ros2_lv/(?P<domain>\d+)/(?P<zid>[0-9a-f]+)/(?P<nid>\d+)/(?P<eid>\d+)/(?P<kind>NN|MP|MS|SS|SC)/"
                   r"(?P<enclave>[^/]+)/(?P<namespace>[^/]+)/(?P<node>[A-Za-z_][A-Za-z0-9_]*)"
                   r"(/(?P<name>%[^/]+)/(?P<type>[^/]+)/(?P<hash>RIHS01_[0-9a-f]{64})"
                   r"/(?P<qos>[0-9]*:[0-9]*:[0-9]*,[0-9]*:[0-9]*,[0-9]*:[0-9]*,[0-9]*:[0-9]*,[0-9]*,[0-9]*))?$")
"""design.md's two token forms: a node's (9 parts) and an entity's (13 parts), the QoS as qos_to_keyexpr writes it."""


def token(domain: int, zid: str, nid: int, eid: int, kind: str, namespace: str, node: str, ros_name: str = "",
          type_name: str = "", qos: str = "::,:,:,:,,") -> str:
    """A token as design.md spells it (namespace and names mangled, '/' as '%')."""
    head = f"@ros2_lv/{domain}/{zid}/{nid}/{eid}/{kind}/%/{namespace.replace('/', '%') or '%'}/{node}"
    if kind == "NN":
        return head
    return f"{head}/{ros_name.replace('/', '%')}/{dds_name(type_name)}/{rihs01(type_name)}/{qos}"


def attachment(sequence: int, stamp_ns: int, gid: bytes) -> bytes:
    return struct.pack("<qqB", sequence, stamp_ns, len(gid)) + gid


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    sequence, stamp, n = struct.unpack_from("<qqB", raw)
    assert n == 16 and len(raw) == 17 + n, f"attachment of {len(raw)} bytes, gid length {n}"
    return sequence, stamp, raw[17:]


# -- CDR by hand ----------------------------------------------------------------------------------------------------
LE = b"\x00\x01\x00\x00"


def _align(buf: bytearray, n: int) -> None:
    buf.extend(bytes(-len(buf) % n))


def _string(buf: bytearray, text: str) -> None:
    _align(buf, 4)
    raw = text.encode() + b"\x00"
    buf.extend(struct.pack("<I", len(raw)) + raw)


def state_estimate(state) -> bytes:
    """StateEstimate: six float64 after the header."""
    return LE + struct.pack("<6d", *map(float, state))


def state_estimate_sub(state, pixels: bytes = bytes(64 * 64 * 3), height: int = 64, width: int = 64,
                       encoding: str = "8UC3") -> bytes:
    """StateEstimateSub as upstream's estimator_sub fills it: the state, then cv_bridge's image of the ball (a
    default header, ``8UC3`` for a 64x64x3 uint8 array, step = width * 3)."""
    buf = bytearray(struct.pack("<6d", *map(float, state)))
    buf.extend(struct.pack("<iI", 0, 0))          # subimg.header.stamp (offset 48, aligned)
    _string(buf, "")                                # subimg.header.frame_id
    _align(buf, 4)
    buf.extend(struct.pack("<II", height, width))
    _string(buf, encoding)
    buf.extend(struct.pack("<B", 0))               # is_bigendian
    _align(buf, 4)
    buf.extend(struct.pack("<I", len(pixels) // height))  # step
    buf.extend(struct.pack("<I", len(pixels)) + pixels)
    return LE + bytes(buf)


def state_of(payload: bytes) -> tuple[float, ...]:
    """The six state values at the start of either state message."""
    assert payload[:2] == b"\x00\x01", payload[:4].hex()
    return struct.unpack_from("<6d", payload, 4)


def command_of(payload: bytes) -> tuple[float, float]:
    """DynamixelVel: the header (options counting up to 3 bytes of padding), then two float64."""
    assert payload[:2] == b"\x00\x01", f"header {payload[:4].hex()}"
    padding = payload[3] & 3
    assert len(payload) - padding == 4 + 16, f"a DynamixelVel of {len(payload)} bytes"
    return struct.unpack_from("<2d", payload, 4)


def reset_request_of(payload: bytes) -> int:
    assert payload[:2] == b"\x00\x01" and len(payload) - (payload[3] & 3) == 6, payload.hex()
    return struct.unpack_from("<H", payload, 4)[0]


PADDED_RESET_REPLY = b"\x00\x01\x00\x03" + b"\x01" + bytes(3)
"""DynamixelReset's response ``success = 1`` as CycloneDDS sends it: one byte of data, padded to four, the
options counting the 3 bytes of padding."""
