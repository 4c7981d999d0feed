import json

import numpy as np
import pytest
from safetensors.numpy import save as st_save

from common.files import modelfile
from common.files.modelfile import Architecture, ModelFileError, ModelMeta, PolicyWeights

SMALL = Architecture(hidden=(8, 8))


def _policy(arch: Architecture = SMALL, board: str = "test") -> PolicyWeights:
    rng = np.random.default_rng(0)
    shapes = arch.layer_shapes
    return PolicyWeights(
        architecture=arch,
        weights=tuple(rng.normal(size=s).astype(np.float32) for s in shapes),
        biases=tuple(rng.normal(size=s[0]).astype(np.float32) for s in shapes),
        mean=rng.normal(size=arch.inputs).astype(np.float32),
        std=rng.uniform(0.1, 1.0, arch.inputs).astype(np.float32),
        meta=ModelMeta(board=board, dataset_size=123, policy_version=4, training={"epochs": 3}),
    )


def test_round_trip(tmp_path):
    p = _policy()
    path = modelfile.save(tmp_path / "m.safetensors", p)
    back = modelfile.load(path, board="test", architecture=SMALL)
    assert back.architecture == p.architecture and back.meta == p.meta
    for a, b in zip(p.tensors().values(), back.tensors().values()):
        np.testing.assert_array_equal(a, b)


def test_truncated_file_is_refused(tmp_path):
    path = modelfile.save(tmp_path / "m.safetensors", _policy())
    data = path.read_bytes()
    for cut in (4, 100, len(data) - 10):
        path.write_bytes(data[:cut])
        with pytest.raises(ModelFileError, match="truncated|corrupt"):
            modelfile.load(path)


def test_corrupted_weights_are_refused(tmp_path):
    path = modelfile.save(tmp_path / "m.safetensors", _policy())
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF  # one byte of the last tensor
    path.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="checksum"):
        modelfile.load(path)


def test_mismatches_are_refused(tmp_path):
    path = modelfile.save(tmp_path / "m.safetensors", _policy())
    with pytest.raises(ModelFileError, match="trained on board 'test', not 'brio'"):
        modelfile.load(path, board="brio")
    with pytest.raises(ModelFileError, match="does not match the expected"):
        modelfile.load(path, architecture=Architecture())
    with pytest.raises(ModelFileError, match="no such file"):
        modelfile.load(tmp_path / "missing.safetensors")


def test_foreign_or_inconsistent_files_are_refused(tmp_path):
    path = tmp_path / "other.safetensors"
    path.write_bytes(st_save({"w": np.zeros(3, np.float32)}))
    with pytest.raises(ModelFileError, match="not a labyrinth-policy file"):
        modelfile.load(path)
    # a header that claims the small architecture over tensors of another shape
    p = _policy()
    tensors = dict(p.tensors(), **{"layer1.weight": np.zeros((8, 9), np.float32)})
    header = {"format": modelfile.FORMAT, "version": modelfile.FORMAT_VERSION,
              "architecture": {"inputs": 6, "hidden": [8, 8], "outputs": 2, "activation": "relu"},
              "meta": {"board": "test", "dataset_size": 1}, "sha256": modelfile.digest(tensors)}
    path.write_bytes(st_save(tensors, metadata={"labyrinth": json.dumps(header)}))
    with pytest.raises(ModelFileError, match="layer1.weight has shape"):
        modelfile.load(path)
    header["version"] = 99
    path.write_bytes(st_save(tensors, metadata={"labyrinth": json.dumps(header)}))
    with pytest.raises(ModelFileError, match="format version 99"):
        modelfile.load(path)


def test_a_board_free_model_loads_for_any_board_and_a_board_bound_one_only_for_its_own(tmp_path):
    from common import features

    free = modelfile.save(tmp_path / "free.safetensors",
                          _policy(Architecture(inputs=16, hidden=(8,), features=features.RELATIVE), board="brio"))
    assert modelfile.load(free, board="cyberrunner_hard").meta.board == "brio"
    bound = modelfile.save(tmp_path / "bound.safetensors",
                           _policy(Architecture(inputs=14, hidden=(8,), features=features.PATH), board="brio"))
    with pytest.raises(ModelFileError, match=r"trained on board 'brio', not 'test'.*'path' inputs hold that board's "
                       r"absolute coordinates.*pass --layout brio.*--features relative"):
        modelfile.load(bound, board="test")


def test_the_boards_of_a_model_trained_on_several_are_kept(tmp_path):
    from dataclasses import replace

    from common import features

    p = _policy(Architecture(inputs=16, hidden=(8,), features=features.RELATIVE), board="brio+test")
    p = replace(p, meta=replace(p.meta, boards=["brio", "test"]))
    back = modelfile.load(modelfile.save(tmp_path / "m.safetensors", p), board="cyberrunner_easy")
    assert back.meta.boards == ("brio", "test") == back.meta.trained_on
    assert _policy().meta.trained_on == ("test",)  # one board: its name
