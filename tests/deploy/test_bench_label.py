"""``labyrinth bench label --reference``: the two experts' labels compared state by state."""
from __future__ import annotations

import numpy as np
import pytest

from common.files.dataset import Samples
from deploy.bench.label import _by_state
from deploy.bench.mpc import command_differences
from deploy.errors import UsageError


def _labels(ids, commands) -> Samples:
    n = len(ids)
    return Samples.build(np.zeros((n, 6)), np.asarray(commands, float), episode=0, step=np.arange(n),
                         source="offline", solver="nmpc", state_id=np.asarray(ids))


def test_the_labels_are_compared_by_state_id_whatever_order_they_came_back_in():
    ours = _labels([2, 0, 1], [[0.3, 0.0], [0.1, 0.0], [0.2, 0.0]])
    theirs = _labels([0, 1, 2], [[0.1, 0.0], [0.2, -0.5], [0.25, 0.0]])
    diff = command_differences(*_by_state(ours, theirs))
    assert diff["compared"] == 3 and diff["max"] == pytest.approx(0.5)  # state 1's beta
    assert diff["median"] == pytest.approx(0.05, abs=1e-6)  # state 2's alpha; state 0 agrees


def test_a_state_one_expert_could_not_label_is_left_out():
    ours = _labels([0, 1], [[np.nan, np.nan], [0.2, 0.0]])
    assert command_differences(*_by_state(ours, _labels([0, 1], [[0.1, 0.0], [0.2, 0.0]])))["compared"] == 1


def test_labels_of_other_states_are_refused():
    with pytest.raises(UsageError, match="other states"):
        _by_state(_labels([0, 1], [[0, 0], [0, 0]]), _labels([0, 2], [[0, 0], [0, 0]]))
