"""Small policies for the inference tests, and the trained torch model's answer to compare them with."""
import numpy as np
import torch

from common.files.modelfile import Architecture, ModelMeta, PolicyWeights
from learner.network import PolicyNet

MEAN = np.array([0.02, -0.01, 0.0, 0.0, 0.0, 0.0], np.float32)
STD = np.array([0.06, 0.05, 0.03, 0.03, 0.02, 0.02], np.float32)


def untrained_policy(seed: int) -> PolicyWeights:
    """The default 2x1024 network, randomly initialised, with the test board's state statistics."""
    net = PolicyNet(Architecture(), MEAN, STD).initialize(torch.Generator().manual_seed(seed))
    return net.to_weights(ModelMeta(board="test", dataset_size=0))


def torch_reference(policy: PolicyWeights, states: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return PolicyNet.from_weights(policy)(torch.from_numpy(states)).numpy()
