"""CasADi functions evaluated on numpy arrays without conversion.

Calling a CasADi ``Function`` with numpy arrays converts each input to a ``DM`` element
by element: ~130 µs for a vector of 1000 doubles on this project's hosts, against ~2 µs
for the evaluation of a rollout or constraint function of that size. A planning cycle
makes dozens of such calls (every solve's eight inputs, rollouts, constraint checks,
reports), so the conversion was a millisecond or more of every cycle. ``Function.buffer``
evaluates on raw memory instead; :class:`NumericFunction` wraps it: numpy in, numpy out,
the same arithmetic (bit-identical results), no copy of the inputs beyond making them
contiguous in CasADi's column-major order.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class NumericFunction:
    """A CasADi ``Function`` with dense inputs and outputs, called on numpy arrays.

    Each call writes into output arrays owned by the wrapper and returns copies, so a
    result stays valid after the next call. Not re-entrant (one buffer per wrapper).
    """

    def __init__(self, function: ca.Function) -> None:
        for i in range(function.n_in()):
            if not function.sparsity_in(i).is_dense():
                raise ValueError(f"{function.name()}: input {function.name_in(i)} is sparse")
        for i in range(function.n_out()):
            if not function.sparsity_out(i).is_dense():
                raise ValueError(f"{function.name()}: output {function.name_out(i)} is sparse")
        self.function = function
        self._sizes_in = [function.nnz_in(i) for i in range(function.n_in())]
        self._outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer, self._evaluate = function.buffer()
        for i, out in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(out))

    def __call__(self, *args: Any) -> list[np.ndarray]:
        """Evaluate; every output as a flat array of its entries in column-major order.

        Args:
            *args: one array-like per input, of the input's number of entries (a matrix
                input is read in column-major order, as CasADi stores it).

        Raises:
            ValueError: an input of the wrong size.
            RuntimeError: CasADi reported a failed evaluation.
        """
        if len(args) != len(self._sizes_in):
            raise ValueError(
                f"{self.function.name()}: {len(args)} inputs, expected {len(self._sizes_in)}"
            )
        held = []
        for i, (value, size) in enumerate(zip(args, self._sizes_in, strict=True)):
            flat = column_major(value)
            if flat.size != size:
                raise ValueError(
                    f"{self.function.name()}: input {self.function.name_in(i)} has "
                    f"{flat.size} entries, expected {size}"
                )
            held.append(flat)  # alive until the evaluation is done
            self._buffer.set_arg(i, memoryview(flat))
        self._evaluate()
        flag = self._buffer.ret()
        if flag:
            raise RuntimeError(f"{self.function.name()}: evaluation failed (flag {flag})")
        return [out.copy() for out in self._outputs]

    def stats(self) -> dict[str, Any]:
        """The statistics of the last call (an ``nlpsol``'s return status, iterations)."""
        return dict(self._buffer.stats())


def column_major(value: Any) -> np.ndarray:
    """A contiguous float array of ``value``'s entries in column-major order."""
    if isinstance(value, ca.DM):
        value = value.full()
    array = np.asarray(value, dtype=float)
    if array.ndim > 1:
        array = array.ravel(order="F")
    return np.ascontiguousarray(array)
