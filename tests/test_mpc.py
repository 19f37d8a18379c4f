"""Tests of the economic MPC of eqs. (14)-(18) (tcu_lib.control) with the linear model and the NNARX.

Models are real, with chosen parameters: the linear model of eq. (4) with the study's typical numbers, and an
NNARX trained (seeded, 300 epochs) on PI data from the simulated plant. The checks are analytic values,
independent routes (an independent QP solver, a linear program, CasADi's own derivatives, grid searches,
filterpy run by hand, the models' own numpy/torch simulators) and the documented fallbacks.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, linprog

from tcu_lib import paths
from tcu_lib.control import (
    INPUT_SNAP,
    MPC,
    RHO,
    STATUS_CODES,
    TERMINAL_TOL,
    EquilibriumSolver,
    Unreachable,
    equilibrium,
    largest_feasible_step,
    snap_inputs,
    stage_cost,
    trap_scan,
)
from tcu_lib.control.estimators import HistoryEstimator, KalmanEstimator
from tcu_lib.control.ocp import OCP
from tcu_lib.data import dataset, resample
from tcu_lib.events import Fallback
from tcu_lib.loop.references import Steps
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX, train
from tcu_lib.plant import TCUPlant
from tcu_lib.settings import LAMBDA
from tcu_lib.study import experiments

# all tests of this module on one xdist worker: the trained model and the built MPCs are shared fixtures
pytestmark = pytest.mark.xdist_group("mpc")

NP = 30  # horizon of the paper


# ------------------------------------------------------------------------------------------------- models
@pytest.fixture(scope="module")
def lin() -> LinearModel:
    """Eq. (4) with typical numbers of the water unit: 0.7 K per 6 s at full heating, -2 K at full cooling."""
    return LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)


@pytest.fixture(scope="module")
def plant_data():
    """PI closed-loop data from the simulated water unit (two 2400 s training runs, one 1800 s validation),
    the gains and reference ranges of notebook 01."""
    refs, val = dataset.identification_references(0, 2, 2400, 1800, 30.0, 80.0, 120.0, 600.0)
    logs = dataset.collect("water", [*refs, val], dataset.experiment_seeds(0, 3), Kp=0.25, Ki=0.004)
    return [resample(d) for d in logs[:2]], resample(logs[2])


@pytest.fixture(scope="module")
def nn(plant_data) -> NNARX:
    """The paper's architecture (N = 8, 10 tanh neurons), 300 seeded epochs (~5 s): a rough but real model
    (free-run validation RMSE about 1.4 K; steady duties of a few percent, as the plant's)."""
    tr, va = plant_data
    res = train(None, tr, va, max_epochs=300, seed=0, progress=False, input_bounds=(0.0, 1.0))
    return res.model


@pytest.fixture(scope="module")
def nn_state(nn, plant_data) -> np.ndarray:
    """A measured NNARX state (eq. 7) from the validation data, away from any steady state."""
    return nn.initial_state(plant_data[1], 60).numpy()


@pytest.fixture(scope="module")
def mpc_nn(nn) -> MPC:
    return MPC(nn)


@pytest.fixture(scope="module")
def mpc_lin(lin) -> MPC:
    return MPC(lin)


def rollout_nn(nn: NNARX, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """y_0..y_Np by the model's own torch simulator (independent of the CasADi export)."""
    with torch.no_grad():
        y = nn.simulate(torch.as_tensor(x0), torch.as_tensor(U)).numpy()[:, 0]
    return np.concatenate([[x0[-3]], y])


def rollout_lin(lin: LinearModel, x0: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outputs y_0..y_Np and states by the model's numpy simulator."""
    x, _ = lin.simulate(U, x0)
    return x[:, 1], x


# ------------------------------------------------------------------------------------- stage cost, eq. (14)
def test_stage_cost_by_hand():
    # (41 - 40)^2 + 50 (0.2 + 0) = 11; arrays broadcast
    assert stage_cost(41.0, (0.2, 0.0), 40.0) == pytest.approx(11.0, abs=1e-12)
    np.testing.assert_allclose(stage_cost(np.array([40.0, 42.0]), np.array([[0.0, 0.1], [0.0, 0.0]]), 40.0),
                               [5.0, 4.0], atol=1e-12)
    # a float output against a plan of inputs still broadcasts (not the one-stage path of Python floats)
    np.testing.assert_allclose(stage_cost(41.0, np.array([[0.0, 0.1], [0.2, 0.0]]), 40.0), [6.0, 11.0],
                               atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(y=st.floats(-1e200, 1e200), r=st.floats(-100.0, 200.0), uh=st.floats(0.0, 1.0), uc=st.floats(0.0, 1.0))
def test_stage_cost_of_python_floats_equals_numpys(y, r, uh, uc):
    """One stage in Python floats (the MPC's check of the model) gives numpy's value to the bit; an
    overflow of the square is inf, as in numpy, not an OverflowError."""
    u = np.array([uh, uc])
    with np.errstate(over="ignore"):
        ref = float((np.asarray(y) - r) ** 2 + LAMBDA * (u[..., 0] + u[..., 1]))
    got = stage_cost(y, u, r)
    assert type(got) is float and (got == ref or (math.isinf(got) and math.isinf(ref)))
    assert stage_cost(1e200, u, 0.0) == math.inf


@settings(max_examples=300, deadline=None)
@given(u=st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, INPUT_SNAP, 1.0 - INPUT_SNAP, 0.5 * INPUT_SNAP, 1.0 - 0.5 * INPUT_SNAP]), max_size=6))
def test_snap_inputs_clips_and_snaps(u):
    """Clipped to [0, 1], then within INPUT_SNAP of a bound set to it (a +0, never -0); NaN stays NaN."""
    a = np.array(u, dtype=float)
    ref = np.clip(a, 0.0, 1.0)
    ref = np.where(ref < INPUT_SNAP, 0.0, np.where(ref > 1.0 - INPUT_SNAP, 1.0, ref))
    got = snap_inputs(a)
    assert got.shape == a.shape
    np.testing.assert_array_equal(got, ref)
    assert not np.signbit(got[got == 0.0]).any()
    assert snap_inputs(a.reshape(-1, 1)).shape == (len(u), 1)


# ---------------------------------------------------------------------------------- equilibrium, eq. (15)
@pytest.mark.parametrize("r", [30.0, 55.0, 80.0])
def test_linear_equilibrium_closed_form_and_full_nlp_agree(lin, r):
    x, u, y = equilibrium(lin, r)
    # eq. (4): any temperature is a steady state with u = 0, and l = 0 there, so x_eq = [r, r], u_eq = 0
    np.testing.assert_array_equal(x, [r, r])
    np.testing.assert_array_equal(u, [0.0, 0.0])
    assert y == r
    eq = EquilibriumSolver(lin, method="nlp").solve(r)
    # IPOPT at tol 1e-12 (interior point: u stays ~1e-12 above its bound); 1e-6 K / 1e-6 are far above that
    np.testing.assert_allclose(eq.x, [r, r], atol=1e-6)
    np.testing.assert_allclose(eq.u, [0.0, 0.0], atol=1e-6)
    assert eq.residual <= 1e-8 and eq.reachable


@pytest.mark.parametrize("r", [35.0, 45.0, 60.0, 70.0])
def test_nnarx_equilibrium_fixed_point_and_two_routes(nn, r):
    eq = EquilibriumSolver(nn).solve(r)
    assert eq.reachable and eq.method == "structured"
    # x = f(x, u) by the model's own torch step (not the CasADi export the solver used); float64 round-off of
    # one network evaluation is ~1e-13 K, so 1e-8 checks the solver's tol-1e-12 solution
    with torch.no_grad():
        x_next = nn.step(torch.as_tensor(eq.x), torch.as_tensor(eq.u)).numpy()
    np.testing.assert_allclose(x_next, eq.x, atol=1e-8, rtol=0)
    # the structure x_eq = [y; u; ...; y; u]
    np.testing.assert_array_equal(eq.x, np.tile([eq.y, *eq.u], nn.N))
    # the full-state NLP of eq. (15) (26 variables) reaches the same optimum
    full = EquilibriumSolver(nn, method="nlp").solve(r)
    assert full.cost == pytest.approx(eq.cost, rel=1e-9, abs=1e-9)
    np.testing.assert_allclose(full.u, eq.u, atol=1e-6)
    # economic offset: eq. (15) trades a little tracking for energy; the optimum has y within 1 K of r
    assert abs(eq.y - r) < 1.0


def test_nnarx_equilibrium_beats_a_grid_of_steady_states(nn):
    """No steady state found by an independent root search on a grid of inputs has a lower stage cost."""
    r = 55.0
    eq = EquilibriumSolver(nn).solve(r)
    grid = [(uh, 0.0) for uh in np.linspace(0, 0.3, 31)] + [(0.0, uc) for uc in np.linspace(0, 0.3, 31)] + [
        (uh, uc) for uh in np.linspace(0.02, 0.2, 4) for uc in np.linspace(0.02, 0.2, 4)]
    ys = np.linspace(r - 25.0, r + 25.0, 201)

    def residual(y, u):  # eta([y; u; ...], u) - y by the torch model
        with torch.no_grad():
            x = torch.as_tensor(np.tile([y, *u], nn.N))
            return float(nn.eta(x, torch.as_tensor(u, dtype=torch.float64))) - y

    costs = []
    for u in grid:
        res = np.array([residual(y, u) for y in ys])
        for i in np.flatnonzero(np.sign(res[:-1]) != np.sign(res[1:])):
            y_ss = brentq(residual, ys[i], ys[i + 1], args=(u,), xtol=1e-12)
            costs.append(float(stage_cost(y_ss, u, r)))
    assert len(costs) > 20
    # IPOPT's optimum is at least as good as every grid point (1e-9: the solvers' tolerance)
    assert eq.cost <= min(costs) + 1e-9


def test_unreachable_reference_is_reported(nn):
    with pytest.raises(Unreachable, match="not reachable") as info:
        equilibrium(nn, 200.0)
    near = info.value.nearest
    assert not near.reachable and near.gap > 1.0 and near.residual <= 1e-8
    assert isinstance(info.value, ValueError)
    # a reachable one does not raise, and its gap is 0 to the reachability tolerance
    assert EquilibriumSolver(nn).solve(50.0).gap <= 1e-6


def test_sqp_route_of_the_equilibrium_equals_ipopts(nn):
    """nlp_solver="sqp" (CasADi's sqpmethod, the compiled NN-MPC's route) reaches IPOPT's solutions of both
    3-variable problems: reachable and unreachable references, inputs on and off their bounds. 1e-9: both
    stop at tolerance 1e-12 and the output is polished to round-off; measured 1.1e-12 at most (an interior
    point leaves an idle actuator ~1e-15 above 0, the SQP's active set puts it at 0)."""
    ipopt, sqp = EquilibriumSolver(nn), EquilibriumSolver(nn, nlp_solver="sqp")
    assert sqp.nlp_solver == "sqp" and ipopt.nlp_solver == "ipopt"
    seen = set()
    for r in (5.0, 20.0, 38.0, 45.0, 52.0, 60.0, 75.0, 95.0, 200.0):
        a, b = ipopt.solve(r), sqp.solve(r)
        assert a.reachable == b.reachable
        seen.add(a.reachable)
        np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)
        assert b.y == pytest.approx(a.y, abs=1e-9) and b.gap == pytest.approx(a.gap, abs=1e-9)
        assert b.cost == pytest.approx(a.cost, abs=1e-9) and b.residual <= 1e-8
    assert seen == {True, False}  # both kinds of reference were checked
    with pytest.raises(ValueError, match=r"nlp_solver must be 'ipopt' or 'sqp', got 'newton'"):
        EquilibriumSolver(nn, nlp_solver="newton")
    # the linear model's closed form and the full-state check need no SQP route
    assert EquilibriumSolver(nn, method="nlp", nlp_solver="sqp").nlp_solver == "ipopt"


