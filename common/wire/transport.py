"""Zenoh sessions for every role: one config, typed publishing and validated subscribing.

::

    with Bus.open(TransportConfig(connect=("tcp/127.0.0.1:7447",)), keys, role="learner", process="learner-1") as bus:
        bus.subscribe(keys.all_labels, Decoder(LabelledBatch), on_labels)
        weights = bus.publisher(keys.weights, priority=LOW)
        bus.put(weights, Weights(...))

Sessions connect to a router with multicast scouting off, notice a hung peer
within a lease of a few seconds, and hold a liveliness token on their own
key. Data that must arrive (states, labels, weights) is published with
``CongestionControl.BLOCK``; weights at a lower priority than states. A bus
undeclares its subscribers and closes its session when it leaves the ``with``
block, whatever happened (a process that exits with a live callback
subscriber hangs).

On ``tls/`` (or ``quic/``) endpoints a session shows its identity's
certificate from a folder made by ``labyrinth certs`` and checks the other
side's against the cluster's CA (mutual TLS; :mod:`common.wire.access` names the
files and writes the router's access control). Plain ``tcp/`` endpoints,
loopback's, take no certificates. Where TLS cannot be had, ``passwords``
proves the identity by user name and password instead, on every link (the
router then asks it of every session, loopback's too).
"""
from __future__ import annotations

import json
import logging
import os
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import zenoh

from common import wire
from common.wire.access import IDENTITIES, CertFiles, roles_acl
from common.wire.bus import HIGH, LOW, NORMAL, RECOVER_SAMPLES, Priority, wait_for_match
from common.wire.keys import Keys
from common.wire.seal import RUN_KEY_ENV, RunSeal, SealError, open_plain
from common.wire import Decoder

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("client", "peer", "router")
SECURE_PROTOCOLS = ("tls", "quic")
"""Endpoints of these protocols authenticate both sides with the cluster's certificates."""
CERTS_ENV, IDENTITY_ENV, PASSWORDS_ENV = "LABYRINTH_CERTS", "LABYRINTH_IDENTITY", "LABYRINTH_PASSWORDS"
ZENOH_PRIORITY = {HIGH: zenoh.Priority.DATA_HIGH, NORMAL: zenoh.Priority.DATA, LOW: zenoh.Priority.DATA_LOW}
"""The Zenoh priority of each of common.wire.bus's publishing priorities (HIGH, NORMAL, LOW, re-exported here)."""


class TransportError(RuntimeError):
    """A Zenoh session that cannot be opened as configured; the message says what to change."""


