"""Every path that runs eq. (4) with the heat-loss term, against one reference written out here.

With ``T_loss`` given the linear model is :math:`x_{k+1} = A x_k + B u_k + c` with :math:`A_{11} = 1 - \\ell`
and :math:`c = [\\ell T_{loss}, 0]'` (paper eq. 4 and ``docs/linear_loss.md``, section 2). The reference,
:func:`reference_step`, is that model row by row as the documentation writes it,

    x1' = x1 + b_h u_heat + b_c u_cool - ell (x1 - T_loss),    x2' = x2 + a (x1 - x2),

from the model's scalar parameters only (none of its A, B or c); it is checked once against python-control's
``forced_response`` of ``to_control()`` (which carries c as a third input held at 1). The models have a loss
with :math:`\\ell T_{loss} \\ge 0.01` K per step, with a cooler (``b_c < 0``) and without (``b_c = 0``): a
path that drops c is off by at least 0.01 K after one step in :math:`x^1` and :math:`a \\cdot 0.01` in the
output after two (checked in the first test), far above the tolerances used here (1e-9 K for round-off,
1e-8 K for filters, 1e-6 K for solver tolerances).

The paths: :meth:`LinearModel.step`, :meth:`~LinearModel.rollout` (one start and many), ``simulate`` (with
and without noise) and ``predict``; the Kalman filter (``kalman_filter``'s predict, the likelihood's
recursion, :func:`tcu_lib.study.compare.filtered_states`, the MPC's :class:`KalmanEstimator`), each against a
Kalman filter written here on the reference step; the open-loop comparison of Fig. 7
(:func:`~tcu_lib.study.compare.open_loop_predictions`); the MPC's f and g
(:class:`~tcu_lib.control.prediction.PredictionModel`), its OCP's rollout and the planned outputs of every
formulation and QP solver; the equilibrium of eq. (15) (a fixed point of the reference); the monitor's
:class:`~tcu_lib.loop.monitor.LinearPredictor` as :func:`tcu_lib.study.experiments.make_monitor` builds it;
the ALS predictor (:func:`tcu_lib.models.linear.als.innovations`). The notebooks have no simulation of their
own (notebook 02 calls ``predict``, notebook 03 the open-loop comparison).
"""

from __future__ import annotations

import math

import control
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib.control import MPC, EquilibriumSolver, KalmanEstimator
from tcu_lib.control.prediction import PredictionModel
from tcu_lib.loop.monitor import LinearPredictor
from tcu_lib.models.linear import LinearModel, als
from tcu_lib.study import compare, experiments

#: A model with the heat loss and a cooler, and one without cooler (heater only), for the slower paths.
LOSS = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 4e-4]), R=1e-2, ell=0.004, T_loss=30.0)
HEATER_LOSS = LinearModel(a=0.3, b_h=0.9, b_c=0.0, Q=np.diag([1e-3, 4e-4]), R=1e-2, ell=0.01, T_loss=45.0)
FIXED = {"cooler": LOSS, "heater_only": HEATER_LOSS}
#: Round-off over a few dozen steps near 50 degC (measured: below 1e-12 K).
ATOL = 1e-9


# ---------------------------------------------------------------------------------------------------------
# The reference
# ---------------------------------------------------------------------------------------------------------


def reference_step(m: LinearModel, x, u) -> np.ndarray:
    """Eq. (4) with the heat loss, row by row (docs/linear_loss.md, section 2), noise-free."""
    x1, x2 = (float(v) for v in x)
    u_heat, u_cool = (float(v) for v in u)
    return np.array([x1 + m.b_h * u_heat + m.b_c * u_cool - m.ell * (x1 - m.T_loss), x2 + m.a * (x1 - x2)])


def reference_rollout(m: LinearModel, x0, u, noise=None) -> np.ndarray:
    """States x_0 .. x_N of :func:`reference_step` (plus ``noise[k]`` after step k), shape (N + 1, 2)."""
    x = [np.asarray(x0, dtype=float)]
    for k in range(len(u)):
        x.append(reference_step(m, x[-1], u[k]) + (0.0 if noise is None else noise[k]))
    return np.array(x)


