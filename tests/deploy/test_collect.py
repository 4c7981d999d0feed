"""``labyrinth collect``: the expert reaches the collection loop through the command's factories."""
from __future__ import annotations

import json

import numpy as np

from common.files import dataset
from common.files.dataset import episode_id
from deploy.cli import main


def test_collect_with_the_mpc_labeller_stores_expert_labels_and_their_provenance(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["collect", "--layout", "test", "--controller", "mpc", "--driver", "baseline", "--episodes", "2",
                 "--timeout", "0.5", "--run", "r1", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["run"] == "r1" and printed["samples"] == 56  # two episodes of 0.5 s at 55 Hz
    rows = dataset.read([out])
    assert printed["labels"] == {"nmpc": int((rows.solver_names() == "nmpc").sum()), **(
        {"lmpc": int((rows.solver_names() == "lmpc").sum())} if "lmpc" in rows.solver_names() else {})}
    meta = dataset.headers([out])[0]["meta"]
    assert (meta["run"], meta["labeller"], meta["driver"]) == ("r1", "mpc", "baseline")
    assert set(np.unique(rows.episode)) == {episode_id("r1", 0), episode_id("r1", 1)}
    assert set(rows.solver_names()) <= {"nmpc", "lmpc"} and rows.trainable.all()
    first = rows.step == 0
    assert not rows.warm[first].any() and rows.warm[~first].mean() > 0.9  # each episode starts cold, then warm
    assert np.all(rows.solve_ms > 0)


def test_collect_runs_into_one_dataset_get_their_own_episode_ids(tmp_path, capsys):
    out = tmp_path / "data"
    for _ in range(2):  # no --run: a fresh one each time
        assert main(["collect", "--layout", "test", "--episodes", "1", "--timeout", "0.5", "--out", str(out)]) == 0
    runs = [json.loads(line)["run"] for line in capsys.readouterr().out.splitlines()]
    rows = dataset.read([out])
    assert runs[0] != runs[1] and len(np.unique(rows.episode)) == 2
    assert [h["meta"]["run"] for h in dataset.headers([out])] == runs


def test_collect_with_the_privileged_labeller_names_its_own_teacher_and_labels_otherwise(tmp_path, capsys):
    runs = {}
    for name in ("mpc", "mpc-privileged"):  # the same episodes (seeds, rig and baseline driver), two labellers
        out = tmp_path / name
        assert main(["collect", "--layout", "test", "--controller", name, "--driver", "baseline", "--episodes", "2",
                     "--timeout", "0.5", "--run", "r1", "--out", str(out)]) == 0
        assert main(["data", "info", str(out), "--json"]) == 0
        lines = capsys.readouterr().out.splitlines()
        runs[name] = (dataset.read([out]), json.loads(lines[-1]), dataset.headers([out])[0]["meta"])
    (nominal, nominal_info, _), (privileged, info, meta) = runs["mpc"], runs["mpc-privileged"]
    [teacher] = info["teachers"]
    assert teacher.startswith("mpc-privileged@") and info["teachers"][teacher] == len(privileged) == 56
    assert list(nominal_info["teachers"]) != [teacher] and list(nominal_info["teachers"])[0].startswith("mpc@")
    assert meta["teacher"] == teacher and meta["labeller"] == "mpc-privileged"
    np.testing.assert_array_equal(privileged.states, nominal.states)  # the rows keep the estimates as given
    assert np.abs(privileged.commands - nominal.commands).max() > 1e-3  # labelled by an expert told the truth
