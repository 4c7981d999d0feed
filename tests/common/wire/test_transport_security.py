"""A cluster's router admits only its roles: three refusals on loopback TLS with generated certificates.

The router is the one ``labyrinth router --listen tls/... --certs DIR`` runs (router_config with certs: mutual
TLS as identity router and the roles' access control); the certificates come from ``deploy.certs.make``. The
access control and the digest are checked again where user/password stands in for TLS (``--passwords``).
"""
from __future__ import annotations

import hashlib
import json
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from actors.sim.rig import SimRig
from actors.rig_actor import ActorConfig, PolicySlot, RigActor, initial_policy
from actors.sim.config import RigConfig
from common.wire import metrics as m
from common.files import modelfile
from common.wire.keys import Keys
from common.wire.messages import Weights
from common.files.modelfile import ModelFileError
from common.wire.transport import Bus, TransportConfig, TransportError, open_session, router_config, zenoh_config
from deploy import certs as cluster_certs
from deploy.net import free_port

WAIT_S = 10.0


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("certs")
    cluster_certs.make(folder)
    return folder


@pytest.fixture(scope="module")
def endpoint(certs):
    ep = f"tls/localhost:{free_port()}"
    router = open_session(router_config(ep, certs=str(certs)))
    try:
        yield ep
    finally:
        router.close()


@dataclass(frozen=True)
class Cluster:
    endpoint: str
    certs: Path
    passwords: bool

    def client(self, **fields) -> TransportConfig:
        return TransportConfig(connect=(self.endpoint,), certs=str(self.certs), passwords=self.passwords, **fields)


@pytest.fixture(scope="module", params=["tls", "passwords"])
def cluster(request, certs, endpoint):
    """The TLS router, or one on tcp/ that admits by user name and password (where TLS cannot be had)."""
    if request.param == "tls":
        yield Cluster(endpoint, certs, passwords=False)
        return
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(ep, certs=str(certs), passwords=True))
    try:
        yield Cluster(ep, certs, passwords=True)
    finally:
        router.close()


def _client(endpoint, certs, **fields) -> TransportConfig:
    return TransportConfig(connect=(endpoint,), certs=str(certs), **fields)


class Inbox:
    """Raw payloads received on some keys, waited for with a timeout."""

    def __init__(self, session: zenoh.Session, *keys: str):
        self.payloads: list[bytes] = []
        self._cond = threading.Condition()
        self._subs = [session.declare_subscriber(key, self._on_sample) for key in keys]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self.payloads.append(sample.payload.to_bytes())
            self._cond.notify_all()

    def wait_for(self, payload: bytes, *, again=None, timeout_s: float = WAIT_S) -> None:
        """Until ``payload`` has come; ``again()`` every half second meanwhile (a first put can be lost at start)."""
        deadline = time.monotonic() + timeout_s
        if again is not None:
            again()
        with self._cond:
            while payload not in self.payloads:
                left = deadline - time.monotonic()
                assert left > 0, f"{payload!r} never came within {timeout_s} s; received {self.payloads}"
                self._cond.wait(min(left, 0.5))
                if again is not None and payload not in self.payloads:
                    again()

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def test_a_session_without_the_clusters_certificate_cannot_connect(endpoint, certs, tmp_path):
    port = endpoint.rsplit(":", 1)[1]
    # Plain TCP to the TLS port: the handshake fails, and open_session says what the router wants.
    with pytest.raises(TransportError, match=r"refuses a session without the cluster's certificates: connect to "
                                             r"tls/HOST:PORT with --certs DIR"):
        open_session(TransportConfig(connect=(f"tcp/localhost:{port}",)))
    # TLS that trusts the router but shows no certificate of its own (Zenoh's config with the CA only).
    config = zenoh_config(TransportConfig(connect=(f"tcp/localhost:{port}",)))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(config).close()
    # A learner's certificate from another CA, trusting the cluster's CA: the router refuses it.
    stranger = tmp_path / "stranger"
    cluster_certs.make(stranger)
    shutil.copy(certs / "ca.pem", stranger / "ca.pem")
    with pytest.raises(TransportError, match="one signed by another CA is refused"):
        open_session(_client(endpoint, stranger, identity="learner"))
    # No certificates given for a tls/ endpoint: refused before Zenoh is asked, saying where to get them.
    with pytest.raises(TransportError, match=r"needs the cluster's certificates: pass --certs DIR or set "
                                             r"LABYRINTH_CERTS=DIR, with DIR made by `labyrinth certs"):
        open_session(TransportConfig(connect=(endpoint,), certs=None, identity="learner"))
    # The cluster's own certificate is admitted (so the refusals above are the certificates', not the router's).
    open_session(_client(endpoint, certs, identity="learner")).close()


def test_where_tls_cannot_be_had_a_session_without_its_identitys_password_cannot_connect(certs, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint, certs=str(certs), passwords=True))
    stranger = tmp_path / "stranger"
    cluster_certs.make(stranger)
    try:
        with pytest.raises(TransportError, match="refuses a session without --passwords and this identity's password"):
            open_session(TransportConfig(connect=(endpoint,), passwords=False))
        with pytest.raises(TransportError, match="cannot open a zenoh client session"):  # another folder's password
            open_session(TransportConfig(connect=(endpoint,), certs=str(stranger), identity="learner", passwords=True))
        with pytest.raises(TransportError, match=r"no learner.password; make the folder with `labyrinth certs"):
            (tmp_path / "empty").mkdir()
            open_session(TransportConfig(connect=(endpoint,), certs=str(tmp_path / "empty"), identity="learner",
                                         passwords=True))
        open_session(TransportConfig(connect=(endpoint,), certs=str(certs), identity="learner", passwords=True)).close()
    finally:
        router.close()