def reference_filter(m: LinearModel, y, u):
    """filterpy's Kalman filter (update with y_k, then predict with u_k; Joseph form) written out on the
    reference step: priors x_{k|k-1}, posteriors x_{k|k}, innovations e_k and their variances S_k."""
    F = np.array([[1.0 - m.ell, 0.0], [m.a, 1.0 - m.a]])  # the Jacobian of reference_step
    H = np.array([[0.0, 1.0]])
    x, P = np.array([y[0], y[0]], dtype=float), m.P0.copy()
    priors, posts, es, Ss = [], [], [], []
    for k in range(len(y)):
        priors.append(x.copy())
        e, S = y[k] - x[1], P[1, 1] + m.R
        K = P[:, 1] / S
        x = x + K * e
        I_KH = np.eye(2) - np.outer(K, H)
        P = I_KH @ P @ I_KH.T + np.outer(K, K) * m.R
        posts.append(x.copy())
        es.append(e)
        Ss.append(S)
        x = reference_step(m, x, u[k])
        P = F @ P @ F.T + m.Q
    return np.array(priors), np.array(posts), np.array(es), np.array(Ss)


@st.composite
def loss_models(draw) -> LinearModel:
    """A model with the loss term, 0 < ell < a, c = ell T_loss >= 0.01 K per step, b_c = 0 or < 0."""
    a = draw(st.floats(0.05, 0.9))
    ell = draw(st.floats(1e-3, 0.5 * a))
    T_loss = draw(st.floats(10.0, 70.0))
    b_c = draw(st.one_of(st.just(0.0), st.floats(-3.0, -0.2)))
    return LinearModel(a=a, b_h=draw(st.floats(0.2, 1.5)), b_c=b_c, Q=np.diag([1e-3, 4e-4]), R=1e-2,
                       ell=ell, T_loss=T_loss)


