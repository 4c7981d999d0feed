"""Every message that crosses a process boundary: typed, frozen, versioned.

Each message is a frozen dataclass with a ``KIND`` (what it is) and a
``VERSION`` (of its schema); each field names its check (:mod:`common.wire.schema`).
:mod:`common.wire` encodes them as msgpack ``{"kind", "v", "body"}`` (arrays as
dtype + shape + bytes, never pickle) and decodes and validates them, and
:mod:`common.wire.keys` says on which key each travels. Liveliness is not a
message: each process holds a Zenoh liveliness token on its own key.

The flow of one DAgger run::

    rig actor --StateBatch--> labeller service --LabelledBatch--> learner
        ^                                           |                |
        +------------------- LabelledBatch ---------+                |
        +------------------------ Weights ---------------------------+
                                                    ^----- Wanted -------+   (labels the learner lacks)
    every process --Metrics--> monitor;  evaluator --EvalResult--> dagger;  dagger --Control--> all
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from common.solvers import LABEL_SOLVERS, NONE
from common.wire.schema import Blob, Numbers, TextList, array, flag, integer, real, spec, text

NAME = r"[A-Za-z0-9_.-]{1,64}"
"""Process, rig and worker names: they appear in key expressions."""
TEACHER = r"[A-Za-z0-9_.:@-]{1,80}"
"""A teacher's name (common/teachers.py): ``mpc@3fa2c1d09b``, ``mpc-privileged@...``, ``stand-in``."""
MAX_ROWS = 4096


@dataclass(frozen=True)
class StateBatch:
    """Consecutive states one rig actor visited in one episode, to be labelled."""

    KIND: ClassVar[str] = "states"
    VERSION: ClassVar[int] = 1
    ROWS: ClassVar[tuple[int, int]] = (1, MAX_ROWS)

    rig: str = text(NAME, doc="the actor that visited the states")
    seq: int = integer(0, doc="batch number of this rig, from 0 without gaps (the receiver counts gaps)")
    state_ids: np.ndarray = array(np.int64, ("n",), doc="each state's number, counting up per rig from 0")
    episode: int = integer(0, doc="episode id (common.files.dataset.episode_id)")
    steps: np.ndarray = array(np.int32, ("n",), doc="control step of each state within the episode")
    waypoints: np.ndarray = array(np.int32, ("n",), doc="last waypoint reached at each state, tracked on the estimate")
    states: np.ndarray = array(np.float32, ("n", 6), doc="the state estimates (x, y, vx, vy, alpha, beta)")
    policy_version: int = integer(-1, doc="version of the network that drove (-1: none yet)")
    time: float = real(0.0, doc="unix time the batch was sent (s)")
    urgent: bool = flag(doc="the actor waits for this label to drive (the expert's turn); label it first")


@dataclass(frozen=True)
class LabelledBatch:
    """The expert's labels for one state batch, row by row with their provenance."""

    KIND: ClassVar[str] = "labels"
    VERSION: ClassVar[int] = 2
    """2: ``teacher``, the expert that gave the labels (issue 36: a privileged expert's labels are another teacher's)."""
    ROWS: ClassVar[tuple[int, int]] = (1, MAX_ROWS)

    rig: str = text(NAME, doc="the actor that visited the states")
    seq: int = integer(0, doc="the state batch's number")
    episode: int = integer(0, doc="episode id")
    worker: str = text(NAME, doc="the labelling worker")
    teacher: str = text(TEACHER, doc="the expert that gave the labels, KIND@DIGEST of its settings (common/teachers.py)")
    state_ids: np.ndarray = array(np.int64, ("n",), doc="state id of each row")
    steps: np.ndarray = array(np.int32, ("n",), doc="control step of each state")
    waypoints: np.ndarray = array(np.int32, ("n",), doc="last waypoint reached at each state, as the expert was told")
    states: np.ndarray = array(np.float32, ("n", 6), doc="the states, exactly as labelled")
    commands: np.ndarray = array(np.float32, ("n", 2), allow_nan=True,
                                 doc="the expert's tilt-rate commands (rad/s); NaN exactly where solver is none")
    solvers: tuple = spec(TextList("n", LABEL_SOLVERS), doc="which solver answered each row")
    statuses: tuple = spec(TextList("n"), doc="the answering solver's status per row (ok, or what failed)")
    solve_ms: np.ndarray = array(np.float32, ("n",), doc="wall time of each label's solves (ms)")
    warm: np.ndarray = array(np.bool_, ("n",), doc="whether each label's NMPC was warm-started")
    policy_version: int = integer(-1, doc="version of the network that visited the states")
    sent: float = real(0.0, doc="unix time the state batch was sent (s)")
    time: float = real(0.0, doc="unix time the labels were published (s)")
    urgent: bool = flag(doc="answers an urgent state batch")

    def validate(self) -> None:
        """Commands are NaN exactly where no solver answered."""
        none = np.array([s == NONE for s in self.solvers])
        finite = np.isfinite(self.commands).all(axis=1)
        if np.any(finite == none):
            raise ValueError("commands must be finite where a solver answered and NaN where solver is none")
        if np.any(self.solve_ms < 0):
            raise ValueError("solve_ms must be >= 0")

    @property
    def failed(self) -> int:
        """Rows no solver could label."""
        return sum(s == NONE for s in self.solvers)


