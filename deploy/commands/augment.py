"""``labyrinth augment``: the offline dataset method, a tube of noisy states around one expert run.

Reads the state estimates of a successful run recorded by ``labyrinth sim
--controller mpc --record RUN``, or the rig's StateEstimates in an MCAP of
one (``--run FILE.mcap``, from ``labyrinth record``: found by the
``--ros-*`` names, turned into the project's frame by the ``--ros-*`` origin
and signs or ``--ros-config``, frames with the ball not seen left out, on
the board ``--layout`` names), and writes the states to label, numbered and
ordered along the path, to a states file that ``labyrinth label`` reads in
chunks (the steps: labeler/offline/augment.py). Defaults come from AugmentConfig,
then ``--config FILE``, then the flags.
"""
from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass

import numpy as np

from common import config, layout as layouts
from common.files import recording, statefile
from common.geometry import BoardGeometry
from deploy import options
from deploy.errors import UsageError
from labeler.offline.augment import AugmentConfig

log = logging.getLogger(__name__)

FLAGS = options.ConfigFlags(AugmentConfig, aliases={"tilt_weight_deg": "--tilt-weight"})
"""A flag per AugmentConfig field (``--tilt-weight`` is the short name of ``--tilt-weight-deg``)."""


@dataclass(frozen=True)
class AugmentOptions:
    """Everything ``labyrinth augment`` is told."""

    run: str
    """The recording of a successful expert run, or an MCAP of one."""
    out: str
    """The states file to write."""
    method: AugmentConfig
    """The method's parameters: defaults, then ``--config``, then the flags."""
    episode: int | None = None
    """Which recorded episode (None: the first that reached the goal)."""
    layout: str | None = None
    """The board (None: the one the run was recorded on)."""
    ros: options.RosOptions = options.RosOptions()
    """The rig's ROS 2 names and frame, for an MCAP."""
    json: bool = False
    """Print one JSON object."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "AugmentOptions":
        return cls(run=args.run, out=args.out, method=FLAGS.apply(FLAGS.overrides(args), path=args.config),
                   episode=args.episode, layout=args.layout, ros=options.RosOptions.from_args(args), json=args.json)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("augment", help="make the offline states to label: a noisy tube around an expert run",
                       description=__doc__)
    p.add_argument("--run", required=True, metavar="RUN",
                   help="recording of a successful expert run (`sim --record`), or FILE.mcap of one (`labyrinth record`)")
    p.add_argument("--out", required=True, metavar="STATES", help="states file to write")
    p.add_argument("--episode", type=options.non_negative_int, metavar="I",
                   help="which recorded episode (default: the first that reached the goal)")
    p.add_argument("--layout", metavar="L", help="the board (default: the one the run was recorded on)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    m = p.add_argument_group("the method (labeler/offline/augment.py: AugmentConfig; defaults: the method's values)")
    m.add_argument("--config", metavar="FILE", help="JSON file overriding AugmentConfig fields; flags win")
    FLAGS.add(m)
    options.RosOptions.add(p, with_rig=False)
    p.set_defaults(handler=lambda args: main(AugmentOptions.from_args(args)))


def mcap_run(o: AugmentOptions, board: layouts.Layout) -> np.ndarray:
    """(T, 6) the states of ``--run FILE.mcap`` in the project's frame, those with the ball not seen left out."""
    from common.ros.mcap import RosMcapError, rig_states

    ros = o.ros.config()
    try:
        rig = rig_states(o.run, ros.names)
    except RosMcapError as exc:
        raise UsageError(str(exc)) from None
    states = np.array([ros.to_project(s) for s in rig]).reshape(-1, 6)
    states = states[np.isfinite(states).all(axis=1)]
    if len(states) and np.linalg.norm(states[0, :2] - board.start) > 0.03:
        log.warning("augment: %s starts %.0f mm from the start of %s; is the rig's frame right (--ros-origin-x-m, "
                    "--ros-sign-x, ... or --ros-config)?", o.run, 1e3 * np.linalg.norm(states[0, :2] - board.start),
                    board.name)
    return states


def main(o: AugmentOptions) -> int:
    from labeler.offline.augment import AugmentError, augment, in_holes

    cfg = o.method
    if str(o.run).endswith(".mcap"):
        if o.layout is None or o.episode is not None:
            raise UsageError(f"{o.run}: an MCAP is one run and does not name its board; pass --layout (and no --episode)")
        board = layouts.load(o.layout)
        run_states, seed = mcap_run(o, board), None
    else:
        run = recording.load(o.run)
        board = layouts.load(o.layout or run.layout)
        if board.name != run.layout:
            raise UsageError(f"{o.run} was recorded on board {run.layout!r}, not {board.name!r}; pass the right --layout")
        episode = recording.pick_episode(run, o.episode, o.run)
        run_states, seed = episode.estimates, episode.seed
    try:
        tube = augment(run_states, board, cfg)
    except AugmentError as exc:
        raise UsageError(f"{o.run}: {exc}") from None
    meta = {"run": str(o.run), "episode_seed": seed, "method": config.to_dict(cfg),
            "path_points": tube.path_points, "delta": tube.delta.tolist(),
            "nominal": np.round(tube.nominal, 6).tolist(), "bounds": np.round(tube.bounds, 6).tolist()}
    statefile.write(o.out, board, tube.states, tube.waypoints, tube.path, meta)
    positions = tube.states[:: cfg.copies, :2].astype(float)  # one per tube state: copies share positions
    clearance = BoardGeometry(board).wall_clearance(positions)
    in_hole = in_holes(board, positions)
    result = {"states": len(tube.states), "path_points": tube.path_points, "out": str(o.out),
              "board": board.name, "run": str(o.run), "episode_seed": seed,
              "delta": {"vx": round(float(tube.delta[0]), 4), "vy": round(float(tube.delta[1]), 4),
                        "alpha_deg": round(float(np.degrees(tube.delta[2])), 3),
                        "beta_deg": round(float(np.degrees(tube.delta[3])), 3)},
              "touching_walls": round(float(np.mean(clearance < board.ball_radius)), 4),
              "in_holes": round(float(np.mean(in_hole)), 4)}
    if o.json:
        print(json.dumps(result))
    else:
        print(f"{result['states']} states ({result['path_points']} path points x {cfg.across} across x {cfg.copies} copies"
              f"{', without those in holes' if cfg.drop_in_holes else ''}) written to {o.out}")
    return 0
