"""The plan's functions as compiled C: the same plans as CasADi's virtual machine, and a fallback without a compiler."""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest

from labeler import compiled
from labeler.config import ExpertConfig, NmpcConfig
from labeler.expert import Expert
from common.roles import StepContext
from tests.labeler.conftest import DT


def test_without_a_compiler_the_virtual_machine_is_kept_and_says_so(test_expert, tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="labeler.compiled"):
        assert compiled.library(test_expert.nmpc._cold, flags=("-O1",), cc="/nonexistent/cc", directory=tmp_path) is None
    assert "no C compiler found" in caplog.text and "virtual machine" in caplog.text


def test_a_failed_compile_falls_back_with_the_compiler_message(test_expert, tmp_path, caplog):
    if compiled.compiler() is None:
        pytest.skip("no C compiler on this machine")
    with caplog.at_level(logging.WARNING, logger="labeler.compiled"):
        lib = compiled.library(test_expert.nmpc._cold, flags=("-fno-such-flag-at-all",), directory=tmp_path)
    assert lib is None and "compiling failed" in caplog.text and "no-such-flag" in caplog.text
    assert not list(tmp_path.glob("*.so"))


@pytest.mark.slow
def test_compiled_functions_give_the_same_labels(test_board, tmp_path, monkeypatch):
    if compiled.compiler() is None:
        pytest.skip("no C compiler on this machine")
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))  # a cold cache: this compiles (a minute or more)
    vm = Expert(test_board, dt=DT)
    cc = Expert(test_board, config=ExpertConfig(nmpc=NmpcConfig(compiled=True)), dt=DT)
    assert vm.nmpc.library is None and cc.nmpc.library is not None and cc.nmpc.library.parent == tmp_path / "nmpc"
    for solver in (cc.nmpc._cold, cc.nmpc._warm):  # both solvers evaluate the library, not the virtual machine
        assert solver.get_function("nlp_hess_l").class_name() == "External"
    assert vm.nmpc._warm.get_function("nlp_hess_l").class_name() == "SXFunction"
    again = Expert(test_board, config=ExpertConfig(nmpc=replace(NmpcConfig(compiled=True), tol=1e-4)), dt=DT)
    assert again.nmpc.library == cc.nmpc.library  # solver settings do not change the code: compiled once
    rng = np.random.default_rng(0)
    for k in range(6):
        state = np.concatenate([test_board.waypoints[k] + rng.normal(0, 0.003, 2), rng.normal(0, 0.03, 2), np.zeros(2)])
        a, b = vm.label(state, StepContext(k, k, 1)), cc.label(state, StepContext(k, k, 1))
        assert a.solver == b.solver == "nmpc" and a.iterations == b.iterations
        np.testing.assert_allclose(a.commands, b.commands, atol=1e-9)
