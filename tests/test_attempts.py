"""The attempt policy of one MPC solve (tcu_lib.control.attempts), rule by rule and through MPC.solve.

Each rule is a small function checked on its whole truth table; then the starts that MPC.solve reports
(``MPCSolution.starts``) are checked against the documented sequences on the linear model and the study's
NNARX (models/nnarx.json): warm start, target change, second guess, multi-start, retries, the time rule.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from tcu_lib import paths
from tcu_lib.control import MPC, TERMINAL_TOL, MPCSolution
from tcu_lib.control import attempts as at
from tcu_lib.control.attempts import COLD, IPOPT, WARM, Attempt, Tally
from tcu_lib.control.equilibrium import Equilibrium
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX

LIN = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
W0 = np.arange(3.0)


def eqm(y: float = 45.0) -> Equilibrium:
    return Equilibrium(r=y, x=np.array([y, y]), u=np.zeros(2), y=y, cost=0.0, reachable=True, gap=0.0,
                       residual=0.0, method="test")


def solution(success=True, objective=1.0, penalty=0.0, violation=0.0, start="cold", iterations=3,
             terminal="soft", cost_weight=1.0, eq=None, r=45.0, setpoint=math.nan) -> MPCSolution:
    """A solution as MPC._unpack makes it (terminal_relaxed from the violation)."""
    return MPCSolution(u0=np.zeros(2), u_plan=np.zeros((3, 2)), y_plan=np.zeros(4), x_terminal=np.zeros(2),
                       objective=objective, penalty=penalty, status="Solve_Succeeded" if success else "x",
                       success=success, iterations=iterations, solve_time=math.nan,
                       terminal_violation=violation,
                       terminal_relaxed=bool(success and violation > TERMINAL_TOL),
                       terminal=terminal, r=r, x0=np.zeros(2), equilibrium=eq, start=start,
                       cost_weight=cost_weight, setpoint=setpoint)


# ---- the rules, one by one --------------------------------------------------------------------------------
def test_first_starts_truth_table():
    """Section IV-D's warm start, the stale multipliers after a target change, the second guess."""
    table = {}
    for warm, same, given, has_warm, second in itertools.product((False, True), repeat=5):
        table[warm, same, given, has_warm, second] = at.first_starts(warm, same, given=given,
                                                                     has_warm_solver=has_warm,
                                                                     second_guess=second)
    for (warm, same, given, has_warm, second), labels in table.items():
        if not warm:
            assert labels == (("given",) if given else ("cold",))
        elif same:
            assert labels == (("shifted+dual",) if has_warm else ("shifted",))
        else:
            assert labels == (("shifted", "cold") if second else ("shifted",))
    assert all(label in at.START_ROLES for labels in table.values() for label in labels)
    assert at.START_ROLES["shifted+dual"] == WARM and {at.START_ROLES[k] for k in at.START_ROLES
                                                       if k != "shifted+dual"} == {COLD}


def test_usable_warm_start_and_same_target():
    eq = eqm()
    prev = solution(eq=eq)
    assert at.usable_warm_start(prev, "soft", 1.0) is prev
    assert at.usable_warm_start(None, "soft", 1.0) is None
    assert at.usable_warm_start(prev, "hard", 1.0) is None  # another terminal constraint
    assert at.usable_warm_start(prev, "soft", 0.0) is None  # the feasibility problem
    assert at.usable_warm_start(solution(eq=None), "soft", 1.0) is None
    # without a setpoint: the same reference and equilibrium (the same object, or equal states)
    assert at.same_target(prev, eq, 45.0, None) and at.same_target(prev, eqm(), 45.0, None)
    assert not at.same_target(prev, eqm(46.0), 45.0, None) and not at.same_target(prev, eq, 45.5, None)
    # with one: the setpoint alone (an offset-free MPC's shifted references move from tick to tick)
    held = solution(eq=eq, setpoint=50.0)
    assert at.same_target(held, eqm(46.0), 45.5, 50.0) and not at.same_target(held, eq, 45.0, 51.0)


def test_time_left_only_the_first_attempt_always_runs():
    assert at.time_left(10.0, 0, 2.5)  # the first attempt, whatever the clock
    assert at.time_left(1.25, 1, 2.5) and not at.time_left(1.2500001, 1, 2.5)  # half of max_wall_time
    assert not at.time_left(2.0, 3, 2.5) and at.time_left(0.0, 3, 2.5)