def test_sqp_route_falls_back_to_ipopt(nn, monkeypatch):
    """SQP solves that cannot converge (one iteration allowed) leave the answer to IPOPT: the same result."""
    import importlib

    eqm = importlib.import_module("tcu_lib.control.equilibrium")  # the package exports a function so named
    monkeypatch.setattr(eqm, "SQP_OPTIONS", {**eqm.SQP_OPTIONS, "max_iter": 1})
    sqp = EquilibriumSolver(nn, nlp_solver="sqp")
    a, b = EquilibriumSolver(nn).solve(45.0), sqp.solve(45.0)
    assert not sqp._sqp[0].stats()["success"]  # its economic solves did fail
    np.testing.assert_array_equal(b.u, a.u)
    assert b.y == a.y and b.reachable


# ---------------------------------------------------------------------------------------- OCP, eq. (16)
@pytest.mark.parametrize("formulation", ["lifted", "multiple_shooting"])
def test_nnarx_solution_terminal_bounds_and_model(nn, nn_state, formulation):
    mpc = MPC(nn, formulation=formulation)
    r = float(nn_state[-3]) + 4.0
    sol = mpc.solve(nn_state, r)
    assert sol.success and not sol.terminal_relaxed
    assert sol.terminal_violation <= 1e-6  # terminal equality (16e)
    assert np.all(sol.u_plan >= -1e-8) and np.all(sol.u_plan <= 1 + 1e-8)  # (16d)
    # the last N inputs equal u_eq: the input entries of x_Np = x_eq
    np.testing.assert_allclose(sol.u_plan[-nn.N:], np.tile(sol.u_eq, (nn.N, 1)), atol=1e-6)
    # the plan obeys the model: the torch simulator from x gives y_plan (1e-6 K: IPOPT's constraint tol)
    np.testing.assert_allclose(rollout_nn(nn, nn_state, sol.u_plan), sol.y_plan, atol=1e-6)
    # the reported objective is eq. (16a) recomputed from the plan
    J = float(np.sum(stage_cost(sol.y_plan[:-1], sol.u_plan, r)))
    assert sol.objective == pytest.approx(J, rel=1e-9)
    assert sol.penalty <= 1e-4 and sol.u_plan.shape == (NP, 2) and sol.y_plan.shape == (NP + 1,)


