"""The policy network in torch: normalise the state, an MLP with ReLU, two commands out."""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from common.files.modelfile import Architecture, ModelMeta, PolicyWeights


class PolicyNet(nn.Module):
    """``u = MLP((s - mean) / std)``; the statistics are buffers, saved with the weights."""

    def __init__(self, architecture: Architecture, mean: np.ndarray, std: np.ndarray):
        super().__init__()
        self.architecture = architecture
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean, np.float32)))
        self.register_buffer("std", torch.as_tensor(np.asarray(std, np.float32)))
        layers: list[nn.Module] = []
        for i, (n_out, n_in) in enumerate(architecture.layer_shapes):
            if i:
                layers.append(nn.ReLU())
            layers.append(nn.Linear(n_in, n_out))
        self.layers = nn.Sequential(*layers)

    @property
    def linears(self) -> list[nn.Linear]:
        return [m for m in self.layers if isinstance(m, nn.Linear)]

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        return self.layers((states - self.mean) / self.std)

    def initialize(self, generator: torch.Generator) -> "PolicyNet":
        """PyTorch's default uniform(+-1/sqrt(fan_in)) initialisation, drawn from ``generator``."""
        with torch.no_grad():
            for layer in self.linears:
                bound = 1.0 / math.sqrt(layer.in_features)
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.uniform_(-bound, bound, generator=generator)
        return self

    @classmethod
    def from_weights(cls, policy: PolicyWeights) -> "PolicyNet":
        net = cls(policy.architecture, policy.mean, policy.std)
        with torch.no_grad():
            for layer, w, b in zip(net.linears, policy.weights, policy.biases):
                layer.weight.copy_(torch.as_tensor(np.asarray(w)))
                layer.bias.copy_(torch.as_tensor(np.asarray(b)))
        return net

    def to_weights(self, meta: ModelMeta) -> PolicyWeights:
        as_np = lambda t: t.detach().to("cpu", torch.float32).numpy().copy()  # noqa: E731
        return PolicyWeights(
            architecture=self.architecture,
            weights=tuple(as_np(m.weight) for m in self.linears),
            biases=tuple(as_np(m.bias) for m in self.linears),
            mean=as_np(self.mean),
            std=as_np(self.std),
            meta=meta,
        )


def state_statistics(states: np.ndarray, std_floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and standard deviation (floored) of the training states."""
    states = np.asarray(states, np.float64)
    return states.mean(axis=0).astype(np.float32), np.maximum(states.std(axis=0), std_floor).astype(np.float32)


def renormalised(policy: PolicyWeights, mean: np.ndarray, std: np.ndarray) -> PolicyWeights:
    """The same function with input statistics ``mean``/``std``: the first layer refolded.

    ``W (s - m) / sd + b == W' (s - m') / sd' + b'`` for every ``s`` with
    ``W' = W diag(sd' / sd)`` and ``b' = b - W (m - m') / sd``, so a network
    fine-tuned on a growing dataset can follow that dataset's statistics
    without forgetting what it computes.
    """
    m0, s0 = np.asarray(policy.mean, np.float64), np.asarray(policy.std, np.float64)
    m1, s1 = np.asarray(mean, np.float64), np.asarray(std, np.float64)
    w = np.asarray(policy.weights[0], np.float64)
    first_w = (w * (s1 / s0)).astype(np.float32)
    first_b = (np.asarray(policy.biases[0], np.float64) - w @ ((m0 - m1) / s0)).astype(np.float32)
    return PolicyWeights(architecture=policy.architecture, weights=(first_w, *policy.weights[1:]),
                         biases=(first_b, *policy.biases[1:]), mean=m1.astype(np.float32), std=s1.astype(np.float32),
                         meta=policy.meta)
