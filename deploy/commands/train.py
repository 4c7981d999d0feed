"""``labyrinth train``: behaviour-cloning training of the policy network on dataset shards.

Defaults come from learner/config.py (``TrainConfig``), then ``--config FILE``,
then the flags. Writes the model file and a per-epoch CSV loss log next to it.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from common import config, dataset, modelfile
from deploy import options
from deploy.errors import UsageError
from learner.config import TrainConfig

_FLAGS = {"epochs": "epochs", "batch": "batch_size", "lr": "lr", "device": "device", "seed": "seed"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the policy network on labelled dataset shards", description=__doc__)
    p.add_argument("--data", nargs="+", required=True, metavar="PATH", help="shard files or dataset directories")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (safetensors)")
    p.add_argument("--config", metavar="FILE", help="JSON file overriding TrainConfig fields")
    p.add_argument("--epochs", type=options.positive_int, help="passes over the data (default: 300)")
    p.add_argument("--batch", type=options.positive_int, help="batch size (default: 512)")
    p.add_argument("--lr", type=float, help="Adam learning rate (default: 1e-3)")
    p.add_argument("--device", help="auto (default: CUDA when present), cpu, cuda or cuda:N")
    p.add_argument("--seed", type=options.non_negative_int, help="seed of initialisation, split and shuffles (default: 0)")
    p.add_argument("--init", metavar="MODEL", help="start from this model's weights and normalisation (fine-tuning)")
    p.add_argument("--log", metavar="CSV", help="per-epoch loss log (default: MODEL with .csv)")
    p.add_argument("--board", help="board name to record (default: the one in the shards' metadata)")
    p.set_defaults(handler=main)


def train_config(args: argparse.Namespace) -> TrainConfig:
    cfg = config.load(TrainConfig, args.config)
    overrides = {field: getattr(args, flag) for flag, field in _FLAGS.items() if getattr(args, flag) is not None}
    return config.merge(cfg, overrides, "command line") if overrides else cfg


def main(args: argparse.Namespace) -> int:
    from learner.train import fit  # torch loads only when training

    cfg = train_config(args)
    board = args.board or _board(args.data)
    samples = dataset.read(args.data)
    init = modelfile.load(args.init, board=board) if args.init else None
    out = Path(args.out)
    log_path = Path(args.log) if args.log else out.with_suffix(".csv")
    try:
        result = fit(samples, cfg, board=board, init=init, log_path=log_path)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    modelfile.save(out, result.policy)
    print(json.dumps({"out": str(out), "log": str(log_path), "board": board, "samples": len(samples),
                      "epochs": cfg.epochs, "device": result.device, "policy_version": result.policy.meta.policy_version,
                      "learner/loss": result.train_loss, "learner/val_loss": result.val_loss}))
    return 0


def _board(paths: list[str]) -> str:
    boards = {h.get("meta", {}).get("board") for h in dataset.headers(paths)}
    boards.discard(None)
    if len(boards) != 1:
        raise UsageError(f"the shards name boards {sorted(boards) or 'none'}; pass --board NAME to say which one this model drives")
    return boards.pop()