def record(m: LinearModel, n: int, seed: int) -> pd.DataFrame:
    """n rows of the reference with process and measurement noise under random inputs (a resampled
    experiment: t, T_feed, u_heat, u_cool at the model's dt)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, 1.0, (n, 2)) * (rng.uniform(size=(n, 1)) < 0.6)
    noise = rng.normal(0.0, np.sqrt(np.diag(m.Q)), (n, 2))
    x = reference_rollout(m, [45.0, 44.0], u, noise)
    y = x[:-1, 1] + rng.normal(0.0, math.sqrt(m.R), n)
    return pd.DataFrame({"t": m.dt * np.arange(n), "T_feed": y, "u_heat": u[:, 0], "u_cool": u[:, 1]})


@settings(max_examples=30, deadline=None)
@given(m=loss_models(), seed=st.integers(0, 2**32 - 1))
def test_the_reference_is_python_controls_response_and_c_matters(m, seed):
    """The reference agrees with python-control on ``to_control()`` (c as the input "one" held at 1), and
    without c it would be off by at least 0.01 K in x^1 after one step and a * 0.01 K in y after two."""
    rng = np.random.default_rng(seed)
    u, x0 = rng.uniform(0.0, 1.0, (40, 2)), rng.uniform(20.0, 80.0, 2)
    x = reference_rollout(m, x0, u)
    sys = m.to_control()
    assert sys.ninputs == 3 and sys.input_labels[2] == "one"
    # states and outputs at the 40 sample times: x_0 .. x_39 and y_0 .. y_39
    resp = control.forced_response(sys, timepts=m.dt * np.arange(40), inputs=np.vstack([u.T, np.ones(40)]),
                                   initial_state=x0)
    np.testing.assert_allclose(resp.states.T, x[:-1], rtol=0, atol=ATOL)
    np.testing.assert_allclose(resp.outputs[0], x[:-1, 1], rtol=0, atol=ATOL)
    without_c = LinearModel(a=m.a, b_h=m.b_h, b_c=m.b_c, Q=m.Q, R=m.R, ell=m.ell, T_loss=0.0)
    gap = np.abs(x - reference_rollout(without_c, x0, u))
    assert gap[1, 0] >= 0.01 - 1e-12 and gap[2, 1] >= m.a * 0.01 - 1e-12


# ---------------------------------------------------------------------------------------------------------
# The model's own simulation: step, rollout, simulate, predict
# ---------------------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(m=loss_models(), seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), w=st.integers(1, 5))
def test_step_rollout_and_simulate_follow_the_reference(m, seed, n, w):
    rng = np.random.default_rng(seed)
    u, x0 = rng.uniform(0.0, 1.0, (n, 2)), rng.uniform(20.0, 80.0, 2)
    ref = reference_rollout(m, x0, u)
    np.testing.assert_allclose(m.step(x0, u[0]), ref[1], rtol=0, atol=ATOL)
    np.testing.assert_allclose(m.rollout(x0, u), ref, rtol=0, atol=ATOL)
    x, y = m.simulate(u, x0)
    np.testing.assert_allclose(x, ref, rtol=0, atol=ATOL)
    np.testing.assert_allclose(y, ref[:-1, 1], rtol=0, atol=ATOL)
    # W start states at once: one input sequence for all, or one each; step on W states
    X0, U = rng.uniform(20.0, 80.0, (w, 2)), rng.uniform(0.0, 1.0, (w, n, 2))
    shared, each = m.rollout(X0, u), m.rollout(X0, U)
    assert shared.shape == each.shape == (w, n + 1, 2)
    for i in range(w):
        np.testing.assert_allclose(shared[i], reference_rollout(m, X0[i], u), rtol=0, atol=ATOL)
        np.testing.assert_allclose(each[i], reference_rollout(m, X0[i], U[i]), rtol=0, atol=ATOL)
    np.testing.assert_allclose(m.step(X0, U[:, 0]), each[:, 1], rtol=0, atol=ATOL)
    # with noise: the draws of simulate (n_k = L z_k, Q = L L', then n^y_k = sqrt(R) z'_k) added to the step
    draws = np.random.default_rng(seed + 1)
    noise = draws.standard_normal((n, 2)) @ np.linalg.cholesky(m.Q).T
    v = draws.standard_normal(n) * math.sqrt(m.R)
    x, y = m.simulate(u, x0, rng=np.random.default_rng(seed + 1))
    ref = reference_rollout(m, x0, u, noise)
    np.testing.assert_allclose(x, ref, rtol=0, atol=ATOL)
    np.testing.assert_allclose(y, ref[:-1, 1] + v, rtol=0, atol=ATOL)


@pytest.mark.parametrize("name", sorted(FIXED))
def test_predict_one_step_and_free_run_follow_the_reference(name):
    """``predict`` (notebook 02's validation figure): one-step = the filter's prior, free run = the reference
    from the prior at the end of the burn-in."""
    m = FIXED[name]
    df = record(m, 150, 3)
    y, u = df.T_feed.to_numpy(), df[["u_heat", "u_cool"]].to_numpy()
    priors, _, _, _ = reference_filter(m, y, u)
    pred = m.predict(df, burn_in=12)
    np.testing.assert_allclose(pred.y_one_step, priors[:, 1], rtol=0, atol=1e-8)
    assert pred.y_open_loop.iloc[:12].isna().all()
    free = reference_rollout(m, priors[12], u[12:])[:-1, 1]
    np.testing.assert_allclose(pred.y_open_loop.iloc[12:], free, rtol=0, atol=1e-8)


def test_the_paper_model_adds_nothing_and_keeps_its_bits():
    """Without the loss term no constant is added: one start runs ``A @ x + B @ u`` and many starts
    ``X @ A.T + U @ B.T``, with the same bits (the committed study's numbers of the paper's model)."""
    m = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 4e-4]), R=1e-2)
    rng = np.random.default_rng(8)
    u, x0 = rng.uniform(0.0, 1.0, (30, 2)), np.array([41.3, 40.7])
    x = [x0]
    for k in range(30):
        x.append(m.A @ x[-1] + m.B @ u[k])
    np.testing.assert_array_equal(m.rollout(x0, u), np.array(x))
    X0, U = rng.uniform(20.0, 80.0, (6, 2)), rng.uniform(0.0, 1.0, (6, 30, 2))
    X = [X0]
    for k in range(30):
        X.append(X[-1] @ m.A.T + U[:, k] @ m.B.T)
    np.testing.assert_array_equal(m.rollout(X0, U), np.stack(X, axis=1))


@pytest.mark.parametrize(("call", "match"), [
    (lambda m: m.step([1.0, 2.0, 3.0], [0.0, 0.0]),
     r"step: x must have shape \(2,\) or \(W, 2\), got \(3,\)"),
    (lambda m: m.step([40.0, 40.0], [[[0.0, 0.0]]]),
     r"step: u must have shape \(2,\) or \(W, 2\), got \(1, 1, 2\)"),
    (lambda m: m.step([40.0, 40.0], [0.0, 0.0], noise=[0.0]),
     r"step: noise must have shape \(2,\) or \(W, 2\), got \(1,\)"),
    (lambda m: m.rollout(np.zeros((2, 2, 2)), np.zeros((3, 2))),
     r"rollout: x0 must have shape \(2,\) or \(W, 2\), got \(2, 2, 2\)"),
    (lambda m: m.rollout([40.0, 40.0], np.zeros(3)), r"rollout: u must have shape \(N, 2\), .* got \(3,\)"),
    (lambda m: m.rollout([40.0, 40.0], np.zeros((1, 3, 2))),
     r"rollout: u must have shape .*one sequence per start state of x0 \(x0 is one state\), got \(1, 3, 2\)"),
    (lambda m: m.rollout(np.zeros((2, 2)), np.zeros((3, 3, 2))),
     r"rollout: u must have shape .*one sequence per start state of x0 \(W = 2\), got \(3, 3, 2\)"),
    (lambda m: m.rollout([40.0, 40.0], np.zeros((3, 2)), noise=np.zeros((2, 2))),
     r"rollout: noise must have shape \(3, 2\) \(one n_k per step and start state\), got \(2, 2\)"),
    (lambda m: m.simulate(np.zeros((3, 2)), 40.0), r"simulate: x0 must have shape \(2,\), got \(\)"),
    (lambda m: m.simulate(np.zeros((3, 2)), np.zeros((2, 2))),
     r"simulate: x0 must have shape \(2,\), got \(2, 2\)"),
    (lambda m: m.simulate(np.zeros(3), [40.0, 40.0]), r"simulate: u must have shape \(N, 2\), got \(3,\)"),
])
def test_simulation_arguments_are_checked(call, match):
    with pytest.raises(ValueError, match=match):
        call(LOSS)


# ---------------------------------------------------------------------------------------------------------
# Filters: filterpy's predict, the likelihood, compare.filtered_states, the MPC's estimator
# ---------------------------------------------------------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(m=loss_models(), seed=st.integers(0, 2**32 - 1))
def test_every_kalman_filter_predicts_with_the_reference(m, seed):
    """Priors, posteriors and innovations of the four filters equal those of the filter on the reference
    (1e-8 K: the same operations, round-off only); filterpy's predict is the reference step of its
    posterior."""
    df = record(m, 60, seed)
    y, u = df.T_feed.to_numpy(), df[["u_heat", "u_cool"]].to_numpy()
    priors, posts, es, Ss = reference_filter(m, y, u)
    kf = m.kalman_filter(y[0])
    for k in range(len(y)):
        np.testing.assert_allclose(kf.x[:, 0], priors[k], rtol=0, atol=1e-8)
        kf.update(y[k])
        x_post = kf.x[:, 0].copy()
        kf.predict(u=u[k])
        np.testing.assert_allclose(kf.x[:, 0], reference_step(m, x_post, u[k]), rtol=0, atol=ATOL)
        np.testing.assert_array_equal(kf.x_prior, kf.x)
    inn = m.innovations(df, burn_in=0)[0]
    np.testing.assert_allclose(inn.x_prior, priors, rtol=0, atol=1e-8)
    np.testing.assert_allclose(inn.e, es, rtol=0, atol=1e-8)
    np.testing.assert_allclose(inn.S, Ss, rtol=1e-9, atol=0)
    np.testing.assert_allclose(compare.filtered_states(m, df), posts, rtol=0, atol=1e-8)
    est = KalmanEstimator(m)
    for k in range(len(y)):
        x = est.step(y[k], u[k - 1] if k else np.zeros(2))  # u_{k-1}: the input the loop kept
        np.testing.assert_allclose(x, posts[k], rtol=0, atol=1e-8)


# ---------------------------------------------------------------------------------------------------------
# The open-loop comparison of Fig. 7
# ---------------------------------------------------------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(m=loss_models(), seed=st.integers(0, 2**32 - 1), horizon=st.integers(1, 40))
def test_open_loop_predictions_are_the_reference_from_the_filtered_state(m, seed, horizon):
    """Every window (all of them at once, and one alone) is the reference's free run from the filtered state
    x_{k|k} that filtered_states gives, and open_loop_errors is the measurement minus it."""
    df = record(m, 80, seed)
    u, y = df[["u_heat", "u_cool"]].to_numpy(), df.T_feed.to_numpy()
    xs = compare.filtered_states(m, df)
    starts, y_hat = compare.open_loop_predictions(m, df, horizon)
    assert y_hat.shape == (len(starts), horizon) and len(starts) > 1
    free = lambda k: reference_rollout(m, xs[k], u[k:k + horizon])[1:, 1]  # y_{k+1} .. y_{k+h}
    for k, row in zip(starts, y_hat, strict=True):
        np.testing.assert_allclose(row, free(k), rtol=0, atol=ATOL)
    k = int(starts[len(starts) // 2])
    _, one = compare.open_loop_predictions(m, df, horizon, starts=[k])
    np.testing.assert_allclose(one[0], free(k), rtol=0, atol=ATOL)
    _, err = compare.open_loop_errors(m, df, horizon, starts=[k])
    np.testing.assert_allclose(err[0], y[k + 1:k + 1 + horizon] - one[0], rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------------------
# The MPC: f and g, the OCP's rollout, the planned outputs, the equilibrium of eq. (15)
# ---------------------------------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(m=loss_models(), seed=st.integers(0, 2**32 - 1))
def test_prediction_model_f_and_g_are_the_reference_step(m, seed):
    rng = np.random.default_rng(seed)
    x, u = rng.uniform(20.0, 80.0, 2), rng.uniform(0.0, 1.0, 2)
    pm = PredictionModel(m)
    ref = reference_step(m, x, u)
    np.testing.assert_allclose(np.array(pm.f(x, u)).ravel(), ref, rtol=0, atol=ATOL)
    np.testing.assert_allclose(pm.f_of(x, u), ref, rtol=0, atol=ATOL)
    assert float(pm.g(x)) == pm.y_of(x) == x[1]
    f, yk = pm.f_and_y(x, u)
    np.testing.assert_allclose(f, ref, rtol=0, atol=ATOL)
    assert yk == x[1]


@pytest.mark.parametrize("name", sorted(FIXED))
@pytest.mark.parametrize("kw", [{}, {"formulation": "multiple_shooting"}, {"formulation": "single_shooting"},
                                {"qp_solver": "hpipm"}, {"qp_solver": "qpoases"}, {"qp_solver": "compiled"}],
                         ids=["lifted", "multiple_shooting", "single_shooting", "hpipm", "qpoases",
                              "compiled"])
def test_mpc_plans_predict_the_reference(name, kw):
    """The planned outputs y_plan (y_0 .. y_Np) and terminal state of each formulation and QP solver are the
    reference's rollout of the planned inputs u_plan (1e-6 K: the solvers' feasibility tolerance), from a
    heating, a cooling or coasting and a holding start; and the OCP's own rollout of a plan is the
    reference's."""
    m = FIXED[name]
    mpc = MPC(m, **kw)
    for x0, r in (([45.0, 44.0], 55.0), ([62.0, 63.0], 40.0), ([50.0, 50.0], 50.0)):
        x0 = np.array(x0)
        sol = mpc.solve(x0, r)
        assert sol.success, sol.status
        ref = reference_rollout(m, x0, sol.u_plan)
        np.testing.assert_allclose(sol.y_plan, ref[:, 1], rtol=0, atol=1e-6)
        np.testing.assert_allclose(sol.x_terminal, ref[-1], rtol=0, atol=1e-6)
    U = np.random.default_rng(2).uniform(0.0, 1.0, (mpc.horizon, 2))
    np.testing.assert_allclose(mpc.ocp.predict_outputs(x0, U), reference_rollout(m, x0, U)[1:, 1], rtol=0,
                               atol=ATOL)


