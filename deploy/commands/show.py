"""``labyrinth show``: draw a board, optionally with recorded trajectories and its surface.

``--surface`` colours the board by the height of the rig's surface
irregularities (the smooth field and the dents and ridges) as the preset,
``--rig-config`` and ``--surface-deg`` set them: red is high, blue low.
"""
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
    group = p.add_argument_group("surface")
    group.add_argument("--surface", action="store_true", help="draw the rig's surface irregularities over the board")
    options.add_preset(group)
    group.add_argument("--rig-config", metavar="FILE", help="JSON file overriding RigConfig fields over the preset")
    group.add_argument("--surface-deg", type=float, metavar="DEG", help="RMS slope of the smooth surface field (degrees)")
    p.set_defaults(handler=main)


def _surface(args: argparse.Namespace, board) -> tuple:
    """(heights in um on a 1 mm grid, a caption) of the board's surface under the chosen rig."""
    import numpy as np

    from actors.surface import build_surface
    from common import config

    cfg = options.rig_config(argparse.Namespace(preset=args.preset, rig_config=args.rig_config))
    if args.surface_deg is not None:
        cfg = config.merge(cfg, {"surface_deg": args.surface_deg}, "command line")
    surface = build_surface(board, cfg)
    hx, hy = board.half_extent
    xs, ys = np.arange(-hx, hx, 1e-3) + 5e-4, np.arange(-hy, hy, 1e-3) + 5e-4
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    heights = surface.height(grid.reshape(-1, 2)).reshape(grid.shape[:2]) * 1e6
    slopes = np.degrees(surface.slope(grid.reshape(-1, 2)))
    rms = np.sqrt((slopes**2).mean(axis=0))
    caption = (f"surface ({args.preset} preset): RMS slope {rms[0]:.2f} / {rms[1]:.2f} deg (x / y), "
               f"steepest {np.abs(slopes).max():.2f} deg, {cfg.surface_dents if cfg.surface_dent_deg > 0 else 0} dents and ridges")
    return heights, caption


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
    heights, caption = _surface(args, board) if args.surface else (None, "")
    plotting.draw_board(board, episodes, Path(args.out), surface=heights, surface_label=caption)
    print(args.out)
    return 0
