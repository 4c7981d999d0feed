"""Which of a network's inputs matter: the loss on labelled data with each group of inputs shuffled (issue 36).

    python tools/input_importance.py --model joint.safetensors --data runs/A/data --data runs/B/data [--layout FILE]

Each sample's inputs are computed with its own shard's board (as ``labyrinth train`` does); then, group by
group (a state entry, or the x and y of one offset), the group's rows are permuted across the samples and the
mean squared error of the network's commands against the labels is measured again. A group whose shuffling
leaves the loss where it was is one the network does not use; the ratio says how much it leans on each.
This is the network's dependence on its inputs on these states, not the expert's: a network that fits its
labels closely shares the expert's, and the ratio is only as good as that fit. Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from actors.policy import forward_batch
from common import features as F
from common.features import Features
from common import layout as layouts
from common.files import dataset, modelfile

STATE_NAMES = ("x", "y", "vx", "vy", "alpha", "beta")


def groups(name: str) -> list[tuple[str, list[int]]]:
    """(label, columns) of each input group of the input set ``name``, in the row's order."""
    spec = F.spec(name)
    first = spec.first
    out = [(STATE_NAMES[i], [i - first]) for i in range(first, F.STATE_DIM)]
    col = F.STATE_DIM - first
    pairs = [f"path {ahead * 100:g} cm ahead" for ahead in spec.ahead_m]
    pairs += [f"hole {k + 1}" for k in range(spec.holes)] + [f"wall {k + 1}" for k in range(spec.walls)]
    for label in pairs:
        out.append((label, [col, col + 1]))
        col += 2
    if spec.rays:
        out.append(("free distances", list(range(col, col + spec.rays))))
        col += spec.rays
    assert col == spec.dim, (name, col, spec.dim)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True)
    p.add_argument("--data", action="append", required=True, help="dataset directories or shards (repeat)")
    p.add_argument("--layout", action="append", default=[],
                   help="a board's layout file, for shards of a board that is not built in (repeat)")
    p.add_argument("--seed", type=int, default=0, help="seed of the permutations")
    p.add_argument("--repeats", type=int, default=3, help="permutations per group (mean reported)")
    args = p.parse_args()
    try:
        policy = modelfile.load(args.model)
        name = policy.architecture.features
        given = {lay.name: lay for lay in map(layouts.load, args.layout)}
        xs, ys = [], []
        for board, samples in dataset.read_by_board(args.data).items():
            samples = samples.take(samples.trainable)
            xs.append(Features(given.get(board), name, board=board).batch(samples.states, samples.waypoint))
            ys.append(samples.commands.astype(np.float32))
    except ValueError as exc:  # a broken model, layout or dataset file, or a board without its layout
        p.error(str(exc))
    x, y = np.concatenate(xs), np.concatenate(ys)
    rng = np.random.default_rng(args.seed)
    base = float(((forward_batch(policy, x) - y) ** 2).mean())
    result = {"model": args.model, "features": name, "samples": len(x), "mse": base, "shuffled": {}}
    for label, cols in groups(name):
        losses = []
        for _ in range(args.repeats):
            shuffled = x.copy()
            shuffled[:, cols] = x[rng.permutation(len(x))][:, cols]
            losses.append(float(((forward_batch(policy, shuffled) - y) ** 2).mean()))
        result["shuffled"][label] = {"mse": float(np.mean(losses)), "ratio": float(np.mean(losses) / base)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