@pytest.mark.parametrize("formulation", ["lifted", "multiple_shooting"])
def test_linear_solution_terminal_bounds_and_model(lin, formulation):
    mpc = MPC(lin, formulation=formulation)
    x0, r = np.array([41.0, 40.0]), 46.0
    sol = mpc.solve(x0, r)
    assert sol.success and sol.terminal_violation <= 1e-6
    assert np.all(sol.u_plan >= -1e-8) and np.all(sol.u_plan <= 1 + 1e-8)
    y, x = rollout_lin(lin, x0, sol.u_plan)
    np.testing.assert_allclose(y, sol.y_plan, atol=1e-8)
    np.testing.assert_allclose(x[-1], [r, r], atol=1e-6)


@pytest.mark.slow
def test_formulations_agree_from_a_common_guess(nn, nn_state, lin):
    """Same objective from the same initial guess: lifted vs the paper's multiple shooting (vs single)."""
    # tight IPOPT tolerance so that the comparison measures the formulations, not the stopping test
    cases = [(nn, nn_state, float(nn_state[-3]) + 3.0, ("lifted", "multiple_shooting", "single_shooting")),
             (nn, nn_state, float(nn_state[-3]) - 2.0, ("lifted", "multiple_shooting")),
             (nn, nn_state, float(nn_state[-3]) + 30.0, ("lifted", "multiple_shooting")),  # relaxed
             (lin, np.array([42.0, 40.0]), 47.0, ("lifted", "multiple_shooting"))]
    for model, x0, r, forms in cases:
        mpcs = [MPC(model, formulation=f, tol=1e-10) for f in forms]
        U = np.tile(mpcs[0].equilibrium(r).u, (NP, 1))
        sols = [m.solve(x0, r, initial=U) for m in mpcs]
        assert all(s.success for s in sols), [s.status for s in sols]
        J = [s.nlp_objective for s in sols]
        # 1e-6 relative (the required agreement); measured agreement is ~1e-14
        assert max(J) - min(J) <= 1e-6 * abs(J[0]), (forms, J)
        assert len({s.terminal_relaxed for s in sols}) == 1


def test_hand_written_derivatives_equal_casadi(nn, mpc_nn):
    """The matrix-form Jacobian and Lagrangian Hessian of the lifted NNARX problem equal CasADi's AD."""
    ocp = OCP(mpc_nn.m, NP, 50.0, "lifted", derivatives="casadi")
    w, p = ocp.nlp["x"], ocp.nlp["p"]
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ocp.G.n)
    L = lam_f * ocp.nlp["f"] + ca.dot(lam_g, ocp.nlp["g"])
    ref = ca.Function("ref", [w, p, lam_f, lam_g],
                      [ca.jacobian(ocp.nlp["g"], w), ca.triu(ca.hessian(L, w)[0])])
    jac, hess = mpc_nn.ocp.options["jac_g"], mpc_nn.ocp.options["hess_lag"]
    rng = np.random.default_rng(1)
    eq = mpc_nn.equilibrium(50.0)
    for _ in range(3):
        wv = rng.uniform(0.0, 1.0, ocp.V.n)
        wv[ocp.V.slices["Y"]] = rng.uniform(40.0, 60.0, NP)
        pv = ocp.param(np.tile([rng.uniform(40, 60), 0.1, 0.0], nn.N), 52.0, eq.x, RHO, rng.uniform(0.5, 2.0))
        lf, lg = rng.uniform(0.5, 2.0), rng.standard_normal(ocp.G.n) * 100.0
        J_ref, H_ref = (np.array(ca.densify(v)) for v in ref(wv, pv, lf, lg))
        g_fast, J_fast = jac(wv, pv)
        H_fast = np.array(ca.densify(hess(wv, pv, lf, lg)))
        # both are exact; they differ by the order of float64 sums: 1e-10 relative to the largest entry
        np.testing.assert_allclose(np.array(ca.densify(J_fast)), J_ref, atol=1e-10 * np.abs(J_ref).max())
        np.testing.assert_allclose(H_fast, H_ref, atol=1e-10 * np.abs(H_ref).max())
        g_ref = np.array(ca.Function("g", [w, p], [ocp.nlp["g"]])(wv, pv)).ravel()
        np.testing.assert_allclose(np.array(g_fast).ravel(), g_ref, atol=1e-10 * np.abs(g_ref).max())


def condensed_qp(lin: LinearModel, x0: np.ndarray, r: float, Np: int, lam: float = 50.0):
    """Eq. (16) with eq. (4) as a dense QP in u = [u_0; ...; u_{Np-1}], built by hand with numpy.

    y_i = C A^i x0 + sum_{j<i} C A^{i-1-j} B u_j, so J = ||F x0 + G u - r||^2 + lam 1'u and the terminal
    equality is A^Np x0 + T u = [r, r].
    """
    A, B, C = lin.A, lin.B, lin.C
    F = np.vstack([C @ np.linalg.matrix_power(A, i) for i in range(Np)])
    G = np.zeros((Np, 2 * Np))
    for i in range(Np):
        for j in range(i):
            G[i, 2 * j:2 * j + 2] = (C @ np.linalg.matrix_power(A, i - 1 - j) @ B).ravel()
    T = np.hstack([np.linalg.matrix_power(A, Np - 1 - j) @ B for j in range(Np)])
    e = F @ x0 - r
    H = 2.0 * G.T @ G
    g = 2.0 * G.T @ e + lam
    b = np.array([r, r]) - np.linalg.matrix_power(A, Np) @ x0
    return H, g, T, b, float(e @ e)


