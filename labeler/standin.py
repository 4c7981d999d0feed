"""A stand-in expert of fixed service time, for benchmarks of the pipeline around the expert.

``labyrinth bench fleet`` asks how many labels per second the online pipeline carries (the rigs, Zenoh, the
dispatcher, Ray, the learner's intake) when the expert is not what limits it. The stand-in answers every state
after ``service_s`` asleep, using no CPU, with a zero command (solver ``nmpc``, status ``stand-in``): a pool of
N of them can label N / service_s states a second, the capacity its measured rate is compared with. Its labels
are no expert's: a run that uses it measures throughput, never what a network learns.
"""
from __future__ import annotations

import time

import numpy as np

from common.roles import NMPC, Label, StepContext
from common.teachers import STAND_IN

STATUS = "stand-in"


class StandInExpert:
    """:class:`labeler.expert.Expert`'s ``label`` and ``forget``, answering after a fixed sleep."""

    def __init__(self, service_s: float):
        if not service_s > 0:
            raise ValueError(f"stand-in expert: service time {service_s} s must be positive")
        self.service_s = service_s
        self.nmpc = None
        """No solver (what LabelWorker.stats reads of a real expert)."""
        self.teacher = STAND_IN
        """No expert's labels (:mod:`common.teachers`)."""

    def label(self, state: np.ndarray, context: StepContext) -> Label:  # noqa: ARG002 - a fixed answer
        time.sleep(self.service_s)  # the service time itself: asleep, so that a pool of them uses no CPU
        ms = self.service_s * 1e3
        return Label(commands=np.zeros(2), solver=NMPC, status=STATUS, solve_ms=ms, iterations=0, warm=True, nmpc_ms=ms)

    def forget(self) -> None:
        """Nothing to forget."""
