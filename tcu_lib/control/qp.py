r"""Eq. (16) with the linear model of eq. (4) as what it is: a convex QP, handed to a QP solver.

With :math:`f(x, u) = A x + B u + c` the condensed problem of :mod:`tcu_lib.control.ocp` has the 60 planned
inputs and the terminal slacks as variables, a quadratic objective (tracking of eq. 14 plus the linear
energy term and the l1 penalty) and linear constraints (the terminal rows). CasADi's ``qpsol`` builds the QP
matrices from the same NLP the IPOPT path solves, so both solve one problem; ``MPC(qp_solver=...)`` picks
one of :data:`QP_SOLVERS`, CasADi's (:data:`CONIC_SOLVERS`, this module) or ``"compiled"``, the QP solver of
:mod:`tcu_lib.control.linear_qp` (it keeps the problem's constant matrices between calls, which a CasADi
``conic`` cannot):

* ``"hpipm"``: an interior-point QP solver (dense here: the condensed problem has no stage structure left);
* ``"qpoases"``: an active-set solver. It prints its licence banner whenever it creates a problem (when
  built and at the first solve: twice per MPC, so twice per run of a sweep), through CasADi's output stream,
  which is Python's ``sys.stdout``; :func:`qp_solver` silences both that and C's standard output meanwhile
  (:func:`quiet_stdout`).

HiGHS (also in CasADi) is left out: in the closed loop of ``benchmarks/bench_mpc.py`` it failed on 8 of 400
ticks and took 27 s on one.

The QP has degenerate directions (an input cost that is linear, inputs at their bounds): solvers that stop at
different points can return plans a few 1e-4 apart with objectives equal to ~1e-8 relative; compare them by
objective (``tests/test_qp.py``, ``benchmarks/bench_mpc.py``). A solve the QP solver does not report as a
success gets the status ``qp_failed`` (:data:`tcu_lib.control.ipopt.STATUS_CODES`) and the MPC's fallback
handles it as an IPOPT failure.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
from collections.abc import Iterator
from typing import Any

import casadi as ca

from .fastcall import BufferedFunction

#: QP solvers of CasADi's ``conic`` interface that solve the linear MPC's QP (tests compare each with IPOPT).
CONIC_SOLVERS = ("hpipm", "qpoases")
#: Every QP solver ``MPC(qp_solver=...)`` takes: CasADi's, and the compiled interior-point solver of
#: :mod:`tcu_lib.control.linear_qp` (``"compiled"``).
QP_SOLVERS = (*CONIC_SOLVERS, "compiled")

#: QP solvers called on numpy buffers (:mod:`tcu_lib.control.fastcall`; not hpipm, see there).
_BUFFERED = ("qpoases",)

_OPTIONS: dict[str, dict[str, Any]] = {
    "hpipm": {},
    "qpoases": {"printLevel": "none"},
}


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Drop what the block prints: Python's ``sys.stdout`` (where CasADi sends its plugins' output) is
    replaced, and file descriptor 1 (C's standard output) goes to the null device. What was printed before
    is flushed first."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    libc.fflush(None)
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        libc.fflush(None)  # what the block printed into C's buffer goes to the null device, not later to 1
        os.dup2(saved, 1)
        os.close(saved)


class QPSolver:
    """A CasADi ``qpsol`` called like ``nlpsol`` (``solver(**args)``, :meth:`stats`), whose first call (where
    qpOASES creates its problem and prints its banner) runs under :func:`quiet_stdout`.

    qpOASES is called through :class:`~tcu_lib.control.fastcall.BufferedFunction` (numpy arrays in and out),
    every call through the same buffer: the conversions of a plain call cost about 0.08 ms per solve (0.37
    against 0.28 ms in ``benchmarks/bench_qp.py``), 40 % of qpOASES' own time on this problem. hpipm keeps the
    plain call: behind a reused buffer CasADi's hpipm interface returns wrong plans (module notes of
    :mod:`~tcu_lib.control.fastcall`).
    """

    def __init__(self, name: str, solver: str, nlp: dict):
        opts = {"print_time": False, "error_on_fail": False, **_OPTIONS[solver]}
        with quiet_stdout():
            self.function = ca.qpsol(name, solver, nlp, opts)
        self._call: Any = BufferedFunction(self.function) if solver in _BUFFERED else self.function
        self._called = False

    def __call__(self, **args: Any) -> dict:
        if self._called:
            return self._call(**args)
        with quiet_stdout():
            out = self._call(**args)
        self._called = True
        return out

    def stats(self) -> dict:
        return self._call.stats()


def qp_solver(name: str, solver: str, nlp: dict) -> QPSolver:
    """CasADi ``qpsol`` of ``nlp`` (quadratic objective, linear constraints) with ``solver`` of
    :data:`CONIC_SOLVERS`, silent (no banner, no timings), returning (not raising) on a failed solve."""
    if solver not in CONIC_SOLVERS:
        raise ValueError(f"qp_solver: solver must be one of CasADi's {CONIC_SOLVERS}, got {solver!r}")
    return QPSolver(name, solver, nlp)


def qp_status(stats: dict) -> tuple[str, int]:
    """(status, iterations) of a QP solve in the MPC's terms: ``Solve_Succeeded`` or ``qp_failed``."""
    status = "Solve_Succeeded" if stats.get("success") else "qp_failed"
    return status, max(int(stats.get("iter_count", 0)), 0)
