"""The board pictures show what is on the board."""
from dataclasses import replace

import matplotlib.image
import numpy as np

from common import layout as layouts
from deploy.plotting import draw_board


def test_walls_and_holes_are_drawn_above_the_boards_face(tmp_path):
    """A picture of the board with its holes differs from one without them where the holes are, and so do the
    walls (the board's face once lay on top of them: every `labyrinth show` picture was an empty board)."""
    board = layouts.load("test")
    pictures = {}
    for name, variant in {"board": board, "no holes": replace(board, holes=np.zeros((0, 2))),
                          "no walls": replace(board, walls_h=np.zeros((0, 3)), walls_v=np.zeros((0, 3)))}.items():
        draw_board(variant, [], tmp_path / f"{name}.png")
        pictures[name] = matplotlib.image.imread(tmp_path / f"{name}.png")
    for other in ("no holes", "no walls"):
        changed = np.abs(pictures["board"] - pictures[other]).max(axis=-1) > 0.2
        assert changed.mean() > 0.001, f"the picture with {other} looks like the board's"
