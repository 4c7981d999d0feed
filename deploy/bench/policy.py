"""``labyrinth bench policy``: time per control of the network at batch size 1, on one core.

The process is pinned to one core, BLAS and torch run one thread. Each
inference path evaluates a control loop's state sequence, ``--repeats``
times, one call per control, timed one by one. The states are those of
``--states FILE``: a recording of ``labyrinth sim --record`` (the estimates
its controller acted on; record an expert run, ``--controller mpc``, for
full-speed states) or dataset shards, in order. Without it, a baseline run on
the board, which the baseline caps at 6 cm/s: slower than the expert and the
network drive, so fewer first-layer units flip per control than in their runs.

* ``numpy_us``, ``torch_us``, ``c_us``: ``{median, p99, max}`` microseconds
  of the fastest float32 numpy path, of the torch path and of the compiled
  C path (None without a C compiler);
* ``best_us``: the median of the fastest of them by the actor's own
  criterion (``cost``, :func:`actors.policy.control_cost_us`: the mean time
  per call, the slowest 1 % left out), the one the actor would keep;
* ``control_step_us``: ``{median, p99, max}`` of the actor's whole control
  step with that path: the network's inputs (``features``: with ``path``, the
  path ahead and the nearest holes from the estimate and the last waypoint
  reached, tracked along the states where they do not record it), then the
  inference;
* ``paths``: every path measured, with its ``cost`` and its largest deviation
  from the trained torch model (``max_abs_err``) over the states;
* ``incremental_catch_up``: how often the incremental path answered a call
  densely while its map caught up with many flipped units (``fraction`` of
  the calls, ``max_flips`` the most it updates in one call) and what such a
  call costs (``{median, p99, max}`` microseconds).
"""
from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from actors.baseline import BaselineController
from actors.collect import ControllerLabeller, collect
from actors.native_features import compiled_inputs
from actors.native_policy import Unavailable
from actors.policy import PATHS, IncrementalPath, control_cost_us, time_path
from actors.sim.rig import SimRig
from actors.threads import limit_blas_threads
from common.files import dataset, modelfile, recording
from common import layout as layouts
from common.features import Features
from common.files.modelfile import Architecture, ModelMeta
from labeler.offline.augment import path_waypoints
from learner.config import TrainConfig
from deploy.errors import UsageError
from deploy.options import non_negative_int, positive_int

NUMPY_PATHS = ("numpy", "numpy-incremental")
TORCH_PATHS = ("torch",)
C_PATHS = ("c",)


