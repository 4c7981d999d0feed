"""Board layouts: loading, validation and the immutable :class:`Layout` value.

A board is a JSON file (see ``../shared/reference/README.md`` for the format).
Loading validates every item and raises :class:`LayoutError` with a message that
names the file, the item and how to fix it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from common import segments

BOARDS_PACKAGE = "common.boards"


class LayoutError(ValueError):
    """A board file is missing, malformed or geometrically inconsistent."""


@dataclass(frozen=True, eq=False)
class Layout:
    """One labyrinth board. Origin at the board centre, metres, x along the width."""

    name: str
    width: float
    height: float
    ball_radius: float
    hole_radius: float
    wall_half_thickness: float
    walls_h: np.ndarray
    """(n, 3) horizontal walls ``[x_start, x_end, y]``."""
    walls_v: np.ndarray
    """(n, 3) vertical walls ``[y_start, y_end, x]``."""
    holes: np.ndarray
    """(n, 2) hole centres."""
    waypoints: np.ndarray
    """(n, 2) reference path, start first, goal last."""
    source: str = ""

    @property
    def half_extent(self) -> np.ndarray:
        """Half width and half height of the playing area."""
        return np.array([self.width / 2.0, self.height / 2.0])

    @property
    def wall_segments(self) -> np.ndarray:
        """All walls as (n, 4) segments ``[x0, y0, x1, y1]``, horizontal first."""
        h = self.walls_h
        v = self.walls_v
        hs = np.stack([h[:, 0], h[:, 2], h[:, 1], h[:, 2]], axis=1) if len(h) else np.zeros((0, 4))
        vs = np.stack([v[:, 2], v[:, 0], v[:, 2], v[:, 1]], axis=1) if len(v) else np.zeros((0, 4))
        return np.concatenate([hs, vs], axis=0)

    @property
    def centre_limit(self) -> np.ndarray:
        """Largest |x| and |y| of the ball's centre: the border less the ball radius."""
        return self.half_extent - self.ball_radius

    @property
    def wall_boxes(self) -> np.ndarray:
        """All walls as (n, 4) rectangles ``[x_lo, y_lo, x_hi, y_hi]``, horizontal first.

        A wall's ends are exactly its listed coordinates; its thickness is twice
        the half-thickness across it. (The measured boards need flat ends: with
        ends grown by the half-thickness some of their gaps are narrower than
        the ball.)
        """
        h = self.wall_half_thickness
        s = self.wall_segments
        lo = np.minimum(s[:, :2], s[:, 2:])
        hi = np.maximum(s[:, :2], s[:, 2:])
        across = np.zeros_like(lo)
        across[: len(self.walls_h), 1] = h
        across[len(self.walls_h) :, 0] = h
        return np.concatenate([lo - across, hi + across], axis=1)

    @property
    def segment_lengths(self) -> np.ndarray:
        """Length of each path segment between consecutive waypoints."""
        return np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)

    @property
    def cumulative_length(self) -> np.ndarray:
        """Arc length at each waypoint, starting at 0."""
        return np.concatenate([[0.0], np.cumsum(self.segment_lengths)])

    @property
    def path_length(self) -> float:
        """Total length of the reference path in metres."""
        return float(self.segment_lengths.sum())

    @property
    def start(self) -> np.ndarray:
        return self.waypoints[0]

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]

    def summary(self) -> dict:
        """The board's figures, as printed by ``labyrinth layout``."""
        return {
            "name": self.name,
            "width_m": self.width,
            "height_m": self.height,
            "holes": int(len(self.holes)),
            "walls": int(len(self.walls_h) + len(self.walls_v)),
            "walls_h": int(len(self.walls_h)),
            "walls_v": int(len(self.walls_v)),
            "waypoints": int(len(self.waypoints)),
            "path_length_m": round(self.path_length, 4),
        }


def builtin_boards() -> list[str]:
    """Names of the boards shipped with the project."""
    root = resources.files(BOARDS_PACKAGE)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".json"))


