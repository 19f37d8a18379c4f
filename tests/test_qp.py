"""The linear MPC on a QP solver (tcu_lib.control.qp): the same optimum as IPOPT, the same closed loop costs.

Reference routes: IPOPT at tol 1e-10 on the same NLP (the QP solvers get no say in what the problem is), and
the hand-built condensed QP of ``tests/test_mpc.py`` for the plan itself. The QP has degenerate directions
(linear input cost, inputs at their bounds), so plans are compared where the optimum is unique and objectives
everywhere.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tcu_lib.control import MPC, STATUS_CODES
from tcu_lib.control.qp import QP_SOLVERS, qp_solver, qp_status
from tcu_lib.loop.references import BENCHMARK_STEPS
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.models.linear import LinearModel
from tcu_lib.plant import TCUPlant

LIN = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)  # as in tests/test_mpc.py


def _states(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        T = rng.uniform(35.0, 70.0)
        yield np.array([T, T + rng.uniform(-1.0, 1.0)]), T + rng.uniform(-12.0, 12.0)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_qp_solver_reaches_ipopts_optimum(solver):
    """From 20 states and references (steps of up to 12 K: some feasible, some relaxed) the QP solver's
    objective equals IPOPT's (tol 1e-10) to 1e-7 relative; measured 5e-9 at most (both stop near the same
    optimum; the plans may differ by up to 3e-4 along degenerate directions, which cost nothing)."""
    ipopt, qp = MPC(LIN, tol=1e-10), MPC(LIN, qp_solver=solver)
    for x, r in _states(20):
        ref, sol = ipopt.solve(x, r, initial="cold"), qp.solve(x, r, initial="cold")
        assert ref.success and sol.success and sol.status == "Solve_Succeeded"
        assert sol.starts == ("cold",)  # solved by the QP solver itself (the compiled one has an IPOPT retry)
        assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-7)
        assert sol.terminal_relaxed == ref.terminal_relaxed
        assert sol.terminal_violation == pytest.approx(ref.terminal_violation, abs=1e-6)
        assert np.all(sol.u_plan >= 0.0) and np.all(sol.u_plan <= 1.0)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_qp_plan_equals_the_hand_built_qp(solver):
    """Where the optimum is unique (feasible steps, hard terminal), the plan itself equals the hand-condensed
    QP's to 1e-6 (the required agreement; measured about 1e-8)."""
    from test_mpc import condensed_qp  # the independent QP of the IPOPT tests
    for x0, r in ((np.array([41.0, 40.0]), 46.0), (np.array([55.0, 57.0]), 50.0)):
        H, g, T, b, c0 = condensed_qp(LIN, x0, r, 30)
        ref = ca.conic("qp", "highs", {"h": ca.DM(H).sparsity(), "a": ca.DM(T).sparsity()},
                       {"highs": {"output_flag": False}, "error_on_fail": True})(
            h=H, g=g, a=T, lba=b, uba=b, lbx=0.0, ubx=1.0)
        sol = MPC(LIN, qp_solver=solver, terminal="hard").solve(x0, r)
        assert sol.success and sol.starts == ("cold",)
        assert sol.objective == pytest.approx(float(ref["cost"]) + c0, rel=1e-6)
        np.testing.assert_allclose(sol.u_plan.ravel(), np.array(ref["x"]).ravel(), atol=1e-6)


@pytest.mark.slow
def test_closed_loop_costs_match_ipopt():
    """The closed loop of benchmarks/bench_mpc.py (40 minutes, six steps of 6-22 K): tracking and energy over
    t >= 600 s within 0.1 % of IPOPT's (the issue's criterion; measured 0.03 % and 0.04 %).

    The inputs are not identical: a difference of 1e-4 along a degenerate direction moves a modulator pulse by
    a second, and from there the loops differ by a quantization step; the costs they add up to differ by
    ~0.15 % over 15 minutes and less the longer the run."""
    ref = BENCHMARK_STEPS
    costs = {}
    for solver in (None, *QP_SOLVERS):
        log = run_closed_loop(TCUPlant(seed=1, T0=40.0), MPC(LIN, qp_solver=solver), ref, int(ref.duration),
                              delay=1)
        late = log[log.t >= 600.0]
        assert (log.success[log.t % 6 == 0] == 1.0).all()
        if solver is not None:  # one solve per tick on a QP solver: no IPOPT retry of the compiled one
            assert (log.n_solves[log.t % 6 == 0] == 1.0).all()
        costs[solver] = (((late.T_feed - late.r) ** 2).mean(), (50.0 * (late.u_heat + late.u_cool)).mean())
    for solver in QP_SOLVERS:
        np.testing.assert_allclose(costs[solver], costs[None], rtol=1e-3)


