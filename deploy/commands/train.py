"""``labyrinth train``: behaviour-cloning training of the policy network on dataset shards.

Defaults come from learner/config.py (``TrainConfig``), then ``--config FILE``,
then the flags (one per TrainConfig field). Writes the model file and a
per-epoch CSV loss log next to it.

Datasets of several boards train one network together (issue 36): each
shard's header names its board, and each sample's inputs are computed with
that board's layout, so only the board-free input sets (``--features
relative``, ``relative-dense``, ...; ``relative-dense`` for boards the network
will not see) are accepted over several boards; the model records them all.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from common.files import dataset, modelfile
from common import features, layout as layouts
from deploy.errors import UsageError
from deploy.options import ConfigFlags, positive_int
from learner.config import TrainConfig

TRAIN_FLAGS = ConfigFlags(TrainConfig, aliases={"batch_size": "--batch"})


@dataclass(frozen=True)
class TrainOptions:
    """Everything ``labyrinth train`` is told."""

    data: tuple[str, ...]
    """Shard files or dataset directories."""
    out: Path
    """Model file to write."""
    config: TrainConfig
    """Training settings: defaults, then the config file, then the flags."""
    init: str | None = None
    """Model to fine-tune."""
    log: Path | None = None
    """Per-epoch CSV loss log (None: the model's path with .csv)."""
    board: str | None = None
    """Board name of shards that name none (None: the ones in the shards' metadata)."""
    region: tuple[int, int] | None = None
    """Train only on states whose waypoint lies in [first, last) (a region of a mixture of experts)."""
    threads: int | None = None
    """Torch CPU threads (None: torch's choice, one per core)."""
    layouts: tuple[str, ...] = ()
    """Board names or layout files for the path inputs, matched to the data's boards by name (none: the built-in
    boards of the data's names)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "TrainOptions":
        return cls(data=tuple(args.data), out=Path(args.out),
                   config=TRAIN_FLAGS.apply(TRAIN_FLAGS.overrides(args), path=args.config), init=args.init,
                   log=Path(args.log) if args.log else None, board=args.board, region=args.region,
                   threads=args.threads, layouts=tuple(args.layout or ()))


def region(text: str) -> tuple[int, int]:
    """``A:B``: waypoints A (included) to B (excluded)."""
    try:
        first, last = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give a waypoint range A:B, such as 30:42") from None
    if not 0 <= first < last:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= A < B")
    return first, last


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the policy network on labelled dataset shards", description=__doc__)
    p.add_argument("--data", nargs="+", action="extend", required=True, metavar="PATH",
                   help="shard files or dataset directories; repeat --data to train on several datasets together "
                   "(for example offline plus online)")
    p.add_argument("--region", type=region, metavar="A:B",
                   help="train only on the states of waypoints A to B (excluded), for one region of a mixture of experts")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (safetensors)")
    p.add_argument("--init", metavar="MODEL", help="start from this model's weights and normalisation (fine-tuning)")
    p.add_argument("--log", metavar="CSV", help="per-epoch loss log (default: MODEL with .csv)")
    p.add_argument("--board", help="board of shards that name none (default: the ones in the shards' metadata); "
                   "shards of several boards train one network on board-free inputs (--features relative-dense)")
    p.add_argument("--layout", metavar="BOARD|FILE", action="append",
                   help="a board's layout, for the inputs relative to the board (every set but estimate; default: the built-in "
                   "boards named by --board or the shards); repeat it for data of several boards")
    p.add_argument("--threads", type=positive_int, metavar="N",
                   help="torch CPU threads (default: torch's, one per core; on a machine busy with other jobs, such as "
                   "labellers, 1 is several times faster: measured 1.5k against 11k samples/s beside two labellers)")
    group = p.add_argument_group("training (learner/config.py)")
    group.add_argument("--config", metavar="FILE", help="JSON file overriding TrainConfig fields")
    TRAIN_FLAGS.add(group)
    p.set_defaults(handler=lambda args: main(TrainOptions.from_args(args)))


def main(options: TrainOptions) -> int:
    from learner.train import BoardSamples, TrainingError, fit  # torch loads only when training

    if options.threads:
        import torch

        torch.set_num_threads(options.threads)
    cfg = options.config
    by_board = _by_board(options.data, options.board)
    boards = tuple(by_board)
    board = "+".join(boards)
    if options.region is not None:
        by_board = {b: in_region(samples, *options.region) for b, samples in by_board.items()}
    init = modelfile.load(options.init, board=boards[0]) if options.init else None
    log_path = options.log or options.out.with_suffix(".csv")
    given = {lay.name: lay for lay in map(_layout, options.layouts)} if cfg.features != features.ESTIMATE else {}
    if len(boards) == 1 and len(given) == 1:  # one board's data: its --layout, whatever the file's name
        given = {boards[0]: next(iter(given.values()))}
    unused = sorted(set(given) - set(boards))
    if unused:
        raise UsageError(f"--layout: boards {unused} are not in the data, which holds {list(boards)}; name each "
                         "board's layout once, or leave --layout out for the built-in boards")
    layout_of = {b: given.get(b) or (_layout(b) if cfg.features != features.ESTIMATE else None) for b in boards}
    parts = [BoardSamples(b, samples, layout_of[b]) for b, samples in by_board.items()]
    try:
        result = fit(parts, cfg, init=init, log_path=log_path)
    except TrainingError as exc:  # what the data or settings make impossible; anything else is a bug
        raise UsageError(str(exc)) from None
    samples = sum(len(s) for s in by_board.values())
    modelfile.save(options.out, result.policy)
    print(json.dumps({"out": str(options.out), "log": str(log_path), "board": board, "boards": list(boards),
                      "samples": samples, "teachers": result.policy.meta.training.get("teachers", {}),
                      "epochs": cfg.epochs, "device": result.device, "policy_version": result.policy.meta.policy_version,
                      "learner/loss": result.train_loss, "learner/val_loss": result.val_loss}))
    return 0


def _layout(name: str) -> layouts.Layout:
    try:
        return layouts.load(name)
    except layouts.LayoutError as exc:
        raise UsageError(f"{exc}; inputs relative to the board need each board's layout: pass --layout BOARD|FILE "
                         "(once for each board that is not built in)") from None


def in_region(samples: dataset.Samples, first: int, last: int) -> dataset.Samples:
    """The rows whose waypoint lies in [first, last); refused when the data records no waypoints."""
    known = samples.waypoint >= 0
    if not known.any():
        raise UsageError("--region: these shards record no waypoint per state (written before waypoints were kept); "
                         "collect or label them again")
    keep = known & (samples.waypoint >= first) & (samples.waypoint < last)
    if not keep.any():
        raise UsageError(f"--region {first}:{last}: no state of the data lies on waypoints {first} to {last}")
    return samples.take(keep)


def _by_board(paths: tuple[str, ...], board: str | None) -> dict[str, dataset.Samples]:
    """The data's samples per board, as the shards name them; ``board`` names the shards that name none."""
    by_board = dataset.read_by_board(paths)
    unnamed = by_board.pop(None, None)
    if board is not None and len(by_board) > 1:
        raise UsageError(f"--board {board}: the shards name boards {sorted(by_board)}; leave --board out to train on "
                         "each shard's own board")
    if board is not None and by_board:  # one board's shards, recorded under the name given
        by_board = {board: next(iter(by_board.values()))}
    if unnamed is not None:
        if board is None:
            raise UsageError("some shards name no board; pass --board NAME to say which one they were collected on")
        by_board[board] = dataset.concat([by_board.pop(board), unnamed]) if board in by_board else unnamed
    if not by_board:
        raise UsageError("the data holds no shard; pass dataset directories or shard files with --data")
    return by_board
