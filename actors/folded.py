"""The network's layers with its input normalisation folded into the first, for every inference path.

``(s - mean) / std`` then ``W0 @ . + b0`` is one affine map, ``(W0 / std) @ s + (b0 - (W0 / std) @ mean)``, so a
control needs only matrix-vector products. The numpy, torch and compiled C paths (:mod:`actors.policy`,
:mod:`actors.native_policy`) all start from it.
"""
from __future__ import annotations

import numpy as np

from common.files.modelfile import PolicyWeights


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
