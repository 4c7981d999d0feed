"""Pictures of a board: walls, holes, the numbered reference path, trajectories."""
from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from common.layout import Layout  # noqa: E402
from common.files.recording import RecordedEpisode  # noqa: E402

STATUS_COLOURS = {"goal": "tab:green", "fell": "tab:red", "timeout": "tab:orange", "running": "tab:gray"}


def draw_board(layout: Layout, episodes: list[RecordedEpisode], out: Path, surface: np.ndarray | None = None,
               surface_label: str = "") -> None:
    """Save a PNG of the board with the episodes' true trajectories, coloured by how they ended.

    ``surface`` is an optional (nx, ny) grid of surface heights (micrometres) over
    the board, x along the first axis; it is drawn beneath walls and holes.
    """
    w, h = layout.width, layout.height
    fig, ax = plt.subplots(figsize=(9, 9 * h / w) if surface is None else (10.5, 9 * h / w))
    # The board's face lies beneath everything; walls, holes, path and runs above it (a face on top hid them).
    ax.add_patch(Rectangle((-w / 2, -h / 2), w, h, facecolor="#f3e3c3" if surface is None else "none",
                           edgecolor="black", linewidth=3, zorder=0.5))
    if surface is not None:
        limit = float(np.abs(surface).max()) or 1.0
        image = ax.imshow(surface.T, origin="lower", extent=(-w / 2, w / 2, -h / 2, h / 2), cmap="RdBu_r",
                          vmin=-limit, vmax=limit, zorder=0, interpolation="bilinear")
        fig.colorbar(image, ax=ax, fraction=0.04, pad=0.02, label="surface height (um)")
    _walls_holes_path(ax, layout, linewidth=1, alpha=0.7)
    wp = layout.waypoints
    step = max(1, len(wp) // 40)
    for i in range(0, len(wp), step):
        ax.annotate(str(i), wp[i], fontsize=6, color="tab:blue", ha="center", va="bottom")
    ax.plot(*wp[0], "o", color="tab:green", markersize=8)
    ax.plot(*wp[-1], "*", color="tab:green", markersize=14)
    for ep in episodes:
        if len(ep.trajectory) < 2:
            continue
        xs, ys = ep.trajectory[:, 0], ep.trajectory[:, 1]
        colour = STATUS_COLOURS.get(ep.status, "tab:purple")
        ax.plot(xs, ys, "-", color=colour, linewidth=1.2, alpha=0.8)
        ax.plot(xs[-1], ys[-1], "x", color=colour)
    _frame(ax, layout)
    title = f"{layout.name}: {len(layout.holes)} holes, {len(layout.walls_h) + len(layout.walls_v)} walls, path {layout.path_length:.2f} m"
    ax.set_title(title if not surface_label else f"{title}\n{surface_label}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _walls_holes_path(ax, layout: Layout, *, linewidth: float, alpha: float) -> None:
    """The board's walls, holes and path on ``ax`` (the one drawing of them every figure uses)."""
    t = layout.wall_half_thickness
    for x0, x1, y in layout.walls_h:
        ax.add_patch(Rectangle((x0, y - t), x1 - x0, 2 * t, color="#5b3a1a"))
    for y0, y1, x in layout.walls_v:
        ax.add_patch(Rectangle((x - t, y0), 2 * t, y1 - y0, color="#5b3a1a"))
    for x, y in layout.holes:
        ax.add_patch(Circle((x, y), layout.hole_radius, color="black"))
    wp = layout.waypoints
    ax.plot(wp[:, 0], wp[:, 1], "-", color="tab:blue", linewidth=linewidth, alpha=alpha)


def _frame(ax, layout: Layout) -> None:
    """The board's extent, a few mm beyond its border, at equal scale."""
    w, h = layout.width, layout.height
    ax.set_xlim(-w / 2 - 0.005, w / 2 + 0.005)
    ax.set_ylim(-h / 2 - 0.005, h / 2 + 0.005)
    ax.set_aspect("equal")


def _board_axes(ax, layout: Layout) -> None:
    w, h = layout.width, layout.height
    ax.add_patch(Rectangle((-w / 2, -h / 2), w, h, facecolor="#f3e3c3", edgecolor="black", linewidth=2))
    _walls_holes_path(ax, layout, linewidth=0.8, alpha=0.5)
    _frame(ax, layout)
    ax.set_xticks([])
    ax.set_yticks([])


def draw_last_waypoints(layout: Layout, last_waypoints: list[int], out: Path, *, title: str) -> Path:
    """The method's figure 3.2: the board with the last waypoint reached in every run marked
    (a marker per waypoint, sized and labelled by how many runs ended there; the goal in green)."""
    fig, ax = plt.subplots(figsize=(8, 8 * layout.height / layout.width))
    _board_axes(ax, layout)
    goal = len(layout.waypoints) - 1
    counts: dict[int, int] = {}
    for w in last_waypoints:
        counts[int(w)] = counts.get(int(w), 0) + 1
    for w, n in sorted(counts.items()):
        x, y = layout.waypoints[w]
        colour = "tab:green" if w == goal else "tab:red"
        ax.plot(x, y, "o", color=colour, markersize=6 + 4 * n, alpha=0.7)
        ax.annotate(f"{w}" + (f" x{n}" if n > 1 else ""), (x, y), fontsize=7, ha="center", va="bottom",
                    xytext=(0, 6 + 2 * n), textcoords="offset points")
    ax.set_title(f"{title}: last waypoint of {len(last_waypoints)} runs")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def draw_trajectories(layout: Layout, runs: dict[str, list[dict]], out: Path) -> Path:
    """One board per controller with every run's trajectory, coloured by how it ended."""
    names = list(runs)
    cols = min(3, max(1, len(names)))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 5 * rows * layout.height / layout.width), squeeze=False)
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax, name in zip(axes.flat, names):
        _board_axes(ax, layout)
        for ep in runs[name]:
            traj = ep.get("trajectory") or []
            if len(traj) >= 2:
                xs, ys = zip(*traj)
                colour = STATUS_COLOURS.get(ep.get("status"), "tab:purple")
                ax.plot(xs, ys, "-", color=colour, linewidth=0.8, alpha=0.7)
                ax.plot(xs[-1], ys[-1], "x", color=colour, markersize=4)
        ax.set_title(name, fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def draw_tube(layout: Layout, nominal: np.ndarray, positions: np.ndarray, bounds: np.ndarray, out: Path, *,
              title: str, arrows: np.ndarray | None = None) -> Path:
    """The offline method's figure: the tube of states over the board, its bounds and its centre line.

    ``nominal`` is the (points, 2) centre line, ``positions`` the (m, 2) tube
    positions, ``bounds`` the (points, 2, 2) left and right bound positions;
    ``arrows`` (k, 4) draws velocities ``[x, y, vx, vy]`` (the steering back at the bounds).
    """
    fig, ax = plt.subplots(figsize=(9, 9 * layout.height / layout.width))
    _board_axes(ax, layout)
    ax.scatter(positions[:, 0], positions[:, 1], s=0.8, color="tab:orange", alpha=0.6, linewidths=0, label="tube states")
    for side in range(2):
        ax.plot(bounds[:, side, 0], bounds[:, side, 1], "-", color="tab:red", linewidth=0.8,
                label="bounds" if side == 0 else None)
    ax.plot(nominal[:, 0], nominal[:, 1], "-", color="black", linewidth=1.0, label="smoothed run")
    if arrows is not None and len(arrows):
        ax.quiver(arrows[:, 0], arrows[:, 1], arrows[:, 2], arrows[:, 3], color="tab:purple", angles="xy",
                  scale_units="xy", scale=6.0, width=0.002, label="velocity at the bounds (distance in 1/6 s)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=4, fontsize=7, markerscale=6, frameon=False)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