@dataclass(frozen=True)
class Weights:
    """A trained policy: the model file's bytes (safetensors, checksummed) and its version."""

    KIND: ClassVar[str] = "weights"
    VERSION: ClassVar[int] = 2
    """2: train_s and loss, so that a watcher need not read the model file (4 MB for 2 x 1024) for them."""

    version: int = integer(0, doc="policy version (increments since the run began)")
    sha256: str = text(r"[0-9a-f]{64}", doc="SHA-256 of the model file's bytes")
    model: bytes = spec(Blob(1 << 27), doc="the model file (common.files.modelfile format)")
    board: str = text(doc="the board the policy drives")
    samples: int = integer(0, doc="labelled samples it was trained on")
    time: float = real(0.0, doc="unix time it was published (s)")
    train_s: float = real(0.0, doc="wall time of the training that made it (s; 0: not trained here)", default=0.0)
    loss: float = real(0.0, doc="its training loss in its last epoch (0: not known, as of an initial network)",
                       default=0.0)


@dataclass(frozen=True)
class Metrics:
    """One process's figures, published once a second (names are ``role/metric``)."""

    KIND: ClassVar[str] = "metrics"
    VERSION: ClassVar[int] = 2
    """2: lineage, so that a watcher adds up the processes of a role without counting a restarted one twice."""

    role: str = text(NAME, doc="actor, evaluator, labeler, learner or dagger")
    process: str = text(NAME, doc="the process's unique name")
    lineage: str = text(NAME, doc="what a restart of this process goes on as (the role, or the rig's name): a process "
                                  "of a lineage carries its predecessors' counters, so only the newest one counts")
    time: float = real(0.0, doc="unix time of the figures (s)")
    values: dict = spec(Numbers(), doc="metric name -> value")
    final: bool = flag(doc="the process's last report before it exits (its totals)")


@dataclass(frozen=True)
class EvalResult:
    """Episodes the evaluator ran with one policy version, without learning, on held-out seeds."""

    KIND: ClassVar[str] = "eval"
    VERSION: ClassVar[int] = 1
    ROWS: ClassVar[tuple[int, int]] = (1, 1000)

    version: int = integer(-1, doc="the policy version evaluated")
    samples: int = integer(0, doc="labelled samples that version was trained on")
    seeds: np.ndarray = array(np.int64, ("n",), doc="episode seeds")
    distances: np.ndarray = array(np.float64, ("n",), doc="fraction of the path covered per episode")
    statuses: tuple = spec(TextList("n", ("goal", "fell", "timeout")), doc="how each episode ended")
    control_ms: float = real(0.0, doc="mean wall time per control (ms)")
    time: float = real(0.0, doc="unix time (s)")

    @property
    def distance(self) -> float:
        return float(np.mean(self.distances))

    @property
    def success_rate(self) -> float:
        return sum(s == "goal" for s in self.statuses) / len(self.statuses)


MAX_WANTED = 1024
"""Batch numbers one :class:`Wanted` may name."""


@dataclass(frozen=True)
class Wanted:
    """Labelled batches of one rig that a learner lacks: numbers below the highest it stored that have not come
    for a while. The labeller service publishes those it still holds once more, on the rig's labels key."""

    KIND: ClassVar[str] = "wanted"
    VERSION: ClassVar[int] = 1
    ROWS: ClassVar[tuple[int, int]] = (1, MAX_WANTED)

    rig: str = text(NAME, doc="the rig whose labelled batches are wanted")
    seqs: np.ndarray = array(np.int64, ("n",), doc="the batch numbers wanted")
    time: float = real(0.0, doc="unix time (s)")

    def validate(self) -> None:
        if np.any(self.seqs < 0):
            raise ValueError("seqs must be >= 0")


STOP = "stop"


@dataclass(frozen=True)
class Control:
    """An instruction from the launcher: ``stop`` (finish what is in flight, report totals, exit)."""

    KIND: ClassVar[str] = "control"
    VERSION: ClassVar[int] = 1

    command: str = text(choices=(STOP,), doc="what to do")
    role: str = text(r"\*|" + NAME, doc="which role it is for (* for all)")
    time: float = real(0.0, doc="unix time (s)")


MESSAGES: tuple[type, ...] = (StateBatch, LabelledBatch, Weights, Metrics, EvalResult, Control, Wanted)