PUBLISHERS = [  # data key, its owner, an identity that is not its owner
    (lambda keys: keys.weights, "learner", "labeler"),
    (lambda keys: keys.labels("rig-1"), "labeler", "actor"),
    (lambda keys: keys.states("rig-1"), "actor", "learner"),
]


@pytest.mark.parametrize("key_of,owner,intruder", PUBLISHERS, ids=["weights", "labels", "states"])
def test_only_the_owner_of_a_data_key_may_publish_on_it(cluster, key_of, owner, intruder):
    keys = Keys(f"acl-{owner}")
    key, allowed = key_of(keys), keys.metrics(intruder, "x")  # anyone may publish metrics
    listener = Bus.open(cluster.client(), keys, role="monitor", process="listener")
    mine = Bus.open(cluster.client(), keys, role=owner, process="owner")
    theirs = Bus.open(cluster.client(), keys, role=intruder, process="intruder")
    inbox = Inbox(listener.session, key, allowed)
    try:
        # Both sessions reach the listener: the owner on its key, the intruder on a key anyone may use.
        inbox.wait_for(b"owner-warm", again=lambda: mine.session.put(key, b"owner-warm"))
        inbox.wait_for(b"intruder-warm", again=lambda: theirs.session.put(allowed, b"intruder-warm"))
        for i in range(5):
            theirs.session.put(key, f"intruder-{i}".encode())
        # Its next put on an allowed key comes after those on the same link: once it is here, they would be too.
        inbox.wait_for(b"intruder-after", again=lambda: theirs.session.put(allowed, b"intruder-after"))
        inbox.wait_for(b"owner-after", again=lambda: mine.session.put(key, b"owner-after"))
        refused = [p for p in inbox.payloads if p.startswith(b"intruder-") and p[len(b"intruder-"):].isdigit()]
        assert refused == [], f"the router let the {intruder} publish on {key}"
    finally:
        inbox.close()
        for bus in (theirs, mine, listener):
            bus.close()


def test_only_the_learner_may_answer_for_the_latest_weights(cluster):
    keys = Keys("acl-query")
    asker = Bus.open(cluster.client(), keys, role="actor", process="asker")
    labeler = Bus.open(cluster.client(), keys, role="labeler", process="impostor")
    learner = Bus.open(cluster.client(), keys, role="learner", process="learner")

    def answers(key: str) -> list[bytes]:
        return [r.ok.payload.to_bytes() for r in asker.session.get(key, timeout=1.0) if r.ok]

    def until_answered(key: str, expected: bytes) -> None:
        deadline = time.monotonic() + WAIT_S
        while (got := answers(key)) != [expected]:  # a new queryable takes a moment to be known
            assert time.monotonic() < deadline and b"impostor" not in got, f"answers on {key}: {got}"

    try:
        labeler.serve(keys.weights_latest, lambda: b"impostor")
        labeler.serve(keys.eval, lambda: b"allowed")  # declared after it on the same link: known after it
        until_answered(keys.eval, b"allowed")
        assert answers(keys.weights_latest) == [], "the router let the labeler answer for the weights"
        learner.serve(keys.weights_latest, lambda: b"learner")
        until_answered(keys.weights_latest, b"learner")
    finally:
        for bus in (learner, labeler, asker):
            bus.close()


def _weights(policy, version: int, *, sha256: str | None = None) -> Weights:
    policy = modelfile.PolicyWeights(**{**policy.__dict__, "meta": modelfile.ModelMeta(
        board=policy.meta.board, dataset_size=version, policy_version=version)})
    data = modelfile.dumps(policy)
    return Weights(version=version, sha256=sha256 or hashlib.sha256(data).hexdigest(), model=data,
                   board=policy.meta.board, samples=version, time=time.time())


def test_tampered_weights_are_refused_by_their_digest_and_counted(cluster, test_board):
    keys = Keys("acl-digest")
    rig = SimRig(test_board, RigConfig())
    policy = initial_policy(test_board.name, half_extent=test_board.half_extent, tilt_max=rig.config.model.tilt_max,
                            seed=0)
    genuine = _weights(policy, 1)
    tampered = _weights(policy, 1, sha256=hashlib.sha256(genuine.model + b"x").hexdigest())
    with pytest.raises(ModelFileError, match="weights v1: the model bytes do not match their SHA-256"):
        PolicySlot(policy, board=test_board.name, inference="numpy").offer(tampered)

    bus = Bus.open(cluster.client(), keys, role="actor", process="rig-d")
    learner = Bus.open(cluster.client(), keys, role="learner", process="learner")
    report = m.Reporter(bus, interval_s=3600)
    slot = PolicySlot(policy, board=test_board.name, inference="numpy")
    try:
        RigActor(bus, rig, slot, ActorConfig(), report, run=keys.run, name="rig-d").start()
        pub = learner.publisher(keys.weights)
        assert learner.wait_for_subscribers(pub, give_up=_after(WAIT_S))
        _until(lambda: report.counters.get(m.REJECTED, 0) >= 1, "the tampered weights to be refused",
               again=lambda: learner.put(pub, tampered))
        assert slot.latest_seen == 0, "the tampered weights were offered for a swap"
        _until(lambda: slot.latest_seen == 1, "the genuine weights to be offered", again=lambda: learner.put(pub, genuine))
        assert report.snapshot()[m.REJECTED] >= 1
    finally:
        learner.close()
        bus.close()


def _after(seconds: float):
    deadline = time.monotonic() + seconds
    return lambda: time.monotonic() > deadline


def _until(condition, what: str, *, again, timeout_s: float = WAIT_S) -> None:
    """Until ``condition()``; ``again()`` now and every half second meanwhile."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        again()
        end = time.monotonic() + 0.5
        while time.monotonic() < end and not condition():
            time.sleep(0.01)
