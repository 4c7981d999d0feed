"""rmw_zenoh's ROS graph: the liveliness tokens that make a process a ROS node, and what other nodes' say.

rmw_zenoh (ros2/rmw_zenoh: ``docs/design.md``, "Graph Cache"; built by
``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``) announces each node and
each of its publishers, subscriptions, service servers and clients with a
liveliness token, and ``ros2 node list`` and ``ros2 topic info`` read the
graph from them::

    @ros2_lv/<domain>/<session>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>
    @ros2_lv/<domain>/<session>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>/<name>/<type>/<hash>/<qos>

- ``kind``: ``NN`` node, ``MP`` publisher, ``MS`` subscription, ``SS``
  service server, ``SC`` service client;
- names mangled: every ``/`` written ``%`` (an unset enclave or namespace
  is ``%``; a topic ``/a/b`` is ``%a%b``);
- ``session``: the Zenoh session's id as Zenoh writes it; ids count up from
  0 in a session, the node's first;
- ``type`` and ``hash``: those of the data key (:mod:`common.ros.keys`);
- ``qos``: rmw_zenoh's compact form (:func:`qos_text`), empty where a
  setting is rmw_zenoh's default (reliable, volatile, keep last 42, no
  deadline, lifespan or lease).

:class:`RosNode` declares a node's tokens (and nothing with the bridge's
keys, which have no graph) and watches the others': a token of the other
side of one of its topics or services (a publisher for its subscription, a
subscription for its publisher, a server for its client) with another type
or hash is a mismatch, said in one line (:attr:`RosNode.mismatches`). Its
probe does the same from the key of a sample that another type's publisher
puts, for a publisher that declares no token.
"""
from __future__ import annotations

import itertools
import logging
import threading
from dataclasses import dataclass
from typing import Callable

import zenoh

from common.ros.keys import RosNames

log = logging.getLogger(__name__)

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION, SERVER, CLIENT = "NN", "MP", "MS", "SS", "SC"
KINDS = (NODE, PUBLISHER, SUBSCRIPTION, SERVER, CLIENT)
COUNTERPART = {SUBSCRIPTION: PUBLISHER, PUBLISHER: SUBSCRIPTION, CLIENT: SERVER, SERVER: CLIENT}
"""The kind of entity at the other end of one."""
DEFAULT_DEPTH = 42
"""rmw_zenoh's default history depth (``qos.cpp``)."""
SERVICE_DEPTH = 10
"""The depth of ROS 2's default service QoS (``rmw_qos_profile_services_default``)."""
_PARTS_NODE, _PARTS_ENTITY = 9, 13


def mangle(name: str) -> str:
    """A ROS name as one key chunk: ``/`` as ``%`` (the empty or root name ``%``)."""
    return name.replace("/", "%") or "%"


def qos_text(depth: int = DEFAULT_DEPTH) -> str:
    """rmw_zenoh's QoS chunk of a reliable, volatile, keep-last entity of ``depth`` with no deadline, lifespan or
    lease: ``reliability:durability:history,depth:deadline s,ns:lifespan s,ns:liveliness,lease s,ns``, each empty
    at its default."""
    return f"::,{'' if depth == DEFAULT_DEPTH else depth}:,:,:,,"


