"""The compiled QP solver of the linear MPC (tcu_lib.control.linear_qp) against independent routes.

References: IPOPT at tol 1e-10 on the same NLP (the objective; the QP has degenerate directions, so plans are
compared only where the optimum is unique), CasADi's derivatives of that NLP for the KKT conditions at the
returned point, and ``OCP.evaluate`` for the outputs and costs the solver reports. The CasADi QP solvers'
tests (``tests/test_qp.py``) run on this solver too (it is one of ``QP_SOLVERS``): the hand-built QP's plan,
the closed-loop costs against IPOPT, the infeasible hard problem.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tcu_lib.control import MPC
from tcu_lib.control.linear_qp import CompiledQP, Layout, load
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX

LIN = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)  # as in tests/test_mpc.py
#: A unit without a cooler (u_cool fixed at 0) and one with the heat-loss term (an affine f).
NO_COOLER = LinearModel(a=0.3, b_h=0.9, b_c=0.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
LOSS = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01, ell=0.02, T_loss=20.0)


def _states(n: int, seed: int, steps: tuple[float, float] = (-12.0, 12.0)):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        T = rng.uniform(35.0, 70.0)
        yield np.array([T, T + rng.uniform(-1.0, 1.0)]), T + rng.uniform(*steps)


def _problem(mpc: MPC, x: np.ndarray, r: float, hard: bool = False, cost_weight: float = 1.0):
    eq = mpc.equilibrium(r)
    p = mpc.ocp.param(x, r, eq.x, mpc.rho, cost_weight)
    lbx, ubx = mpc.ocp.bounds(hard, eq)
    w0 = mpc.ocp.guess(x, np.tile(eq.u, (mpc.horizon, 1)), eq, hard)
    return {"x0": w0, "p": p, "lbx": lbx, "ubx": ubx}


@pytest.mark.parametrize(("model", "terminal"), [(LIN, "soft"), (NO_COOLER, "soft"), (LOSS, "soft"),
                                                (LIN, "hard"), (LOSS, "hard")],
                         ids=["paper", "no_cooler", "heat_loss", "paper-hard", "heat_loss-hard"])
def test_objective_equals_ipopts(model, terminal):
    """From 12 states and references the objective equals IPOPT's at tol 1e-10 to 1e-7 relative (the MPC's
    tol 1e-8 on the duality gap relative to the objective; measured 7e-8 at most over the 400 ticks of
    benchmarks/bench_mpc.py), and the terminal violation agrees to 1e-6 K. Soft terminal: steps of up to
    12 K, feasible and relaxed ones; hard: steps of up to 4 K, and a hard terminal that cannot be met is
    skipped (both fail there; a unit without a cooler can never bring its heater side back down, so it has
    no hard case)."""
    ipopt = MPC(model, tol=1e-10, terminal=terminal)
    comp = MPC(model, qp_solver="compiled", terminal=terminal)
    checked = 0
    for x, r in _states(12, seed=3, steps=(-12.0, 12.0) if terminal == "soft" else (-4.0, 4.0)):
        ref, sol = ipopt.solve(x, r, initial="cold"), comp.solve(x, r, initial="cold")
        if not ref.success:
            assert terminal == "hard" and not sol.success
            continue
        checked += 1
        assert sol.success and sol.starts == ("cold",)  # no IPOPT retry
        assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-7)
        assert sol.terminal_violation == pytest.approx(ref.terminal_violation, abs=1e-6)
        assert np.all(sol.u_plan >= 0.0) and np.all(sol.u_plan <= model.u_max)
    assert checked >= 6


@pytest.mark.parametrize(("model", "terminal"), [(LIN, "soft"), (NO_COOLER, "soft"), (LOSS, "soft"),
                                                (LIN, "hard"), (LOSS, "hard")],
                         ids=["paper", "no_cooler", "heat_loss", "paper-hard", "heat_loss-hard"])
def test_kkt_conditions_by_casadi(model, terminal):
    r"""The returned point and multipliers satisfy the KKT conditions of ``ocp.nlp`` as CasADi differentiates
    it (an independent route to the gradient): stationarity :math:`\nabla f + J^\top \lambda_g + \lambda_x
    = 0` to 1e-8 of the gradient's scale (the stopping test's tol 1e-8; the scale here is the largest of rho
    (soft), lambda and the largest tracking derivative at the solution), the terminal rows to the stopping
    test's 1e-8 max(1, |x_eq|_1) K, every variable inside its bounds, and complementarity: a multiplier times
    its variable's distance to the bound it pushes toward at most 1e-8 of the objective (at least 1; the
    stopping test bounds their sum so; interior-point multipliers are never exactly zero). Hard terminal:
    steps of up to 3 K to reachable references, where the slacks are fixed and their multipliers are
    nu - rho and -nu - rho."""
    mpc = MPC(model, qp_solver="compiled")
    nlp = mpc.ocp.nlp
    grad = ca.Function("grad", [nlp["x"], nlp["p"]], [ca.gradient(nlp["f"], nlp["x"]),
                                                      ca.jacobian(nlp["g"], nlp["x"]), nlp["g"]])
    hard = terminal == "hard"
    checked = 0
    for x, r in _states(8, seed=5, steps=(-3.0, 3.0) if hard else (-12.0, 12.0)):
        if hard and not mpc.equilibrium(r).reachable:
            continue  # the heat-loss unit cannot hold T >= ~58 degC: no hard target (IPOPT: infeasible)
        checked += 1
        for cost_weight in (1.0, 0.0):  # 0: the feasibility problem of largest_feasible_step
            args = _problem(mpc, x, r, hard=hard, cost_weight=cost_weight)
            out = mpc._solver_cold(**args)
            assert mpc._solver_cold.stats()["success"]
            w, lam_x, lam_g = out["x"], out["lam_x"], out["lam_g"]
            g_f, J, g = (np.array(v) for v in grad(w, args["p"]))
            stat = g_f.ravel() + J.T @ lam_g + lam_x
            scale = max(1.0, 0.0 if hard else mpc.rho, cost_weight * mpc.lam,
                        2.0 * cost_weight * float(np.abs(out["y"][:-1] - r).max()))
            assert np.abs(stat).max() <= 1e-8 * scale
            assert np.abs(g).max() <= 1e-8 * max(1.0, float(np.abs(mpc.equilibrium(r).x).sum()))
            lo, hi = args["lbx"], args["ubx"]
            assert np.all(w >= lo) and np.all(w <= hi)
            free = hi > lo  # (a fixed input's multiplier is whatever stationarity needs, checked above)
            below, above = np.maximum(-lam_x, 0.0), np.maximum(lam_x, 0.0)  # CasADi's sign convention
            gap = 1e-8 * max(1.0, abs(out["f"]))
            assert np.all((below * (w - lo))[free] <= gap)
            upper = free & np.isfinite(hi)
            assert np.all(above[upper] * (hi - w)[upper] <= gap)
            assert np.all(above[~np.isfinite(hi)] == 0.0)
    assert checked >= 4  # (measured: residuals of at most 8e-10 of the scale)


def test_reported_outputs_equal_ocp_evaluate():
    """The outputs, terminal state and cost parts the solver returns (so that the MPC need not evaluate the
    plan) equal ``OCP.evaluate`` of its plan to round-off, and ``f`` is their weighted sum (stage-cost weight
    0.5 here, so that a missing weight shows)."""
    mpc = MPC(LOSS, qp_solver="compiled")
    for x, r in _states(5, seed=7):
        args = _problem(mpc, x, r, cost_weight=0.5)
        out = mpc._solver_cold(**args)
        y, x_N, stage, penalty = (np.array(v).ravel() for v in mpc.ocp.evaluate(out["x"], args["p"]))
        np.testing.assert_allclose(out["y"], y, rtol=1e-13, atol=1e-11)
        np.testing.assert_allclose(out["x_N"], x_N, rtol=1e-13, atol=1e-11)
        assert out["stage"] == pytest.approx(float(stage[0]), rel=1e-12)
        assert out["penalty"] == pytest.approx(float(penalty[0]), rel=1e-12, abs=1e-12)
        assert out["f"] == pytest.approx(0.5 * out["stage"] + out["penalty"], rel=1e-12)
        np.testing.assert_array_equal(out["U"].ravel(), out["x"][:2 * mpc.horizon])


def test_no_state_carried_between_calls():
    """The solver's work memory is reused across calls; a problem solved after others gives the bytes a fresh
    solver gives (the reason hpipm stays off reused buffers, tcu_lib.control.fastcall)."""
    mpc = MPC(LIN, qp_solver="compiled")
    problems = [_problem(mpc, x, r, hard=k % 3 == 2) for k, (x, r) in enumerate(_states(6, seed=11))]
    for args in problems:
        mpc._solver_cold(**args)
    last = mpc._solver_cold(**problems[0])
    fresh = CompiledQP(mpc.ocp, tol=mpc.tol)(**problems[0])
    for key in ("x", "lam_x", "lam_g", "y", "x_N"):
        assert last[key].tobytes() == fresh[key].tobytes(), key
    assert (last["f"], last["stage"]) == (fresh["f"], fresh["stage"])


def test_other_horizon_and_lambda():
    """A horizon of 12 and lambda = 5: the same agreement with IPOPT (the C side takes Np and lambda from
    the OCP)."""
    ipopt = MPC(LIN, horizon=12, lam=5.0, tol=1e-10)
    comp = MPC(LIN, horizon=12, lam=5.0, qp_solver="compiled")
    for x, r in _states(6, seed=13):
        ref, sol = ipopt.solve(x, r, initial="cold"), comp.solve(x, r, initial="cold")
        assert ref.success and sol.success and sol.starts == ("cold",)
        assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-7)


def test_iteration_limit_falls_back_to_ipopt():
    """A solve stopped by the iteration limit is a failure with IPOPT's status name, and the MPC solves the
    same problem again with IPOPT (start ``cold/ipopt``), which succeeds."""
    mpc = MPC(LIN, qp_solver="compiled")
    mpc._solver_cold = CompiledQP(mpc.ocp, max_iter=2)
    x, r = np.array([45.0, 44.0]), 52.0
    out = mpc._solver_cold(**_problem(mpc, x, r))
    assert out["x"].shape == (mpc.ocp.V.n,)
    assert mpc._solver_cold.stats()["return_status"] == "Maximum_Iterations_Exceeded"
    assert not mpc._solver_cold.stats()["success"] and mpc._solver_cold.stats()["iter_count"] == 2
    sol = mpc.solve(x, r)
    assert sol.success and sol.starts == ("cold", "cold/ipopt") and sol.n_solves == 2


def test_nonfinite_parameters_are_reported():
    """A NaN in the parameters (a corrupt state that got past the MPC's own checks) stops the solve with
    ``Invalid_Number_Detected`` at once."""
    mpc = MPC(LIN, qp_solver="compiled")
    args = _problem(mpc, np.array([45.0, 44.0]), 50.0)
    args["p"] = args["p"].copy()
    args["p"][0] = np.nan
    mpc._solver_cold(**args)
    st = mpc._solver_cold.stats()
    assert st["return_status"] == "Invalid_Number_Detected" and not st["success"] and st["iter_count"] == 0


def test_errors():
    nn = NNARX(N=2, hidden=3, n_u=2, n_y=1, seed=0)
    with pytest.raises(ValueError, match="qp_solver applies to the linear model"):
        MPC(nn, horizon=4, qp_solver="compiled")
    ms = MPC(LIN, formulation="multiple_shooting")
    with pytest.raises(ValueError, match=r"CompiledQP: only the linear model's condensed problem .* linear / "
                                         r"'multiple_shooting'"):
        CompiledQP(ms.ocp)
    ocp = MPC(LIN).ocp
    with pytest.raises(ValueError, match=r"CompiledQP: max_iter must be an integer >= 1, got 0"):
        CompiledQP(ocp, max_iter=0)
    with pytest.raises(ValueError, match=r"CompiledQP: tol must be a positive number, got -1.0"):
        CompiledQP(ocp, tol=-1.0)
    with pytest.raises(ValueError, match=r"CompiledQP: tol must be a positive number, got True"):
        CompiledQP(ocp, tol=True)
    assert CompiledQP(ocp, max_iter=np.int64(5)).opts[1] == 5.0  # a numpy integer is an integer


def test_bad_bounds_are_refused():
    """Bounds the C side cannot solve with raise (instead of being ignored): slacks neither [0, inf) nor
    [0, 0], infinite or crossed input bounds, terminal rows that are not equalities."""
    mpc = MPC(LIN, qp_solver="compiled")
    qp = mpc._solver_cold
    args = _problem(mpc, np.array([45.0, 44.0]), 50.0)
    n = 2 * mpc.horizon
    bad = dict(args, ubx=args["ubx"].copy())
    bad["ubx"][n] = 5.0  # a finite upper bound on a slack
    msg = (r"slacks' bounds must be \[0, inf\) \(soft terminal\) or \[0, 0\] \(hard\), got lbx "
           r"\[0.0, 0.0, 0.0, 0.0\], ubx \[5.0, inf, inf, inf\]")
    with pytest.raises(ValueError, match=msg):
        qp(**bad)
    bad = dict(args, lbx=args["lbx"].copy())
    bad["lbx"][3] = -np.inf
    with pytest.raises(ValueError, match=r"input bounds must be finite with lbx <= ubx"):
        qp(**bad)
    bad = dict(args, lbx=args["lbx"].copy())
    bad["lbx"][3] = 2.0  # above its upper bound 1
    with pytest.raises(ValueError, match=r"input bounds must be finite with lbx <= ubx"):
        qp(**bad)
    with pytest.raises(ValueError, match=r"terminal rows are equalities \(lbg = ubg = 0\), got lbg -1.0"):
        qp(**args, lbg=-1.0)


def test_layout_matches_the_c_side():
    """The buffer's offsets, field by field, and its length in Python and in C agree for several horizons
    (the constructor checks the same for its own); ``lqp_solve`` takes its pointers from the same C
    function."""
    lib = load()
    for Np in (1, 7, 30, 61):
        layout = Layout(Np)
        assert layout.offsets() == Layout.c_offsets(Np)
        assert len(layout.offsets()) == len(layout.slices) + 1 and lib.lqp_buffer_size(Np) == layout.n


_MODELS = {"paper": LIN, "no_cooler": NO_COOLER, "heat_loss": LOSS}
_MPCS: dict = {}


@settings(max_examples=40, deadline=None)
@given(model=st.sampled_from(sorted(_MODELS)), horizon=st.sampled_from([1, 2, 5, 12, 30, 45]),
       lam=st.sampled_from([0.0, 5.0, 50.0]), T=st.floats(20.0, 90.0), dx=st.floats(-5.0, 5.0),
       r=st.floats(20.0, 90.0), rho=st.sampled_from([1.0, 100.0, 1e4]),
       cost_weight=st.sampled_from([0.0, 1.0]), terminal=st.sampled_from(["soft", "hard"]))
def test_random_problems_match_ipopt(model, horizon, lam, T, dx, r, rho, cost_weight, terminal):
    """Wherever IPOPT (tol 1e-10) solves a random problem, the MPC on the compiled QP solves it too, with
    IPOPT's objective to 1e-6 relative (near 0: 1e-8 rho absolute): by the compiled solver itself, or, where
    that fails (by hand, 1 of 600 such problems: a hard terminal, horizon 45, short steps up to the iteration
    limit), by its IPOPT retry. A hard terminal on an unreachable reference is left out (below)."""
    key = (model, horizon, lam)
    if key not in _MPCS:  # built once per model, horizon and lambda (a build takes ~0.05 s)
        _MPCS[key] = (MPC(_MODELS[model], horizon=horizon, lam=lam, qp_solver="compiled"),
                      MPC(_MODELS[model], horizon=horizon, lam=lam, tol=1e-10))
    comp, ipopt = _MPCS[key]
    # a hard terminal on an unreachable reference: the target's input sits on its bound (u_eq = 1), so the
    # feasible set has no interior; interior-point methods stall there, and IPOPT's own answers from two
    # starts differ (by hand: 40.56 and 39.87 from the same problem): no reference to compare with
    assume(terminal == "soft" or comp.equilibrium(r).reachable)
    x = np.array([T + dx, T])
    kw = {"initial": "cold", "rho": rho, "cost_weight": cost_weight, "terminal": terminal}
    ref, sol = ipopt.solve(x, r, **kw), comp.solve(x, r, **kw)
    if ref.success:
        assert sol.success and sol.starts[0] == "cold"
        # abs, where f is ~0: the stopping test bounds the duality gap by tol * max(1, |f|) = 1e-8 and the
        # dual residual by tol times the gradient's scale (at least rho), so a slack of a few 1e-9 K may be
        # left, which costs rho times that (measured: 1.8e-7 with rho = 1, 1.9e-5 with rho = 1e4, both the
        # feasibility problem of horizon 45 and IPOPT's 4e-9)
        assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-6, abs=max(1e-6, 1e-8 * rho))


def test_compiled_solver_alone_rarely_needs_ipopt():
    """The IPOPT retry must stay the exception: over 150 seeded random problems of the kinds above that IPOPT
    solves (hard terminals on unreachable references left out), the compiled solver alone succeeds on all but
    at most 2 (measured by hand: 1 failure in 600), with IPOPT's objective as in the test above."""
    rng = np.random.default_rng(2026)
    failures, solved = 0, 0
    for _ in range(150):
        model = sorted(_MODELS)[rng.integers(3)]
        horizon, lam = int(rng.choice([1, 2, 5, 12, 30, 45])), float(rng.choice([0.0, 5.0, 50.0]))
        key = (model, horizon, lam)
        if key not in _MPCS:
            _MPCS[key] = (MPC(_MODELS[model], horizon=horizon, lam=lam, qp_solver="compiled"),
                          MPC(_MODELS[model], horizon=horizon, lam=lam, tol=1e-10))
        comp, ipopt = _MPCS[key]
        T, r = rng.uniform(20.0, 90.0), rng.uniform(20.0, 90.0)
        x = np.array([T + rng.uniform(-5.0, 5.0), T])
        rho, cost_weight = float(rng.choice([1.0, 100.0, 1e4])), float(rng.choice([0.0, 1.0]))
        terminal = "hard" if rng.random() < 0.5 else "soft"
        if terminal == "hard" and not comp.equilibrium(r).reachable:
            continue
        kw = {"initial": "cold", "rho": rho, "cost_weight": cost_weight, "terminal": terminal}
        ref = ipopt.solve(x, r, **kw)
        if not ref.success:
            continue
        sol = comp.solve(x, r, **kw)
        solved += 1
        failures += sol.starts != ("cold",)
        assert sol.success
        assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-6, abs=max(1e-6, 1e-8 * rho))
    assert solved >= 80 and failures <= 2
