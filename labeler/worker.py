"""A labelling worker: the expert answering whole state batches, row by row with provenance.

The worker does not know where it runs: in the labeller service's own
process, or as one actor of a Ray pool on another machine. Across processes
it takes and returns wire payloads (:mod:`common.wire` bytes, never pickled
objects)::

    worker = LabelWorker(WorkerSpec(layout=layout_dict, dt=1 / 55), name="w0")
    labels = worker.label(batch)                 # StateBatch -> LabelledBatch
    payload = worker.label_payload(wire.encode(batch))

Consecutive batches of one episode warm-start each other (the expert keeps
its last solution), so a pool routes an episode's batches to one worker.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from common import config as configs
from common import layout as layouts
from common import wire
from common.dynamics import PlateModel
from common.wire.messages import LabelledBatch, StateBatch
from common.roles import NONE, StepContext
from labeler.config import ExpertConfig
from labeler.expert import Expert, StateError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker needs to build its expert, as plain JSON-able data (it may run on another machine)."""

    layout: dict
    """The board, as layout JSON (so a remote node needs no file)."""
    dt: float
    """The rig's control period (s): every MPC stage lasts one."""
    model: dict = field(default_factory=dict)
    """PlateModel fields that differ from the defaults (the nominal model the expert plans with)."""
    expert: dict = field(default_factory=dict)
    """ExpertConfig fields that differ from the defaults."""
    stand_in_ms: float | None = None
    """Benchmarks of the pipeline only: a stand-in expert that answers each state after this many ms asleep
    (:mod:`labeler.standin`), instead of the MPC."""

    @classmethod
    def for_board(cls, layout_source: str, dt: float, model: PlateModel | None = None,
                  expert: ExpertConfig | None = None, stand_in_ms: float | None = None) -> "WorkerSpec":
        board = layouts.load(layout_source)
        return cls(layout=layouts.to_dict(board), dt=dt, model=configs.to_dict(model or PlateModel()),
                   expert=configs.to_dict(expert or ExpertConfig()), stand_in_ms=stand_in_ms)


class LabelWorker:
    """Labels state batches with one expert."""

    def __init__(self, spec: WorkerSpec, *, name: str):
        self.name = name
        board = layouts.from_dict(spec.layout, origin=f"worker {name}")
        model = configs.from_dict(PlateModel, spec.model, "worker model")
        expert = configs.from_dict(ExpertConfig, spec.expert, "worker expert config")
        t0 = time.perf_counter()
        if spec.stand_in_ms is not None:
            from labeler.standin import StandInExpert

            self.expert = StandInExpert(spec.stand_in_ms / 1e3)
        else:
            self.expert = Expert(board, model, expert, dt=spec.dt)
        log.info("worker %s: expert for %s built in %.1f s", name, board.name, time.perf_counter() - t0)
        self.decoder = wire.Decoder(StateBatch, where=f"worker {name}")
        self.busy_s = 0.0
        """Seconds spent labelling."""
        self.cpu_s = 0.0
        """CPU seconds of this process spent labelling (on a shared machine, less than ``busy_s``)."""
        self.call_s = 0.0
        """Seconds in calls: ``busy_s`` and each call's decoding and encoding (what a pool's call costs here, less
        the pool's own transport)."""
        self.labelled = 0

    def label(self, batch: StateBatch) -> LabelledBatch:
        """The expert's label for every state of ``batch``, exactly as it was visited."""
        t0, c0 = time.perf_counter(), time.process_time()
        n = len(batch.states)
        commands = np.full((n, 2), np.nan, np.float32)
        solvers, statuses = [], []
        solve_ms = np.zeros(n, np.float32)
        warm = np.zeros(n, bool)
        for i in range(n):
            state = batch.states[i].astype(np.float64)
            context = StepContext(step=int(batch.steps[i]), waypoint=int(batch.waypoints[i]), episode=int(batch.episode))
            try:
                label = self.expert.label(state, context)
            except StateError as exc:
                solvers.append(NONE)
                statuses.append(f"refused: {exc}"[:500])
                continue
            solvers.append(label.solver)
            statuses.append(label.status[:500])
            solve_ms[i] = label.solve_ms
            warm[i] = label.warm
            if label.ok:
                commands[i] = label.commands
        self.busy_s += time.perf_counter() - t0
        self.cpu_s += time.process_time() - c0
        self.labelled += n
        return LabelledBatch(
            rig=batch.rig, seq=batch.seq, episode=batch.episode, worker=self.name, teacher=self.expert.teacher,
            state_ids=np.asarray(batch.state_ids, np.int64),
            steps=np.asarray(batch.steps, np.int32), waypoints=np.asarray(batch.waypoints, np.int32),
            states=np.asarray(batch.states, np.float32),
            commands=commands, solvers=tuple(solvers), statuses=tuple(statuses), solve_ms=solve_ms, warm=warm,
            policy_version=batch.policy_version, sent=batch.time, time=time.time(), urgent=batch.urgent,
        )

    def label_payload(self, payload: bytes) -> bytes:
        """:meth:`label` between wire payloads; a payload that does not decode raises ValueError."""
        t0 = time.perf_counter()
        try:
            batch = self.decoder.decode(payload, f"worker {self.name}")
            if batch is None:
                raise ValueError(f"worker {self.name}: the job is not a valid StateBatch payload")
            return wire.encode(self.label(batch))
        finally:
            self.call_s += time.perf_counter() - t0

    def label_payloads(self, payloads: list[bytes]) -> list[bytes]:
        """:meth:`label_payload` of several batches in one call, in order (a dispatcher's coalesced call)."""
        return [self.label_payload(payload) for payload in payloads]

    def pid(self) -> int:
        """The worker's process id (tests kill it)."""
        return os.getpid()

    def stats(self) -> dict:
        return {"busy_s": self.busy_s, "cpu_s": self.cpu_s, "call_s": self.call_s, "labelled": self.labelled,
                "compiled": self.expert.nmpc is not None and self.expert.nmpc.library is not None}
