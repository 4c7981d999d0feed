"""Policy model files: weights, input normalisation, architecture and metadata.

A model file is a safetensors file (it loads without executing code). Its
tensors are ``layer<i>.weight`` (out, in), ``layer<i>.bias`` and
``norm.mean`` / ``norm.std`` (the training data's state statistics). Its
safetensors metadata holds one JSON document under ``labyrinth``: format name
and version, the architecture, the training metadata (board, dataset size,
policy version, creation time, training config) and a SHA-256 of the tensor
bytes, so that a corrupted file is refused rather than silently run.

Both the learner (which writes) and the actor (which reads, without torch)
use this module.
"""
from __future__ import annotations

import hashlib
import json
import struct
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from common import features, frames

FORMAT = "labyrinth-policy"
FORMAT_VERSION = 1
_KEY = "labyrinth"


class ModelFileError(ValueError):
    """A model file that is missing, corrupt, truncated or does not match what was asked for."""


@dataclass(frozen=True)
class Architecture:
    """Shape of the policy network: an MLP with ReLU between layers."""

    inputs: int = 6
    """State dimensions fed in (x, y, vx, vy, alpha, beta)."""
    hidden: tuple[int, ...] = (1024, 1024)
    """Units of each hidden layer."""
    outputs: int = 2
    """Commands out (u_alpha, u_beta)."""
    activation: str = "relu"
    """Nonlinearity after every hidden layer."""
    features: str = "estimate"
    """Which inputs (common/features.py): ``estimate``, the 6-d estimate; ``path``, with the path ahead
    and the nearest holes relative to the ball; ``relative``, those without the absolute x, y, which name
    no board; ``relative-walls``, with the nearest walls too; ``relative-dense``, with a denser path and four
    holes; and ``relative-rays``, those and the free distance to the walls in eight directions (a file without
    the field is ``estimate``)."""

    def __post_init__(self) -> None:
        want = features.dim(self.features)
        if self.inputs != want:
            raise ValueError(f"architecture: the {self.features!r} input set has {want} inputs, not {self.inputs}")

    @classmethod
    def from_dict(cls, raw: dict) -> "Architecture":
        """The architecture as a file's header stores it (raises KeyError, TypeError or ValueError if malformed)."""
        return cls(inputs=int(raw["inputs"]), hidden=tuple(int(h) for h in raw["hidden"]),
                   outputs=int(raw["outputs"]), activation=str(raw["activation"]),
                   features=str(raw.get("features", features.ESTIMATE)))

    @property
    def layer_shapes(self) -> list[tuple[int, int]]:
        """(out, in) of each linear layer."""
        sizes = [self.inputs, *self.hidden, self.outputs]
        return [(o, i) for i, o in zip(sizes[:-1], sizes[1:])]


@dataclass(frozen=True)
class ModelMeta:
    """Where a model came from."""

    board: str
    """Name of the board the training data was collected on (the boards joined by ``+`` for several)."""
    dataset_size: int
    """Labelled samples the model was trained on (training split plus validation)."""
    policy_version: int = 0
    """Version number of this policy (the online pipeline counts increments)."""
    created: float = field(default_factory=time.time)
    """Unix time the model was written."""
    training: dict = field(default_factory=dict)
    """The training config and results (losses, epochs), as plain JSON."""
    boards: tuple[str, ...] = ()
    """Every board the training data came from, where there were several (empty: ``board`` alone)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "boards", tuple(str(b) for b in self.boards))

    @property
    def trained_on(self) -> tuple[str, ...]:
        """The boards of the training data."""
        return self.boards or (self.board,)


@dataclass(frozen=True)
class PolicyWeights:
    """A policy network as numpy float32 arrays, framework-free."""

    architecture: Architecture
    weights: tuple[np.ndarray, ...]
    """Per layer, (out, in) float32."""
    biases: tuple[np.ndarray, ...]
    """Per layer, (out,) float32."""
    mean: np.ndarray
    """(inputs,) state mean subtracted before the first layer."""
    std: np.ndarray
    """(inputs,) state scale divided out before the first layer."""
    meta: ModelMeta

    def __post_init__(self) -> None:
        _check_shapes(self.architecture, self.tensors(), "weights")

    def tensors(self) -> dict[str, np.ndarray]:
        named = {"norm.mean": self.mean, "norm.std": self.std}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            named[f"layer{i}.weight"] = w
            named[f"layer{i}.bias"] = b
        return named


def dumps(policy: PolicyWeights) -> bytes:
    """The model file's bytes for ``policy`` (what :func:`save` writes and the learner publishes)."""
    tensors = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in policy.tensors().items()}
    header = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "architecture": asdict(policy.architecture),
        "meta": asdict(policy.meta),
        "sha256": digest(tensors),
    }
    return st_save(tensors, metadata={_KEY: json.dumps(header)})


def save(path: str | Path, policy: PolicyWeights) -> Path:
    """Write ``policy`` to ``path`` atomically (a reader never sees half a file)."""
    return frames.atomic_write(path, dumps(policy))


