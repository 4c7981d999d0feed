"""``labyrinth show``: draw a board, optionally with recorded trajectories or the offline states' tube."""
from __future__ import annotations

import argparse
from pathlib import Path

from common import recording
from deploy import options
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="draw a board (and recorded trajectories) to a PNG", description=__doc__)
    options.add_layout(p)
    p.add_argument("--out", default="board.png", help="output image (default: board.png)")
    p.add_argument("--trajectories", metavar="FILE", help="episodes recorded by `labyrinth sim --record FILE`")
    p.add_argument("--states", metavar="STATES", help="states file of `labyrinth augment`: draw its tube over the board")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from common import plotting

    if args.states:
        if args.trajectories:
            raise UsageError("--states and --trajectories draw different pictures; pass one of them")
        return _tube(args)
    board = options.load_layout(args)
    episodes = []
    if args.trajectories:
        recorded = recording.load(args.trajectories)
        if recorded.layout != board.name:
            raise UsageError(f"{args.trajectories} was recorded on board {recorded.layout!r}, not {board.name!r}; "
                             "pass --layout accordingly")
        episodes = list(recorded.episodes)
    plotting.draw_board(board, episodes, Path(args.out))
    print(args.out)
    return 0


def _tube(args: argparse.Namespace) -> int:
    """The tube of a states file over its board, as the method's figure shows it."""
    import numpy as np

    from common import plotting, statefile

    states = statefile.open_states(args.states)
    states.check_board(options.load_layout(args))
    meta, method = states.meta, states.meta.get("method", {})
    try:
        copies = int(method["copies"])
        nominal = np.asarray(meta["nominal"], float)
        bounds = np.asarray(meta["bounds"], float)
    except (KeyError, TypeError, ValueError):
        raise UsageError(f"states {args.states}: its header lacks the tube (nominal path, bounds, copies); "
                         "was it written by `labyrinth augment`?") from None
    if copies < 1 or states.count % copies or bounds.shape != (len(nominal), 2, 6):
        raise UsageError(f"states {args.states}: {states.count} states and a tube of shape {bounds.shape} do not fit "
                         f"{copies} copies per tube state; write it again with `labyrinth augment`")
    positions = states.records["state"][::copies, :2]  # copies share their tube state's position
    every = max(1, len(nominal) // 60)
    arrows = np.concatenate([np.concatenate([bounds[::every, side, :2], bounds[::every, side, 2:4]], axis=1)
                             for side in range(2)])
    title = (f"{states.layout.name}: {states.count:,} states, {len(nominal)} path points x {method.get('across', '?')} across"
             f" x {copies} copies (tube +-{method.get('tube_radii', '?')} ball radii)")
    plotting.draw_tube(states.layout, nominal[:, :2], positions, bounds[:, :, :2], Path(args.out), title=title,
                       arrows=arrows)
    print(args.out)
    return 0
