"""Recorded episodes: what ``labyrinth sim --record`` writes and ``show`` and ``bench policy`` read.

A recording is one JSON file::

    {"schema": "labyrinth-recording", "version": 2, "layout": "brio",
     "episodes": [{"seed": 0, "status": "goal", "steps": 3245, "time_s": 59.0,
                   "last_waypoint": 71, "distance": 1.0,
                   "trajectory": [[x, y], ...],          # true positions, steps + 1 of them
                   "estimates": [[x, y, vx, vy, alpha, beta], ...]}]}   # what the controller saw, one per step

Version 1 files (no schema or version key, no estimates) still read. A file
that is not a recording is refused with :class:`RecordingError` saying which.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.rig import Outcome

SCHEMA = "labyrinth-recording"
VERSION = 2
READABLE_VERSIONS = (1, 2)


class RecordingError(ValueError):
    """A file that is not a readable recording; the message names the file and the problem."""


@dataclass(frozen=True, eq=False)
class RecordedEpisode(Outcome):
    """One recorded episode: its outcome and what was seen of it."""

    trajectory: np.ndarray
    """(steps + 1, 2) true ball positions (m)."""
    estimates: np.ndarray | None = None
    """(steps, 6) state estimates the controller acted on; None in version 1 recordings."""


@dataclass(frozen=True, eq=False)
class Recording:
    """The episodes of one ``labyrinth sim --record`` run on one board."""

    layout: str
    """Name of the board they ran on."""
    episodes: tuple[RecordedEpisode, ...]

    def estimates(self) -> np.ndarray:
        """(n, 6) every episode's state estimates in order (a control loop's state sequence)."""
        parts = [e.estimates for e in self.episodes if e.estimates is not None and len(e.estimates)]
        return np.concatenate(parts) if parts else np.zeros((0, 6))


def save(path: str | Path, recording: Recording) -> Path:
    """Write ``recording`` as JSON (positions to 10 um, estimates to 1e-6)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    episodes = []
    for e in recording.episodes:
        item = {"seed": e.seed, "status": e.status, "steps": e.steps, "time_s": round(e.time_s, 4),
                "last_waypoint": e.last_waypoint, "distance": round(e.distance, 4),
                "trajectory": np.round(np.asarray(e.trajectory, float), 5).tolist()}
        if e.estimates is not None:
            item["estimates"] = np.round(np.asarray(e.estimates, float), 6).tolist()
        episodes.append(item)
    path.write_text(json.dumps({"schema": SCHEMA, "version": VERSION, "layout": recording.layout, "episodes": episodes}))
    return path


def load(path: str | Path) -> Recording:
    """The recording at ``path``; :class:`RecordingError` if it is not one."""
    path = Path(path)
    where = f"{path}: not a recording from `labyrinth sim --record`"
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read the file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{where} (byte {exc.start} is not UTF-8 text)") from None
    except json.JSONDecodeError as exc:
        raise RecordingError(f"{where} (invalid JSON at line {exc.lineno}: {exc.msg})") from None
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise RecordingError(f"{where} (no list of episodes)")
    version = data.get("version", 1)
    if data.get("schema", SCHEMA) != SCHEMA or version not in READABLE_VERSIONS:
        raise RecordingError(f"{path}: recording schema {data.get('schema')!r} version {version!r}; "
                             f"this build reads {SCHEMA!r} versions {READABLE_VERSIONS}")
    layout = data.get("layout")
    if not isinstance(layout, str):
        raise RecordingError(f"{where} (no layout name)")
    return Recording(layout, tuple(_episode(item, f"{path}: episode {i}") for i, item in enumerate(data["episodes"])))


def _episode(item: object, where: str) -> RecordedEpisode:
    if not isinstance(item, dict):
        raise RecordingError(f"{where} is a {type(item).__name__}, not an object")
    try:
        trajectory = _array(item["trajectory"], 2, where, "trajectory")
        estimates = _array(item["estimates"], 6, where, "estimates") if "estimates" in item else None
        return RecordedEpisode(seed=int(item["seed"]), status=str(item["status"]), steps=int(item["steps"]),
                               time_s=float(item["time_s"]), last_waypoint=int(item["last_waypoint"]),
                               distance=float(item["distance"]), trajectory=trajectory, estimates=estimates)
    except KeyError as exc:
        raise RecordingError(f"{where} lacks the key {exc}") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, RecordingError):
            raise
        raise RecordingError(f"{where} has a value of the wrong type ({exc})") from None


def _array(rows: object, width: int, where: str, name: str) -> np.ndarray:
    try:
        array = np.asarray(rows, dtype=float)
    except (TypeError, ValueError):
        raise RecordingError(f"{where}: {name} must be a list of [{width} numbers] rows") from None
    if len(array) == 0:
        return np.zeros((0, width))
    if array.ndim != 2 or array.shape[1] != width or not np.all(np.isfinite(array)):
        raise RecordingError(f"{where}: {name} must be a list of [{width} finite numbers] rows")
    return array


def pick_episode(run: Recording, index: int | None, where: str) -> RecordedEpisode:
    """The episode to augment: ``index``, or the first that reached the goal."""
    if index is not None:
        if index >= len(run.episodes):
            raise RecordingError(f"{where} holds {len(run.episodes)} episodes; --episode must be below that")
        episode = run.episodes[index]
        if episode.status != "goal":
            raise RecordingError(f"{where}: episode {index} ended {episode.status!r}; the method needs a successful run")
    else:
        goals = [e for e in run.episodes if e.status == "goal"]
        if not goals:
            raise RecordingError(f"{where}: no episode reached the goal; record a successful expert run "
                             "(`labyrinth sim --controller mpc --record RUN`)")
        episode = goals[0]
    if episode.estimates is None:
        raise RecordingError(f"{where}: the recording holds positions only (an older `sim --record`); "
                         "record the run again so that it holds the state estimates")
    return episode