@dataclass(frozen=True)
class Token:
    """One entity of the graph, as its liveliness token says."""

    domain: int
    session: str
    node_id: int
    entity_id: int
    kind: str
    namespace: str
    """The node's namespace (``/`` for none)."""
    node: str
    name: str | None = None
    """The topic or service, fully qualified (None for a node)."""
    type_name: str | None = None
    """The DDS type name (``package::msg::dds_::Type_``)."""
    type_hash: str | None = None
    qos: str | None = None
    enclave: str = "/"

    @property
    def key(self) -> str:
        head = [ADMIN_SPACE, str(self.domain), self.session, str(self.node_id), str(self.entity_id), self.kind,
                mangle(self.enclave.rstrip("/")), mangle(self.namespace.rstrip("/")), self.node]
        if self.kind == NODE:
            return "/".join(head)
        return "/".join(head + [mangle(self.name), self.type_name, self.type_hash, self.qos])

    @classmethod
    def parse(cls, key: str) -> "Token":
        """The token of a key; ValueError if it is not one of the forms above."""
        parts = str(key).split("/")
        if parts[0] != ADMIN_SPACE or len(parts) < _PARTS_NODE or parts[5] not in KINDS:
            raise ValueError(f"ros graph: {key!r} is not an rmw_zenoh liveliness token")
        if len(parts) != (_PARTS_NODE if parts[5] == NODE else _PARTS_ENTITY):
            raise ValueError(f"ros graph: token {key!r} has {len(parts)} parts; a {parts[5]} token has "
                             f"{_PARTS_NODE if parts[5] == NODE else _PARTS_ENTITY}")
        try:
            domain, node_id, entity_id = int(parts[1]), int(parts[3]), int(parts[4])
        except ValueError:
            raise ValueError(f"ros graph: token {key!r}: domain and ids must be numbers") from None
        unmangle = lambda chunk: chunk.replace("%", "/")  # noqa: E731
        topic = {} if parts[5] == NODE else {"name": unmangle(parts[9]), "type_name": parts[10],
                                              "type_hash": parts[11], "qos": parts[12]}
        return cls(domain, parts[2], node_id, entity_id, parts[5], unmangle(parts[7]), parts[8],
                   enclave=unmangle(parts[6]), **topic)


_ids: dict[str, itertools.count] = {}
_ids_lock = threading.Lock()


def _next_id(session: str) -> int:
    """The next entity id of a Zenoh session (rmw_zenoh counts per context, which is one session)."""
    with _ids_lock:
        return next(_ids.setdefault(session, itertools.count()))


