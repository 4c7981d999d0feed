"""A function called through its buffer gives what the keyword call gives, and refuses unknown inputs."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from labeler.buffered import Buffered


def test_the_buffer_gives_the_keyword_calls_numbers_and_keeps_fixed_inputs():
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    f = ca.Function("f", [x, p], [ca.sin(x) * p[0] + p[1], ca.sumsqr(x)], ["x", "p"], ["y", "n"])
    call = Buffered(f, p=np.array([2.0, 0.5]))
    for v in (np.array([0.1, -0.4, 2.0]), np.array([3.0, 0.0, -1.0])):
        out = call(x=v)
        want = f(x=v, p=np.array([2.0, 0.5]))
        np.testing.assert_array_equal(out["y"], np.asarray(want["y"]).ravel())
        np.testing.assert_array_equal(out["n"], np.asarray(want["n"]).ravel())
    with pytest.raises(KeyError, match=r"f: no input 'q'; inputs are \['p', 'x'\]"):
        call(q=1.0)
