"""The run's seal: every payload on a run's keys carries an HMAC that only the run's own processes can make.

Mutual TLS and the router's access control (:mod:`common.wire.access`) decide who
may join a cluster's router; on loopback anyone on the machine may publish,
and on a shared router a second run with the same id reaches the same keys.
So ``labyrinth dagger`` makes a secret per run (32 random bytes in
``RUN_DIR/run.key``, readable by its owner only) and hands it to the roles
it starts. Every payload one of them sends on a run key is sealed::

    b"LBS1" + HMAC-SHA256(secret, key expression + b"\\0" + payload) + payload

and every payload it receives must be sealed with the same secret, for the
key it came on. Anything else is refused and counted like a malformed
payload (reason ``unsealed`` or ``forged``, :mod:`common.wire`), so forged
weights, a second run's control messages and replays onto another key never
reach a service. Within one key, the receivers' own checks catch replays:
batch numbers are stored once, weights must be newer than the newest seen.

A process started without the secret (``--run-key`` unset) sends and takes
plain payloads, as a run of hand-started roles does; it refuses sealed ones
with a message that says where the key is. The ROS 2 topics of a physical
rig are not the run's and are never sealed.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from pathlib import Path

MAGIC = b"LBS1"
"""The first bytes of a sealed payload (a plain one is a msgpack map, whose first byte is 0x8N or 0xDE/0xDF)."""
TAG_BYTES = 32
SECRET_BYTES = 32
RUN_KEY_FILE = "run.key"
"""In a run directory: the secret of the run (hex), written by ``labyrinth dagger``."""
RUN_KEY_ENV = "LABYRINTH_RUN_KEY"
"""The run key file a process uses when ``--run-key`` is not given (a dagger's children inherit it)."""


class SealError(ValueError):
    """A payload that the run's seal refuses; ``reason`` is ``unsealed``, ``forged`` or ``sealed``."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


class RunKeyError(ValueError):
    """A run key file that cannot be used; the message says how to fix it."""


def is_sealed(payload: bytes) -> bool:
    return payload[:len(MAGIC)] == MAGIC


def unverified(payload: bytes) -> bytes:
    """The payload inside a sealed one without checking its seal (a read-only watcher without the key), or the
    payload itself if it is not sealed."""
    return payload[len(MAGIC) + TAG_BYTES:] if is_sealed(payload) else payload


class RunSeal:
    """Seals and opens the payloads of one run with its secret."""

    def __init__(self, secret: bytes):
        if len(secret) < 16:
            raise RunKeyError(f"run key: {len(secret)} bytes is too short a secret; make one with labyrinth dagger")
        self._secret = bytes(secret)

    @classmethod
    def generate(cls) -> "RunSeal":
        return cls(secrets.token_bytes(SECRET_BYTES))

    @property
    def fingerprint(self) -> str:
        """A short public name of the secret (its hash's first 8 hex digits), for logs."""
        return hashlib.sha256(b"labyrinth run key\0" + self._secret).hexdigest()[:8]

    @classmethod
    def load(cls, path: str | Path) -> "RunSeal":
        path = Path(path)
        try:
            text = path.read_text().strip()
        except OSError as exc:
            raise RunKeyError(f"run key {path}: cannot read it ({exc.strerror}); copy RUN_DIR/{RUN_KEY_FILE} from the "
                              "machine that runs labyrinth dagger, or leave --run-key out for an unsealed run") from None
        try:
            secret = bytes.fromhex(text)
        except ValueError:
            raise RunKeyError(f"run key {path}: not a hex secret; copy the run's {RUN_KEY_FILE} unchanged") from None
        return cls(secret)

    def save(self, path: str | Path) -> Path:
        """Write the secret to ``path`` (hex), readable by this user only, atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, (self._secret.hex() + "\n").encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        return path

    def _tag(self, key: str, payload: bytes) -> bytes:
        mac = hmac.new(self._secret, str(key).encode() + b"\0", hashlib.sha256)
        mac.update(payload)
        return mac.digest()

    def seal(self, key: str, payload: bytes) -> bytes:
        """``payload`` sealed for the key expression ``key``."""
        return MAGIC + self._tag(key, payload) + bytes(payload)

    def open(self, key: str, payload: bytes) -> bytes:
        """The payload inside a sealed one, if it was sealed with this run's secret for ``key``; else SealError."""
        payload = bytes(payload)
        if not is_sealed(payload):
            raise SealError("unsealed", "a payload without the run's seal (not sent by one of this run's processes: "
                                        "every process of a sealed run needs its --run-key)")
        inner = payload[len(MAGIC) + TAG_BYTES:]
        if not hmac.compare_digest(payload[len(MAGIC):len(MAGIC) + TAG_BYTES], self._tag(key, inner)):
            raise SealError("forged", "a payload whose seal is not this run's (another run with the same id, a "
                                      "forgery, or a payload replayed onto another key)")
        return inner


def open_plain(payload: bytes) -> bytes:
    """What a process without the run's key takes: a plain payload; SealError for a sealed one."""
    if is_sealed(payload):
        raise SealError("sealed", f"a sealed payload, and this process has no run key: pass --run-key "
                                  f"RUN_DIR/{RUN_KEY_FILE} (or set {RUN_KEY_ENV}) as the run's other processes have")
    return payload
