"""Region maps of a mixture of experts: which network drives on which stretch of the path.

A region map is JSON::

    {"board": "brio",
     "regions": [
        {"name": "start",  "waypoints": [0, 30],  "model": "models/online.safetensors"},
        {"name": "trap",   "waypoints": [30, 42], "model": "models/region.safetensors",
         "polygon": [[-0.05, 0.02], [0.03, 0.02], [0.03, 0.06], [-0.05, 0.06]]},
        {"name": "finish", "waypoints": [42, 90], "model": "models/offline.safetensors"}]}

``waypoints [A, B]`` is the half-open range of path segments from waypoint A
to waypoint B; together the ranges must cover the path (0 to the goal) once,
without gaps or overlaps. A region with a ``polygon`` also takes over any
state inside its polygon, wherever the ball is along the path (for a trap the
path passes twice). Loading refuses a broken map with a message that names
the file, the region and the fix.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class RegionError(ValueError):
    """A region map that is missing, malformed, or does not cover the path exactly once."""


@dataclass(frozen=True)
class Region:
    """One stretch of the path and the network that drives there."""

    name: str
    first: int
    """First waypoint of the stretch."""
    last: int
    """Waypoint where the stretch ends (exclusive; the goal's index + 1 for the last region)."""
    model: str
    """Model file of the region's network (as the map names it)."""
    polygon: tuple[tuple[float, float], ...] = ()
    """Optional area (board metres) that also belongs to this region."""

    def contains(self, point: np.ndarray) -> bool:
        """Whether ``point`` lies inside the polygon (even-odd rule); False without a polygon."""
        if not self.polygon:
            return False
        poly = np.asarray(self.polygon)
        x, y = float(point[0]), float(point[1])
        inside = False
        for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0)):
            if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
        return inside


@dataclass(frozen=True)
class RegionMap:
    """Regions ordered along the path, covering waypoints 0 .. n-1 exactly once."""

    board: str
    regions: tuple[Region, ...]
    waypoints: int
    """Waypoints of the board (the last region ends at this index)."""

    def to_dict(self) -> dict:
        return {"board": self.board, "regions": [
            {"name": r.name, "waypoints": [r.first, r.last], "model": r.model,
             **({"polygon": [list(p) for p in r.polygon]} if r.polygon else {})} for r in self.regions]}


def load(path: str | Path, *, board: str, waypoints: int, half_extent: np.ndarray | None = None) -> RegionMap:
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise RegionError(f"region map {path}: no such file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RegionError(f"region map {path}: not valid JSON ({exc}); see the format in common/files/regions.py") from None
    return from_dict(raw, board=board, waypoints=waypoints, half_extent=half_extent, origin=str(path))


def from_dict(raw: object, *, board: str, waypoints: int, half_extent: np.ndarray | None = None,
              origin: str = "<dict>") -> RegionMap:
    """Build and validate a map for a board with ``waypoints`` waypoints (goal index ``waypoints - 1``)."""
    where = f"region map {origin}"
    if not isinstance(raw, dict) or not isinstance(raw.get("regions"), list) or not raw["regions"]:
        raise RegionError(f"{where}: expected an object with a non-empty list \"regions\"")
    if raw.get("board", board) != board:
        raise RegionError(f"{where}: made for board {raw.get('board')!r}, but the layout's name is {board!r}; write "
                          f"\"board\": \"{board}\" in the map (a layout's own name, which for a built-in board may "
                          "differ from the name --layout takes) or pass the layout it was made for (--layout)")
    regions = []
    for i, item in enumerate(raw["regions"]):
        label = f"{where}: region {i}"
        if not isinstance(item, dict):
            raise RegionError(f"{label} must be an object with name, waypoints and model")
        name = str(item.get("name", f"region{i}"))
        span = item.get("waypoints")
        if (not isinstance(span, list) or len(span) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in span)
                or not 0 <= span[0] < span[1]):
            raise RegionError(f"{label} ({name}): \"waypoints\" must be [first, last] with 0 <= first < last, got {span!r}")
        model = item.get("model")
        if not isinstance(model, str) or not model:
            raise RegionError(f"{label} ({name}): \"model\" must name a model file")
        polygon = item.get("polygon", [])
        if polygon:
            ok = isinstance(polygon, list) and len(polygon) >= 3 and all(
                isinstance(p, list) and len(p) == 2 and all(isinstance(v, (int, float)) and np.isfinite(v) for v in p)
                for p in polygon)
            if not ok:
                raise RegionError(f"{label} ({name}): \"polygon\" must be a list of at least 3 [x, y] points in metres")
            if half_extent is not None and np.any(np.abs(np.asarray(polygon)) > np.asarray(half_extent) + 1e-9):
                raise RegionError(f"{label} ({name}): the polygon reaches off the board (|x| <= {half_extent[0]}, |y| <= {half_extent[1]})")
        regions.append(Region(name, span[0], span[1], model, tuple((float(x), float(y)) for x, y in polygon)))
    regions.sort(key=lambda r: r.first)
    end = waypoints
    if regions[0].first != 0:
        raise RegionError(f"{where}: waypoints 0 to {regions[0].first} belong to no region; start the first region at 0")
    for a, b in zip(regions, regions[1:]):
        if b.first < a.last:
            raise RegionError(f"{where}: regions {a.name!r} and {b.name!r} overlap on waypoints {b.first} to {min(a.last, b.last)}; "
                              "make each region start where the previous one ends")
        if b.first > a.last:
            raise RegionError(f"{where}: waypoints {a.last} to {b.first} belong to no region (between {a.name!r} and {b.name!r})")
    if regions[-1].last != end:
        raise RegionError(f"{where}: the last region ends at waypoint {regions[-1].last}, but the path ends at {end} "
                          f"(the goal is waypoint {end - 1}); end the last region at {end}")
    return RegionMap(board=board, regions=tuple(regions), waypoints=waypoints)


