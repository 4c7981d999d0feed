"""Where ROS 2 topics and services live in Zenoh: the bridge's keys and rmw_zenoh's.

Two ways bring a ROS 2 graph onto Zenoh, and they name things differently:

- ``bridge``: Eclipse Zenoh's ``zenoh-bridge-ros2dds`` on the rig's computer
  maps a topic ``/a/b`` to the key ``a/b`` (a bridge namespace, when set,
  comes first). Payloads are the DDS samples' CDR, header included. A
  service is a queryable on the same kind of key: the query's payload is the
  request's CDR, the reply's the response's.
- ``rmw_zenoh``: ROS 2 itself on Zenoh (``ros2/rmw_zenoh``, ``docs/design.md``).
  A topic's key is ``<domain>/<name>/<DDS type name>/<type hash>``, and every
  sample and query carries an attachment: the sequence number, the source
  timestamp (ns since the epoch) and the 16-byte GID of the publisher,
  serialised with Zenoh's own serializer.

Every key carries the exact type hash, as rmw_zenoh's own subscriptions and
queries do: a publisher whose ``cyberrunner_interfaces`` differs from the
project's (another hash) is not heard, and :mod:`common.ros.graph` says so
from its liveliness token or its key. With rmw_zenoh's keys the rig also
declares the liveliness tokens that make it a node of the ROS graph
(``ros2 node list``, ``ros2 topic info``).
"""
from __future__ import annotations

import itertools
import os
import time
from dataclasses import dataclass

from zenoh import ZBytes
from zenoh.ext import Int64, z_deserialize, z_serialize

from common.ros.messages import COMMAND, RESET, STATE_TYPES, RosType

BRIDGE, RMW_ZENOH = "bridge", "rmw_zenoh"
KEY_FORMATS = (BRIDGE, RMW_ZENOH)
GID_BYTES = 16


@dataclass(frozen=True)
class RosNames:
    """The rig's ROS names and how they reach Zenoh."""

    keys: str = BRIDGE
    """How ROS 2 reaches Zenoh: ``bridge`` (zenoh-bridge-ros2dds) or ``rmw_zenoh``."""
    domain: int = 0
    """ROS domain id (rmw_zenoh's first key chunk)."""
    namespace: str = ""
    """ROS namespace before every name (``/rig1``), or none."""
    state_topic: str = "cyberrunner_state_estimation/estimate_subimg"
    """The estimator's topic: upstream's ``estimator_sub`` publishes StateEstimateSub on
    cyberrunner_state_estimation/estimate_subimg (the default), its ``estimator`` StateEstimate on stateEstimation."""
    state_type: str = "StateEstimateSub"
    """The estimator's message: StateEstimateSub (a StateEstimate and the ball's image, upstream's
    ``estimator_sub``) or StateEstimate (upstream's ``estimator``)."""
    command_topic: str = "cyberrunner_dynamixel/cmd"
    """The servo driver's topic (cyberrunner_interfaces/msg/DynamixelVel)."""
    reset_service: str = "cyberrunner_dynamixel/reset"
    """The reset service (cyberrunner_interfaces/srv/DynamixelReset)."""

    def __post_init__(self) -> None:
        if self.keys not in KEY_FORMATS:
            raise ValueError(f"ros: keys {self.keys!r} must be one of {KEY_FORMATS}")
        if self.state_type not in STATE_TYPES:
            raise ValueError(f"ros: state_type {self.state_type!r} must be one of {tuple(STATE_TYPES)} (what the "
                             "estimator publishes: StateEstimateSub from estimator_sub, StateEstimate from estimator)")
        if self.domain < 0:
            raise ValueError(f"ros: domain {self.domain} must be >= 0")
        for name in (self.state_topic, self.command_topic, self.reset_service):
            if not name.strip("/") or any(c in name for c in "*$?#"):
                raise ValueError(f"ros: {name!r} is not a ROS name; use names such as cyberrunner_dynamixel/cmd")

    def topic(self, name: str) -> str:
        """The ROS name, fully qualified (``/ns/a/b``)."""
        return "/" + "/".join(p for p in (self.namespace.strip("/"), name.strip("/")) if p)

    def _key(self, name: str, dds_type: str, type_hash: str) -> str:
        path = self.topic(name).lstrip("/")
        return path if self.keys == BRIDGE else f"{self.domain}/{path}/{dds_type}/{type_hash}"

    @property
    def state_kind(self) -> RosType:
        """The estimator's message type."""
        return STATE_TYPES[self.state_type]

    @property
    def state_key(self) -> str:
        """Where the estimator's states go (the exact key)."""
        return self._key(self.state_topic, self.state_kind.dds_name, self.state_kind.type_hash)

    @property
    def command_key(self) -> str:
        return self._key(self.command_topic, COMMAND.dds_name, COMMAND.type_hash)

    @property
    def reset_key(self) -> str:
        """The reset service's queryable."""
        return self._key(self.reset_service, RESET.dds_name, RESET.type_hash)

    def any_type_key(self, name: str) -> str:
        """The keys of topic or service ``name`` whatever its type and hash (rmw_zenoh's keys), to tell which other
        type a publisher or a service has."""
        return self._key(name, "*", "*")

    @property
    def attached(self) -> bool:
        """Whether samples and queries carry rmw_zenoh's attachment."""
        return self.keys == RMW_ZENOH


@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's per-sample metadata."""

    sequence: int
    timestamp_ns: int
    gid: bytes

    def to_bytes(self) -> bytes:
        return z_serialize((Int64(self.sequence), Int64(self.timestamp_ns), self.gid)).to_bytes()

    @classmethod
    def parse(cls, raw) -> "Attachment | None":
        """The attachment of a sample, or None if it has none or it is not rmw_zenoh's."""
        if raw is None:
            return None
        if isinstance(raw, (bytes, bytearray)):
            raw = ZBytes(bytes(raw))
        try:
            sequence, stamp, gid = z_deserialize(tuple[Int64, Int64, bytes], raw)
        except Exception:  # noqa: BLE001 - zenoh raises ZError on bytes of another shape
            return None
        return cls(int(sequence), int(stamp), bytes(gid)) if len(gid) == GID_BYTES else None


class AttachmentSource:
    """Attachments for one publisher or client: a fresh GID, sequence numbers from 1, the wall clock."""

    def __init__(self) -> None:
        self.gid = os.urandom(GID_BYTES)
        self._sequence = itertools.count(1)

    def next(self) -> bytes:
        return Attachment(next(self._sequence), time.time_ns(), self.gid).to_bytes()
