"""Write a mirrored or rotated copy of a board, for checking a network on a board it never saw (issue 36).

    python tools/transform_board.py cyberrunner_hard --mirror x --out runs/hard-mirror-x.json
    python tools/transform_board.py cyberrunner_medium --rotate 180 --out runs/medium-rot180.json

``--mirror x`` flips the board left to right (x -> -x), ``--mirror y`` top to bottom, ``--rotate 180`` does
both; the walls, holes and path move with it and the copy is named after the board and the change
(``cyberrunner-hard-mirror-x``). Rotating by 90 degrees would swap the board's width and height, which the rig
(a fixed 0.276 x 0.231 m frame) does not take, so it is not offered. The copy is validated by loading it back.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from common import layout as layouts


def transformed(board: layouts.Layout, flip_x: bool, flip_y: bool, suffix: str) -> dict:
    """The layout JSON of ``board`` flipped along x and/or y."""
    sx, sy = (-1.0 if flip_x else 1.0), (-1.0 if flip_y else 1.0)
    raw = layouts.to_dict(board)

    def span(lo: np.ndarray, hi: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
        a, b = s * lo, s * hi
        return np.minimum(a, b), np.maximum(a, b)

    h = board.walls_h.copy()
    if len(h):
        h[:, 0], h[:, 1] = span(board.walls_h[:, 0], board.walls_h[:, 1], sx)
        h[:, 2] = sy * board.walls_h[:, 2]
    v = board.walls_v.copy()
    if len(v):
        v[:, 0], v[:, 1] = span(board.walls_v[:, 0], board.walls_v[:, 1], sy)
        v[:, 2] = sx * board.walls_v[:, 2]
    scale = np.array([sx, sy])
    raw.update(name=f"{board.name}-{suffix}", walls_h=h.tolist(), walls_v=v.tolist(),
               holes=(board.holes * scale).tolist(), waypoints=(board.waypoints * scale).tolist(),
               source=f"{board.source} ({suffix}: tools/transform_board.py)".strip())
    return raw


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("board", help="built-in board name or layout file")
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--mirror", choices=("x", "y"), help="flip x -> -x (x) or y -> -y (y)")
    how.add_argument("--rotate", choices=("180",), help="rotate the board half a turn")
    p.add_argument("--out", required=True, help="layout JSON file to write")
    args = p.parse_args()
    board = layouts.load(args.board)
    if args.rotate:
        raw = transformed(board, True, True, "rot180")
    else:
        raw = transformed(board, args.mirror == "x", args.mirror == "y", f"mirror-{args.mirror}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(raw, indent=1) + "\n")
    layouts.load(out)  # validated as any board file
    print(json.dumps({"out": str(out), "name": raw["name"]}))


if __name__ == "__main__":
    main()
