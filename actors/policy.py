"""The network policy in the actor: batch-size-1 inference as fast as the hardware allows.

The model file (``common/modelfile.py``) is read without torch. The input
normalisation is folded into the first layer once, at load time, so a control
is only matrix-vector products. Three float32 evaluators compute the same
function (within 1e-5 of the trained torch model):

* ``numpy``: dense matrix-vector products into preallocated buffers;
* ``torch``: the same with ``torch.addmv`` under ``inference_mode``;
* ``numpy-incremental``: uses that a ReLU network is piecewise linear: while
  the first layer's active units stay the same, the second layer is an affine
  map of the 6-d state, updated from the few units that flip between
  consecutive controls (see :class:`IncrementalEvaluator`).

:func:`fastest` times them on the states at hand and keeps the quickest.
"""
from __future__ import annotations

import logging
import time
from typing import Callable, Protocol

import numpy as np

from common.roles import Controller, StepContext
from actors.threads import limit_blas_threads
from common.features import Features
from common.layout import Layout
from common.modelfile import PolicyWeights

log = logging.getLogger(__name__)

EXACT = ("numpy", "torch", "numpy-incremental")
"""Evaluators that agree with the trained float32 model within 1e-5."""


class Evaluator(Protocol):
    name: str

    def __call__(self, state: np.ndarray) -> np.ndarray:
        """(2,) commands for one (6,) state."""