def plan_from_failures(last_waypoints: dict[str, list[int]], *, board: str, waypoints: int, stretches: int) -> dict:
    """A region map (as :func:`from_dict` reads it) made from where each network fails.

    ``last_waypoints`` maps a model file to the last waypoint of each of its
    evaluation runs (``labyrinth eval``'s ``last_waypoints``; the goal is
    ``waypoints - 1``). The borders go in the ``stretches - 1`` widest gaps
    between the waypoints where any network's runs ended short of the goal,
    so that each failure cluster lies inside one stretch. Each stretch
    ``[a, b)`` then goes to the network whose runs, having reached ``a``, most
    often got past it: ``(passed + 1) / (reached + 2)``, passed meaning a
    last waypoint at or beyond ``b`` (the goal, for the last stretch). A
    network none of whose runs reached the stretch is untested there and is
    not a candidate (its rate is None); when no network reached it, it goes
    to the one that got farthest on average. The figures are kept in each
    region's ``pass_rates`` for the record.
    """
    if stretches < 1:
        raise RegionError(f"stretches must be at least 1, got {stretches}")
    if not last_waypoints or not all(last_waypoints.values()):
        raise RegionError("plan a region map from at least one network's evaluation runs")
    goal = waypoints - 1
    fails = sorted({w for runs in last_waypoints.values() for w in runs if w < goal})
    gaps = sorted(((b - a, a, b) for a, b in zip(fails, fails[1:]) if b - a > 1), reverse=True)[: stretches - 1]
    borders = sorted((a + b + 1) // 2 for _, a, b in gaps)
    edges = [0, *borders, waypoints]
    planned = []
    for a, b in zip(edges, edges[1:]):
        target = goal if b == waypoints else b
        rates: dict[str, float | None] = {}
        for model, runs in last_waypoints.items():
            reached = sum(w >= a for w in runs)
            passed = sum(w >= target for w in runs)
            rates[model] = round((passed + 1) / (reached + 2), 4) if reached else None
        tested = [m for m in rates if rates[m] is not None]
        if tested:
            best = max(tested, key=lambda m: rates[m])  # the first listed on a tie
        else:
            best = max(last_waypoints, key=lambda m: sum(last_waypoints[m]) / len(last_waypoints[m]))
        planned.append({"name": f"w{a}-{b}", "waypoints": [a, b], "model": best, "pass_rates": rates})
    return {"board": board, "regions": planned}
