"""Labelled (state, command) pairs as columns, with each row's provenance: values only, no I/O.

``Samples`` is what every role hands on (the actor's collection, the labeller's
answers, the learner's aggregate); :mod:`common.files.dataset` writes and reads them
as shards. A state no solver could label is kept with NaN commands and solver
``none`` (:data:`common.solvers.NONE`), and never trained on
(:attr:`Samples.trainable`).
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from common import teachers
from common.solvers import NONE

SCHEMA_VERSION = 3
"""Version of the columns below (and of the shards that hold them): 3 added ``teacher``."""
SOURCES = ("offline", "online")
"""How the visited state was produced: by the expert's own rollouts, or by the learner's policy (DAgger)."""
NO_POLICY = -1
"""``policy_version`` of states visited by the expert itself rather than by a network."""
NO_STATE_ID = -1
"""``state_id`` of rows that were not numbered."""
UNLABELLED = NONE
"""The solver name of a state that no solver could label: kept, never trained on."""
UNKNOWN_TEACHER = teachers.UNKNOWN
"""The teacher of rows written before datasets named it (schema versions 1 and 2)."""

# Columns: name -> (dtype, trailing shape). Vocabulary columns index a per-frame tuple of names.
COLUMNS = {
    "states": (np.float32, (6,)),
    "commands": (np.float32, (2,)),
    "episode": (np.int64, ()),
    "step": (np.int32, ()),
    "policy_version": (np.int32, ()),
    "source": (np.uint8, ()),
    "solver": (np.uint8, ()),
    "status": (np.uint8, ()),
    "solve_ms": (np.float32, ()),
    "warm": (np.bool_, ()),
    "state_id": (np.int64, ()),
    "waypoint": (np.int32, ()),
    "teacher": (np.uint8, ()),
}
V2_COLUMNS = ("status", "solve_ms", "warm", "state_id", "waypoint")
"""Columns version 1 shards lack (filled with their defaults)."""
V3_COLUMNS = ("teacher",)
"""Columns version 1 and 2 shards lack (their teacher is UNKNOWN_TEACHER)."""
_VOCABULARIES = (("solvers", "solver"), ("statuses", "status"), ("teachers", "teacher"))
"""Each vocabulary (a per-frame tuple of names) and the column of codes into it."""


def episode_id(run: str, seed: int) -> int:
    """A dataset-wide episode id: 31 bits of the run's hash above the 32-bit episode seed.

    Two runs that write into one dataset (two ``collect`` calls, an online run next to an
    offline one) then never share an episode id, while the seed stays readable
    (``id & 0xFFFFFFFF``).
    """
    if not 0 <= seed < 1 << 32:
        raise ValueError(f"episode seed {seed} must lie in [0, 2**32)")
    tag = zlib.crc32(run.encode()) & 0x7FFFFFFF
    return (tag << 32) | seed


def episode_seed(episode: int) -> int:
    """The episode seed inside an :func:`episode_id`."""
    return int(episode) & 0xFFFFFFFF


class DatasetError(ValueError):
    """A dataset path or shard that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Samples:
    """A batch of labelled states, column by column (all of length ``n``), with each row's provenance."""

    states: np.ndarray
    """(n, 6) float32 state estimates (x, y, vx, vy, alpha, beta) that were visited."""
    commands: np.ndarray
    """(n, 2) float32 tilt-rate commands the labelling solver chose (rad/s); NaN where none could."""
    episode: np.ndarray
    """(n,) int64 episode identifier, unique across the runs that write one dataset."""
    step: np.ndarray
    """(n,) int32 control step within the episode."""
    policy_version: np.ndarray
    """(n,) int32 version of the policy that visited the state; NO_POLICY for the expert."""
    source: np.ndarray
    """(n,) uint8 index into SOURCES."""
    solver: np.ndarray
    """(n,) uint8 index into ``solvers``: which solver labelled the state (UNLABELLED: none could)."""
    solvers: tuple[str, ...] = field(default=())
    """Names of the labelling solvers that ``solver`` indexes."""
    status: np.ndarray | None = None
    """(n,) uint8 index into ``statuses``: the labelling solver's status (``ok`` or what failed)."""
    statuses: tuple[str, ...] = ("ok",)
    """Names that ``status`` indexes."""
    solve_ms: np.ndarray | None = None
    """(n,) float32 wall time of the label's solves (ms; NaN when unknown)."""
    warm: np.ndarray | None = None
    """(n,) bool: whether the solver was warm-started."""
    state_id: np.ndarray | None = None
    """(n,) int64 number of the state in its source (NO_STATE_ID when not numbered). An online rig numbers its
    states from 0, so in a fleet's data a state is named by (episode, state_id): see ``state_keys``."""
    waypoint: np.ndarray | None = None
    """(n,) int32 the last waypoint reached, as the labeller was told (its reference depends on it; -1: unknown)."""
    teacher: np.ndarray | None = None
    """(n,) uint8 index into ``teachers``: which expert labelled the row (:mod:`common.teachers`: its kind and a
    digest of its settings, model and period), so that labels of different teachers (a privileged expert's, another
    expert config's) are told apart in one dataset."""
    teachers: tuple[str, ...] = (UNKNOWN_TEACHER,)
    """Names that ``teacher`` indexes."""

    def __post_init__(self) -> None:
        n = len(self.states)
        defaults = {"status": np.zeros(n, np.uint8), "solve_ms": np.full(n, np.nan, np.float32),
                    "warm": np.zeros(n, bool), "state_id": np.full(n, NO_STATE_ID, np.int64),
                    "waypoint": np.full(n, -1, np.int32), "teacher": np.zeros(n, np.uint8)}
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name, (dtype, shape) in COLUMNS.items():
            column = getattr(self, name)
            if not isinstance(column, np.ndarray) or column.shape != (n, *shape):
                got = getattr(column, "shape", type(column).__name__)
                raise DatasetError(f"samples: column {name} must have shape {(n, *shape)}, got {got}")
            if column.dtype != dtype:
                raise DatasetError(f"samples: column {name} must be {np.dtype(dtype)}, got {column.dtype}")
        if n and (int(self.source.max()) >= len(SOURCES) or int(self.solver.max()) >= len(self.solvers)
                  or int(self.status.max()) >= len(self.statuses) or int(self.teacher.max()) >= len(self.teachers)):
            raise DatasetError(
                f"samples: source, solver, status or teacher code out of range (sources {SOURCES}, solvers "
                f"{self.solvers}, statuses {self.statuses}, teachers {self.teachers})")

    def __len__(self) -> int:
        return len(self.states)

    @classmethod
    def build(
        cls,
        states: np.ndarray,
        commands: np.ndarray,
        *,
        episode: np.ndarray | int,
        step: np.ndarray,
        source: str,
        solver: str | Sequence[str],
        status: str | Sequence[str] = "ok",
        solve_ms: np.ndarray | float = np.nan,
        warm: np.ndarray | bool = False,
        policy_version: np.ndarray | int = NO_POLICY,
        state_id: np.ndarray | int = NO_STATE_ID,
        waypoint: np.ndarray | int = -1,
        teacher: str | Sequence[str] = UNKNOWN_TEACHER,
    ) -> "Samples":
        """Samples from plain values; scalars broadcast to every row, names are encoded as vocabularies."""
        if source not in SOURCES:
            raise DatasetError(f"samples: unknown source {source!r}; use one of {SOURCES}")
        n = len(states)
        solver_codes, solvers = _vocabulary(solver, n)
        status_codes, statuses = _vocabulary(status, n)
        teacher_codes, teachers = _vocabulary(teacher, n)
        full = lambda v, dtype: np.broadcast_to(np.asarray(v, dtype), (n,)).copy()  # noqa: E731
        return cls(
            states=np.asarray(states, np.float32).reshape(n, 6),
            commands=np.asarray(commands, np.float32).reshape(n, 2),
            episode=full(episode, np.int64),
            step=np.asarray(step, np.int32).reshape(n),
            policy_version=full(policy_version, np.int32),
            source=np.full(n, SOURCES.index(source), np.uint8),
            solver=solver_codes,
            solvers=solvers,
            status=status_codes,
            statuses=statuses,
            solve_ms=full(solve_ms, np.float32),
            warm=full(warm, bool),
            state_id=full(state_id, np.int64),
            waypoint=full(waypoint, np.int32),
            teacher=teacher_codes,
            teachers=teachers,
        )

    @classmethod
    def labelled(cls, states: np.ndarray, commands: np.ndarray, episode: np.ndarray | int, step: np.ndarray, *,
                 source: str, solver: str, policy_version: np.ndarray | int = NO_POLICY) -> "Samples":
        """Samples from one source and one solver (every row labelled, status ``ok``)."""
        return cls.build(states, commands, episode=episode, step=step, source=source, solver=solver,
                         policy_version=policy_version)

    def state_keys(self) -> np.ndarray:
        """(m, 2) int64 (episode, state_id) of the numbered rows: the name of a state across a fleet's rigs (each
        rig numbers its own states from 0, and no two rigs share an episode id)."""
        numbered = self.state_id != NO_STATE_ID
        return np.stack([self.episode[numbered].astype(np.int64), self.state_id[numbered]], axis=1)

    def solver_names(self) -> np.ndarray:
        """(n,) the labelling solver of each row, by name."""
        return np.asarray(self.solvers, dtype=object)[self.solver] if len(self) else np.zeros(0, object)

    def teacher_counts(self) -> dict[str, int]:
        """Rows per teacher, by name (:mod:`common.teachers`), in the order the names first appear."""
        counts = np.bincount(self.teacher, minlength=len(self.teachers))
        return {name: int(c) for name, c in zip(self.teachers, counts) if c}

    @property
    def trainable(self) -> np.ndarray:
        """(n,) mask of rows a network may learn from: labelled by some solver, with finite commands."""
        labelled = self.solver != self.solvers.index(UNLABELLED) if UNLABELLED in self.solvers else np.ones(len(self), bool)
        return labelled & np.isfinite(self.commands).all(axis=1) & np.isfinite(self.states).all(axis=1)

    def take(self, index: np.ndarray) -> "Samples":
        """The rows ``index`` (a mask or integer indices), with the same vocabularies."""
        return Samples(**{name: getattr(self, name)[index] for name in COLUMNS},
                       solvers=self.solvers, statuses=self.statuses, teachers=self.teachers)

    def to_columns(self) -> dict:
        columns = {name: getattr(self, name) for name in COLUMNS}
        columns.update(solvers=list(self.solvers), statuses=list(self.statuses), teachers=list(self.teachers))
        return columns

    @classmethod
    def from_columns(cls, columns: dict, version: int = SCHEMA_VERSION) -> "Samples":
        """Samples from a decoded frame; a column of the wrong dtype or shape raises DatasetError."""
        if not isinstance(columns, dict):
            raise DatasetError(f"samples frame is a {type(columns).__name__}, not a table of columns")
        names = [n for n in COLUMNS
                 if not (n in V2_COLUMNS and (version < 2 or n not in columns) or n in V3_COLUMNS and version < 3)]
        missing = [n for n in names + ["solvers"] if n not in columns]
        if missing:
            raise DatasetError(f"samples frame lacks the column(s) {missing}")
        values = {}
        for name in names:
            dtype, _ = COLUMNS[name]
            column = columns[name]
            if not isinstance(column, np.ndarray) or not np.can_cast(column.dtype, dtype, casting="same_kind"):
                got = column.dtype if isinstance(column, np.ndarray) else type(column).__name__
                raise DatasetError(f"samples frame: column {name} holds {got}, expected {np.dtype(dtype)}")
            values[name] = column.astype(dtype, copy=False)
        try:
            vocab = {"solvers": tuple(str(v) for v in columns["solvers"])}
            vocab["statuses"] = tuple(str(v) for v in columns["statuses"]) if version >= 2 else ("unknown",)
            if version >= 3:
                vocab["teachers"] = tuple(str(v) for v in columns["teachers"])
        except (KeyError, TypeError) as exc:
            raise DatasetError(f"samples frame lacks or mistypes a vocabulary ({exc})") from None
        return cls(**values, **vocab)


