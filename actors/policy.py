"""The network policy in the actor: batch-size-1 inference as fast as the hardware allows.

The model file (``common/files/modelfile.py``) is read without torch. The input
normalisation is folded into the first layer once, at load time, so a control
is only matrix-vector products. Four float32 inference paths compute the same
function (within float32 rounding of the trained torch model):

* ``numpy``: dense matrix-vector products into preallocated buffers;
* ``torch``: the same with ``torch.addmv`` under ``inference_mode``;
* ``c``: the whole network in one call of a small compiled C kernel, which
  reads only the weights of the units that fire (:mod:`actors.native_policy`;
  needs a C compiler);
* ``numpy-incremental``: uses that a ReLU network is piecewise linear: while
  the first layer's active units stay the same, the second layer is an affine
  map of the input, updated from the few units that flip between
  consecutive controls, at a bounded cost per call (see
  :class:`IncrementalPath`).

:func:`fastest` times them on the states at hand and keeps the quickest.
"""
from __future__ import annotations

import functools
import logging
import time
from typing import Callable, Protocol

import numpy as np

from common.roles import Controller, StepContext
from actors.native_features import CompiledPathInputs, compiled_inputs
from actors.folded import folded_layers
from actors.native_policy import CPath, Unavailable
from actors.threads import limit_blas_threads
from common.features import Features, board_free
from common.geometry import BoardGeometry
from common.layout import Layout
from common.files.modelfile import PolicyWeights

log = logging.getLogger(__name__)

EXACT = ("numpy", "torch", "numpy-incremental", "c")
"""Evaluators that agree with the trained float32 model within float32 rounding (1e-5 in tests/actors)."""
AUTO = ("numpy", "numpy-incremental", "c")
"""The paths ``inference="auto"`` measures: the exact ones but torch, which for one state at a time is the
slowest on every measure here (201 us against numpy-incremental's 48, ``bench policy``) and whose import alone
costs a process 0.1-0.4 GB (the CUDA build that PyPI gives most: an actor and an evaluator at 0.69-0.73 GB
each instead of 0.29-0.32), which put a run's roles over 3 GB together; ``inference="torch"`` still has it."""


class InferencePath(Protocol):
    """One way of computing the network at batch size 1 (the actor's inference path; not the held-out evaluator)."""

    name: str
    keeps_state: bool
    """Whether an answer depends on the calls before it (in its rounding), so a rehearsal must not call it."""

    def __call__(self, state: np.ndarray) -> np.ndarray:
        """(2,) commands for one (6,) state."""


def forward_batch(policy: PolicyWeights, states: np.ndarray) -> np.ndarray:
    """(n, 2) float32 commands for (n, 6) states, in plain numpy (for vectorised rigs)."""
    h = (np.asarray(states, np.float32) - policy.mean) / policy.std
    last = len(policy.weights) - 1
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases)):
        h = h @ w.T + b
        if i < last:
            np.maximum(h, 0.0, out=h)
    return h


class NumpyPath:
    """Dense float32 numpy, weights stored (in, out) so each product streams rows."""

    name = "numpy"
    keeps_state = False

    def __init__(self, policy: PolicyWeights):
        self.layers = [(np.ascontiguousarray(w.T), b) for w, b in folded_layers(policy)]
        self.buffers = [np.empty(len(b), np.float32) for _, b in self.layers]
        self.x = np.empty(policy.architecture.inputs, np.float32)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        self.x[:] = state
        h = self.x
        last = len(self.layers) - 1
        for i, ((w, b), out) in enumerate(zip(self.layers, self.buffers)):
            np.dot(h, w, out=out)
            out += b
            if i < last:
                np.maximum(out, 0.0, out=out)
            h = out
        return h.copy()


class TorchPath:
    """Dense float32 ``torch.addmv`` into preallocated tensors, under ``inference_mode``."""

    name = "torch"
    keeps_state = False

    def __init__(self, policy: PolicyWeights, *, threads: int | None = 1):
        import torch

        if threads is not None:
            torch.set_num_threads(threads)  # process-wide: at batch 1, more threads only add sync cost
        self.torch = torch
        self.layers = [(torch.from_numpy(w), torch.from_numpy(b)) for w, b in folded_layers(policy)]
        self.buffers = [torch.empty(len(b)) for _, b in self.layers]
        self.x_np = np.empty(policy.architecture.inputs, np.float32)
        self.x = torch.from_numpy(self.x_np)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        torch = self.torch
        self.x_np[:] = state
        with torch.inference_mode():
            h = self.x
            last = len(self.layers) - 1
            for i, ((w, b), out) in enumerate(zip(self.layers, self.buffers)):
                torch.addmv(b, w, h, out=out)
                if i < last:
                    out.relu_()
                h = out
            return h.numpy().copy()


