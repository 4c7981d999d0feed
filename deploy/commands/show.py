"""``labyrinth show``: draw a board, optionally with recorded trajectories."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from deploy import options
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="draw a board (and recorded trajectories) to a PNG", description=__doc__)
    options.add_layout(p)
    p.add_argument("--out", default="board.png", help="output image (default: board.png)")
    p.add_argument("--trajectories", metavar="FILE", help="episodes recorded by `labyrinth sim --record FILE`")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from common import plotting

    board = options.load_layout(args)
    episodes = []
    if args.trajectories:
        try:
            data = json.loads(Path(args.trajectories).read_text())
            episodes = data["episodes"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise UsageError(f"{args.trajectories}: not a recording from `labyrinth sim --record` ({exc})") from None
        if data.get("layout") not in (None, board.name):
            raise UsageError(f"{args.trajectories} was recorded on board {data['layout']!r}, not {board.name!r}; pass --layout accordingly")
    plotting.draw_board(board, episodes, Path(args.out))
    print(args.out)
    return 0