def test_linear_mpc_matches_an_independent_qp(lin):
    """IPOPT on the condensed NLP vs HiGHS (active set) on the QP built by hand: same plan and cost."""
    cases = ((np.array([41.0, 40.0]), 46.0), (np.array([55.0, 57.0]), 50.0), (np.array([43.0, 41.0]), 44.0))
    for x0, r in cases:
        H, g, T, b, c0 = condensed_qp(lin, x0, r, NP)
        qp = ca.conic("qp", "highs", {"h": ca.DM(H).sparsity(), "a": ca.DM(T).sparsity()},
                      {"highs": {"output_flag": False}, "error_on_fail": True})
        ref = qp(h=H, g=g, a=T, lba=b, uba=b, lbx=0.0, ubx=1.0)
        u_ref, J_ref = np.array(ref["x"]).ravel(), float(ref["cost"]) + c0
        for form in ("lifted", "multiple_shooting"):
            sol = MPC(lin, formulation=form, terminal="hard", tol=1e-10).solve(x0, r)
            assert sol.success
            # 1e-6 (the required agreement); measured 1e-12 in u, 1e-13 relative in J (active set vs IPOPT)
            assert sol.objective == pytest.approx(J_ref, rel=1e-6, abs=1e-6)
            np.testing.assert_allclose(sol.u_plan.ravel(), u_ref, atol=1e-6)


def test_exact_penalty_soft_equals_hard_when_feasible(nn, nn_state, lin):
    lams = []
    for model, x0, r in ((nn, nn_state, float(nn_state[-3]) + 5.0), (nn, nn_state, float(nn_state[-3]) - 5.0),
                         (lin, np.array([40.0, 40.0]), 50.0), (lin, np.array([60.0, 60.0]), 45.0)):
        mpc = MPC(model, tol=1e-10)
        U = np.tile(mpc.equilibrium(r).u, (NP, 1))
        soft = mpc.solve(x0, r, terminal="soft", initial=U)
        hard = mpc.solve(x0, r, terminal="hard", initial=U)
        assert soft.success and hard.success and not soft.terminal_relaxed
        assert soft.objective == pytest.approx(hard.objective, rel=1e-6)
        assert soft.penalty <= 1e-6 * soft.objective
        lams.append(hard.lam_terminal)
    # rho exceeds the terminal multipliers of the feasible problems by a wide margin (exactness condition)
    assert max(lams) < RHO / 5, lams