def builtin_layout_names() -> dict[str, str]:
    """The ``name`` inside each built-in board's JSON (what model files, reports and recordings carry, e.g.
    ``cyberrunner-hard``) -> its built-in name (``cyberrunner_hard``)."""
    root = resources.files(BOARDS_PACKAGE)
    out = {}
    for board in builtin_boards():
        try:
            name = json.loads(root.joinpath(f"{board}.json").read_text("utf-8")).get("name")
        except (OSError, ValueError):
            continue  # a damaged built-in is reported when it is loaded by its own name
        if isinstance(name, str):
            out[name] = board
    return out


def resolve(name_or_path: str | Path) -> Path:
    """A built-in board name (``brio``, ``test``), the name inside a built-in board (``cyberrunner-hard``,
    as model files and reports carry it), or a path to a JSON file."""
    text = str(name_or_path)
    if text in builtin_boards():
        return Path(str(resources.files(BOARDS_PACKAGE).joinpath(f"{text}.json")))
    path = Path(text)
    if not path.exists():
        inside = builtin_layout_names()
        if text in inside:
            return resolve(inside[text])
        raise LayoutError(
            f"layout {text}: no such file and no built-in board of that name; "
            f"pass a path to a layout JSON file or one of {builtin_boards()}"
        )
    return path


def load(name_or_path: str | Path) -> Layout:
    """Load and validate a board by built-in name or path."""
    path = resolve(name_or_path)
    try:
        raw = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise LayoutError(
            f"layout {path}: not a text file (byte {exc.start} is not UTF-8); "
            "pass a layout JSON file (see the layout format in docs/architecture.md#boards)"
        ) from None
    except json.JSONDecodeError as exc:
        raise LayoutError(
            f"layout {path}: invalid JSON at line {exc.lineno} column {exc.colno} ({exc.msg}); "
            "fix the syntax (a JSON linter such as `python -m json.tool` shows where)"
        ) from None
    except OSError as exc:
        raise LayoutError(f"layout {path}: cannot read the file ({exc.strerror})") from None
    return from_dict(raw, origin=str(path))


def from_dict(raw: object, origin: str = "<dict>") -> Layout:
    """Build and validate a :class:`Layout` from parsed JSON."""
    parse = _Parser(origin)
    if not isinstance(raw, dict):
        parse.fail("top level", f"must be a JSON object, got {type(raw).__name__}")
    board = parse.field(raw, "board", dict)
    layout = Layout(
        name=parse.field(raw, "name", str),
        width=parse.positive(board, "board.width", "width"),
        height=parse.positive(board, "board.height", "height"),
        ball_radius=parse.positive(raw, "ball_radius"),
        hole_radius=parse.positive(raw, "hole_radius"),
        wall_half_thickness=parse.positive(raw, "wall_half_thickness"),
        walls_h=parse.rows(raw, "walls_h", 3),
        walls_v=parse.rows(raw, "walls_v", 3),
        holes=parse.rows(raw, "holes", 2),
        waypoints=parse.rows(raw, "waypoints", 2, minimum=2),
        source=str(raw.get("source", "")),
    )
    _validate_geometry(layout, parse)
    return layout


def to_dict(layout: Layout) -> dict:
    """The board as layout JSON (what :func:`from_dict` reads back)."""
    return {
        "name": layout.name,
        "board": {"width": layout.width, "height": layout.height},
        "ball_radius": layout.ball_radius,
        "hole_radius": layout.hole_radius,
        "wall_half_thickness": layout.wall_half_thickness,
        "walls_h": layout.walls_h.tolist(),
        "walls_v": layout.walls_v.tolist(),
        "holes": layout.holes.tolist(),
        "waypoints": layout.waypoints.tolist(),
        "source": layout.source,
    }