def folded_layers(policy: PolicyWeights) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W (out, in), b) float32 per layer, with ``(s - mean) / std`` folded into the first.

    Only the first layer changes (folded in float64); the others are the stored
    float32 arrays themselves, so a new network is ready in a few milliseconds.
    """
    w0 = np.asarray(policy.weights[0], np.float64) / np.asarray(policy.std, np.float64)
    b0 = np.asarray(policy.biases[0], np.float64) - w0 @ np.asarray(policy.mean, np.float64)
    first = (np.ascontiguousarray(w0, np.float32), np.ascontiguousarray(b0, np.float32))
    rest = [(np.ascontiguousarray(w, np.float32), np.ascontiguousarray(b, np.float32))
            for w, b in zip(policy.weights[1:], policy.biases[1:])]
    return [first, *rest]


def forward_batch(policy: PolicyWeights, states: np.ndarray) -> np.ndarray:
    """(n, 2) float32 commands for (n, 6) states, in plain numpy (for vectorised rigs)."""
    h = (np.asarray(states, np.float32) - policy.mean) / policy.std
    last = len(policy.weights) - 1
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases)):
        h = h @ w.T + b
        if i < last:
            np.maximum(h, 0.0, out=h)
    return h


class NumpyEvaluator:
    """Dense float32 numpy, weights stored (in, out) so each product streams rows."""

    name = "numpy"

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


class TorchEvaluator:
    """Dense float32 ``torch.addmv`` into preallocated tensors, under ``inference_mode``."""

    name = "torch"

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


class IncrementalEvaluator:
    """float32 weights, evaluated through the network's piecewise-linear structure.

    While the set ``P`` of active first-layer units stays the same, the second
    layer's pre-activation is an affine function of the 6-d input::

        z = W1 relu(A x + c) + b1 = (W1 D_P [A | c]) [x; 1] + b1 = M_P [x; 1] + b1

    ``M_P`` is (hidden, 7), so a control reads 57 KB instead of the 4 MB of
    ``W1``. Between consecutive controls only the units whose sign flipped
    change ``M_P``: it is updated by their columns of ``W1`` alone (accumulated
    in float64), and rebuilt from scratch after a large jump (an episode
    reset) or every ``refresh_every`` controls, so rounding cannot drift. It computes the same
    function as the dense path; its cost grows with the number of flips, so
    it is fastest on the smooth state sequence of a control loop and about
    as slow as the dense path on unrelated states.
    """

    name = "numpy-incremental"

    def __init__(self, policy: PolicyWeights, *, rebuild_flips: int = 320, refresh_every: int = 1024):
        layers = folded_layers(policy)
        if len(layers) < 3:
            raise ValueError("numpy-incremental needs at least two hidden layers; use the numpy path")
        a, c = layers[0]
        self.first = np.ascontiguousarray(np.concatenate([a, c[:, None]], axis=1), np.float32)  # (h, 7): [A | c]
        self.first_t = np.ascontiguousarray(self.first.T)  # (7, h) for the sign test
        self.w1t = np.ascontiguousarray(layers[1][0].T)  # (in, out): a unit's outgoing weights are a row
        self.b1 = layers[1][1].astype(np.float64)
        self.rest = [(np.ascontiguousarray(w.T), b) for w, b in layers[2:]]
        self.rebuild_flips, self.refresh_every = rebuild_flips, refresh_every
        self.x = np.ones(policy.architecture.inputs + 1, np.float32)  # [x; 1]
        self.active = np.zeros(len(c), bool)
        self.m_t = np.zeros((self.first.shape[1], self.w1t.shape[1]))  # M_P^T, (7, out), float64
        self.m_t32 = np.zeros(self.m_t.shape, np.float32)
        self.since_rebuild = refresh_every  # build on the first call
        self.rebuilds = 0
        """Calls that rebuilt ``M_P`` from scratch (a jump, a refresh or a reset)."""

    def reset(self) -> None:
        """Rebuild ``M_P`` at the next call (e.g. at an episode start)."""
        self.since_rebuild = self.refresh_every

    def __call__(self, state: np.ndarray) -> np.ndarray:
        self.x[:-1] = state
        active = (self.x @ self.first_t) > 0.0
        flipped = np.flatnonzero(active != self.active)
        if len(flipped) > self.rebuild_flips or self.since_rebuild >= self.refresh_every:
            np.matmul(self.first_t * active, self.w1t, out=self.m_t32)
            self.m_t[:] = self.m_t32
            self.since_rebuild = 0
            self.rebuilds += 1
        elif len(flipped):
            signed = self.first[flipped]
            signed[~active[flipped]] *= -1.0
            self.m_t += signed.T @ self.w1t[flipped]
        self.active = active
        self.since_rebuild += 1
        h = self.x.astype(np.float64) @ self.m_t
        h += self.b1
        np.maximum(h, 0.0, out=h)
        h = h.astype(np.float32)
        for i, (w, b) in enumerate(self.rest):
            h = h @ w + b
            if i < len(self.rest) - 1:
                np.maximum(h, 0.0, out=h)
        return h


EVALUATORS: dict[str, Callable[[PolicyWeights], Evaluator]] = {
    "numpy": NumpyEvaluator,
    "torch": TorchEvaluator,
    "numpy-incremental": IncrementalEvaluator,
}


def time_evaluator(evaluator: Evaluator, states: np.ndarray, repeats: int = 1, warmup: int = 50) -> np.ndarray:
    """Microseconds per call over ``states`` in order (a control loop's sequence), ``repeats`` times."""
    for state in states[:warmup]:
        evaluator(state)
    times = np.empty(repeats * len(states))
    clock = time.perf_counter
    k = 0
    for _ in range(repeats):
        for state in states:
            t0 = clock()
            evaluator(state)
            times[k] = clock() - t0
            k += 1
    return times * 1e6


def fastest(policy: PolicyWeights, states: np.ndarray, candidates: tuple[str, ...] = EXACT) -> Evaluator:
    """The candidate with the lowest median time per control on ``states``."""
    best, best_us = None, np.inf
    for name in candidates:
        evaluator = EVALUATORS[name](policy)
        us = float(np.median(time_evaluator(evaluator, states)))
        log.info("actor/control_us %s: median %.1f", name, us)
        if us < best_us:
            best, best_us = evaluator, us
    return best


class NetworkController(Controller):
    """The trained policy as a controller: state estimate in, network commands out."""

    name = "nn"

    def __init__(self, policy: PolicyWeights, *, layout: Layout | None = None, inference: str = "auto",
                 probe_states: np.ndarray | None = None):
        self.policy = policy
        self.features = Features(layout, policy.architecture.features, board=policy.meta.board)
        limit_blas_threads(1)
        if inference == "auto":
            probe = probe_states if probe_states is not None else _probe_states(policy, 300)
            self.evaluator = fastest(policy, probe)
        elif inference in EVALUATORS:
            self.evaluator = EVALUATORS[inference](policy)
        else:
            raise ValueError(f"nn: unknown inference path {inference!r}; choose auto or one of {sorted(EVALUATORS)}")

    def reset(self, seed: int) -> None:
        reset = getattr(self.evaluator, "reset", None)
        if reset is not None:
            reset()

    def act(self, state: np.ndarray, context: StepContext) -> np.ndarray:
        return self.evaluator(self.features.one(state, context.waypoint)).astype(np.float64)

    def act_batch(self, states: np.ndarray, waypoints: np.ndarray, step: int) -> np.ndarray:
        return forward_batch(self.policy, self.features.batch(states, waypoints)).astype(np.float64)

    def describe(self) -> dict:
        return {"inference": self.evaluator.name, "policy_version": self.policy.meta.policy_version,
                "features": self.features.name}


def _probe_states(policy: PolicyWeights, n: int) -> np.ndarray:
    """A smooth random walk through the training distribution, like the states of a control loop."""
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(0.0, 0.05, (n, len(policy.mean))), axis=0)
    return (policy.mean + policy.std * np.clip(walk, -2, 2)).astype(np.float32)
