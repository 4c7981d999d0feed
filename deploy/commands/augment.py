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

import numpy as np

from common import config, layout as layouts, recording, statefile
from common.geometry import BoardGeometry
from deploy import options
from deploy.errors import UsageError

log = logging.getLogger(__name__)

_FLAGS = {"window": "window", "spacing_mm": "spacing_mm", "tube_radii": "tube_radii",
          "velocity_weight": "velocity_weight", "tilt_weight": "tilt_weight_deg", "across": "across",
          "copies": "copies", "noise_span": "noise_span", "correlated": "correlated", "seed": "seed",
          "drop_in_holes": "drop_in_holes"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("augment", help="make the offline states to label: a noisy tube around an expert run",
                       description=__doc__)
    p.add_argument("--run", required=True, metavar="RUN",
                   help="recording of a successful expert run (`sim --record`), or FILE.mcap of one (`labyrinth record`)")
    p.add_argument("--out", required=True, metavar="STATES", help="states file to write")
    p.add_argument("--episode", type=options.non_negative_int, metavar="I",
                   help="which recorded episode (default: the first that reached the goal)")
    p.add_argument("--layout", metavar="L", help="the board (default: the one the run was recorded on)")
    p.add_argument("--config", metavar="FILE", help="JSON file overriding AugmentConfig fields")
    m = p.add_argument_group("the method (defaults: the method's values)")
    m.add_argument("--window", type=options.positive_int, help="samples of the centred moving average (default: 50)")
    m.add_argument("--spacing-mm", type=float, help="resampling spacing along the path, mm (default: 1)")
    m.add_argument("--tube-radii", type=float, help="tube half-width in ball radii along the normal (default: 1.7)")
    m.add_argument("--velocity-weight", type=float, metavar="M_S",
                   help="velocity towards the path added at the bounds, m/s (default: 0.02)")
    m.add_argument("--tilt-weight", type=float, metavar="DEG",
                   help="tilt towards the path added at the bounds, degrees (default: 0.5)")
    m.add_argument("--across", type=options.positive_int, help="states across the tube, both bounds included (default: 13)")
    m.add_argument("--copies", type=options.positive_int, help="noisy copies of every tube state (default: 50)")
    m.add_argument("--noise-span", type=float, metavar="DELTAS",
                   help="width of the uniform noise range in units of Delta, the run's largest |value| (default: 1)")
    m.add_argument("--correlated", action="store_true", default=None,
                   help="draw the velocity noise correlated with the tilt noise (one draw per axis)")
    m.add_argument("--seed", type=options.non_negative_int, help="seed of the noise (default: 0)")
    m.add_argument("--drop-in-holes", action="store_true", default=None,
                   help="leave out tube states whose ball is inside a hole (lost on the rig); not part of the method")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    options.RosOptions.add(p, with_rig=False)
    p.set_defaults(handler=main)


def augment_config(args: argparse.Namespace):
    from labeler.offline.augment import AugmentConfig

    base = config.load(AugmentConfig, args.config)
    overrides = {field: getattr(args, flag) for flag, field in _FLAGS.items() if getattr(args, flag) is not None}
    return config.merge(base, overrides, "command line") if overrides else base


def pick_episode(run: recording.Recording, index: int | None, where: str) -> recording.RecordedEpisode:
    """The episode to augment: ``index``, or the first that reached the goal."""
    if index is not None:
        if index >= len(run.episodes):
            raise UsageError(f"{where} holds {len(run.episodes)} episodes; --episode must be below that")
        episode = run.episodes[index]
        if episode.status != "goal":
            raise UsageError(f"{where}: episode {index} ended {episode.status!r}; the method needs a successful run")
    else:
        goals = [e for e in run.episodes if e.status == "goal"]
        if not goals:
            raise UsageError(f"{where}: no episode reached the goal; record a successful expert run "
                             "(`labyrinth sim --controller mpc --record RUN`)")
        episode = goals[0]
    if episode.estimates is None:
        raise UsageError(f"{where}: the recording holds positions only (an older `sim --record`); "
                         "record the run again so that it holds the state estimates")
    return episode


def mcap_run(args: argparse.Namespace, board: layouts.Layout) -> np.ndarray:
    """(T, 6) the states of ``--run FILE.mcap`` in the project's frame, those with the ball not seen left out."""
    from common.ros_mcap import RosMcapError, rig_states

    ros = options.RosOptions.from_args(args).config()
    try:
        rig = rig_states(args.run, ros.names)
    except RosMcapError as exc:
        raise UsageError(str(exc)) from None
    states = np.array([ros.to_project(s) for s in rig]).reshape(-1, 6)
    states = states[np.isfinite(states).all(axis=1)]
    if len(states) and np.linalg.norm(states[0, :2] - board.start) > 0.03:
        log.warning("augment: %s starts %.0f mm from the start of %s; is the rig's frame right (--ros-origin-x-m, "
                    "--ros-sign-x, ... or --ros-config)?", args.run, 1e3 * np.linalg.norm(states[0, :2] - board.start),
                    board.name)
    return states


def main(args: argparse.Namespace) -> int:
    from labeler.offline.augment import AugmentError, augment, in_holes

    cfg = augment_config(args)
    if str(args.run).endswith(".mcap"):
        if args.layout is None or args.episode is not None:
            raise UsageError(f"{args.run}: an MCAP is one run and does not name its board; pass --layout (and no --episode)")
        board = layouts.load(args.layout)
        run_states, seed = mcap_run(args, board), None
    else:
        run = recording.load(args.run)
        board = layouts.load(args.layout or run.layout)
        if board.name != run.layout:
            raise UsageError(f"{args.run} was recorded on board {run.layout!r}, not {board.name!r}; pass the right --layout")
        episode = pick_episode(run, args.episode, args.run)
        run_states, seed = episode.estimates, episode.seed
    try:
        tube = augment(run_states, board, cfg)
    except AugmentError as exc:
        raise UsageError(f"{args.run}: {exc}") from None
    meta = {"run": str(args.run), "episode_seed": seed, "method": config.to_dict(cfg),
            "path_points": tube.path_points, "delta": tube.delta.tolist(),
            "nominal": np.round(tube.nominal, 6).tolist(), "bounds": np.round(tube.bounds, 6).tolist()}
    statefile.write(args.out, board, tube.states, tube.waypoints, tube.path, meta)
    positions = tube.states[:: cfg.copies, :2].astype(float)  # one per tube state: copies share positions
    clearance = BoardGeometry(board).wall_clearance(positions)
    in_hole = in_holes(board, positions)
    result = {"states": len(tube.states), "path_points": tube.path_points, "out": str(args.out),
              "board": board.name, "run": str(args.run), "episode_seed": seed,
              "delta": {"vx": round(float(tube.delta[0]), 4), "vy": round(float(tube.delta[1]), 4),
                        "alpha_deg": round(float(np.degrees(tube.delta[2])), 3),
                        "beta_deg": round(float(np.degrees(tube.delta[3])), 3)},
              "touching_walls": round(float(np.mean(clearance < board.ball_radius)), 4),
              "in_holes": round(float(np.mean(in_hole)), 4)}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['states']} states ({result['path_points']} path points x {cfg.across} across x {cfg.copies} copies"
              f"{', without those in holes' if cfg.drop_in_holes else ''}) written to {args.out}")
    return 0