def load(path: str | Path, *, board: str | None = None, architecture: Architecture | None = None) -> PolicyWeights:
    """Read and verify a model file; refuse it with a reason if it is not what was asked for.

    ``board`` is the board the model is to drive: a model on board-bound inputs (``estimate``, ``path``) is
    refused on any board but its own; a board-free one (``relative``) drives any, its inputs computed from the
    board it drives."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelFileError(f"model {path}: no such file; train one with `labyrinth train --out {path}`") from None
    return loads(data, source=str(path), board=board, architecture=architecture)


def loads(data: bytes, *, source: str = "<bytes>", board: str | None = None,
          architecture: Architecture | None = None) -> PolicyWeights:
    """:func:`load` from the file's bytes (``source`` names them in errors)."""
    path = source
    header = _read_header(path, data)
    try:
        tensors = st_load(data)
    except SafetensorError as exc:
        raise ModelFileError(f"model {path}: corrupt or truncated tensor data ({exc})") from None
    if digest(tensors) != header.get("sha256"):
        raise ModelFileError(f"model {path}: tensor bytes do not match the stored checksum; the file is corrupt")
    try:
        arch = Architecture.from_dict(header["architecture"])
        meta = ModelMeta(**header["meta"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"model {path}: malformed architecture or metadata ({exc})") from None
    if arch.activation != "relu":
        raise ModelFileError(f"model {path}: activation {arch.activation!r} is not supported (only relu)")
    if architecture is not None and arch != architecture:
        raise ModelFileError(f"model {path}: architecture {arch} does not match the expected {architecture}")
    if board is not None and board not in meta.trained_on and not features.board_free(arch.features):
        raise ModelFileError(
            f"model {path}: trained on board {meta.board!r}, not {board!r}, and its {arch.features!r} inputs hold "
            f"that board's absolute coordinates, so it drives that board only; pass --layout {meta.board}, or "
            f"train a board-free model (`labyrinth train --features {features.RELATIVE}`) to drive any board"
        )
    _check_shapes(arch, tensors, f"model {path}")
    n = len(arch.layer_shapes)
    return PolicyWeights(
        architecture=arch,
        weights=tuple(tensors[f"layer{i}.weight"] for i in range(n)),
        biases=tuple(tensors[f"layer{i}.bias"] for i in range(n)),
        mean=tensors["norm.mean"],
        std=tensors["norm.std"],
        meta=meta,
    )


def _read_header(path, data: bytes) -> dict:
    if len(data) < 8:
        raise ModelFileError(f"model {path}: truncated ({len(data)} bytes); not a model file")
    (size,) = struct.unpack_from("<Q", data)
    if size > len(data) - 8:
        raise ModelFileError(f"model {path}: truncated (header says {size} bytes, file has {len(data) - 8} after it)")
    try:
        raw = json.loads(data[8 : 8 + size])
        header = json.loads(raw["__metadata__"][_KEY])
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError):
        raise ModelFileError(f"model {path}: not a {FORMAT} file (no readable '{_KEY}' metadata)") from None
    if header.get("format") != FORMAT:
        raise ModelFileError(f"model {path}: format {header.get('format')!r}, expected {FORMAT!r}")
    if header.get("version") != FORMAT_VERSION:
        raise ModelFileError(
            f"model {path}: format version {header.get('version')}, this build reads version {FORMAT_VERSION}; retrain or upgrade"
        )
    return header


def _check_shapes(arch: Architecture, tensors: dict[str, np.ndarray], where: str) -> None:
    expected = {"norm.mean": (arch.inputs,), "norm.std": (arch.inputs,)}
    for i, (o, n_in) in enumerate(arch.layer_shapes):
        expected[f"layer{i}.weight"] = (o, n_in)
        expected[f"layer{i}.bias"] = (o,)
    if set(tensors) != set(expected):
        raise ModelFileError(f"{where}: tensors {sorted(tensors)} do not match the architecture's {sorted(expected)}")
    for name, shape in expected.items():
        if tuple(tensors[name].shape) != shape:
            raise ModelFileError(f"{where}: {name} has shape {tuple(tensors[name].shape)}, the architecture needs {shape}")
    if not np.all(np.asarray(tensors["norm.std"]) > 0):
        raise ModelFileError(f"{where}: norm.std must be positive")
    if not all(np.all(np.isfinite(t)) for t in tensors.values()):
        raise ModelFileError(f"{where}: tensors hold non-finite numbers; the training diverged, retrain it")


def random_policy(architecture: Architecture, mean: np.ndarray, std: np.ndarray, meta: ModelMeta,
                  rng: np.random.Generator) -> PolicyWeights:
    """An untrained network: PyTorch's default uniform(+-1/sqrt(fan_in)) initialisation, drawn from ``rng``."""
    weights, biases = [], []
    for n_out, n_in in architecture.layer_shapes:
        bound = 1.0 / np.sqrt(n_in)
        weights.append(rng.uniform(-bound, bound, (n_out, n_in)).astype(np.float32))
        biases.append(rng.uniform(-bound, bound, n_out).astype(np.float32))
    return PolicyWeights(architecture=architecture, weights=tuple(weights), biases=tuple(biases),
                         mean=np.asarray(mean, np.float32), std=np.asarray(std, np.float32), meta=meta)


def digest(tensors: dict[str, np.ndarray]) -> str:
    """SHA-256 over the tensors' names and float32 bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        h.update(name.encode())
        h.update(np.ascontiguousarray(tensors[name], dtype=np.float32).tobytes())
    return h.hexdigest()