@dataclass(frozen=True)
class PolicyBenchOptions:
    """Everything ``labyrinth bench policy`` is told."""

    model: str | None = None
    """Model file (None: an untrained network of the default shape)."""
    states: tuple[str, ...] = ()
    """Recording or dataset shards whose states to evaluate (empty: a baseline run on ``layout``)."""
    layout: str | None = None
    """Board of the default baseline run (None: the model's board, or test)."""
    controls: int = 2000
    """Controls per repeat, at most."""
    repeats: int = 3
    """Passes over the states."""
    core: int | None = None
    """CPU to pin to (None: the first one allowed)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "PolicyBenchOptions":
        return cls(model=args.model, states=tuple(args.states or ()), layout=args.layout, controls=args.controls,
                   repeats=args.repeats, core=args.core)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policy", help="batch-1 inference time of the network (one core)", description=__doc__)
    p.add_argument("--model", metavar="MODEL", help="model file (default: an untrained network of the default shape)")
    p.add_argument("--states", nargs="+", metavar="FILE",
                   help="recording of `labyrinth sim --record`, or dataset shards, whose states to evaluate in order "
                   "(default: a baseline run on --layout)")
    p.add_argument("--layout", help="board of the default baseline run (default: the model's board, or test)")
    defaults = PolicyBenchOptions()
    p.add_argument("--controls", type=positive_int, default=defaults.controls,
                   help=f"controls per repeat, at most (default: {defaults.controls})")
    p.add_argument("--repeats", type=positive_int, default=defaults.repeats,
                   help=f"passes over the states (default: {defaults.repeats})")
    p.add_argument("--core", type=non_negative_int, help="CPU to pin to (default: the first one allowed)")
    p.set_defaults(handler=lambda args: main(PolicyBenchOptions.from_args(args)))


def main(args: PolicyBenchOptions) -> int:
    import torch  # torch loads only when benchmarking

    from learner.network import PolicyNet, state_statistics

    core = args.core if args.core is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    limit_blas_threads(1)
    policy = modelfile.load(args.model) if args.model else None
    board = args.layout or (policy.meta.board if policy else "test")
    lay = layouts.load(board)
    states, waypoints, source = _states(args.states, lay, args.controls)
    states = np.ascontiguousarray(states[: args.controls], np.float32)
    waypoints = waypoints[: args.controls]
    input_set = policy.architecture.features if policy else TrainConfig().features
    inputs = Features(lay, input_set)
    x = inputs.batch(states, waypoints)
    if policy is None:
        mean, std = state_statistics(x, 1e-6)
        net = PolicyNet(Architecture(inputs=inputs.dim, features=input_set), mean, std).initialize(torch.Generator().manual_seed(0))
        policy = net.to_weights(ModelMeta(board=board, dataset_size=0))
    states_6d, states = states, x  # the evaluators see the network's inputs
    reference = _reference(policy, states)
    paths = {}
    for name in (*NUMPY_PATHS, *TORCH_PATHS, *C_PATHS):
        try:
            evaluator = PATHS[name](policy)
        except Unavailable:
            continue
        err = max(float(np.abs(evaluator(s) - r).max()) for s, r in zip(states, reference))
        times = time_path(evaluator, states, repeats=args.repeats)
        paths[name] = dict(_summary(times), cost=_r(control_cost_us(times)), max_abs_err=float(f"{err:.3g}"))
    by_cost = lambda n: paths[n]["cost"]  # noqa: E731  (the actor's own criterion, actors.policy.fastest)
    best_numpy, best_torch = min(NUMPY_PATHS, key=by_cost), min(TORCH_PATHS, key=by_cost)
    best = min(paths, key=by_cost)
    pick = lambda n: {k: paths[n][k] for k in ("median", "p99", "max")}  # noqa: E731
    step = _ControlStep(inputs, PATHS[best](policy), states_6d, waypoints)
    control_us = _summary(time_path(step, np.arange(len(states_6d)), repeats=args.repeats))
    print(json.dumps({
        "numpy_us": pick(best_numpy), "torch_us": pick(best_torch), "c_us": pick("c") if "c" in paths else None,
        "best_us": paths[best]["median"],
        "best": best, "numpy_path": best_numpy, "paths": paths,
        "features": input_set, "control_step_us": control_us,
        "incremental_catch_up": _catch_up(policy, states, args.repeats),
        "core": core, "states": len(states), "states_from": source, "repeats": args.repeats, "board": board,
        "model": args.model or "untrained",
    }))
    return 0


def _summary(us: np.ndarray) -> dict:
    return {"median": _r(np.median(us)), "p99": _r(np.percentile(us, 99)), "max": _r(np.max(us))}


def _catch_up(policy, states: np.ndarray, repeats: int) -> dict:
    """How often the incremental path answers densely while its map catches up on ``states``, and what such a
    call costs (its map pushed off at every call)."""
    evaluator = IncrementalPath(policy)
    for state in states:
        evaluator(state)
    fraction = evaluator.dense_calls / len(states)

    class CatchingUp:
        """The incremental path with its map emptied before every call (a jump at every control)."""

        def __call__(self, state):
            evaluator.mapped[:] = False
            evaluator.m_t[:] = 0.0
            return evaluator(state)

    return dict(_summary(time_path(CatchingUp(), states, repeats=repeats)), fraction=round(fraction, 4),
                max_flips=evaluator.max_flips)


class _ControlStep:
    """The actor's control step on the i-th state: the network's inputs from the estimate, then inference."""

    def __init__(self, features: Features, evaluator, states: np.ndarray, waypoints: np.ndarray):
        self.inputs, self.evaluator = compiled_inputs(features), evaluator  # as NetworkController computes them
        self.states, self.waypoints = states, [int(w) for w in waypoints]

    def __call__(self, i):
        return self.evaluator(self.inputs(self.states[i], self.waypoints[i]))


def _states(paths: tuple[str, ...], lay: layouts.Layout, controls: int) -> tuple[np.ndarray, np.ndarray, str]:
    """States in order, the last waypoint reached at each (tracked along them where not recorded), and their source."""
    if paths:
        waypoints = None
        if len(paths) == 1 and Path(paths[0]).is_file() and not paths[0].endswith(dataset.SUFFIX):
            states = recording.load(paths[0]).estimates()
        else:
            samples = dataset.read(paths)
            states = samples.states
            waypoints = samples.waypoint if np.all(samples.waypoint >= 0) else None
        if len(states) == 0:
            raise UsageError(f"--states {' '.join(paths)}: no states in it (a recording made before version 2 holds "
                             "no estimates: record again with `labyrinth sim --record FILE`)")
        if waypoints is None:
            waypoints = path_waypoints(lay, np.asarray(states)[:, :2])
        return states, waypoints, " ".join(paths)
    rig = SimRig(lay)
    baseline = BaselineController(lay, rig.config.model)
    sink = _Sink()
    collect(rig, driver=baseline, labeller=ControllerLabeller(baseline), seeds=range(max(1, controls // 600 + 1)),
            writer=sink, run="bench-policy")
    samples = dataset.concat(sink.parts)
    return samples.states, samples.waypoint, f"baseline run on {lay.name}"


class _Sink:
    """Collects samples in memory (the bench writes no shards)."""

    def __init__(self):
        self.parts = []

    def append(self, samples):
        self.parts.append(samples)


def _reference(policy, states: np.ndarray) -> np.ndarray:
    import torch

    from learner.network import PolicyNet

    net = PolicyNet.from_weights(policy).eval()
    with torch.inference_mode():
        return net(torch.from_numpy(np.ascontiguousarray(states, np.float32))).numpy()


def _r(x: float) -> float:
    return round(float(x), 1)
