"""What an outsider does to a running pipeline, for ``labyrinth drill``: forge its weights, start its twin.

Both come from outside the run, as an attacker on the machine or on the router would act: the forged messages
are packed here by hand with ``msgpack`` (no :mod:`common.wire`, no run key) and put from a plain Zenoh session of
their own; the twin is a second ``labyrinth dagger`` process with the same run id. The run must not notice
either in its increments, its counts or its end (issue 32).
"""
from __future__ import annotations

import hashlib
import json
import os
import secrets
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import zenoh

from common.wire.keys import Keys

WEIGHTS_SCHEMA = 2
"""The Weights schema the forgeries claim (common.wire.messages.Weights.VERSION, written down independently)."""


def _weights_payload(version: int, model: bytes, *, sha256: str | None = None, samples: int = 424242) -> bytes:
    body = {"version": version, "sha256": sha256 or hashlib.sha256(model).hexdigest(), "model": model,
            "board": "brio", "samples": samples, "time": time.time(), "train_s": 0.0, "loss": 0.0}
    return msgpack.packb({"kind": "weights", "v": WEIGHTS_SCHEMA, "body": body}, use_bin_type=True)


def _foreign_seal(key: str, payload: bytes) -> bytes:
    """Sealed as common.wire.seal does, but with a secret of another run (a second session that made its own key)."""
    import hmac

    secret = secrets.token_bytes(32)
    tag = hmac.new(secret, key.encode() + b"\0" + payload, hashlib.sha256).digest()
    return b"LBS1" + tag + payload


def forged_weights(key: str, replay: bytes | None = None) -> dict[str, bytes]:
    """The forgeries of one round, by kind: stale, future, a wrong architecture, a wrong checksum, one sealed by
    another session, and (given a payload of the run's own seen on the wire) a replay of a genuine old version."""
    model = b"\x00" * 256  # no network at all: the seal refuses it before anyone reads it
    out = {
        "stale": _weights_payload(0, model),
        "future": _weights_payload(999, model),
        "architecture": _weights_payload(998, b"\x01" * 1024),
        "checksum": _weights_payload(997, model, sha256="0" * 64),
        "another-session": _foreign_seal(key, _weights_payload(996, model)),
    }
    if replay is not None:
        out["replay"] = replay
    return out


def plain_session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


@dataclass
class Forger:
    """A plain session on the run's router that records the run's first weights payload, then forges."""

    endpoint: str
    keys: Keys
    first_genuine: bytes | None = None
    sent: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.session = plain_session(self.endpoint)
        self._subscriber = self.session.declare_subscriber(self.keys.weights, self._on_weights)

    def _on_weights(self, sample: zenoh.Sample) -> None:
        if self.first_genuine is None:
            self.first_genuine = sample.payload.to_bytes()

    def forge(self) -> dict[str, int]:
        """Put one of each forgery on the run's weights key; how many of each kind were put."""
        for kind, payload in forged_weights(self.keys.weights, self.first_genuine).items():
            self.session.put(self.keys.weights, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            self.sent[kind] = self.sent.get(kind, 0) + 1
        return dict(self.sent)

    def close(self) -> None:
        try:
            self._subscriber.undeclare()
        finally:
            self.session.close()


TWINS = ("connect", "same-dir", "listen")
"""The second daggers of a twin-run: joining the run's router with its own run dir (``--connect``), the same
command again (its own router, the run's run dir), and one that would listen on the run's endpoint."""


def start_twins(run_id: str, layout: str, endpoint: str, run_dir: Path) -> dict[str, subprocess.Popen]:
    """Second daggers of the same run id (:data:`TWINS`). Each must be refused, in one line (exit 2), before it
    starts anything; their stderr goes to RUN_DIR/twins/NAME.txt."""
    env = dict(os.environ)
    env.pop("LABYRINTH_RUN_KEY", None)  # an outsider: it has no key of the run
    base = [sys.executable, "-m", "deploy.cli", "dagger", "--layout", layout, "--run-id", run_id, "--labelers", "1",
            "--quiet", "--final-episodes", "0", "--budget-s", "60"]
    folder = Path(run_dir) / "twins"
    folder.mkdir(parents=True, exist_ok=True)
    where = {"connect": ["--connect", endpoint, "--run-dir", str(folder / "connect")],
             "same-dir": ["--run-dir", str(run_dir)],
             "listen": ["--listen", endpoint, "--run-dir", str(folder / "listen")]}
    out = {}
    for name in TWINS:
        with open(folder / f"{name}.txt", "wb") as err:
            out[name] = subprocess.Popen([*base, *where[name]], env=env, stdout=subprocess.DEVNULL, stderr=err,
                                         start_new_session=True)
    return out
