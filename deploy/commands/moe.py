"""``labyrinth moe``: build a mixture-of-experts policy from a region map.

The map (JSON, see ``common/files/regions.py``) names waypoint ranges along the
path, optionally with polygons, and a model file for each; they must cover the
path once, and every model must be for the map's board. The result is one
checksummed policy file that ``sim``, ``dagger`` and ``eval`` take wherever
they take a model.

``--from-eval REPORT.json`` plans the map instead from where each network
failed in a ``labyrinth eval`` report (its ``nn:MODEL`` columns): borders in
the widest gaps between the failure points, each stretch to the network that
most often got past it (``common.files.regions.plan_from_failures``); the planned
map, with every network's pass rate per stretch, is written next to the
policy (``--regions-out``). Plan on evaluation seeds you then do not report.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from common import layout as layouts
from common.files import mixture, regions
from deploy.errors import UsageError
from deploy.options import positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("moe", help="build a mixture-of-experts policy from a region map", description=__doc__)
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--regions", metavar="REGIONS.json", help="the region map")
    source.add_argument("--from-eval", metavar="REPORT.json",
                        help="plan the map from where the nn:MODEL columns of this `labyrinth eval` report failed")
    p.add_argument("--stretches", type=positive_int, default=3,
                   help="with --from-eval: regions to plan at most (default: 3)")
    p.add_argument("--regions-out", metavar="REGIONS.json",
                   help="with --from-eval: where the planned map goes (default: POLICY with .regions.json)")
    p.add_argument("--layout", help="board (default: the map's \"board\")")
    p.add_argument("--out", required=True, metavar="POLICY", help="policy file to write")
    p.set_defaults(handler=main)


def _read_json(path: Path, what: str) -> object:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"{what} {path}: no such file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{what} {path}: not valid JSON ({exc})") from None


def _plan(args: argparse.Namespace) -> tuple[dict, Path]:
    """The region map planned from an eval report, written to --regions-out; (map, its path)."""
    report_path = Path(args.from_eval)
    report = _read_json(report_path, "eval report")
    columns = report.get("controllers") if isinstance(report, dict) else None
    if not isinstance(columns, dict):
        raise UsageError(f"eval report {report_path}: no \"controllers\"; pass the report.json of `labyrinth eval`")
    # models as absolute paths: the eval named them from its working directory, the map lives elsewhere
    runs = {str(Path(name[3:]).resolve()): col.get("last_waypoints") for name, col in columns.items()
            if name.startswith("nn:")}
    if not runs or not all(isinstance(r, list) and r for r in runs.values()):
        raise UsageError(f"eval report {report_path}: no nn:MODEL column with its last_waypoints; "
                         "evaluate the networks with `labyrinth eval --controllers nn:A,nn:B ...` first")
    board = layouts.load(args.layout or report.get("board", ""))
    try:
        raw = regions.plan_from_failures(runs, board=board.name, waypoints=len(board.waypoints), stretches=args.stretches)
    except regions.RegionError as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.regions_out) if args.regions_out else Path(args.out).with_suffix(".regions.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(raw, indent=1))
    return raw, out


def main(args: argparse.Namespace) -> int:
    if args.from_eval:
        raw, path = _plan(args)
    else:
        path = Path(args.regions)
        raw = _read_json(path, "region map")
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
                      "experts": len(built.experts), "map": str(path),
                      "models": {r.name: r.model for r in region_map.regions}}))
    return 0
