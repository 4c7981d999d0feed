"""tools/input_importance.py names every input column of every input set once, in the row's order."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from common import features

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("input_importance", ROOT / "tools" / "input_importance.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", features.NAMES)
def test_the_groups_cover_each_column_once(tool, name):
    groups = tool.groups(name)
    columns = [c for _, cols in groups for c in cols]
    assert columns == list(range(features.dim(name)))
    labels = [label for label, _ in groups]
    assert len(set(labels)) == len(labels)


def test_the_ray_set_groups_name_its_parts(tool):
    labels = [label for label, _ in tool.groups(features.RELATIVE_RAYS)]
    assert labels[:4] == ["vx", "vy", "alpha", "beta"]
    assert "path 1 cm ahead" in labels and "hole 4" in labels and labels[-1] == "free distances"


def test_a_broken_layout_file_is_a_usage_error_that_names_it(tool, tmp_path, monkeypatch, capsys):
    from common.files import modelfile
    from common.files.modelfile import Architecture, ModelMeta
    import numpy as np

    arch = Architecture(inputs=features.dim(features.RELATIVE_DENSE), hidden=(4,), features=features.RELATIVE_DENSE)
    model = modelfile.save(tmp_path / "m.safetensors", modelfile.random_policy(
        arch, np.zeros(arch.inputs, np.float32), np.ones(arch.inputs, np.float32),
        ModelMeta(board="brio", dataset_size=0), np.random.default_rng(0)))
    broken = tmp_path / "board.json"
    broken.write_text("{not json")
    monkeypatch.setattr("sys.argv", ["input_importance", "--model", str(model), "--data", str(tmp_path),
                                     "--layout", str(broken)])
    with pytest.raises(SystemExit) as end:
        tool.main()
    assert end.value.code == 2
    assert str(broken) in capsys.readouterr().err
