"""``labyrinth moe``: build a mixture-of-experts policy from a region map.

The map (JSON, see ``common/regions.py``) names waypoint ranges along the
path, optionally with polygons, and a model file for each; they must cover the
path once, and every model must be for the map's board. The result is one
checksummed policy file that ``sim``, ``dagger`` and ``eval`` take wherever
they take a model.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from common import layout as layouts, mixture, regions
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("moe", help="build a mixture-of-experts policy from a region map", description=__doc__)
    p.add_argument("--regions", required=True, metavar="REGIONS.json", help="the region map")
    p.add_argument("--layout", help="board (default: the map's \"board\")")
    p.add_argument("--out", required=True, metavar="POLICY", help="policy file to write")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    path = Path(args.regions)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"region map {path}: no such file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"region map {path}: not valid JSON ({exc})") from None
    board_name = args.layout or (raw.get("board") if isinstance(raw, dict) else None)
    if not board_name:
        raise UsageError(f"region map {path}: name the board in the map (\"board\") or pass --layout")
    board = layouts.load(board_name)
    try:
        region_map = regions.from_dict(raw, board=board.name, waypoints=len(board.waypoints), half_extent=board.half_extent,
                                       origin=str(path))
        built = mixture.build(region_map, base=path.parent)
    except regions.RegionError as exc:
        raise UsageError(str(exc)) from None
    out = mixture.save(args.out, built)
    print(json.dumps({"out": str(out), "board": board.name, "regions": [r.name for r in region_map.regions],
                      "experts": len(built.experts)}))
    return 0
