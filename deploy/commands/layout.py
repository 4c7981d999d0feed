"""``labyrinth layout``: check a board and print its figures, or list the built-in boards and where they come from."""
from __future__ import annotations

import argparse
import json

from common import layout
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("layout", help="validate a board and print its figures; --list the built-in boards",
                       description=__doc__)
    p.add_argument("board", metavar="L", nargs="?",
                   help=f"built-in board {layout.builtin_boards()} or path to a layout JSON file")
    p.add_argument("--list", action="store_true", help="list the built-in boards, their figures and their sources")
    p.add_argument("--json", action="store_true", help="print JSON (keys holes, walls, waypoints, path_length_m, ...)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    if args.list:
        return _list(args.json)
    if not args.board:
        raise UsageError("layout: name a board (a built-in name or a layout JSON file), or pass --list")
    board = layout.load(args.board)
    info = board.summary()
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"board      {info['name']}")
    print(f"size       {info['width_m'] * 1e3:.0f} x {info['height_m'] * 1e3:.0f} mm")
    print(f"holes      {info['holes']}")
    print(f"walls      {info['walls']} ({info['walls_h']} horizontal, {info['walls_v']} vertical)")
    print(f"waypoints  {info['waypoints']}")
    print(f"path       {info['path_length_m']:.3f} m")
    return 0


def _list(as_json: bool) -> int:
    boards = {name: layout.load(name) for name in layout.builtin_boards()}
    if as_json:
        print(json.dumps({name: dict(b.summary(), source=b.source) for name, b in boards.items()}))
        return 0
    for name, b in boards.items():
        info = b.summary()
        print(f"{name:<20} {info['holes']:>3} holes, {info['walls']:>3} walls, {info['waypoints']:>3} waypoints, "
              f"path {info['path_length_m']:.2f} m  {b.source}")
    return 0
