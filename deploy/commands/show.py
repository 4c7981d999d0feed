"""``labyrinth show``: draw a board, optionally with recorded trajectories or the offline states' tube."""
from __future__ import annotations

import argparse
from pathlib import Path

from common import layout as layouts, recording
from deploy.errors import UsageError
from deploy.options import add_layout


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="draw a board (and recorded trajectories) to a PNG", description=__doc__)
    add_layout(p)
    p.add_argument("--out", default="board.png", help="output image (default: board.png)")
    p.add_argument("--trajectories", metavar="FILE", help="episodes recorded by `labyrinth sim --record FILE`")
    p.add_argument("--states", metavar="STATES", help="states file of `labyrinth augment`: draw its tube over the board")
    p.set_defaults(handler=lambda args: main(args.layout, args.trajectories, Path(args.out), args.states))


def main(layout: str, trajectories: str | None, out: Path, states: str | None = None) -> int:
    from common import plotting  # matplotlib loads only to draw

    if states:
        if trajectories:
            raise UsageError("--states and --trajectories draw different pictures; pass one of them")
        return tube(layout, states, out)
    board = layouts.load(layout)
    episodes = []
    if trajectories:
        recorded = recording.load(trajectories)
        if recorded.layout != board.name:
            raise UsageError(f"{trajectories} was recorded on board {recorded.layout!r}, not {board.name!r}; "
                             "pass --layout accordingly")
        episodes = list(recorded.episodes)
    plotting.draw_board(board, episodes, out)
    print(out)
    return 0


def tube(layout: str, path: str, out: Path) -> int:
    """The tube of a states file over its board, as the method's figure shows it."""
    import numpy as np

    from common import plotting, statefile

    states = statefile.open_states(path)
    states.check_board(layouts.load(layout))
    meta, method = states.meta, states.meta.get("method", {})
    try:
        copies = int(method["copies"])
        nominal = np.asarray(meta["nominal"], float)
        bounds = np.asarray(meta["bounds"], float)
    except (KeyError, TypeError, ValueError):
        raise UsageError(f"states {path}: its header lacks the tube (nominal path, bounds, copies); "
                         "was it written by `labyrinth augment`?") from None
    if copies < 1 or states.count % copies or bounds.shape != (len(nominal), 2, 6):
        raise UsageError(f"states {path}: {states.count} states and a tube of shape {bounds.shape} do not fit "
                         f"{copies} copies per tube state; write it again with `labyrinth augment`")
    positions = states.records["state"][::copies, :2]  # copies share their tube state's position
    every = max(1, len(nominal) // 60)
    arrows = np.concatenate([np.concatenate([bounds[::every, side, :2], bounds[::every, side, 2:4]], axis=1)
                             for side in range(2)])
    title = (f"{states.layout.name}: {states.count:,} states, {len(nominal)} path points x {method.get('across', '?')} across"
             f" x {copies} copies (tube +-{method.get('tube_radii', '?')} ball radii)")
    plotting.draw_tube(states.layout, nominal[:, :2], positions, bounds[:, :, :2], out, title=title, arrows=arrows)
    print(out)
    return 0