def test_retry_of_a_compiled_solver():
    warm, cold = Attempt("shifted+dual", WARM, W0), Attempt("cold", COLD, W0)
    retried = Attempt("x/cold", COLD, W0)
    assert at.retry(warm, False, True) == Attempt("shifted+dual/cold", COLD, W0)  # cold multipliers
    assert at.retry(cold, False, True) == Attempt("cold/ipopt", IPOPT, W0)  # IPOPT from the same guess
    assert at.retry(retried, False, True).label == "x/cold/ipopt"
    dual = Attempt("shifted+dual", WARM, W0, np.ones(2), np.ones(1))
    assert at.retry(dual, False, True).lam_x0 is None and at.retry(dual, False, True).w0 is W0
    for a in (warm, cold):
        assert at.retry(a, True, True) is None  # converged
        assert at.retry(a, False, False) is None  # IPOPT or a CasADi QP solver: no retry


def test_second_chance_after_a_failed_dual_warm_start():
    assert at.second_chance("shifted+dual", False, True)
    assert at.second_chance("shifted+dual/cold/ipopt", False, True)  # its retries failed as well
    assert not at.second_chance("shifted+dual", True, True)
    assert not at.second_chance("shifted+dual", False, False)
    assert not any(at.second_chance(label, False, True) for label in ("shifted", "cold", "toward_target",
                                                                       "given", "cold/ipopt"))


def test_wants_heading():
    ok, relaxed, failed = solution(), solution(violation=0.5), solution(success=False)
    assert relaxed.terminal_relaxed and not ok.terminal_relaxed
    assert at.wants_heading(True, ok)  # after a change of the target
    assert not at.wants_heading(False, ok)
    assert at.wants_heading(False, relaxed) and at.wants_heading(False, failed)


def test_better_keeps_the_first_then_a_lower_converged_objective():
    first = solution(objective=100.0)
    assert at.better(first, None) and at.better(solution(success=False), None)
    # a margin of 1e-9 relative (plus absolute): 100 - 1.01e-7 wins, 100 - 1e-7 does not
    assert at.better(solution(objective=100.0 - 1.02e-7), first)
    assert not at.better(solution(objective=100.0 - 1.0e-7), first)
    # and an absolute 1e-9 at an objective of 0: a start must gain more than round-off
    assert not at.better(solution(objective=-5e-10), solution(objective=0.0))
    assert at.better(solution(objective=-1.1e-9), solution(objective=0.0))
    assert not at.better(solution(objective=50.0, success=False), first)
    assert at.better(solution(objective=500.0), solution(objective=1.0, success=False))
    # the NLP objective counts: cost weight times the stage cost plus the penalty
    assert not at.better(solution(objective=90.0, penalty=20.0), first)
    assert at.better(solution(objective=200.0, cost_weight=0.0, penalty=1.0), first)


def test_tally_counts_every_attempt_in_order():
    tally = Tally()
    with pytest.raises(ValueError, match="Tally.result: no attempt was made"):
        tally.result()
    a = solution(start="shifted", objective=5.0, violation=0.3, iterations=4)  # relaxed
    b = solution(start="cold", objective=7.0, iterations=6)  # reaches the target, costs more
    c = solution(start="toward_target", success=False, iterations=9)
    for s in (a, b, c):
        tally.add(s)
    best = tally.result()
    assert best is a and best.iterations == 19 and best.n_solves == 3
    assert best.starts == ("shifted", "cold", "toward_target") and best.reached_by == ("cold",)
    assert best.defect  # relaxed plan kept although another start reached the target


def test_parallel_batch_is_the_cold_solvers_starts():
    queue = [Attempt("shifted", COLD, W0), Attempt("cold", COLD, W0)]
    head = Attempt("toward_target", COLD, W0)
    assert [a.label for a in at.parallel_batch(queue, head)] == ["shifted", "cold", "toward_target"]
    assert [a.label for a in at.parallel_batch([Attempt("shifted+dual", WARM, W0)], None)] == []
    assert at.parallel_batch(queue, None) == queue


# ---- through MPC.solve -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nn() -> NNARX:
    return NNARX.load(paths.MODELS / "nnarx.json")