class _Parser:
    """Type checks that name the file and the item in their messages."""

    def __init__(self, origin: str):
        self.origin = origin

    def fail(self, item: str, problem: str) -> None:
        raise LayoutError(f"layout {self.origin}: {item} {problem}")

    def field(self, raw: dict, key: str, kind: type, label: str | None = None):
        label = label or key
        if key not in raw:
            self.fail(label, f"is missing; add the key \"{key}\" (see the layout format in docs/architecture.md#boards)")
        value = raw[key]
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                self.fail(label, f"must be a number, got {json.dumps(value)[:40]}")
            return float(value)
        if not isinstance(value, kind):
            self.fail(label, f"must be a JSON {_json_type(kind)}, got {type(value).__name__}")
        return value

    def positive(self, raw: dict, label: str, key: str | None = None) -> float:
        value = self.field(raw, key or label, float, label)
        if not np.isfinite(value) or value <= 0:
            self.fail(label, f"must be a positive number of metres, got {value}")
        return value

    def rows(self, raw: dict, key: str, width: int, minimum: int = 0) -> np.ndarray:
        value = self.field(raw, key, list)
        if len(value) < minimum:
            self.fail(key, f"needs at least {minimum} entries, got {len(value)}")
        for i, row in enumerate(value):
            ok = isinstance(row, list) and len(row) == width and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in row
            )
            if not ok or not np.all(np.isfinite(row)):
                self.fail(f"{key}[{i}]", f"must be a list of {width} finite numbers, got {json.dumps(row)[:60]}")
        return np.asarray(value, dtype=float).reshape(-1, width)


def _json_type(kind: type) -> str:
    return {dict: "object", list: "array", str: "string"}.get(kind, kind.__name__)


def _validate_geometry(layout: Layout, parse: _Parser) -> None:
    hx, hy = layout.half_extent
    tol = 1e-9

    def inside(x: float, y: float) -> bool:
        return abs(x) <= hx + tol and abs(y) <= hy + tol

    for i, (x0, x1, y) in enumerate(layout.walls_h):
        if x1 <= x0:
            parse.fail(f"walls_h[{i}]", f"has x_end {x1} <= x_start {x0}; list it as [x_start, x_end, y] with x_start < x_end")
        for x in (x0, x1):
            if not inside(x, y):
                parse.fail(f"walls_h[{i}]", _outside(x, y, hx, hy))
    for i, (y0, y1, x) in enumerate(layout.walls_v):
        if y1 <= y0:
            parse.fail(f"walls_v[{i}]", f"has y_end {y1} <= y_start {y0}; list it as [y_start, y_end, x] with y_start < y_end")
        for y in (y0, y1):
            if not inside(x, y):
                parse.fail(f"walls_v[{i}]", _outside(x, y, hx, hy))
    for i, (x, y) in enumerate(layout.holes):
        if not inside(x, y):
            parse.fail(f"hole {i}", _outside(x, y, hx, hy))

    walls = layout.wall_boxes
    names = [f"walls_h[{i}]" for i in range(len(layout.walls_h))] + [
        f"walls_v[{i}]" for i in range(len(layout.walls_v))
    ]
    h = layout.wall_half_thickness
    for i, (x, y) in enumerate(layout.waypoints):
        if not inside(x, y):
            parse.fail(f"waypoint {i}", _outside(x, y, hx, hy))
        if len(walls):
            inside_wall = np.flatnonzero(segments.point_box_distance(np.array([[x, y]]), walls)[0] == 0.0)
            if len(inside_wall):
                parse.fail(
                    f"waypoint {i}",
                    f"({x:.4f}, {y:.4f}) lies inside wall {names[inside_wall[0]]} (walls are {2 * h:.4f} m thick); move it off the wall",
                )
        if len(layout.holes):
            d = np.linalg.norm(layout.holes - [x, y], axis=1)
            j = int(np.argmin(d))
            if d[j] < layout.hole_radius:
                parse.fail(
                    f"waypoint {i}",
                    f"({x:.4f}, {y:.4f}) lies inside hole {j} (distance {d[j]:.4f} < hole radius {layout.hole_radius}); move it out of the hole",
                )
    if len(walls):
        wp = layout.waypoints
        bad = np.argwhere(segments.hits_boxes(wp[:-1], wp[1:], walls[None, :, :2], walls[None, :, 2:]))
        if len(bad):
            i, j = (int(v) for v in bad[0])
            parse.fail(
                f"path segment {i}->{i + 1}",
                f"crosses wall {names[j]}; add a waypoint that routes the path around the wall",
            )


def _outside(x: float, y: float, hx: float, hy: float) -> str:
    axis, value, limit = ("x", x, hx) if abs(x) > hx else ("y", y, hy)
    return (
        f"lies outside the board ({axis}={value:.4f}, |{axis}| > {limit:.4f}); "
        "coordinates are metres from the board centre"
    )