@settings(max_examples=60, deadline=None)
@given(m=loss_models(), r=st.floats(0.0, 200.0))
def test_the_equilibrium_is_a_fixed_point_of_the_reference(m, r):
    """Eq. (15) in closed form: x_eq = reference_step(x_eq, u_eq), u_eq in [0, u_max], for references above,
    below and far outside the reachable range."""
    eq = EquilibriumSolver(m).solve(r)
    np.testing.assert_allclose(reference_step(m, eq.x, eq.u), eq.x, rtol=0, atol=ATOL)
    assert np.all(eq.u >= 0.0) and np.all(eq.u <= m.u_max) and eq.residual <= ATOL


@pytest.mark.parametrize("name", sorted(FIXED))
@pytest.mark.parametrize("r", [20.0, 38.0, 60.0, 500.0])
def test_the_full_state_equilibrium_nlp_is_a_fixed_point_of_the_reference(name, r):
    """Eq. (15) as the NLP with x = f(x, u) as constraint (method "nlp", IPOPT tol 1e-12), and the closed form
    it checks."""
    m = FIXED[name]
    for method in ("auto", "nlp"):
        eq = EquilibriumSolver(m, method=method).solve(r)
        np.testing.assert_allclose(reference_step(m, eq.x, eq.u), eq.x, rtol=0, atol=1e-8)


