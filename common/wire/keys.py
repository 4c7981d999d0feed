"""Every Zenoh key expression of a run, built in one place, under ``labyrinth/<run-id>/``.

=========================================  ==================  ==========================
key                                        message             from -> to
=========================================  ==================  ==========================
``labyrinth/R/states/<rig>``               StateBatch          actor -> labeller service
``labyrinth/R/labels/<rig>``               LabelledBatch       labeller -> learner, actor
``labyrinth/R/wanted``                     Wanted              learner -> labeller service
``labyrinth/R/weights``                    Weights             learner -> actors
``labyrinth/R/weights/latest``             Weights (query)     learner's queryable
``labyrinth/R/eval``                       EvalResult          evaluator -> dagger
``labyrinth/R/metrics/<role>/<process>``   Metrics             everyone -> monitor, dagger
``labyrinth/R/control``                    Control             dagger -> everyone
``labyrinth/R/alive/<role>/<process>``     (liveliness token)  everyone
=========================================  ==================  ==========================
"""
from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "labyrinth"
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def check_name(value: str, what: str) -> str:
    """``value`` if it can be one chunk of a key expression, else a ValueError saying how to fix it."""
    if not _NAME.fullmatch(value or ""):
        raise ValueError(
            f"{what} {value!r} cannot be part of a key: use 1 to 64 letters, digits, '_', '-' or '.' "
            "(no '/', '*', '$', '?', '#' or spaces)"
        )
    return value


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run."""

    run: str

    def __post_init__(self) -> None:
        check_name(self.run, "run id")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run}"

    def states(self, rig: str) -> str:
        return f"{self.prefix}/states/{check_name(rig, 'rig name')}"

    @property
    def all_states(self) -> str:
        return f"{self.prefix}/states/*"

    def labels(self, rig: str) -> str:
        return f"{self.prefix}/labels/{check_name(rig, 'rig name')}"

    @property
    def all_labels(self) -> str:
        return f"{self.prefix}/labels/*"

    @property
    def wanted(self) -> str:
        """Labelled batches the learner lacks (not under ``labels/``, where it would read as a rig's)."""
        return f"{self.prefix}/wanted"

    @property
    def weights(self) -> str:
        return f"{self.prefix}/weights"

    @property
    def weights_latest(self) -> str:
        return f"{self.prefix}/weights/latest"

    @property
    def eval(self) -> str:
        return f"{self.prefix}/eval"

    def metrics(self, role: str, process: str) -> str:
        return f"{self.prefix}/metrics/{check_name(role, 'role')}/{check_name(process, 'process name')}"

    @property
    def all_metrics(self) -> str:
        return f"{self.prefix}/metrics/**"

    @property
    def control(self) -> str:
        return f"{self.prefix}/control"

    def alive(self, role: str, process: str) -> str:
        return f"{self.prefix}/alive/{check_name(role, 'role')}/{check_name(process, 'process name')}"

    @property
    def all_alive(self) -> str:
        return f"{self.prefix}/alive/**"

    def all_alive_of(self, role: str) -> str:
        """The liveliness tokens of every process of ``role``."""
        return f"{self.prefix}/alive/{check_name(role, 'role')}/*"


def parse_alive(key: str) -> tuple[str, str]:
    """(role, process) of a liveliness key ``labyrinth/R/alive/<role>/<process>``."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "alive":
        raise ValueError(f"not a liveliness key: {key}")
    return parts[3], parts[4]