def test_large_step_soft_acts_hard_fails_then_recovers(lin):
    """A weak heater (0.05 K per step): +5 K in 30 steps is infeasible; soft heats fully, hard falls back."""
    weak = LinearModel(a=0.4, b_h=0.05, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    x0 = np.array([40.0, 40.0])
    soft = MPC(weak).solve(x0, 45.0)
    assert soft.success and soft.terminal_relaxed and soft.terminal_violation > 1.0
    np.testing.assert_allclose(soft.u0, [1.0, 0.0], atol=1e-6)  # full heating toward the target
    mpc = MPC(weak, terminal="hard")
    hard = mpc.solve(x0, 45.0)
    assert not hard.success and hard.status in ("Infeasible_Problem_Detected", "Restoration_Failed")
    ok = mpc.solve(x0, 41.0)  # feasible: 0.05 K x 29 steps > 1 K
    assert ok.success and ok.start == "cold" and np.all(np.isfinite(ok.u_plan))


def test_largest_feasible_step_linear_equals_lp(lin, mpc_lin):
    """Bisection on the hard problem's feasibility vs the exact LP max d s.t. x_Np = (T + d) [1, 1]."""
    T = 40.0
    A, B = lin.A, lin.B
    Tm = np.hstack([np.linalg.matrix_power(A, NP - 1 - j) @ B for j in range(NP)])
    for direction in (1, -1):
        # variables (u, d): A^Np [T, T] + Tm u = (T + direction d) [1, 1]  <=>  Tm u - direction d 1 = 0
        A_eq = np.hstack([Tm, -direction * np.ones((2, 1))])
        res = linprog(np.r_[np.zeros(2 * NP), -1.0], A_eq=A_eq, b_eq=np.zeros(2),
                      bounds=[(0, 1)] * (2 * NP) + [(0, None)], method="highs")
        assert res.success
        fs = largest_feasible_step(mpc_lin, T, direction, tol=0.01)
        lo, hi = fs.bracket
        # the LP optimum lies in the final bracket (1e-4 K: the TERMINAL_TOL feasibility threshold)
        assert lo - 1e-4 <= res.x[-1] <= hi + 1e-4, (direction, res.x[-1], fs)
    assert fs.evaluations > 5


def test_largest_feasible_step_nnarx_brackets_feasibility(mpc_nn):
    fs = largest_feasible_step(mpc_nn, 45.0, 1, tol=0.05)
    lo, hi = fs.bracket
    assert 0.5 < lo < 60.0 and hi - lo <= 0.05
    x0 = mpc_nn.equilibrium(45.0).x
    below = mpc_nn.solve(x0, 45.0 + lo - 0.5, terminal="hard", initial="cold")
    above = mpc_nn.solve(x0, 45.0 + hi + 1.0, initial="cold")
    assert below.success and below.terminal_violation <= TERMINAL_TOL
    assert above.success and above.terminal_relaxed  # beyond the largest step the soft constraint acts


# --------------------------------------------------------------------------------- closed-loop protocol
# (the estimators themselves: tests/test_estimators.py)
def test_step_solves_from_the_state_it_is_given(lin):
    """step(x, r) is eq. (17) from x: the same solve as solve(x, r), and no estimation of its own."""
    x = np.array([40.2, 40.0])
    a, b = MPC(lin), MPC(lin)
    u = a.step(x, 47.0)
    sol = b.solve(x, 47.0)
    np.testing.assert_array_equal(u, snap_inputs(sol.u0))
    np.testing.assert_array_equal(a.last.x0, x)
    assert a.info["success"] == 1.0 and a.event == "" and a.fallback == Fallback.NONE
    assert set(a.info) == set(MPC._INFO_KEYS) and all(isinstance(v, float) for v in a.info.values())


def test_make_estimator_matches_the_model(lin, nn):
    assert isinstance(MPC(lin).make_estimator(), KalmanEstimator)
    assert isinstance(MPC(nn).make_estimator(), HistoryEstimator)


def test_no_state_yet_gives_the_safe_input_and_no_solve(lin):
    fresh = MPC(lin)
    assert fresh.step(None, 45.0) == (0.0, 0.0)
    assert "fallback: safe input" in fresh.event and fresh.fallback == Fallback.SAFE_INPUT
    assert fresh.info["n_solves"] == 0.0 and fresh.info["status_code"] == STATUS_CODES["not_solved"]


def test_nonfinite_reference_uses_the_plan_tail_then_recovers(mpc_lin):
    mpc_lin.reset()
    mpc_lin.step(np.array([40.0, 40.0]), 50.0)
    plan = mpc_lin.last.u_plan.copy()
    u = mpc_lin.step(np.array([40.2, 40.1]), float("nan"))
    assert mpc_lin.event.startswith("nonfinite_reference")
    assert "input 1 of the last successful plan" in mpc_lin.event
    np.testing.assert_array_equal(u, snap_inputs(plan[1]))
    assert mpc_lin.fallback == Fallback.BAD_REFERENCE | Fallback.PLAN
    assert mpc_lin.info["status_code"] == STATUS_CODES["not_solved"]
    u = mpc_lin.step(np.array([40.5, 40.3]), 50.0)
    assert mpc_lin.info["success"] == 1.0 and mpc_lin.event == "" and np.all(np.isfinite(u))
    assert mpc_lin.fallback == Fallback.NONE


def test_solver_failure_falls_back_and_the_next_solve_starts_clean(lin):
    """Hard terminal equality with an infeasible step (weak heater): IPOPT fails, the loop gets the plan's
    tail, the warm start is dropped, and the next feasible solve succeeds from a cold start."""
    weak = LinearModel(a=0.4, b_h=0.05, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    mpc = MPC(weak, terminal="hard")
    x = np.array([40.0, 40.0])
    u_ok = mpc.step(x, 40.5)
    assert mpc.info["success"] == 1.0
    plan = mpc.last.u_plan.copy()
    u = mpc.step(x, 46.0)
    assert "solver_failed" in mpc.event and "fallback: input 1" in mpc.event
    np.testing.assert_array_equal(u, snap_inputs(plan[1]))
    assert mpc.info["success"] == 0.0 and mpc.fallback == Fallback.SOLVER_FAILED | Fallback.PLAN
    assert np.all(np.isfinite(u_ok))
    mpc.step(x, 40.5)
    assert mpc.info["success"] == 1.0 and mpc.last.start == "cold" and np.all(np.isfinite(mpc.last.u_plan))


def test_nonfinite_state_and_model_output_then_clean_solve(mpc_nn, nn_state):
    r = float(nn_state[-3]) + 2.0
    mpc_nn.solve(nn_state, r)  # a warm start exists now
    bad = mpc_nn.solve(np.full_like(nn_state, np.nan), r)
    assert not bad.success and bad.status == "nonfinite_state" and np.all(np.isnan(bad.u0))
    # a finite but absurd state: the stage cost overflows (1e400 K^2) before IPOPT is called
    bad = mpc_nn.solve(np.full_like(nn_state, 1e200), r)
    assert not bad.success and bad.status == "nonfinite_model_output" and bad.n_solves == 0
    good = mpc_nn.solve(nn_state, r)
    assert good.success and good.start == "cold" and np.all(np.isfinite(good.u_plan))
    assert np.all(np.isfinite(good.y_plan)) and good.terminal_violation <= 1e-6


def test_bad_reference_events_and_mpc_error(nn, mpc_lin, nn_state):
    mpc = MPC(nn)  # default r_range: the training output range
    lo, hi = mpc.r_range
    u = mpc.step(nn_state, hi + 50.0)
    assert "reference_out_of_range" in mpc.event and mpc.info["r_used"] == hi and np.all(np.isfinite(u))
    wide = MPC(nn, r_range=(0.0, 300.0))
    u = wide.step(nn_state, 200.0)
    assert "unreachable_reference" in wide.event and wide.info["reachable"] == 0.0 and np.all(np.isfinite(u))
    mpc_lin.reset()
    u = mpc_lin.step(np.array([40.0, 40.0]), "not a number")
    assert mpc_lin.event.startswith("mpc_error: ValueError") and u == (0.0, 0.0)
    assert mpc_lin.fallback == Fallback.CONTROLLER_ERROR | Fallback.SAFE_INPUT


def test_a_programming_error_in_the_mpc_raises_in_strict_mode_and_is_flagged_otherwise(lin, monkeypatch):
    """A bug (here: the equilibrium solver replaced by something that is not one) is not a fallback in
    strict mode; without strict mode it falls back, flagged PROGRAMMING_ERROR, not CONTROLLER_ERROR."""
    x = np.array([40.0, 40.0])
    strict, lenient = MPC(lin, strict=True), MPC(lin, strict=False)
    for mpc in (strict, lenient):
        monkeypatch.setattr(mpc, "_eq_solver", None)
    with pytest.raises(AttributeError, match="solve"):
        strict.step(x, 45.0)
    assert lenient.step(x, 45.0) == (0.0, 0.0)
    assert lenient.event.startswith("programming_error: AttributeError")
    assert lenient.fallback == Fallback.PROGRAMMING_ERROR | Fallback.SAFE_INPUT


def test_a_casadi_runtime_error_inside_ipopt_is_a_failed_solve(lin, monkeypatch):
    """CasADi raises RuntimeError when a function evaluation fails inside IPOPT: solve() reports the status
    'exception' (no exception escapes) and the next solve starts cold."""
    mpc = MPC(lin)
    x = np.array([40.0, 40.0])
    assert mpc.solve(x, 45.0).success
    real = mpc._solver_warm

    def failing(**kwargs):
        raise RuntimeError("Error in Function::call for 'mpc': evaluation failed")

    monkeypatch.setattr(mpc, "_solver_warm", failing)
    monkeypatch.setattr(mpc, "_solver_cold", failing)
    sol = mpc.solve(x, 45.0)
    assert not sol.success and sol.status == "exception" and sol.status_code == STATUS_CODES["exception"]
    assert mpc._warm is None  # nothing stale is kept for the next warm start
    monkeypatch.setattr(mpc, "_solver_warm", real)
    monkeypatch.undo()
    again = mpc.solve(x, 45.0)
    assert again.success and again.start == "cold"


def test_a_failed_dual_warm_start_is_retried_cold(lin, monkeypatch):
    """When the shifted primal-dual start fails, the same tick solves once more from the cold guess."""
    mpc = MPC(lin)
    x = np.array([40.0, 40.0])
    assert mpc.solve(x, 45.0).success

    def failing(**kwargs):
        raise RuntimeError("warm start broke")

    monkeypatch.setattr(mpc, "_solver_warm", failing)
    sol = mpc.solve(x, 45.0)  # same target: the dual warm start is tried first, fails, then the cold guess
    assert sol.success and sol.start == "cold" and sol.n_solves == 2


def test_multiple_shooting_warm_start_shifts_states_and_multipliers(nn, nn_state):
    """The shifted guess of the multiple-shooting form: states one step on, x_0 replaced by the new state,
    the last state the equilibrium; the multipliers shifted the same way (so IPOPT starts near the last
    solution's continuation, converging in a few iterations)."""
    mpc = MPC(nn, formulation="multiple_shooting")
    r = float(nn_state[-3]) + 2.0
    first = mpc.solve(nn_state, r)
    assert first.success
    eq = mpc.equilibrium(r)
    x1 = np.array(mpc.ocp.rollout(nn_state, first.u_plan.T))[:, 0]  # where the plan goes in one step
    w, lam_x, lam_g = mpc.ocp.shift(first, x1, eq)
    X_prev, X = mpc.ocp.V.get(first.w, "X"), mpc.ocp.V.get(w, "X")
    np.testing.assert_array_equal(X[:, 0], x1)
    np.testing.assert_array_equal(X[:, 1:-1], X_prev[:, 2:])
    np.testing.assert_array_equal(X[:, -1], eq.x)
    U_prev, U = mpc.ocp.V.get(first.w, "U"), mpc.ocp.V.get(w, "U")
    np.testing.assert_array_equal(U[:, :-1], U_prev[:, 1:])
    np.testing.assert_array_equal(U[:, -1], eq.u)
    D_prev, D = mpc.ocp.G.get(first.lam_g, "dyn"), mpc.ocp.G.get(lam_g, "dyn")
    np.testing.assert_array_equal(D[:, 1:-1], D_prev[:, 2:])
    second = mpc.solve(x1, r)
    assert second.success and second.start == "shifted+dual" and second.iterations <= first.iterations


@pytest.mark.parametrize(("which", "formulation"), [("nnarx", "lifted"), ("nnarx", "multiple_shooting"),
                                                   ("linear", "lifted"), ("linear", "multiple_shooting")])
def test_shift_moves_every_stage_one_step(which, formulation, lin, nn):
    """OCP.shift on random vectors, checked block by block: every stage of the plan one step earlier, the
    last stage the equilibrium (multipliers: repeated), the multiple-shooting x_0 the new state and its first
    model row kept; every entry outside the shifted blocks (slacks, terminal rows) unchanged."""
    from types import SimpleNamespace

    model = lin if which == "linear" else nn
    ocp = MPC(model, formulation=formulation).ocp
    V, G = ocp.V, ocp.G
    rng = np.random.default_rng(3)
    prev = SimpleNamespace(w=rng.normal(size=V.n), lam_x=rng.normal(size=V.n), lam_g=rng.normal(size=G.n))
    eq = SimpleNamespace(u=rng.uniform(size=2), y=float(rng.normal()), x=rng.normal(size=ocp.m.nx))
    x0 = rng.normal(size=ocp.m.nx)
    w, lam_x, lam_g = ocp.shift(prev, x0, eq)
    for name in V.slices:
        A, B, LA, LB = V.get(prev.w, name), V.get(w, name), V.get(prev.lam_x, name), V.get(lam_x, name)
        if name in ("U", "Y", "X"):
            k = 1 if name == "X" else 0  # x_0 is replaced by the new state (below)
            np.testing.assert_array_equal(B[:, k:-1], A[:, k + 1:])
            np.testing.assert_array_equal(B[:, -1], {"U": eq.u, "Y": [eq.y], "X": eq.x}[name])
        else:
            np.testing.assert_array_equal(B, A)
        if name == "U":
            np.testing.assert_array_equal(LB, np.column_stack([LA[:, 1:], LA[:, -1]]))
        else:
            np.testing.assert_array_equal(LB, LA)
    if "X" in V.slices:
        np.testing.assert_array_equal(V.get(w, "X")[:, 0], x0)
    for name in G.slices:
        A, B = G.get(prev.lam_g, name), G.get(lam_g, name)
        if name == "dyn" and ("Y" in V.slices or "X" in V.slices):
            k = 1 if "X" in V.slices else 0  # x_0 - x stays the first row block
            np.testing.assert_array_equal(B[:, :k], A[:, :k])
            np.testing.assert_array_equal(B, np.column_stack([A[:, :k], A[:, k + 1:], A[:, -1]]))
        else:
            np.testing.assert_array_equal(B, A)


@pytest.mark.parametrize("which", ["linear", "nnarx"])
def test_closed_loop_on_the_plant_stays_in_bounds(which, lin, nn):
    """Five minutes on the simulated TCU with a reference step; the loop never sees an exception."""
    mpc = MPC(lin if which == "linear" else nn)
    ref = Steps((0.0, 60.0), (45.0, 49.0), 300.0)
    log = run_closed_loop(TCUPlant(seed=3, T0=45.0), mpc, ref, 300, delay="measured")
    assert len(log) == 300
    assert not log.event.str.contains("controller_error|mpc_error").any() and log.fallback.eq(0).all()
    u = log[["u_heat", "u_cool"]].to_numpy()
    assert u.min() >= 0.0 and u.max() <= 1.0
    ticks = log[log.t % 6 == 0]
    assert ticks.success.eq(1.0).all() and np.isfinite(log.T_feed).all()
    # it tracks: within 1.5 K of the reference over the last minute (the NNARX is trained only briefly)
    assert abs(log.T_feed.iloc[-60:].mean() - 49.0) < 1.5


# ---------------------------------------------------------------------------- local minima of the NN-MPC
#: Start temperatures of the trap scan [degC]; with steps of +-5..20 K inside the model's training range
#: (its r_range) they make 52 steps.
SCAN_STARTS = (35.0, 40.0, 45.0, 50.0, 55.0, 60.0, 65.0, 70.0, 75.0)


@pytest.fixture(scope="module")
def trap_nn() -> NNARX:
    """Notebook 03's one-step-trained comparison model (tests/reference/make_reference.py: trap_model)."""
    return NNARX.load(paths.ROOT / "tests" / "reference" / "nnarx_one_step.json")


@pytest.mark.slow
def test_the_trap_fixture_has_local_minima_a_single_start_keeps(trap_nn):
    """The premise: from the warm start and the equilibrium guess alone, IPOPT keeps the input at zero
    after some steps up (measured: 4 of the 52) and reports success with a relaxed terminal constraint."""
    scan = trap_scan(MPC(trap_nn, multi_start=False), starts=SCAN_STARTS)
    assert len(scan) == 52
    trapped = scan[scan.trapped]
    assert len(trapped) >= 1
    assert (trapped.r > trapped.T_from).all() and (trapped.u0_heat < 1e-6).all()  # sitting still


@pytest.mark.slow
def test_no_step_of_the_scan_is_trapped(trap_nn):
    """With the start that heads for the target (the default for the NNARX) no step is trapped: every
    relaxed plan belongs to a step the hard problem cannot reach either, and it drives the right actuator."""
    scan = trap_scan(MPC(trap_nn), starts=SCAN_STARTS)
    assert len(scan) == 52 and not scan.trapped.any()
    relaxed = scan[scan.relaxed]
    assert (~relaxed.feasible).all()
    up, down = relaxed[relaxed.r > relaxed.T_from], relaxed[relaxed.r < relaxed.T_from]
    assert (up.u0_heat > 0.99).all() and (down.u0_cool > 0.99).all()


@pytest.mark.slow
def test_the_nn_mpc_reaches_every_step_up_within_six_minutes(trap_nn):
    """Closed loop on the simulated plant (seed 7): each step up is reached (true feed temperature within
    0.5 K of the reference) within 6 minutes; with a single start the same model never leaves 40 degC."""
    profile = Steps((0.0, 300.0, 900.0, 1500.0, 2100.0), (40.0, 48.0, 60.0, 45.0, 52.0), 2700.0)
    ups = [(t, b) for t, a, b in zip(profile.times[1:], profile.levels[:-1], profile.levels[1:], strict=True)
           if b > a]

    def seconds_to_reach(log):
        out = []
        for t_step, r in ups:
            w = log[(log.t >= t_step) & (log.t < t_step + 600)]
            hit = w.t[w.T_feed_true >= r - 0.5]
            out.append(float(hit.iloc[0] - t_step) if len(hit) else math.inf)
        return out

    log = experiments.run(MPC(trap_nn), profile, 7)
    assert max(seconds_to_reach(log)) <= 360.0, seconds_to_reach(log)  # measured 66, 281, 80 s
    assert log.fallback.eq(0).all()
    # a relaxed plan kept although another start reached the target is logged as a defect; here the only
    # ones (measured: 3, during the hold at 45 degC) are exact-penalty trades at the edge of feasibility,
    # a few 1e-4 K short for a much lower stage cost, not traps
    defects = log[log.defect == 1.0]
    assert defects.event.str.contains("terminal_defect: kept a plan").all()
    assert (defects.terminal_violation > TERMINAL_TOL).all() and (defects.terminal_violation < 1e-2).all()
    stuck = experiments.run(MPC(trap_nn, multi_start=False), profile, 7)
    assert all(s == math.inf for s in seconds_to_reach(stuck))


def test_solutions_say_which_starts_were_tried_and_which_reached_the_target(trap_nn):
    """After a change of the target the NN-MPC starts from the warm start, the equilibrium guess and the plan
    heading for the target; here only the last reaches it (the 40 -> 50 degC trap of the fixture)."""
    mpc = MPC(trap_nn)
    x = mpc.equilibrium(40.0).x
    mpc.solve(x, 40.0)
    sol = mpc.solve(x, 50.0)
    assert sol.starts == ("shifted", "cold", "toward_target") and sol.reached_by == ("toward_target",)
    assert sol.start == "toward_target" and not sol.terminal_relaxed and not sol.defect
    assert sol.u0[0] > 0.99  # full heat


# --------------------------------------------------------------------------------------------- bad input
def test_bad_arguments(lin, nn, mpc_lin):
    with pytest.raises(ValueError, match="model must be"):
        MPC("model")
    with pytest.raises(ValueError, match="horizon must be an integer"):
        MPC(lin, horizon=0)
    with pytest.raises(ValueError, match="horizon must be >= N"):
        MPC(nn, horizon=4)
    with pytest.raises(ValueError, match="formulation must be one of"):
        MPC(lin, formulation="collocation")
    with pytest.raises(ValueError, match="terminal must be"):
        MPC(lin, terminal="loose")
    with pytest.raises(ValueError, match="r_range"):
        MPC(lin, r_range=(50.0, 40.0))
    with pytest.raises(ValueError, match="rho"):
        MPC(lin, rho=-1.0)
    with pytest.raises(ValueError, match="derivatives must be one of"):
        MPC(lin, derivatives="numeric")
    with pytest.raises(ValueError, match=r"x must be the model state of shape \(2,\)"):
        mpc_lin.solve([40.0, 40.0, 40.0], 45.0)
    with pytest.raises(ValueError, match="initial must be"):
        mpc_lin.solve([40.0, 40.0], 45.0, initial="warm")
    with pytest.raises(ValueError, match="initial must be a finite"):
        mpc_lin.solve([40.0, 40.0], 45.0, initial=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="r: expected a finite number"):
        equilibrium(lin, float("nan"))
    with pytest.raises(ValueError, match="method must be"):
        EquilibriumSolver(lin, method="newton")
    with pytest.raises(ValueError, match="direction must be"):
        largest_feasible_step(mpc_lin, 40.0, 0)


# --------------------------------------- beyond the paper: an absent cooler and the heat-loss term (eq. 4)
@pytest.fixture(scope="module")
def loss_lin() -> LinearModel:
    """``lin`` with a heat loss toward 22 degC, time constant 50 min (ell = 0.002 per 6 s step)."""
    return LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01, ell=0.002, T_loss=22.0)


@pytest.mark.parametrize("r", [50.0, 15.0, 22.01, 600.0, -700.0])
def test_loss_equilibrium_closed_form_and_full_nlp_agree(loss_lin, r):
    m, lam = loss_lin, 50.0
    eq = EquilibriumSolver(m).solve(r)
    T = eq.y
    if r > 22.0 + lam * m.ell / (2 * m.b_h):  # heating holds it: T = r - lam ell / (2 b_h), the offset
        T_expected = min(r - lam * m.ell / (2 * m.b_h), 22.0 + m.b_h / m.ell)  # T_max = 372 degC
        u_expected = [m.ell * (T - 22.0) / m.b_h, 0.0]
    elif r < 22.0 - lam * m.ell / (2 * -m.b_c):  # cooling holds it, offset toward T_loss
        T_expected = max(r + lam * m.ell / (2 * -m.b_c), 22.0 + m.b_c / m.ell)  # T_min = -978 degC
        u_expected = [0.0, m.ell * (T - 22.0) / m.b_c]
    else:  # close to T_loss: the loss alone holds T_loss, no input
        T_expected, u_expected = 22.0, [0.0, 0.0]
    # closed forms evaluated in another order: round-off (1e-12 K, 1e-14 in u)
    assert T == pytest.approx(T_expected, abs=1e-12) and eq.method == "analytic"
    np.testing.assert_allclose(eq.u, u_expected, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(eq.x, [T, T])
    assert eq.residual <= 1e-12 and eq.reachable == (r != 600.0)
    assert eq.gap == (pytest.approx(600.0 - 372.0) if r == 600.0 else 0.0)
    nlp = EquilibriumSolver(m, method="nlp").solve(r)
    # IPOPT at tol 1e-12 on the full-state problem: 1e-6 K / 1e-6 are far above its accuracy
    np.testing.assert_allclose(nlp.x, eq.x, atol=1e-6)
    np.testing.assert_allclose(nlp.u, eq.u, atol=1e-6)
    assert nlp.cost == pytest.approx(eq.cost, rel=1e-8, abs=1e-8)
    if r == 600.0:
        with pytest.raises(Unreachable, match="r = 600 degC is not reachable"):
            equilibrium(m, r)


def affine_condensed_qp(m: LinearModel, x0: np.ndarray, r: float, x_eq: np.ndarray, Np: int,
                        lam: float = 50.0):
    """:func:`condensed_qp` with the constant c of the loss: x_i = A^i x0 + sum_{j<i} A^(i-1-j) (B u_j + c),
    and the terminal equality x_Np = x_eq."""
    A, B, C, c = m.A, m.B, m.C, m.c
    Ap = [np.linalg.matrix_power(A, i) for i in range(Np + 1)]
    F = np.vstack([C @ Ap[i] for i in range(Np)])
    h = np.array([sum((C @ Ap[i - 1 - j] @ c).item() for j in range(i)) for i in range(Np)])
    G = np.zeros((Np, 2 * Np))
    for i in range(Np):
        for j in range(i):
            G[i, 2 * j:2 * j + 2] = (C @ Ap[i - 1 - j] @ B).ravel()
    T = np.hstack([Ap[Np - 1 - j] @ B for j in range(Np)])
    e = F @ x0 + h - r
    b = x_eq - Ap[Np] @ x0 - sum(Ap[Np - 1 - j] @ c for j in range(Np))
    return 2.0 * G.T @ G, 2.0 * G.T @ e + lam, T, b, float(e @ e)


def test_loss_mpc_condensed_and_multiple_shooting_match_an_independent_qp(loss_lin):
    """The constant of the loss in both formulations of eq. (16): the same plan as HiGHS on a QP by hand."""
    for x0, r in ((np.array([41.0, 40.0]), 46.0), (np.array([30.0, 31.0]), 25.0)):
        eq = EquilibriumSolver(loss_lin).solve(r)
        H, g, T, b, c0 = affine_condensed_qp(loss_lin, x0, r, eq.x, NP)
        qp = ca.conic("qp", "highs", {"h": ca.DM(H).sparsity(), "a": ca.DM(T).sparsity()},
                      {"highs": {"output_flag": False}, "error_on_fail": True})
        ref = qp(h=H, g=g, a=T, lba=b, uba=b, lbx=0.0, ubx=1.0)
        u_ref, J_ref = np.array(ref["x"]).ravel(), float(ref["cost"]) + c0
        for form in ("lifted", "multiple_shooting"):
            sol = MPC(loss_lin, formulation=form, terminal="hard", tol=1e-10).solve(x0, r)
            assert sol.success
            # 1e-6: the required agreement, as in the paper-model test (active set vs interior point)
            assert sol.objective == pytest.approx(J_ref, rel=1e-6, abs=1e-6)
            np.testing.assert_allclose(sol.u_plan.ravel(), u_ref, atol=1e-6)
            _, x = rollout_lin(loss_lin, x0, sol.u_plan)
            np.testing.assert_allclose(x[-1], eq.x, atol=1e-6)


@pytest.mark.parametrize("formulation", ["lifted", "multiple_shooting"])
def test_loss_mpc_holds_the_economic_steady_state(loss_lin, formulation):
    """Closed loop on the loss model (no noise, its Kalman filter): u settles at ell (T - T_loss) / b_h."""
    m, r = loss_lin, 50.0
    mpc = MPC(m, formulation=formulation)
    est = mpc.make_estimator()
    x, u = np.array([40.0, 40.0]), (0.0, 0.0)
    for _ in range(150):  # 15 min: the step of 10 K takes about 5
        u = mpc.step(est.step(m.output(x), u), r)
        x = m.step(x, u)
    T = r - 50.0 * m.ell / (2 * m.b_h)  # the equilibrium of eq. (15): 49.93 degC
    assert mpc.event == "" and mpc.info["y_eq"] == pytest.approx(T, abs=1e-12)
    # at rest at the equilibrium (IPOPT tol 1e-8; 1e-6 K and 1e-6 in u are far above the loop's error, and
    # a missing constant would leave u = 0 and the temperature falling by 0.06 K per step)
    np.testing.assert_allclose(x, [T, T], atol=1e-6)
    assert u[0] == pytest.approx(m.ell * (T - m.T_loss) / m.b_h, abs=1e-6)  # 0.0798
    assert u[1] == 0.0  # snapped (below INPUT_SNAP)


def test_mpc_without_cooler_never_cools():
    """b_c = 0: the OCP bounds u_cool by 0, the equilibrium uses no cooling, the plan never cools."""
    hot = LinearModel(a=0.4, b_h=0.7, b_c=0.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    hot_loss = LinearModel(a=0.4, b_h=0.7, b_c=0.0, Q=np.diag([1e-3, 1e-3]), R=0.01, ell=0.002, T_loss=22.0)
    for model in (hot, hot_loss):
        for form in ("lifted", "multiple_shooting"):
            mpc = MPC(model, formulation=form)
            _, ubx = mpc.ocp.bounds(False, mpc.equilibrium(45.0))
            np.testing.assert_array_equal(mpc.ocp.V.get(ubx, "U")[1], 0.0)
            # from 10 K above the reference: with a cooler the MPC would cool at full power
            sol = mpc.solve(np.array([55.0, 55.0]), 45.0)
            assert sol.success and np.all(sol.u_plan[:, 1] == 0.0)
    est, mpc = KalmanEstimator(hot_loss), MPC(hot_loss)
    x, u, cool = np.array([40.0, 40.0]), (0.0, 0.0), []
    for k in range(200):  # up to 50 degC, then down to 35 (the loss alone cools), then below T_loss
        r = 50.0 if k < 60 else 35.0 if k < 150 else 15.0
        u = mpc.step(est.step(hot_loss.output(x), u), r)
        x = hot_loss.step(x, u)
        cool.append(u[1])
    assert np.all(np.array(cool) == 0.0)
    # below T_loss no steady state without cooling: the nearest one is T_loss itself, with no input
    eq = mpc.equilibrium(15.0)
    assert not eq.reachable and eq.y == 22.0 and eq.gap == pytest.approx(7.0) and np.all(eq.u == 0.0)
    assert "unreachable_reference" in mpc.event
    # and the paper's model without cooler: any temperature is a steady state at u = 0, as with one
    x_eq, u_eq, y_eq = equilibrium(hot, 45.0)
    np.testing.assert_array_equal(u_eq, [0.0, 0.0])
    assert y_eq == 45.0