# ---------------------------------------------------------------------------------------------------------
# The monitor's predictor and the ALS predictor (steady gain L, a correction L e_k)
# ---------------------------------------------------------------------------------------------------------


def reference_predictor(m: LinearModel, L: np.ndarray, y, u):
    """x_{k+1|k} = reference_step(x_{k|k-1}, u_k) + L e_k with e_k = y_k - x^2_{k|k-1}, from
    x_{0|-1} = [y_0, y_0]: the predicted states (N, 2) and the innovations (N,)."""
    x, xs, es = np.array([y[0], y[0]], dtype=float), [], []
    for k in range(len(y)):
        xs.append(x)
        es.append(y[k] - x[1])
        x = reference_step(m, x, u[k]) + L[:, 0] * es[-1]
    return np.array(xs), np.array(es)


@settings(max_examples=15, deadline=None)
@given(m=loss_models(), seed=st.integers(0, 2**32 - 1))
def test_monitor_predictor_is_the_reference(m, seed):
    """The model check of the plausibility monitor as the study builds it (make_monitor: the model's A, B, C,
    c and its steady gain), and with L = 0 (then a free run of the reference)."""
    df = record(m, 50, seed)
    y, u = df.T_feed.to_numpy(), df[["u_heat", "u_cool"]].to_numpy()
    built = experiments.make_monitor(m).predictor
    for p in (built, LinearPredictor(m.A, m.B, m.C, np.zeros((2, 1)), int(m.dt), c=m.c)):
        xs, es = reference_predictor(m, p.L, y, u)
        assert math.isnan(p.innovation(y[0], np.zeros(2)))  # the first reading starts it at [y_0, y_0]
        for k in range(1, len(y)):
            e = p.innovation(y[k], u[k - 1])  # u_{k-1}: the input over the past period
            np.testing.assert_allclose(p.x, xs[k], rtol=0, atol=ATOL)
            assert e == pytest.approx(es[k], abs=ATOL)
    np.testing.assert_allclose(reference_predictor(m, np.zeros((2, 1)), y, u)[0],
                               reference_rollout(m, [y[0], y[0]], u)[:-1], rtol=0, atol=ATOL)


@settings(max_examples=15, deadline=None)
@given(m=loss_models(), seed=st.integers(0, 2**32 - 1))
def test_als_predictor_is_the_reference(m, seed):
    """The innovations that ALS fits (als.innovations) with the model's steady gain and with L = 0."""
    df = record(m, 50, seed)
    y, u = df.T_feed.to_numpy(), df[["u_heat", "u_cool"]].to_numpy()
    for L in (als.steady_predictor_gain(m, m.Q, m.R), np.zeros((2, 1))):
        np.testing.assert_allclose(als.innovations(m, L, y, u), reference_predictor(m, L, y, u)[1], rtol=0,
                                   atol=ATOL)
