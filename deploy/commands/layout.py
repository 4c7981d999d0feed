"""``labyrinth layout``: check a board and print its figures."""
from __future__ import annotations

import argparse
import json

from common import layout


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("layout", help="validate a board and print its figures", description=__doc__)
    p.add_argument("board", metavar="L", help=f"built-in board {layout.builtin_boards()} or path to a layout JSON file")
    p.add_argument("--json", action="store_true", help="print JSON (keys holes, walls, waypoints, path_length_m, ...)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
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
