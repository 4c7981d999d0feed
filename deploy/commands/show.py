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
    method = states.meta.get("method", {})
    across, copies = int(method.get("across", 1)), int(method.get("copies", 1))
    per_point = across * copies
    if per_point < 1 or states.count % per_point:
        raise UsageError(f"states {args.states}: {states.count} states do not split into path points of "
                         f"{across} x {copies}; was it written by `labyrinth augment`?")
    records = states.records
    tube = records["state"][::copies]  # copies share their tube state's position
    points = states.count // per_point
    left = records["state"][0::per_point][:points]
    right = records["state"][(across - 1) * copies::per_point][:points]
    bounds = np.stack([left[:, :2], right[:, :2]], axis=1)
    nominal = np.asarray(states.meta.get("nominal", tube[across // 2::across, :6]), float)[:, :2]
    every = max(1, points // 60)
    arrows = []
    for bound in (left, right):  # the mean velocity of each bound's noisy copies shows the steering back
        base = np.arange(0, points, every)
        ids = (base * per_point)[:, None] + (np.arange(copies) if bound is left else (across - 1) * copies + np.arange(copies))
        v = records["state"][ids][:, :, 2:4].mean(axis=1)
        arrows.append(np.concatenate([bound[base, :2], v], axis=1))
    title = (f"{states.layout.name}: {states.count:,} states, {points} path points x {across} across x {copies} copies"
             f" (tube +-{method.get('tube_radii', '?')} ball radii)")
    plotting.draw_tube(states.layout, nominal, tube[:, :2], bounds, Path(args.out), title=title,
                       arrows=np.concatenate(arrows))
    print(args.out)
    return 0
