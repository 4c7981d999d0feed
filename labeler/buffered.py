"""A CasADi function called through its function buffer: named numpy arrays in, named numpy arrays out.

CasADi's keyword call converts every numpy input to a CasADi matrix and every
output back, element by element: about 100-160 us for a vector of a thousand
numbers here, a millisecond for a solver with ten of them. The buffer instead
reads and writes preallocated arrays in place; the numbers are the same::

    call = Buffered(solver, lbx=lbx, ubx=ubx)   # inputs that never change, set once
    out = call(p=p, x0=x0)                      # the others (unnamed ones keep their last value)
    x = out["x"].copy()                         # outputs are overwritten by the next call
"""
from __future__ import annotations

import casadi as ca
import numpy as np


class Buffered:
    """``function`` evaluated on preallocated arrays of its inputs' and outputs' nonzeros."""

    def __init__(self, function: ca.Function, **fixed: np.ndarray):
        self.function = function
        self.inputs = {name: np.zeros(function.sparsity_in(i).nnz()) for i, name in enumerate(function.name_in())}
        self.outputs = {name: np.zeros(function.sparsity_out(i).nnz()) for i, name in enumerate(function.name_out())}
        self._buffer, self._eval = function.buffer()
        for i, name in enumerate(function.name_in()):
            self._buffer.set_arg(i, memoryview(self.inputs[name]))
        for i, name in enumerate(function.name_out()):
            self._buffer.set_res(i, memoryview(self.outputs[name]))
        self.set(**fixed)

    def set(self, **values: np.ndarray | float) -> None:
        """Write inputs by name (a number fills the input); unknown names are refused."""
        for name, value in values.items():
            if name not in self.inputs:
                raise KeyError(f"{self.function.name()}: no input {name!r}; inputs are {sorted(self.inputs)}")
            self.inputs[name][:] = value

    def __call__(self, **values: np.ndarray | float) -> dict[str, np.ndarray]:
        """Evaluate with these inputs written first; the outputs by name (overwritten by the next call)."""
        self.set(**values)
        self._eval()
        return self.outputs

    def stats(self) -> dict:
        """The function's statistics of the last evaluation (a solver's return status, iterations)."""
        return self._buffer.stats()