@dataclass(frozen=True)
class TransportConfig:
    """How a process joins the Zenoh network."""

    mode: str = "client"
    """``client`` (connects to a router; the default), ``peer`` or ``router``."""
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    """Endpoints to connect to, such as ``tcp/10.0.0.1:7447``."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on (a router's, or a peer's)."""
    config_file: str | None = None
    """A Zenoh JSON5 config file for any other setting; the fields above override it."""
    lease_ms: int = 3000
    """Link lease: a peer silent this long is considered gone (ms)."""
    certs: str | None = field(default_factory=lambda: os.environ.get(CERTS_ENV) or None)
    """Folder made by ``labyrinth certs`` (ca.pem, IDENTITY.pem, IDENTITY.key), used on tls/ endpoints
    (default: $LABYRINTH_CERTS, which a launcher's children inherit)."""
    identity: str | None = None
    """Whose certificate the session shows (one of common.wire.access.IDENTITIES); None: the Bus's role, else
    $LABYRINTH_IDENTITY."""
    passwords: bool = field(default_factory=lambda: os.environ.get(PASSWORDS_ENV) == "1")
    """Prove the identity by user name and password (certs' IDENTITY.password; a router checks passwords.txt),
    where TLS cannot be had: the router and all its sessions alike (default: $LABYRINTH_PASSWORDS=1)."""
    access_control: str | None = None
    """A router's Zenoh ``access_control`` section as JSON or JSON5 (common.wire.access.roles_acl for the roles')."""
    run_key: str | None = field(default_factory=lambda: os.environ.get(RUN_KEY_ENV) or None)
    """The run's key file (RUN_DIR/run.key, common.wire.seal): every payload on the run's keys is sealed with it and
    only payloads sealed with it are taken (default: $LABYRINTH_RUN_KEY, which a dagger's children inherit;
    None: plain payloads, a run of hand-started roles)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"transport: mode {self.mode!r} must be one of {MODES}")
        if self.lease_ms < 500:
            raise ValueError(f"transport: lease_ms {self.lease_ms} is too short; use 500 or more")
        for endpoint in (*self.connect, *self.listen):
            if "/" not in endpoint:
                raise ValueError(f"transport: endpoint {endpoint!r} needs a protocol, for example tcp/127.0.0.1:7447")
        if self.identity is not None and self.identity not in IDENTITIES:
            raise ValueError(f"transport: identity {self.identity!r} must be one of {', '.join(IDENTITIES)}")

    @property
    def secure(self) -> bool:
        """Whether any endpoint authenticates with certificates (tls/, quic/)."""
        return any(endpoint.split("/", 1)[0] in SECURE_PROTOCOLS for endpoint in (*self.connect, *self.listen))


def cert_files(cfg: TransportConfig) -> CertFiles:
    """The files that prove ``cfg``'s identity, checked; a TransportError says how to get them."""
    where = ", ".join(e for e in (*cfg.connect, *cfg.listen)
                      if cfg.passwords or e.split("/", 1)[0] in SECURE_PROTOCOLS)
    if not cfg.certs:
        raise TransportError(
            f"{where} needs the cluster's certificates: pass --certs DIR or set {CERTS_ENV}=DIR, with DIR made by "
            "`labyrinth certs --out DIR --host ROUTER_HOST` (or use tcp/ on loopback)")
    identity = cfg.identity or os.environ.get(IDENTITY_ENV) or None
    if identity is None:
        raise TransportError(f"{where}: which certificate should this session show? pass --identity NAME or set "
                             f"{IDENTITY_ENV}, NAME one of {', '.join(IDENTITIES)}")
    if identity not in IDENTITIES:
        raise TransportError(f"{IDENTITY_ENV}={identity!r} must be one of {', '.join(IDENTITIES)}")
    files = CertFiles(Path(cfg.certs), identity)
    needed = (files.ca, files.cert, files.key) if cfg.secure else ()
    if cfg.passwords:
        needed += (files.password, files.passwords) if cfg.mode == "router" else (files.password,)
    for path in needed:
        if not path.is_file():
            raise TransportError(
                f"certificates {files.folder}: no {path.name}; make the folder with `labyrinth certs --out "
                f"{files.folder}` on one machine and copy {', '.join(p.name for p in needed)} to where the "
                f"{identity} runs")
    return files


def _insert_tls(config: zenoh.Config, files: CertFiles, *, listens: bool) -> None:
    """Mutual TLS: check the other side against the CA, show ``files``' certificate (when listening too)."""
    tls = {"root_ca_certificate": str(files.ca), "enable_mtls": True,
           "connect_certificate": str(files.cert), "connect_private_key": str(files.key)}
    if listens:
        tls.update(listen_certificate=str(files.cert), listen_private_key=str(files.key))
    for name, value in tls.items():
        config.insert_json5(f"transport/link/tls/{name}", json.dumps(value))


def _insert_password(config: zenoh.Config, files: CertFiles, *, router: bool) -> None:
    """User/password: the identity's own, and for a router the dictionary it checks every session against."""
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(files.identity))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(files.password.read_text().strip()))
    if router:
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(files.passwords)))