def test_qp_solver_errors():
    msg = r"qp_solver must be one of \('hpipm', 'qpoases', 'compiled'\) or None, got 'osqp'"
    with pytest.raises(ValueError, match=msg):
        MPC(LIN, qp_solver="osqp")
    from tcu_lib.models.nnarx import NNARX

    nn = NNARX(N=2, hidden=3, n_u=2, n_y=1, seed=0)
    with pytest.raises(ValueError, match="qp_solver applies to the linear model"):
        MPC(nn, horizon=4, qp_solver="hpipm")
    with pytest.raises(ValueError, match=r"qp_solver: solver must be one of CasADi's \('hpipm', 'qpoases'\), "
                                         r"got 'compiled'"):
        qp_solver("q", "compiled", MPC(LIN).ocp.nlp)  # the compiled one is not a CasADi conic
    with pytest.raises(ValueError, match="qp_solver='compiled' solves the condensed QP.*'multiple_shooting'"):
        MPC(LIN, qp_solver="compiled", formulation="multiple_shooting")


def test_qp_status_names_failures():
    assert qp_status({"success": True, "iter_count": 14}) == ("Solve_Succeeded", 14)
    assert qp_status({"success": False, "iter_count": -1}) == ("qp_failed", 0)
    assert STATUS_CODES["qp_failed"] == 106


def test_infeasible_hard_qp_falls_back():
    """A weak heater makes the hard terminal equality infeasible: the QP solver fails, the MPC reports
    qp_failed (CasADi's QP solvers) or, for the compiled solver, repeats the solve with IPOPT, which fails
    too; then its fallback acts. The soft problem with the same solver heats at full power."""
    weak = LinearModel(a=0.4, b_h=0.05, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    x0 = np.array([40.0, 40.0])
    for solver in QP_SOLVERS:
        hard = MPC(weak, qp_solver=solver, terminal="hard")
        sol = hard.solve(x0, 45.0)
        assert not sol.success
        if solver == "compiled":
            assert sol.starts == ("cold", "cold/ipopt") and sol.status != "Solve_Succeeded"
        else:
            assert sol.status == "qp_failed" and sol.starts == ("cold",)
        u = hard.step(x0, 45.0)
        assert "solver_failed: " in hard.event and u == (0.0, 0.0)
        soft = MPC(weak, qp_solver=solver).solve(x0, 45.0)
        assert soft.success and soft.terminal_relaxed
        np.testing.assert_allclose(soft.u0, [1.0, 0.0], atol=1e-6)


def test_qpoases_prints_no_banner(capfd):
    """qpOASES writes its licence banner to C's standard output when it creates a problem (measured: at the
    build and at the first solve); the MPC's QP solver keeps it off file descriptor 1, and what Python
    prints around it still arrives."""
    print("before", flush=True)
    mpc = MPC(LIN, qp_solver="qpoases")
    for _ in range(2):
        assert mpc.solve(np.array([50.0, 50.0]), 55.0).success
    print("after", flush=True)
    out = capfd.readouterr().out
    assert "qpOASES" not in out and out.split() == ["before", "after"]


def test_quiet_stdout_drops_c_output_only_inside(capfd):
    """The independent check of the redirection: C's printf and Python's print inside the block are
    dropped, outside kept."""
    import ctypes

    from tcu_lib.control.qp import quiet_stdout

    libc = ctypes.CDLL(None)
    libc.printf(b"kept-1\n")
    libc.fflush(None)
    with quiet_stdout():
        libc.printf(b"dropped\n")
        print("dropped too")
    print("kept-2", flush=True)
    libc.printf(b"kept-3\n")
    libc.fflush(None)
    assert capfd.readouterr().out.split() == ["kept-1", "kept-2", "kept-3"]