def _vocabulary(names: str | Sequence[str], n: int) -> tuple[np.ndarray, tuple[str, ...]]:
    """uint8 codes and the vocabulary of one name per row (or one name for all)."""
    if isinstance(names, str):
        return np.zeros(n, np.uint8), (names,)
    names = [str(v) for v in names]
    if len(names) != n:
        raise DatasetError(f"samples: {len(names)} names for {n} rows")
    vocab = tuple(dict.fromkeys(names))
    if len(vocab) > 255:
        raise DatasetError("samples: more than 255 distinct solver, status or teacher names in one batch")
    index = {v: i for i, v in enumerate(vocab)}
    return np.fromiter((index[v] for v in names), np.uint8, n), vocab


def concat(parts: Sequence[Samples]) -> Samples:
    """One batch from several, with their vocabularies merged."""
    parts = [p for p in parts if len(p)] or list(parts[:1])
    if not parts:
        return Samples.build(np.zeros((0, 6)), np.zeros((0, 2)), episode=0, step=np.zeros(0), source=SOURCES[0],
                             solver=())
    merged = {}
    for vocab, codes in _VOCABULARIES:
        names = tuple(dict.fromkeys(name for p in parts for name in getattr(p, vocab)))
        remapped = [np.asarray([names.index(s) for s in getattr(p, vocab)], np.uint8)[getattr(p, codes)] for p in parts]
        merged[vocab], merged[codes] = names, np.concatenate(remapped).astype(np.uint8)
    coded = {codes for _, codes in _VOCABULARIES}
    columns = {name: np.concatenate([getattr(p, name) for p in parts]) for name in COLUMNS if name not in coded}
    return Samples(**columns, **merged)
