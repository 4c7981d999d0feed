"""MCAP recordings of the rig's ROS 2 topics: the CDR as it came off the wire, for Foxglove and ``ros2 bag``.

::

    with McapWriter(path, rig_topics(names)) as out:       # what `labyrinth record` writes
        out.write(topic, payload)                          # log time: now (ns since the epoch)
    for topic, log_time_ns, payload in read(path, rig_topics(names)):
        ...                                                # what `labyrinth replay` publishes
    states = rig_states(path, names)                       # (T, 6) the states, rig frame, NaN kept

The file follows MCAP's ``ros2`` profile, as ``ros2 bag record -s mcap``
writes it, so that ROS's own tools read it:

- one schema per message type: name ``package/msg/Type``, encoding
  ``ros2msg``, data the type's ``.msg`` text and those of the types it uses
  (:attr:`common.ros.messages.RosType.schema`): a StateEstimateSub keeps its
  ball image;
- one channel per topic: the fully qualified ROS name
  (``/cyberrunner_state_estimation/estimate_subimg``), message encoding ``cdr``;
- every message holds the payload's bytes exactly as they arrived (CDR
  with its encapsulation header; nothing is decoded or encoded again), its
  log time (the arrival, ns since the epoch), its publish time (the
  sender's source timestamp when rmw_zenoh attached one, else the arrival)
  and a sequence number (rmw_zenoh's, else a count per topic).

Reading checks what the file holds before it yields anything: a file that is
not MCAP, a topic with no channel, or a channel of another type raises
:class:`RosMcapError` saying what was found and what to pass instead. A
recording cut short (the recorder killed) is read as far as it goes, with a
warning. Chunks are small (:data:`CHUNK_BYTES`), so a kill loses little.
"""
from __future__ import annotations

import logging
import threading
import time
from itertools import count
from pathlib import Path
from typing import IO, Iterator, Mapping, NamedTuple

import numpy as np

from common.ros.keys import RosNames
from common.ros.messages import COMMAND, RosPayloadError, RosType, decode_state

log = logging.getLogger(__name__)

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
LIBRARY = "labyrinth-dagger"
CHUNK_BYTES = 64 * 1024
"""The writer's chunk size: about 500 s of the rig's two topics, what a killed recorder can lose."""


class RosMcapError(ValueError):
    """A file that is not a recording of the rig's topics; the message names the file, what it holds and the fix."""


class RosMessage(NamedTuple):
    """One recorded message."""

    topic: str
    """The fully qualified ROS topic."""
    log_time_ns: int
    """When it arrived (ns since the epoch)."""
    payload: bytes
    """The CDR as it came off the wire."""


def rig_topics(names: RosNames) -> dict[str, RosType]:
    """The rig's two topics (fully qualified) and their message types: the state first, then the command."""
    return {names.topic(names.state_topic): names.state_kind, names.topic(names.command_topic): COMMAND}


# -- writing -------------------------------------------------------------------------

class McapWriter:
    """An MCAP file of ``topics`` being written; safe to call from several threads (Zenoh's callbacks)."""

    def __init__(self, path: str | Path, topics: Mapping[str, RosType], *, chunk_size: int = CHUNK_BYTES):
        from mcap.writer import Writer

        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = self.path.open("wb")
        except OSError as exc:
            raise RosMcapError(f"{self.path}: cannot write the recording ({exc.strerror}); pass a writable path") from None
        self._writer = Writer(self._file, chunk_size=chunk_size)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for topic, kind in topics.items():
            if kind.name not in schemas:
                schemas[kind.name] = self._writer.register_schema(kind.name, SCHEMA_ENCODING, kind.schema.encode())
            self._channels[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, schemas[kind.name])
        self.counts = {topic: 0 for topic in topics}
        """Messages written, per topic."""
        self._sequences = {topic: count(1) for topic in topics}
        self._lock = threading.Lock()
        self._closed = False

    def write(self, topic: str, payload: bytes, *, log_time_ns: int | None = None, publish_time_ns: int | None = None,
              sequence: int | None = None) -> None:
        """Append one message of ``topic``; its log time is now unless given (taken under the lock, so that the
        file is in log-time order)."""
        if topic not in self._channels:
            raise ValueError(f"mcap {self.path}: topic {topic!r} has no channel; the file's topics are "
                             f"{sorted(self._channels)}")
        with self._lock:
            if self._closed:
                return  # a late callback after close: nothing more goes in
            now = time.time_ns() if log_time_ns is None else int(log_time_ns)
            number = next(self._sequences[topic]) if sequence is None else sequence
            self._writer.add_message(self._channels[topic], log_time=now, data=bytes(payload),
                                     publish_time=now if publish_time_ns is None else int(publish_time_ns),
                                     sequence=number & 0xFFFFFFFF)
            self.counts[topic] += 1

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def __enter__(self) -> "McapWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading -------------------------------------------------------------------------