class IncrementalPath:
    """float32 weights, evaluated through the network's piecewise-linear structure, at a bounded cost per call.

    While the set ``P`` of active first-layer units stays the same, the second
    layer's pre-activation is an affine function of the input::

        z = W1 relu(A x + c) + b1 = (W1 D_P [A | c]) [x; 1] + b1 = M_P [x; 1] + b1

    ``M_P`` is (hidden, inputs + 1), so a control reads tens of KB instead of
    the 4 MB of ``W1``. Between consecutive controls only the units whose sign
    flipped change ``M_P``: each costs one outer product of its column of
    ``A | c`` and its row of ``W1`` (accumulated in float64, so rounding does
    not drift). When more than ``max_flips`` units flip (an episode reset, the
    nearest hole of the path inputs switching), the call is answered by the
    dense product instead and the map moves ``max_flips`` units towards the
    new set; it is back on the map within a few calls. No call ever rebuilds
    the whole map (15 dense calls' worth of work with the 14 path inputs),
    so the worst call costs about one dense call plus ``max_flips`` updates.
    Every ``refresh_every`` calls the map restarts from the empty set the
    same way, spread over the next calls.
    """

    name = "numpy-incremental"
    keeps_state = True

    def __init__(self, policy: PolicyWeights, *, max_flips: int | None = None, refresh_every: int = 1 << 16):
        layers = folded_layers(policy)
        if len(layers) < 3:
            raise ValueError("numpy-incremental needs at least two hidden layers; use the numpy path")
        a, c = layers[0]
        self.first = np.ascontiguousarray(np.concatenate([a, c[:, None]], axis=1), np.float32)  # (h, in + 1): [A | c]
        self.first_t = np.ascontiguousarray(self.first.T)  # (in + 1, h) for the sign test
        self.w1t = np.ascontiguousarray(layers[1][0].T)  # (in, out): a unit's outgoing weights are a row
        self.b1_32 = layers[1][1]
        self.b1 = self.b1_32.astype(np.float64)
        self.rest = [(np.ascontiguousarray(w.T), b) for w, b in layers[2:]]
        width = self.first.shape[1]
        # One unit's update costs width x out multiply-adds, a dense call hidden x out: half a dense call's worth.
        self.max_flips = max_flips if max_flips is not None else max(8, len(c) // (2 * width))
        self.refresh_every = refresh_every
        self.x = np.ones(width, np.float32)  # [x; 1]
        self.mapped = np.zeros(len(c), bool)  # the set P that M_P holds (empty: M_P = 0)
        self.m_t = np.zeros((width, self.w1t.shape[1]))  # M_P^T, (in + 1, out), float64
        self.calls = 0
        self.dense_calls = 0
        """Calls answered by the dense product while the map caught up (a jump, a refresh, the start)."""

    def _move(self, units: np.ndarray, active: np.ndarray) -> None:
        signed = self.first[units].astype(np.float64)
        signed[~active[units]] *= -1.0
        self.m_t += signed.T @ self.w1t[units]
        self.mapped[units] = active[units]

    def __call__(self, state: np.ndarray) -> np.ndarray:
        self.calls += 1
        if self.calls % self.refresh_every == 0:
            self.m_t[:] = 0.0
            self.mapped[:] = False
        self.x[:-1] = state
        pre = self.x @ self.first_t
        active = pre > 0.0
        flipped = np.flatnonzero(active != self.mapped)
        if len(flipped) <= self.max_flips:
            if len(flipped):
                self._move(flipped, active)
            h = self.x.astype(np.float64) @ self.m_t
            h += self.b1
            np.maximum(h, 0.0, out=h)
            h = h.astype(np.float32)
        else:
            self.dense_calls += 1
            np.maximum(pre, 0.0, out=pre)
            h = pre @ self.w1t
            h += self.b1_32
            np.maximum(h, 0.0, out=h)
            self._move(flipped[: self.max_flips], active)
        for i, (w, b) in enumerate(self.rest):
            h = h @ w + b
            if i < len(self.rest) - 1:
                np.maximum(h, 0.0, out=h)
        return h


PATHS: dict[str, Callable[[PolicyWeights], InferencePath]] = {
    "numpy": NumpyPath,
    "torch": TorchPath,
    "numpy-incremental": IncrementalPath,
    "c": CPath,
}


def time_path(path: InferencePath, states: np.ndarray, repeats: int = 1, warmup: int = 50) -> np.ndarray:
    """Microseconds per call over ``states`` in order (a control loop's sequence), ``repeats`` times."""
    for state in states[:warmup]:
        path(state)
    times = np.empty(repeats * len(states))
    clock = time.perf_counter
    k = 0
    for _ in range(repeats):
        for state in states:
            t0 = clock()
            path(state)
            times[k] = clock() - t0
            k += 1
    return times * 1e6


def control_cost_us(times: np.ndarray) -> float:
    """What a path costs a control loop: the mean of its times per call, the slowest 1 % left out (a preempted
    call is the machine's, not the path's). The mean, not the median: the incremental path's catching-up
    calls are its cost on a loop whose units flip often."""
    times = np.sort(np.asarray(times, float))
    return float(times[: max(1, int(len(times) * 0.99))].mean())


def fastest(policy: PolicyWeights, states: np.ndarray, candidates: tuple[str, ...] = AUTO) -> InferencePath:
    """The candidate with the lowest :func:`control_cost_us` on ``states``."""
    best, best_us = None, np.inf
    for name in candidates:
        try:
            path = PATHS[name](policy)
        except Unavailable as exc:
            log.info("actor/control_us %s: unavailable (%s)", name, exc)
            continue
        us = control_cost_us(time_path(path, states))
        log.info("actor/control_us %s: mean %.1f", name, us)
        if us < best_us:
            best, best_us = path, us
    return best


class NetworkController(Controller):
    """The trained policy as a controller: state estimate in, network commands out."""

    name = "nn"

    def __init__(self, policy: PolicyWeights, *, layout: Layout | None = None, inference: str = "auto",
                 probe_states: np.ndarray | None = None):
        self.policy = policy
        name, trained_on = policy.architecture.features, policy.meta.trained_on
        if layout is not None and name != "estimate" and not board_free(name) and layout.name not in trained_on:
            raise ValueError(f"nn: the network's {name!r} inputs hold the absolute coordinates of board {policy.meta.board!r}"
                             f"; it cannot drive board {layout.name!r} (a board-free model, "
                             "--features relative, can)")
        self.features = Features(layout, name, board=policy.meta.board)
        self.inputs = compiled_inputs(self.features)
        """The network's inputs for one state and its waypoint: ``features.one``, compiled where it can be."""
        limit_blas_threads(1)
        if inference == "auto":
            if probe_states is not None:
                probe = probe_states
            elif layout is not None or self.features.name != "estimate":
                board = layout if layout is not None else self.features.geometry.layout
                probe = control_loop_inputs(self.features, board, 400)
            else:
                probe = _probe_states(policy, 300)
            self.path = fastest(policy, probe)
        elif inference in PATHS:
            self.path = PATHS[inference](policy)
        else:
            raise ValueError(f"nn: unknown inference path {inference!r}; choose auto or one of {sorted(PATHS)}")

    def reset(self, seed: int) -> None:
        reset = getattr(self.path, "reset", None)
        if reset is not None:
            reset()

    def act(self, state: np.ndarray, context: StepContext) -> np.ndarray:
        return self.path(self.inputs(state, context.waypoint)).astype(np.float64)

    def rehearsal(self, state: np.ndarray, context: StepContext) -> Callable[[], object]:
        return functools.partial(self._rehearse, state, context.waypoint)

    def _rehearse(self, state: np.ndarray, waypoint: int) -> None:
        x = self.inputs(state, waypoint)
        if not getattr(self.path, "keeps_state", True):  # the incremental map would round its next answer anew
            self.path(x)

    def act_batch(self, states: np.ndarray, waypoints: np.ndarray, step: int) -> np.ndarray:
        return forward_batch(self.policy, self.features.batch(states, waypoints)).astype(np.float64)

    def describe(self) -> dict:
        return {"inference": self.path.name, "policy_version": self.policy.meta.policy_version,
                "features": self.features.name, "inputs": "c" if isinstance(self.inputs, CompiledPathInputs) else "python"}


def control_loop_inputs(features: Features, layout: Layout, n: int, *, speed: float = 0.15,
                        dt: float = 1.0 / 55.0) -> np.ndarray:
    """(n, dim) the network's inputs along a control loop on ``layout``: a ball rolling along the path at
    ``speed`` (m/s) from its start, weaving 3 mm across it, its tilts swinging within 2 degrees, one
    estimate every ``dt``. Its inputs change as a real run's do, the path inputs' nearest holes switching
    included, so the inference paths are timed on what they will see."""
    geometry = BoardGeometry(layout)
    t = np.arange(n) * dt
    arc = np.minimum(t * speed, geometry.length)
    pos = geometry.point_at(arc) + 0.003 * np.sin(2 * np.pi * 0.7 * t)[:, None]
    vel = np.gradient(pos, dt, axis=0)
    tilt = np.radians(2.0) * np.stack([np.sin(2 * np.pi * 0.9 * t), np.cos(2 * np.pi * 1.1 * t)], axis=1)
    states = np.concatenate([pos, vel, tilt], axis=1).astype(np.float32)
    waypoints = np.clip(np.searchsorted(layout.cumulative_length, arc, side="right") - 1, 0, len(layout.waypoints) - 1)
    return np.ascontiguousarray(features.batch(states, waypoints))


def _probe_states(policy: PolicyWeights, n: int) -> np.ndarray:
    """A smooth random walk through the training distribution, like the states of a control loop."""
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(0.0, 0.05, (n, len(policy.mean))), axis=0)
    return (policy.mean + policy.std * np.clip(walk, -2, 2)).astype(np.float32)