class RosNode:
    """A node of the ROS graph on one Zenoh session: its tokens, and the mismatches other nodes' tokens show.

    ::

        with RosNode(session, names, "labyrinth_rig") as node:
            node.subscription(names.state_topic, names.state_kind, depth=1)
            node.publisher(names.command_topic, COMMAND, depth=1)
            node.client(names.reset_service, RESET)
            ...  node.mismatches: one line each
    """

    def __init__(self, session: zenoh.Session, names: RosNames, node: str, *,
                 on_mismatch: Callable[[str], None] | None = None):
        self.session, self.names, self.node = session, names, node
        self.enabled = names.attached
        """Only rmw_zenoh has a graph: with the bridge's keys the node declares nothing."""
        self.tokens: list[Token] = []
        self._on_mismatch = on_mismatch
        self._declared: list = []
        self._mine: dict[tuple[str, str], Token] = {}
        self._others: dict[str, Token] = {}
        """The other entities' tokens, by key (they may come before this node's entities are declared)."""
        self._seen: dict[tuple, tuple[str, str]] = {}
        """(name, type, hash) seen -> (who, line): what was reported, once each."""
        self._lock = threading.Lock()
        self._probes: dict[str, object] = {}
        if not self.enabled:
            return
        self._session_id = str(session.info.zid())
        self._node_id = _next_id(self._session_id)
        self._declare(Token(names.domain, self._session_id, self._node_id, self._node_id, NODE, self._namespace, node))
        self._watch = session.liveliness().declare_subscriber(f"{ADMIN_SPACE}/{names.domain}/**", self._on_token,
                                                              history=True)

    @property
    def mismatches(self) -> list[str]:
        """What the other nodes' tokens (or keys) showed that does not match this node's types, one line each."""
        with self._lock:
            return [line for _, line in self._seen.values()]

    @property
    def _namespace(self) -> str:
        return "/" + self.names.namespace.strip("/")

    def _declare(self, token: Token) -> Token:
        self._declared.append(self.session.liveliness().declare_token(token.key))
        self.tokens.append(token)
        return token

    def _entity(self, kind: str, name: str, rostype, depth: int) -> Token | None:
        if not self.enabled:
            return None
        token = Token(self.names.domain, self._session_id, self._node_id, _next_id(self._session_id), kind,
                      self._namespace, self.node, self.names.topic(name), rostype.dds_name, rostype.type_hash,
                      qos_text(depth))
        with self._lock:
            self._mine[(COUNTERPART[kind], token.name)] = token
            others = list(self._others.values())
        for other in others:
            self._judge(other)
        return self._declare(token)

    def publisher(self, topic: str, rostype, *, depth: int = DEFAULT_DEPTH) -> Token | None:
        return self._entity(PUBLISHER, topic, rostype, depth)

    def subscription(self, topic: str, rostype, *, depth: int = DEFAULT_DEPTH) -> Token | None:
        return self._entity(SUBSCRIPTION, topic, rostype, depth)

    def client(self, service: str, rostype) -> Token | None:
        return self._entity(CLIENT, service, rostype, SERVICE_DEPTH)

    def server(self, service: str, rostype) -> Token | None:
        return self._entity(SERVER, service, rostype, SERVICE_DEPTH)

    # -- what the others declare ------------------------------------------------------
    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if sample.kind != zenoh.SampleKind.PUT:
            with self._lock:
                self._others.pop(key, None)
            return
        try:
            other = Token.parse(key)
        except ValueError:
            return  # another tool's token in the admin space: not ours to judge
        with self._lock:
            self._others[key] = other
        self._judge(other)

    def _judge(self, other: Token) -> None:
        with self._lock:
            mine = self._mine.get((other.kind, other.name))
        if mine is None or (other.type_name, other.type_hash) == (mine.type_name, mine.type_hash):
            return
        who = f"node {other.namespace.rstrip('/')}/{other.node}"
        self._mismatch((other.name, other.type_name, other.type_hash), mine,
                       f"{other.type_name} {other.type_hash}", who)

    def probe(self, topic: str, rostype) -> None:
        """Listen on ``topic`` for samples of any type until :meth:`unprobe`: one whose key has another type or
        hash than ``rostype``'s is a mismatch (a publisher without a token shows itself so)."""
        if not self.enabled or topic in self._probes:
            return
        mine = Token(self.names.domain, "", 0, 0, SUBSCRIPTION, "/", "", self.names.topic(topic), rostype.dds_name,
                     rostype.type_hash)

        def on_sample(sample: zenoh.Sample) -> None:
            parts = str(sample.key_expr).rsplit("/", 2)
            if len(parts) == 3 and (parts[1], parts[2]) != (mine.type_name, mine.type_hash):
                self._mismatch((mine.name, parts[1], parts[2]), mine, f"{parts[1]} {parts[2]}", "a publisher")

        self._probes[topic] = self.session.declare_subscriber(self.names.any_type_key(topic), on_sample)

    def unprobe(self, topic: str) -> None:
        probe = self._probes.pop(topic, None)
        if probe is not None:
            try:
                probe.undeclare()
            except Exception:  # noqa: BLE001 - the session is closing
                pass

    def _mismatch(self, seen: tuple, mine: Token, theirs: str, who: str) -> None:
        """Report ``seen`` once (again only to name the node, where its key alone told of it first)."""
        with self._lock:
            if seen in self._seen and (self._seen[seen][0] != "a publisher" or who == "a publisher"):
                return
            side = {SUBSCRIPTION: "publishes", PUBLISHER: "subscribes to", CLIENT: "serves"}.get(mine.kind, "uses")
            line = (f"ros: {who} {side} {mine.name} as {theirs}, not {mine.type_name} {mine.type_hash} as this "
                    "side's definitions (common/ros/messages.py, from upstream cyberrunner_interfaces) give: the two "
                    "sides' message definitions differ, so nothing passes; build both from the same "
                    "cyberrunner_interfaces" + (", and check --ros-state-type" if mine.kind == SUBSCRIPTION else ""))
            self._seen[seen] = (who, line)
        log.warning("%s", line)
        if self._on_mismatch is not None:
            self._on_mismatch(line)

    def close(self) -> None:
        for topic in list(self._probes):
            self.unprobe(topic)
        for entity in [getattr(self, "_watch", None), *reversed(self._declared)]:
            if entity is None:
                continue
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._declared.clear()

    def __enter__(self) -> "RosNode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
