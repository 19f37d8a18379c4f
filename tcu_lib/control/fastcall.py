"""CasADi functions called on numpy arrays without the per-call conversion (``casadi.Function.buffer``).

Calling a CasADi :class:`~casadi.Function` from Python converts every numpy argument to a ``DM`` and every
result back: about 20 us per argument and 10 us per result on these machines (measured against a 0.2 us
evaluation of the linear model's f). A linear MPC tick makes four such calls (the QP of eq. 16, the check
of the model at the current state, the evaluation of the plan), so the conversions cost more than the QP
solver's own work. :class:`BufferedFunction` hands CasADi preallocated numpy arrays once (CasADi reads the
inputs from and writes the results into their memory) and copies values in and out per call.

The numbers are the same as ``function(...)``'s: the same compiled code runs on the same doubles. One
difference matters for solvers that keep state between calls (qpOASES keeps its last working set in the
memory of a call): the buffer has its own memory, so a solver must be called through one route only.

A buffer is one memory of the function: it must not be used from two threads at once (each MPC owns its
own).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class BufferedFunction:
    """``function`` evaluated through its :meth:`casadi.Function.buffer` on preallocated numpy arrays.

    Parameters
    ----------
    function : casadi.Function
        With dense inputs and outputs (CasADi's buffer reads and writes the nonzeros; a dense matrix is
        stored column by column, as ``numpy.ravel(order="F")``).

    Raises
    ------
    ValueError
        An input or output of ``function`` is sparse.
    """

    def __init__(self, function: ca.Function):
        name = function.name()
        for kind, n, sparsity, names in (("input", function.n_in(), function.sparsity_in, function.name_in),
                                         ("output", function.n_out(), function.sparsity_out,
                                          function.name_out)):
            for i in range(n):
                if not sparsity(i).is_dense():
                    raise ValueError(f"BufferedFunction: {kind} {names(i)!r} of {name!r} is sparse "
                                     f"({sparsity(i).nnz()} of {sparsity(i).numel()} entries); only dense "
                                     "inputs and outputs map onto a numpy array")
        self.function, self.name = function, name
        self.names_in, self.names_out = list(function.name_in()), list(function.name_out())
        self._index_in = {n: i for i, n in enumerate(self.names_in)}
        n_in, n_out = function.n_in(), function.n_out()
        self._shapes_in = [tuple(function.size_in(i)) for i in range(n_in)]
        self._defaults = [np.full(function.numel_in(i), function.default_in(i)) for i in range(n_in)]
        self._in = [d.copy() for d in self._defaults]
        self._out = [np.zeros(function.numel_out(i)) for i in range(n_out)]
        self._buffer, self._trigger = function.buffer()
        # one Python object per buffer: SWIG reads the pointer and the byte size (checked against the entries)
        # from it, where the stub lists them as two arguments
        for i, a in enumerate(self._in):
            self._buffer.set_arg(i, a.data)  # type: ignore[call-arg]
        for i, a in enumerate(self._out):
            self._buffer.set_res(i, a.data)  # type: ignore[call-arg]

    def _put(self, i: int, value: Any) -> None:
        """Copy ``value`` into input ``i``: its shape, a vector of the same length in any orientation, or a
        scalar for every entry (CasADi's rules)."""
        target, shape = self._in[i], self._shapes_in[i]
        v = np.asarray(value, dtype=float)
        vector = min(shape) == 1 and v.size == target.size and max(v.shape, default=1) == v.size
        if v.shape == shape or vector:
            target[:] = v.ravel(order="F")  # CasADi stores a matrix column by column
        elif v.size == 1:
            target[:] = float(v.ravel()[0])
        else:
            raise ValueError(f"{self.name}: input {self.names_in[i]!r} has shape {shape}, got an array of "
                             f"shape {v.shape}")

    def _run(self) -> None:
        # raises CasADi's RuntimeError where a plain call raises; a solver that fails with error_on_fail False
        # returns normally, as in a plain call (ret() is nonzero then, and ignored as there)
        self._trigger()

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        """Evaluate as ``function(...)`` does: positional inputs give the outputs as a tuple of flat arrays in
        the function's order; named inputs (the others take their defaults) give a dict of them by name.
        The arrays are copies (a scalar output is an array of one entry)."""
        if args and kwargs:
            raise ValueError(f"{self.name}: give the inputs either by position or by name, not both")
        if kwargs:
            unknown = sorted(set(kwargs) - set(self._index_in))
            if unknown:
                raise ValueError(f"{self.name}: unknown input(s) {unknown}; the inputs are {self.names_in}")
            for i, name in enumerate(self.names_in):
                if name in kwargs:
                    self._put(i, kwargs[name])
                else:
                    self._in[i][:] = self._defaults[i]
            self._run()
            return {n: o.copy() for n, o in zip(self.names_out, self._out, strict=True)}
        if len(args) != len(self._in):
            raise ValueError(f"{self.name}: takes {len(self._in)} inputs {self.names_in}, got {len(args)}")
        for i, a in enumerate(args):
            self._put(i, a)
        self._run()
        return tuple(o.copy() for o in self._out)

    def stats(self) -> dict:
        """Statistics of the last evaluation (those of this buffer's memory)."""
        return self._buffer.stats()
