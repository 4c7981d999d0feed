"""``labyrinth show``: draw a board, optionally with recorded trajectories, its surface or the offline states' tube.

``--surface`` colours the board by the height of the rig's surface
irregularities (the smooth field and the dents and ridges) as the preset, the
``--rig-config`` file and the rig's flags set them: red is high, blue low.
``--states`` draws the tube of a states file of ``labyrinth augment``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from common import layout as layouts
from common.files import recording
from deploy.errors import UsageError
from deploy.options import RigOptions, add_layout


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="draw a board (and recorded trajectories) to a PNG", description=__doc__)
    add_layout(p)
    p.add_argument("--out", default="board.png", help="output image (default: board.png)")
    p.add_argument("--trajectories", metavar="FILE", help="episodes recorded by `labyrinth sim --record FILE`")
    p.add_argument("--states", metavar="STATES", help="states file of `labyrinth augment`: draw its tube over the board")
    p.add_argument("--surface", action="store_true",
                   help="draw the rig's surface irregularities under the board (the rig's flags below set them)")
    RigOptions.add(p)
    p.set_defaults(handler=lambda args: main(args.layout, args.trajectories, Path(args.out), args.states,
                                             RigOptions.from_args(args) if args.surface else None))


def main(layout: str, trajectories: str | None, out: Path, states: str | None = None,
         surface: RigOptions | None = None) -> int:
    from deploy import plotting  # matplotlib loads only to draw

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
    heights, caption = _surface(board, surface) if surface is not None else (None, "")
    plotting.draw_board(board, episodes, out, surface=heights, surface_label=caption)
    print(out)
    return 0


def tube(layout: str, path: str, out: Path) -> int:
    """The tube of a states file over its board, as the method's figure shows it."""
    import numpy as np

    from common.files import statefile
    from deploy import plotting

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


def _surface(board, rig: RigOptions) -> tuple:
    """(heights in um on a 1 mm grid, a caption) of the board's surface under the chosen rig."""
    import numpy as np

    from actors.sim.surface import build_surface

    cfg = rig.config()
    surface = build_surface(board, cfg)
    hx, hy = board.half_extent
    xs, ys = np.arange(-hx, hx, 1e-3) + 5e-4, np.arange(-hy, hy, 1e-3) + 5e-4
    points = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    heights = surface.height(points).reshape(len(xs), len(ys)) * 1e6
    slopes = np.degrees(surface.slope(points))
    rms = np.sqrt((slopes**2).mean(axis=0))
    dents = cfg.surface_dents if cfg.surface_dent_deg > 0 else 0
    caption = (f"surface ({rig.preset} preset): RMS slope {rms[0]:.2f} / {rms[1]:.2f} deg (x / y), "
               f"steepest {np.abs(slopes).max():.2f} deg, {dents} dents and ridges")
    return heights, caption