def read(path: str | Path, topics: Mapping[str, RosType]) -> Iterator[RosMessage]:
    """The messages of ``topics`` in log-time order (file order for a file without a summary).

    The file's channels are checked first (:class:`RosMcapError`); the
    messages are read as the iterator is consumed.
    """
    path = Path(path)
    channels, complete = _channels(path)
    _check(path, channels, topics)
    return _messages(path, tuple(topics), complete)


def rig_states(path: str | Path, names: RosNames) -> np.ndarray:
    """(T, 6) the states on the rig's state topic (StateEstimate or StateEstimateSub, as ``names`` say), in the
    rig's frame, NaN rows (ball not seen) kept; payloads that are not that type's CDR are left out, with a warning."""
    topic, kind = names.topic(names.state_topic), names.state_kind
    short = kind.name.rsplit("/", 1)[-1]
    rows, bad = [], 0
    for message in read(path, {topic: kind}):
        try:
            rows.append(decode_state(message.payload, kind))
        except RosPayloadError as exc:
            bad += 1
            if bad == 1:
                log.warning("mcap %s: a message on %s is not a %s (%s); such messages are left out", path, topic,
                            short, exc)
    if bad:
        log.warning("mcap %s: %d of %d messages on %s left out (not %s CDR)", path, bad, bad + len(rows), topic, short)
    return np.array(rows, dtype=float).reshape(-1, 6)


def _open_reader(path: Path, f: IO[bytes]):
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        return make_reader(f)
    except McapError:
        f.seek(0)
        head = f.read(8)
        raise RosMcapError(f"{path}: not an MCAP file (it starts with {head!r}, an MCAP with b'\\x89MCAP0\\r\\n'); "
                           "record one with `labyrinth record --out FILE.mcap` or `ros2 bag record -s mcap`") from None


def _open(path: Path) -> IO[bytes]:
    try:
        return path.open("rb")
    except FileNotFoundError:
        raise RosMcapError(f"{path}: no such file; pass a recording of `labyrinth record --out FILE.mcap`") from None
    except OSError as exc:
        raise RosMcapError(f"{path}: cannot read the file ({exc.strerror})") from None


def _channels(path: Path) -> tuple[list[tuple[str, str, str | None]], bool]:
    """(topic, message encoding, schema name or None) of every channel, and whether the summary was read."""
    from mcap.records import Channel, Schema
    from mcap.stream_reader import StreamReader

    with _open(path) as f:
        reader = _open_reader(path, f)
        try:
            summary = reader.get_summary()
        except Exception:  # noqa: BLE001 - mcap raises its own errors, struct's and EOF on a file cut short
            summary = None
        if summary is not None:
            found = [(c.topic, c.message_encoding, summary.schemas[c.schema_id].name if c.schema_id in summary.schemas
                      else None) for c in summary.channels.values()]
            return found, True
        f.seek(0)  # no summary (cut short, or written without one): the records as far as they go
        schemas: dict[int, str] = {}
        found = []
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    found.append((record.topic, record.message_encoding, schemas.get(record.schema_id)))
        except Exception:  # noqa: BLE001 - where the file is cut short
            pass
        return found, False


def _check(path: Path, channels: list[tuple[str, str, str | None]], topics: Mapping[str, RosType]) -> None:
    held = ", ".join(f"{topic} ({schema or 'no schema'})" for topic, _, schema in channels) or "no channels"
    for topic, kind in topics.items():
        mine = [c for c in channels if c[0] == topic]
        if not mine:
            raise RosMcapError(f"{path}: no channel of topic {topic}; the file holds {held}. Pass the names the rig "
                               "had when it was recorded (--ros-namespace, --ros-state-topic, --ros-command-topic)")
        for _, encoding, schema in mine:
            if encoding != MESSAGE_ENCODING:
                raise RosMcapError(f"{path}: topic {topic} is encoded {encoding!r}, not {MESSAGE_ENCODING!r}; "
                                   "only ROS 2 recordings (the ros2 profile) can be read")
            if schema is not None and schema != kind.name:
                raise RosMcapError(f"{path}: topic {topic} carries {schema}, not {kind.name}; is it the rig's "
                                   f"topic (--ros-state-type names the estimator's message)? The file holds {held}")


def _messages(path: Path, topics: tuple[str, ...], complete: bool) -> Iterator[RosMessage]:
    from mcap.reader import NonSeekingReader

    with _open(path) as f:
        if complete:
            for _, channel, message in _open_reader(path, f).iter_messages(topics=topics, log_time_order=True):
                yield RosMessage(channel.topic, message.log_time, bytes(message.data))
            return
        n = 0
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(topics=topics, log_time_order=False):
                n += 1
                yield RosMessage(channel.topic, message.log_time, bytes(message.data))
        except Exception as exc:  # noqa: BLE001 - mcap raises EndOfFile and others where the file is cut short
            log.warning("mcap %s: the file ends early (%s: %s; was the recorder killed?); read %d messages up to there",
                        path, type(exc).__name__, exc, n)