def zenoh_config(cfg: TransportConfig) -> zenoh.Config:
    """The Zenoh config for ``cfg``: the file (if any), then mode, endpoints, no multicast, the lease, mutual TLS
    on tls/ endpoints, user/password if asked, and a router's access control."""
    if cfg.config_file:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise TransportError(f"zenoh config {path}: no such file; pass a Zenoh JSON5 config file")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types
            raise TransportError(f"zenoh config {path}: {exc}") from None
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(cfg.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/link/tx/lease", str(int(cfg.lease_ms)))
    config.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.secure:
        _insert_tls(config, cert_files(cfg), listens=bool(cfg.listen))
    if cfg.passwords:
        _insert_password(config, cert_files(cfg), router=cfg.mode == "router")
    if cfg.access_control:
        try:
            config.insert_json5("access_control", cfg.access_control)
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types
            raise TransportError(f"access control: {exc}; pass Zenoh's access_control section as JSON5") from None
    return config


def open_session(cfg: TransportConfig) -> zenoh.Session:
    """A Zenoh session as ``cfg`` says; a TransportError says what to change when it cannot be opened."""
    try:
        return zenoh.open(zenoh_config(cfg))
    except TransportError:
        raise
    except Exception as exc:  # noqa: BLE001
        where = ", ".join(cfg.listen if cfg.mode == "router" else cfg.connect)
        hint = ""
        if cfg.mode != "router":
            hint = (" A router that requires TLS refuses a session without the cluster's certificates: connect to "
                    "tls/HOST:PORT with --certs DIR (the folder `labyrinth certs` made for the router, or its ca.pem "
                    "and this identity's files); one signed by another CA is refused too. A router that requires "
                    "user/password refuses a session without --passwords and this identity's password from that "
                    "folder, and one that does not refuses a session with them.")
        raise TransportError(
            f"cannot open a zenoh {cfg.mode} session on {where} ({exc}); is a router running there "
            f"(`labyrinth router`), and is the endpoint free and spelled protocol/host:port?{hint}"
        ) from None


def router_config(listen: str, *, certs: str | None = None, passwords: bool = False) -> TransportConfig:
    """A router listening on ``listen`` (a Python session in router mode is a real Zenoh router).

    With ``certs`` it is a cluster's router: identity ``router``, mutual TLS on a tls/ endpoint (user/password with
    ``passwords``), and the roles' access control (:func:`common.wire.access.roles_acl`).
    """
    if certs is None:
        return TransportConfig(mode="router", connect=(), listen=(listen,), passwords=False)
    return TransportConfig(mode="router", connect=(), listen=(listen,), certs=certs, identity="router",
                           passwords=passwords, access_control=json.dumps(roles_acl()))


class Bus:
    """A Zenoh session of one process: typed publishers, validated subscribers, a liveliness token.

    It is the :class:`common.wire.bus.MessageBus` of a deployment; ``session`` is for deploy/'s own use of Zenoh
    (liveliness of the others, ROS topics), never a role's service.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, *, role: str, process: str, seal: RunSeal | None = None):
        self.session = session
        self.keys = keys
        self.role = role
        self.process = process
        self.seal = seal
        """The run's seal (common.wire.seal): what this bus sends is sealed, and only what is sealed with it is taken."""
        self._subscribers: list[Any] = []
        self._token = session.liveliness().declare_token(keys.alive(role, process))
        self._lock = threading.Lock()
        self.decoders: list[Decoder] = []

    @classmethod
    def open(cls, cfg: TransportConfig, keys: Keys, *, role: str, process: str) -> "Bus":
        """A session for ``process`` of ``role``; over TLS it shows the role's certificate unless ``cfg`` names one."""
        if cfg.identity is None and role in IDENTITIES:
            cfg = replace(cfg, identity=role)
        seal = RunSeal.load(cfg.run_key) if cfg.run_key else None
        session = open_session(cfg)
        try:
            taken = [r for r in session.liveliness().get(keys.alive(role, process), timeout=2.0) if r.ok is not None]
            if taken:
                raise TransportError(
                    f"run {keys.run}: the {role} {process} is already live on this router; two processes of one "
                    f"name would take each other's messages: give this one another name (--name), or another run "
                    f"its own --run-id")
            return cls(session, keys, role=role, process=process, seal=seal)
        except Exception:
            session.close()
            raise

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def publisher(self, key: str, *, priority=NORMAL, block: bool = True, recover: bool = False,
                  cache: int | None = None):
        """A publisher on ``key``. With ``recover`` it is Zenoh's advanced publisher: it keeps its last ``cache``
        (default RECOVER_SAMPLES) samples for subscribers that join late or miss some (:meth:`subscribe` with
        ``recover``)."""
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        if isinstance(priority, Priority):
            priority = ZENOH_PRIORITY[priority]
        if not recover:
            publisher = self.session.declare_publisher(key, congestion_control=congestion, priority=priority)
        else:
            publisher = RecoveringPublisher(self.session, key, congestion=congestion, priority=priority,
                                            cache=cache or RECOVER_SAMPLES)
            self._subscribers.append(publisher)  # its cache answers queries: undeclared before the session closes
        return SealedPublisher(publisher, self.seal) if self.seal is not None else publisher

    def _open(self, key: str, payload: bytes) -> bytes:
        """The payload a service may decode: opened with the run's seal (or plain, without one); SealError."""
        return self.seal.open(key, payload) if self.seal is not None else open_plain(payload)

    def _sealed(self, key: str, payload: bytes) -> bytes:
        return self.seal.seal(key, payload) if self.seal is not None else payload

    @staticmethod
    def wait_for_subscribers(publisher: zenoh.Publisher, stop: threading.Event | None = None, *,
                             what: str = "a subscriber", log_every_s: float = 10.0,
                             give_up: Callable[[], bool] | None = None) -> bool:
        """Block until ``publisher`` has a matching subscriber (Zenoh keeps nothing for absent ones).

        False if ``stop`` was set, or ``give_up()`` returned True, first. Logs every ``log_every_s`` while it waits.
        """
        return wait_for_match(publisher, stop, what=what, log_every_s=log_every_s, give_up=give_up)

    def put(self, publisher: zenoh.Publisher, message: Any) -> int:
        """Publish ``message`` on ``publisher``; the payload's size in bytes."""
        payload = wire.encode(message)
        publisher.put(payload)
        return len(payload)

    def subscribe(self, key: str, decoder: Decoder, on_message: Callable[..., None], *, recover: bool = False,
                  with_payload: bool = False) -> None:
        """Call ``on_message`` with every valid message on ``key`` (invalid ones are counted by ``decoder``).

        With ``recover``, Zenoh's advanced subscriber: it fetches what recovering publishers sent before it
        was there (late joiners both ways) and what it missed (their heartbeats show the gap), so a message
        may come late or out of order; the receivers keep ids, so that one that comes twice counts once.
        With ``with_payload``, ``on_message(message, payload)`` also gets the payload's bytes, to forward them.
        """
        self.decoders.append(decoder)

        def callback(sample: zenoh.Sample) -> None:
            where = str(sample.key_expr)
            try:
                payload = self._open(where, sample.payload.to_bytes())
            except SealError as exc:
                decoder.reject(exc.reason, str(exc), where)
                return
            message = decoder.decode(payload, where)
            if message is None:
                return
            try:
                if with_payload:
                    on_message(message, payload)
                else:
                    on_message(message)
            except Exception:  # noqa: BLE001 - a handler bug must not kill Zenoh's thread silently
                log.exception("%s: handler for %s failed", self.process, sample.key_expr)

        if recover:
            from zenoh import ext

            subscriber = ext.declare_advanced_subscriber(
                self.session, key, callback,
                history=ext.HistoryConfig(detect_late_publishers=True, max_samples=HISTORY_SAMPLES),
                recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None))
        else:
            subscriber = self.session.declare_subscriber(key, callback)
        self._subscribers.append(subscriber)

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> None:
        """Answer queries on ``key`` with ``reply()`` (no answer when it returns None)."""
        def callback(query: zenoh.Query) -> None:
            payload = reply()
            if payload is not None:
                query.reply(key, self._sealed(key, payload))

        self._subscribers.append(self.session.declare_queryable(key, callback))

    def query(self, key: str, decoder: Decoder, timeout_s: float = 2.0) -> Any | None:
        """The first valid reply to a query on ``key``, or None."""
        for reply in self.session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                where = str(reply.ok.key_expr)
                try:
                    payload = self._open(where, reply.ok.payload.to_bytes())
                except SealError as exc:
                    decoder.reject(exc.reason, str(exc), where)
                    continue
                message = decoder.decode(payload, where)
                if message is not None:
                    return message
        return None

    @property
    def rejected(self) -> int:
        """Payloads rejected by every subscriber of this bus."""
        return sum(d.rejected_total for d in self.decoders)

    def close(self) -> None:
        with self._lock:
            for entity in self._subscribers:
                try:
                    entity.undeclare()
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
            self._subscribers.clear()
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001
                pass
            if not self.session.is_closed():
                self.session.close()


