r"""Eq. (16) with the linear model of eq. (4) as what it is: a convex QP, handed to a QP solver.

With :math:`f(x, u) = A x + B u + c` the condensed problem of :mod:`tcu_lib.control.ocp` has the 60 planned
inputs and the terminal slacks as variables, a quadratic objective (tracking of eq. 14 plus the linear
energy term and the l1 penalty) and linear constraints (the terminal rows). CasADi's ``qpsol`` builds the QP
matrices from the same NLP the IPOPT path solves, so both solve one problem; ``MPC(qp_solver=...)`` picks
one of :data:`QP_SOLVERS`:

* ``"hpipm"``: an interior-point QP solver (dense here: the condensed problem has no stage structure left);
* ``"qpoases"``: an active-set solver (prints its licence banner when built).

HiGHS (also in CasADi) is left out: in the closed loop of ``benchmarks/bench_mpc.py`` it failed on 8 of 400
ticks and took 27 s on one.

The QP has degenerate directions (an input cost that is linear, inputs at their bounds): solvers that stop at
different points can return plans a few 1e-4 apart with objectives equal to ~1e-8 relative; compare them by
objective (``tests/test_qp.py``, ``benchmarks/bench_mpc.py``). A solve the QP solver does not report as a
success gets the status ``qp_failed`` (:data:`tcu_lib.control.ipopt.STATUS_CODES`) and the MPC's fallback
handles it as an IPOPT failure.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

#: QP solvers of CasADi's ``conic`` interface that solve the linear MPC's QP (tests compare each with IPOPT).
QP_SOLVERS = ("hpipm", "qpoases")

_OPTIONS: dict[str, dict[str, Any]] = {
    "hpipm": {},
    "qpoases": {"printLevel": "none"},
}


def qp_solver(name: str, solver: str, nlp: dict) -> ca.Function:
    """CasADi ``qpsol`` of ``nlp`` (quadratic objective, linear constraints) with ``solver`` of
    :data:`QP_SOLVERS`, silent, returning (not raising) on a failed solve."""
    if solver not in QP_SOLVERS:
        raise ValueError(f"MPC: qp_solver must be one of {QP_SOLVERS} or None, got {solver!r}")
    return ca.qpsol(name, solver, nlp, {"print_time": False, "error_on_fail": False, **_OPTIONS[solver]})


def qp_status(stats: dict) -> tuple[str, int]:
    """(status, iterations) of a QP solve in the MPC's terms: ``Solve_Succeeded`` or ``qp_failed``."""
    status = "Solve_Succeeded" if stats.get("success") else "qp_failed"
    return status, max(int(stats.get("iter_count", 0)), 0)
