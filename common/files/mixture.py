"""Mixture-of-experts policy files: several networks and the region map that picks between them.

A mixture file is a safetensors file like a model file (it loads without
running code): each expert's tensors under ``expert<i>.`` (``expert0.layer0.weight``,
``expert0.norm.mean``, ...), and one JSON document with format name and
version, the board, the region map (each region naming its expert by index),
each expert's architecture and metadata, and a SHA-256 of all tensors.
A corrupted, truncated or mismatched file is refused with the reason.

:func:`load_policy` reads either kind, so every command that takes a model
takes a mixture too.
"""
from __future__ import annotations

import json
import struct
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from common import frames
from common.files import modelfile, regions
from common.files.modelfile import Architecture, ModelFileError, ModelMeta, PolicyWeights
from common.files.regions import RegionMap

FORMAT = "labyrinth-mixture"
FORMAT_VERSION = 1
_KEY = "labyrinth"


@dataclass(frozen=True)
class MixtureWeights:
    """Experts and the map of where each drives."""

    board: str
    map: RegionMap
    experts: tuple[PolicyWeights, ...]
    expert_of_region: tuple[int, ...]
    """Index into ``experts`` of each region of ``map``."""

    def expert(self, region: int) -> PolicyWeights:
        return self.experts[self.expert_of_region[region]]


def build(region_map: RegionMap, base: Path | None = None) -> MixtureWeights:
    """Load the model each region names (relative to ``base``), checked for the map's board; one copy each."""
    experts: list[PolicyWeights] = []
    index: dict[str, int] = {}
    mapping = []
    for r in region_map.regions:
        path = Path(r.model)
        if base is not None and not path.is_absolute():
            path = base / path
        key = str(path.resolve())
        if key not in index:
            try:
                experts.append(modelfile.load(path, board=region_map.board))
            except ModelFileError as exc:
                raise regions.RegionError(f"region {r.name!r}: {exc}") from None
            index[key] = len(experts) - 1
        mapping.append(index[key])
    return MixtureWeights(region_map.board, region_map, tuple(experts), tuple(mapping))


def dumps(mixture: MixtureWeights) -> bytes:
    tensors = {}
    for i, expert in enumerate(mixture.experts):
        for name, value in expert.tensors().items():
            tensors[f"expert{i}.{name}"] = np.ascontiguousarray(value, dtype=np.float32)
    raw_map = mixture.map.to_dict()
    for region, expert in zip(raw_map["regions"], mixture.expert_of_region):
        region["expert"] = expert
    header = {
        "format": FORMAT, "version": FORMAT_VERSION, "board": mixture.board, "waypoints": mixture.map.waypoints,
        "map": raw_map,
        "experts": [{"architecture": asdict(e.architecture), "meta": asdict(e.meta)} for e in mixture.experts],
        "sha256": modelfile.digest(tensors),
    }
    return st_save(tensors, metadata={_KEY: json.dumps(header)})


def save(path: str | Path, mixture: MixtureWeights) -> Path:
    return frames.atomic_write(path, dumps(mixture))


def header_format(data: bytes) -> str | None:
    """The ``format`` a model or mixture file declares (None if unreadable)."""
    try:
        (size,) = struct.unpack_from("<Q", data)
        return json.loads(json.loads(data[8 : 8 + size])["__metadata__"][_KEY]).get("format")
    except Exception:  # noqa: BLE001 - any failure: not one of ours
        return None


def loads(data: bytes, *, source: str = "<bytes>", board: str | None = None) -> MixtureWeights:
    where = f"mixture {source}"
    if header_format(data) != FORMAT:
        raise ModelFileError(f"{where}: not a {FORMAT} file")
    (size,) = struct.unpack_from("<Q", data)
    header = json.loads(json.loads(data[8 : 8 + size])["__metadata__"][_KEY])
    if header.get("version") != FORMAT_VERSION:
        raise ModelFileError(f"{where}: format version {header.get('version')}, this build reads {FORMAT_VERSION}; rebuild it with `labyrinth moe`")
    if board is not None and header.get("board") != board:
        raise ModelFileError(f"{where}: made for board {header.get('board')!r}, not {board!r}; pass the matching --layout")
    try:
        tensors = st_load(data)
    except SafetensorError as exc:
        raise ModelFileError(f"{where}: corrupt or truncated tensor data ({exc})") from None
    if modelfile.digest(tensors) != header.get("sha256"):
        raise ModelFileError(f"{where}: tensor bytes do not match the stored checksum; the file is corrupt")
    experts = []
    try:
        for i, spec in enumerate(header["experts"]):
            arch = Architecture.from_dict(spec["architecture"])
            n = len(arch.layer_shapes)
            t = lambda name: tensors[f"expert{i}.{name}"]  # noqa: E731
            experts.append(PolicyWeights(
                architecture=arch, weights=tuple(t(f"layer{j}.weight") for j in range(n)),
                biases=tuple(t(f"layer{j}.bias") for j in range(n)), mean=t("norm.mean"), std=t("norm.std"),
                meta=ModelMeta(**spec["meta"])))
        region_map = regions.from_dict(header["map"], board=header["board"], waypoints=int(header["waypoints"]), origin=where)
        mapping = tuple(int(r["expert"]) for r in sorted(header["map"]["regions"], key=lambda r: r["waypoints"][0]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{where}: malformed experts or region map ({exc})") from None
    if any(not 0 <= e < len(experts) for e in mapping):
        raise ModelFileError(f"{where}: a region names an expert that is not in the file")
    return MixtureWeights(header["board"], region_map, tuple(experts), mapping)


def load_policy(path: str | Path, *, board: str | None = None) -> PolicyWeights | MixtureWeights:
    """A model file or a mixture file, whichever ``path`` is, checked for ``board``."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelFileError(f"model {path}: no such file; train one with `labyrinth train` or build one with `labyrinth moe`") from None
    if header_format(data) == FORMAT:
        return loads(data, source=str(path), board=board)
    return modelfile.loads(data, source=str(path), board=board)