HISTORY_SAMPLES = 4096
"""Samples a recovering subscriber fetches, at most, from each recovering publisher's cache when it joins."""
HEARTBEAT_S = 0.5
"""How often a recovering publisher tells its subscribers its last sequence number (so a lost last sample shows)."""


class SealedPublisher:
    """A publisher of a sealed run: each payload put goes out sealed for the publisher's key (common.wire.seal)."""

    def __init__(self, inner, seal: RunSeal):
        self._inner, self._seal = inner, seal
        self.key_expr = inner.key_expr
        self._key = str(inner.key_expr)

    @property
    def matching_status(self):
        return self._inner.matching_status

    def put(self, payload: bytes) -> None:
        self._inner.put(self._seal.seal(self._key, payload))

    def undeclare(self) -> None:
        self._inner.undeclare()


class RecoveringPublisher:
    """Zenoh's advanced publisher (a cache, miss detection by heartbeat, publisher detection) with the
    matching status of a plain one on the same key, which :meth:`Bus.wait_for_subscribers` reads."""

    def __init__(self, session: zenoh.Session, key: str, *, congestion, priority, cache: int = 256):
        from zenoh import ext

        self._advanced = ext.declare_advanced_publisher(
            session, key, congestion_control=congestion, priority=priority,
            cache=ext.CacheConfig(max_samples=cache),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=HEARTBEAT_S, sporadic_heartbeat=None),
            publisher_detection=True)
        self._plain = session.declare_publisher(key, congestion_control=congestion, priority=priority)
        self.key_expr = self._plain.key_expr

    @property
    def matching_status(self):
        return self._plain.matching_status

    def put(self, payload: bytes) -> None:
        self._advanced.put(payload)

    def undeclare(self) -> None:
        for entity in (self._advanced, self._plain):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
