"""CasADi functions called on numpy arrays without the per-call conversion (``casadi.Function.buffer``).

Calling a CasADi :class:`~casadi.Function` from Python converts every numpy argument to a ``DM`` and every
result back: about 20 us per argument and 10 us per result on these machines (measured against a 0.2 us
evaluation of the linear model's f). A linear MPC tick made four such calls (the QP of eq. 16, f and g for the
check of the model at the current state, the evaluation of the plan), so the conversions cost more than the QP
solver's own work. :class:`BufferedFunction` hands CasADi preallocated numpy arrays once (CasADi reads the
inputs from and writes the results into their memory) and copies values in and out per call.

The numbers are the same as ``function(...)``'s: the same compiled code runs on the same doubles. A buffer
has a memory of its own, so a solver that kept state between calls in the memory of a call would see only
the calls made through that buffer: call a solver through one route only.

A buffer is one memory of the function: it must not be used from two threads at once (a thread switch
between copying the inputs in and evaluating would mix two calls). Each MPC builds its own
:class:`~tcu_lib.control.prediction.PredictionModel`, OCP and solvers, and only the compiled solver's copies
run on threads (:mod:`tcu_lib.control.starts`); an object holding a buffer cannot be deep-copied or pickled.

Not every CasADi plugin is safe behind a reused buffer. A plain call hands the function freshly zeroed work
memory; a buffer keeps its work memory from one call to the next. CasADi's ``hpipm`` conic apparently
depends on the former: through one buffer, the linear MPC's condensed QPs of ``benchmarks/bench_qp.py``
came out different from the 14th problem of the closed-loop sequence on (plans up to 1 apart, reported
successful, objectives off by 3.2), while a fresh buffer per call matched the plain call. qpOASES, DAQP,
OSQP and PROXQP on the same 400 problems, the SX functions and the ``sqpmethod`` of eq. (15) on 300
references gave the plain call's numbers to the bit. So only those go through buffers here
(``tests/test_fastcall.py`` checks the ones the library uses); hpipm keeps the plain call.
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
        With dense outputs (CasADi's buffer holds the nonzeros; a dense matrix is stored column by column, as
        ``numpy.ravel(order="F")``). A sparse input takes a full numpy matrix whose entries outside its
        pattern are zero (the qpOASES Hessian of a problem with slacks, say).

    Raises
    ------
    ValueError
        An output of ``function`` is sparse.
    """

    def __init__(self, function: ca.Function):
        name = function.name()
        for i in range(function.n_out()):
            sp = function.sparsity_out(i)
            if not sp.is_dense():
                raise ValueError(f"BufferedFunction: output {function.name_out(i)!r} of {name!r} is sparse "
                                 f"({sp.nnz()} of {sp.numel()} entries); only dense outputs map onto a numpy "
                                 "array")
        self.function, self.name = function, name
        self.names_in, self.names_out = list(function.name_in()), list(function.name_out())
        self._index_in = {n: i for i, n in enumerate(self.names_in)}
        n_in, n_out = function.n_in(), function.n_out()
        self._shapes_in = [tuple(function.size_in(i)) for i in range(n_in)]
        # sparse inputs: the positions of their nonzeros in the column-major full matrix, and a mask of the
        # other positions (which must hold zeros)
        self._pattern: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for i in range(n_in):
            sp = function.sparsity_in(i)
            if not sp.is_dense():
                nz = np.array(sp.find(), dtype=int)
                outside = np.ones(sp.numel(), dtype=bool)
                outside[nz] = False
                self._pattern[i] = (nz, outside)
        self._defaults = [np.full(function.nnz_in(i), function.default_in(i)) for i in range(n_in)]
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
        scalar for every entry (CasADi's rules); for a sparse input a full matrix, zero outside the
        pattern."""
        target, shape = self._in[i], self._shapes_in[i]
        if value is None or isinstance(value, str | bytes):  # np.asarray would make NaN of None, parse "1"
            raise ValueError(f"{self.name}: input {self.names_in[i]!r} must be numbers, got {value!r}")
        v = np.asarray(value, dtype=float)
        vector = min(shape) == 1 and v.size == shape[0] * shape[1] and max(v.shape, default=1) == v.size
        if v.shape == shape or vector:
            flat = v.ravel(order="F")  # CasADi stores a matrix column by column
            if i in self._pattern:
                nz, outside = self._pattern[i]
                if flat[outside].any():
                    raise ValueError(f"{self.name}: input {self.names_in[i]!r} is sparse ({len(nz)} of "
                                     f"{flat.size} entries); the value has nonzeros outside its pattern")
                flat = flat[nz]
            target[:] = flat
        elif v.size == 1:
            target[:] = float(v.ravel()[0])
        else:
            raise ValueError(f"{self.name}: input {self.names_in[i]!r} has shape {shape}, got an array of "
                             f"shape {v.shape}")

    def _run(self) -> None:
        for o in self._out:  # as a plain call's results start: an output a plugin leaves unwritten reads 0
            o.fill(0.0)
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