def test_the_linear_mpcs_starts():
    mpc = MPC(LIN, horizon=10)
    x = np.array([40.0, 40.0])
    assert mpc.solve(x, 45.0).starts == ("cold",)  # no previous solution
    assert mpc.solve(x, 45.0).starts == ("shifted+dual",)  # the same target: primal and dual warm start
    assert mpc.solve(x, 47.0).starts == ("shifted", "cold")  # a new target: stale multipliers, second guess
    assert mpc.solve(x, 47.0, initial=np.full((10, 2), 0.3)).starts == ("given",)  # the caller's plan alone
    assert mpc.solve(x, 47.0, initial="cold").starts == ("cold",)
    # the warm start was of the soft problem (41 degC: a step the terminal equality allows in 10 steps)
    assert mpc.solve(x, 41.0, terminal="hard").starts == ("cold",)
    assert mpc.solve(x, 41.0, terminal="hard").starts == ("shifted+dual",)
    # a failed solve leaves no warm start: 47 degC is beyond 10 steps of full heat with the equality
    infeasible = mpc.solve(x, 47.0, terminal="hard")
    assert not infeasible.success and mpc.solve(x, 47.0, terminal="hard").starts == ("cold",)
    # an offset-free MPC's setpoint: the target is unchanged while the setpoint is, whatever r
    mpc.solve(x, 47.0, setpoint=47.0)
    assert mpc.solve(x, 47.2, setpoint=47.0).starts == ("shifted+dual",)
    assert mpc.solve(x, 47.2, setpoint=47.5).starts == ("shifted", "cold")
    primal = MPC(LIN, horizon=10, dual_warm_start=False, second_guess=False)
    primal.solve(x, 45.0)
    assert primal.solve(x, 45.0).starts == ("shifted",) and primal.solve(x, 46.0).starts == ("shifted",)


def test_the_nnarx_mpcs_starts_include_the_heading_plan(nn):
    mpc = MPC(nn)
    x = mpc.equilibrium(45.0).x
    first = mpc.solve(x, 45.0)
    assert first.starts == ("cold", "toward_target")  # the first tick is a change of the target
    steady = mpc.solve(x, 45.0)
    assert steady.starts[0] == "shifted+dual" and steady.success
    step = mpc.solve(x, 55.0)
    assert step.starts == ("shifted", "cold", "toward_target") and step.n_solves == 3
    assert set(step.reached_by) <= set(step.starts) and step.start in step.starts
    single = MPC(nn, multi_start=False)
    single.solve(x, 45.0)
    assert single.solve(x, 55.0).starts == ("shifted", "cold")


def test_no_second_start_once_half_the_wall_time_is_spent(nn):
    """With max_wall_time far below one solve, only the first attempt runs (IPOPT stops it as well)."""
    mpc = MPC(nn, max_wall_time=1e-6)
    sol = mpc.solve(mpc.equilibrium(45.0).x, 55.0)
    assert sol.starts == ("cold",) and sol.n_solves == 1 and not sol.success


def test_a_failed_dual_warm_start_gets_the_cold_guess(monkeypatch):
    mpc = MPC(LIN, horizon=10)
    x = np.array([40.0, 40.0])
    mpc.solve(x, 45.0)

    def failing(**kwargs):
        raise RuntimeError("warm start broke")  # as CasADi raises for a failed evaluation inside IPOPT

    monkeypatch.setattr(mpc, "_solver_warm", failing)
    sol = mpc.solve(x, 45.0)
    assert sol.starts == ("shifted+dual", "cold") and sol.start == "cold" and sol.success
    no_second = MPC(LIN, horizon=10, second_guess=False)
    no_second.solve(x, 45.0)
    monkeypatch.setattr(no_second, "_solver_warm", failing)
    failed = no_second.solve(x, 45.0)
    assert failed.starts == ("shifted+dual",) and failed.status == "exception" and not failed.success


def test_the_heading_start_is_decided_once_the_queue_is_empty(nn, monkeypatch):
    """Same target, a failed dual warm start: the cold guess comes next and, once it has converged to the
    target, no heading start follows (the multi-start looks at the kept solution when the queue runs out)."""
    mpc = MPC(nn)
    x = mpc.equilibrium(45.0).x
    mpc.solve(x, 45.0)

    def failing(**kwargs):
        raise RuntimeError("warm start broke")

    monkeypatch.setattr(mpc, "_solver_warm", failing)
    sol = mpc.solve(x, 45.0)
    assert sol.success and not sol.terminal_relaxed
    assert sol.starts == ("shifted+dual", "cold") and sol.start == "cold"
