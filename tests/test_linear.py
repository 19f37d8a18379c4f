"""Tests of tcu_lib.linear: the eq. (4) model, its Kalman likelihood, the MLE fit and the model files.

Routes that must agree: the CasADi Kalman recursion vs filterpy's KalmanFilter (innovations, log L); the
innovations likelihood vs a brute-force Gaussian density of the stacked outputs (scipy multivariate_normal);
simulate/predict vs python-control's forced_response. Statistical check: the fit recovers known parameters
of closed-loop data simulated from eq. (4) within 4 standard errors.

Beyond the paper (last section): an absent cooler (b_c fixed at 0 on heater-only data) and the heat-loss
term (recovery of ell and T_loss, the likelihood-ratio test's power on data with a loss and its level on data
without one, the model file's structure).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import control
import numpy as np
import pandas as pd
import pytest
from scipy import stats
from scipy.stats import multivariate_normal
from synthetic import linear_closed_loop as closed_loop
from synthetic import linear_closed_loop_heater_only as heater_only

from tcu_lib import io
from tcu_lib.models.linear import FitError, LinearModel, compare_loss_term, fit_mle, likelihood_ratio_test

# Truths of the consistency test, in the range expected on the simulated TCU at 6 s: a in 0.2-0.6,
# b_h 0.5-1 K per step, b_c -1..-3 K per step, measurement sd 0.1 K; process noise sd 0.1 K (x1) and
# 0.063 K (x2) per step.
TRUTH = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01)


def open_loop_record(model: LinearModel, n: int, rng: np.random.Generator) -> pd.DataFrame:
    """A short record of eq. (4) driven by random inputs in [0, 1] (for the exact likelihood checks)."""
    u = rng.uniform(0.0, 1.0, size=(n, 2))
    _, y = model.simulate(u, [45.0, 44.0], rng=rng)
    return pd.DataFrame({"t": model.dt * np.arange(n), "T_feed": y, "u_heat": u[:, 0], "u_cool": u[:, 1]})


@pytest.fixture(scope="module")
def experiments() -> list[pd.DataFrame]:
    rng = np.random.default_rng(20240611)
    return [closed_loop(TRUTH, 2000, rng), closed_loop(TRUTH, 2000, rng)]


@pytest.fixture(scope="module")
def fitted(experiments) -> LinearModel:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an estimate on the edge of the admissible set would warn
        return fit_mle(experiments)


# ---------------------------------------------------------------------------------------------------------
# Consistency of the MLE
# ---------------------------------------------------------------------------------------------------------


def test_fit_recovers_truth_within_4_standard_errors(fitted, experiments):
    info = fitted.fit_info
    assert info["status"] == "Solve_Succeeded" and info["success"]
    assert info["n_samples"] == 2 * (2000 - fitted.burn_in) and info["n_experiments"] == 2
    se = np.array([info["std_errors"][n] for n in info["param_names"]])
    # 4 SE: if the inverse Hessian is a correct covariance, each |z| > 4 has probability 6e-5 (six
    # parameters: 4e-4 in all); SEs that were too small by a factor 2 or more would show up here.
    z = (fitted.params - TRUTH.params) / se
    assert np.all(np.abs(z) < 4.0), dict(zip(info["param_names"], z, strict=True))
    # the SEs must also be informative (4000 samples): a, b_h, b_c within 2 % (measured 0.4-0.8 %), the
    # noise variances within 30 % (measured 7 %, 23 %, 7 %; q2 is the hardest, hidden behind R)
    assert np.all(se < np.array([0.02, 0.02, 0.02, 0.3, 0.3, 0.3]) * np.abs(TRUTH.params))
    # the MLE beats the truth on the data it was fitted on (IPOPT tol 1e-9 is far below the expected
    # gap of about half a chi-square with 6 degrees of freedom, ~3)
    ll_hat = fitted.log_likelihood(experiments)
    assert ll_hat >= TRUTH.log_likelihood(experiments)
    # fit_info's -log L is the same objective as log_likelihood (1e-9: IPOPT's f vs a re-evaluation)
    assert info["neg_log_likelihood"] == pytest.approx(-ll_hat, rel=1e-12, abs=1e-9)


def test_fit_estimates_diagonal_Q_and_respects_signs(fitted):
    assert fitted.Q[0, 1] == 0.0 and fitted.Q[1, 0] == 0.0
    assert 0 < fitted.a < 1 and fitted.b_h > 0 and fitted.b_c < 0 and fitted.R > 0
    cov = np.array(fitted.fit_info["covariance"])
    # a covariance matrix: symmetric (to round-off of the 6x6 inverse) positive definite, SEs on its diagonal
    np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-10 * np.abs(cov).max())
    assert np.linalg.eigvalsh(cov)[0] > 0
    se = list(fitted.fit_info["std_errors"].values())
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), se, rtol=1e-12)


def test_non_converged_fit_raises(experiments):
    # two IPOPT iterations cannot reach tol 1e-9 from the least-squares start
    with pytest.raises(FitError, match="IPOPT did not converge .*Maximum_Iterations_Exceeded"):
        fit_mle(experiments[0], ipopt_options={"max_iter": 2})


def test_noise_variance_on_the_boundary_warns():
    # With a true q2 of 1e-12 K^2 the likelihood prefers q2 -> 0 on this seed: the fit must say that its
    # SE is not meaningful rather than report a number silently.
    truth = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 1e-12]), R=0.01)
    df = closed_loop(truth, 1500, np.random.default_rng(7))
    with pytest.warns(UserWarning, match="q2 = .* on the edge of the admissible set"):
        m = fit_mle(df)
    assert any(w.startswith("q2") for w in m.fit_info["warnings"])


@pytest.mark.slow
def test_variances_driven_to_zero_are_held_on_the_edge_without_standard_error():
    # Truth with q2 and R both negligible: the likelihood drives them to zero. The fit must not fail; it
    # holds them on the edge (no SE, listed in on_edge) and gives the others SEs from the free Hessian block.
    truth = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.02, 1e-14]), R=1e-14)
    df = closed_loop(truth, 1500, np.random.default_rng(11))
    with pytest.warns(UserWarning, match="on the edge"):
        m = fit_mle(df)
    assert {"q2", "R"} <= set(m.fit_info["on_edge"])
    assert m.fit_info["std_errors"]["q2"] is None and np.isnan(m.summary().loc["R", "std_error"])
    for name, true in (("a", 0.4), ("b_h", 0.8), ("b_c", -2.0)):
        se = m.fit_info["std_errors"][name]
        assert se > 0 and abs(getattr(m, name) - true) < 4 * se


# ---------------------------------------------------------------------------------------------------------
# The likelihood: exact against brute force, identical to filterpy
# ---------------------------------------------------------------------------------------------------------


def stacked_output_gaussian(model: LinearModel, u: np.ndarray, m0: np.ndarray, P0: np.ndarray):
    """Mean and covariance of y_0..y_{N-1} under eq. (4) with x_0 ~ N(m0, P0), built without any filter.

    x_k = A^k x_0 + sum_{j<k} A^(k-1-j) (B u_j + w_j),  y_k = C x_k + v_k.
    """
    A, B, C, N = model.A, model.B, model.C, len(u)
    Apow = [np.linalg.matrix_power(A, k) for k in range(N)]
    G0 = np.vstack([C @ Apow[k] for k in range(N)])  # (N, 2): effect of x_0
    Gw = np.zeros((N, 2 * N))  # effect of w_0..w_{N-1}
    mean = G0 @ m0
    for k in range(N):
        for j in range(k):
            Gw[k, 2 * j:2 * j + 2] = C @ Apow[k - 1 - j]
            mean[k] += (C @ Apow[k - 1 - j] @ B @ u[j]).item()
    cov = G0 @ P0 @ G0.T + Gw @ np.kron(np.eye(N), model.Q) @ Gw.T + model.R * np.eye(N)
    return mean, cov


def test_log_likelihood_equals_brute_force_gaussian_without_burn_in():
    df = open_loop_record(TRUTH, 25, np.random.default_rng(1))
    u = df[["u_heat", "u_cool"]].to_numpy()
    m0, P0 = np.array([44.0, 44.5]), np.array([[4.0, 0.5], [0.5, 1.0]])
    mean, cov = stacked_output_gaussian(TRUTH, u, m0, P0)
    brute = multivariate_normal(mean, cov).logpdf(df["T_feed"].to_numpy())
    ll = TRUTH.log_likelihood(df, burn_in=0, x0=m0, P0=P0)
    # both are exact; 1e-8 on |log L| ~ 10 leaves room only for round-off
    assert ll == pytest.approx(brute, rel=0, abs=1e-8)


def test_log_likelihood_with_burn_in_is_the_conditional_density():
    # Default start x_{0|-1} = [y_0, y_0], P_0 = 100 I, burn-in n_b = 6: the sum over k >= n_b is
    # log p(y_{n_b..N-1} | y_{0..n_b-1}) = log p(y_0..y_{N-1}) - log p(y_0..y_{n_b-1}).
    df = open_loop_record(TRUTH, 30, np.random.default_rng(2))
    y, u, nb = df["T_feed"].to_numpy(), df[["u_heat", "u_cool"]].to_numpy(), 6
    m0 = np.array([y[0], y[0]])
    mean, cov = stacked_output_gaussian(TRUTH, u, m0, TRUTH.P0)
    brute = (multivariate_normal(mean, cov).logpdf(y)
             - multivariate_normal(mean[:nb], cov[:nb, :nb]).logpdf(y[:nb]))
    # 1e-8: exact formulas; the diffuse P_0 = 100 I costs a few digits in the subtraction only
    assert TRUTH.log_likelihood(df, burn_in=nb) == pytest.approx(brute, rel=0, abs=1e-8)


def test_filterpy_filter_gives_the_same_innovations(fitted, experiments):
    df = experiments[1].iloc[:600]
    inn = fitted.innovations(df)[0]
    y, u = df["T_feed"].to_numpy(), df[["u_heat", "u_cool"]].to_numpy()
    kf = fitted.kalman_filter(y[0])
    e, S, x_prior, ll = [], [], [], 0.0
    for k in range(len(df)):
        x_prior.append(kf.x.ravel().copy())
        kf.update(y[k])  # e_k = y_k - C x_{k|k-1}, then x_{k|k}
        e.append(kf.y.item())
        S.append(kf.S.item())
        if k >= fitted.burn_in:
            ll += kf.log_likelihood
        kf.predict(u=u[k])  # x_{k+1|k} with u_k (a flat u is accepted: it is made a column)
    assert kf.x.shape == (2, 1)
    # same operations in the same order (Joseph form): only round-off differs, ~1e-14 K
    np.testing.assert_allclose(e, inn.e, rtol=0, atol=1e-10)
    np.testing.assert_allclose(S, inn.S, rtol=0, atol=1e-10)
    np.testing.assert_allclose(x_prior, inn.x_prior, rtol=0, atol=1e-10)
    assert inn.counted.sum() == len(df) - fitted.burn_in
    # filterpy's own log-likelihood (scipy logpdf of N(0, S)) summed over the counted rows
    assert fitted.log_likelihood(df) == pytest.approx(ll, rel=1e-12, abs=1e-9)


def test_kalman_filter_configuration(fitted):
    kf = fitted.kalman_filter(50.0)
    np.testing.assert_array_equal(kf.F, fitted.A)
    np.testing.assert_array_equal(kf.B, fitted.B)
    np.testing.assert_array_equal(kf.H, fitted.C)
    np.testing.assert_array_equal(kf.Q, fitted.Q)
    np.testing.assert_array_equal(kf.R, [[fitted.R]])
    np.testing.assert_array_equal(kf.x, [[50.0], [50.0]])
    np.testing.assert_array_equal(kf.P, fitted.P0)
    with pytest.raises(ValueError, match="give the first measurement y0"):
        fitted.kalman_filter()


# ---------------------------------------------------------------------------------------------------------
# Matrices, python-control, CasADi, simulation
# ---------------------------------------------------------------------------------------------------------


def test_matrices_follow_eq_4():
    m = TRUTH
    np.testing.assert_array_equal(m.A, [[1.0, 0.0], [0.4, 0.6]])
    np.testing.assert_array_equal(m.B, [[0.8, -2.0], [0.0, 0.0]])
    np.testing.assert_array_equal(m.C, [[0.0, 1.0]])
    assert m.nx == 2 and m.dt == 6.0
    # x1 is an integrator: eigenvalues 1 and 1 - a
    np.testing.assert_allclose(sorted(np.linalg.eigvals(m.A)), [0.6, 1.0], rtol=0, atol=1e-15)


def test_to_control_and_to_casadi_agree_with_simulate():
    m = TRUTH
    rng = np.random.default_rng(3)
    u = rng.uniform(0.0, 1.0, size=(50, 2))
    x0 = np.array([42.0, 40.0])
    x, y = m.simulate(u, x0)
    sys = m.to_control()
    assert sys.dt == 6.0 and sys.ninputs == 2 and sys.noutputs == 1 and sys.nstates == 2
    resp = control.forced_response(sys, timepts=6.0 * np.arange(50), inputs=u.T, initial_state=x0)
    # same linear recursion by two libraries: round-off only (~1e-13 on 40 degC)
    np.testing.assert_allclose(resp.outputs[0], y, rtol=0, atol=1e-10)
    np.testing.assert_allclose(resp.states.T, x[:-1], rtol=0, atol=1e-10)
    fg = m.to_casadi()
    xc = x0
    for k in range(50):
        assert float(fg["g"](xc)) == pytest.approx(y[k], abs=1e-12)
        xc = np.array(fg["f"](xc, u[k])).ravel()
    np.testing.assert_allclose(xc, x[-1], rtol=0, atol=1e-10)


def test_simulate_noise_is_seeded():
    u = np.full((20, 2), 0.5)
    _, y1 = TRUTH.simulate(u, [40.0, 40.0], rng=np.random.default_rng(5))
    _, y2 = TRUTH.simulate(u, [40.0, 40.0], rng=np.random.default_rng(5))
    _, y0 = TRUTH.simulate(u, [40.0, 40.0])
    assert y1.tobytes() == y2.tobytes()
    # with the noise: the measurement noise alone has sd 0.1 K, so the records must differ
    assert np.abs(y1 - y0).max() > 0.05


def test_predict_open_loop_matches_forced_response(fitted, experiments):
    df = experiments[0].iloc[:200]
    pred = fitted.predict(df)
    inn = fitted.innovations(df)[0]
    nb = fitted.burn_in
    assert pred["y_open_loop"].iloc[:nb].isna().all()
    np.testing.assert_allclose(pred["y_one_step"], inn.x_prior[:, 1], rtol=0, atol=0)
    u = df[["u_heat", "u_cool"]].to_numpy()[nb:]
    resp = control.forced_response(fitted.to_control(), timepts=6.0 * np.arange(len(u)), inputs=u.T,
                                   initial_state=inn.x_prior[nb])
    np.testing.assert_allclose(pred["y_open_loop"].iloc[nb:], resp.outputs[0], rtol=0, atol=1e-10)
    # open loop drifts (x1 integrates) but stays close on 190 steps of good data: RMS < 1.5 K
    err = pred["y_open_loop"].iloc[nb:] - df["T_feed"].iloc[nb:]
    assert np.sqrt(np.mean(err**2)) < 1.5


# ---------------------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------------------


def _good(n: int = 200) -> pd.DataFrame:
    return closed_loop(TRUTH, n, np.random.default_rng(11))


def _with(df: pd.DataFrame, **changes) -> pd.DataFrame:
    df = df.copy()
    for col, (row, value) in changes.items():
        df.loc[row, col] = value
    return df


@pytest.mark.parametrize("make, match", [
    (lambda: [_good(), _good().drop(columns="u_cool")], r"experiment 1: missing column\(s\) \['u_cool'\]"),
    (lambda: [_with(_good(), T_feed=(17, np.nan))],
     r"experiment 0, column 'T_feed': 1 NaN/inf value\(s\), first at row 17"),
    (lambda: [_good(), _with(_good(), u_heat=(3, np.inf))], r"experiment 1, column 'u_heat': 1 NaN/inf"),
    (lambda: _good(11), r"experiment 0: too few samples \(11 rows\)"),
    (lambda: [_good(40)], r"too few samples, 30 after the burn-in"),
    (lambda: _good().assign(u_heat=0.0), r"experiment 0, column 'u_heat': constant input .* b_h is not"),
    (lambda: [_good().assign(u_cool=0.25), _good().assign(u_cool=0.25)],
     r"experiments 0\.\.1, column 'u_cool': constant input \(0\.25\)"),
    (lambda: _good().assign(u_cool=lambda d: 0.5 * d["u_heat"]), r"proportional inputs"),
    (lambda: _good().assign(t=lambda d: d["t"] / 6.0),
     r"experiment 0: column 't', row 1: step of 1 s .* of 6 s"),
    (lambda: _with(_good(), u_cool=(5, 100.0)), r"column 'u_cool': inputs must lie in \[0, 1\], found 100"),
    (lambda: _good().assign(T_feed="hot"), r"experiment 0, column 'T_feed': not numeric"),
    (lambda: [], r"non-empty list"),
    (lambda: [_good(), np.zeros((10, 4))], r"experiment 1: expected a pandas DataFrame"),
])
def test_fit_rejects_bad_input(make, match):
    with pytest.raises(ValueError, match=match):
        fit_mle(make())


def test_log_likelihood_rejects_bad_input():
    with pytest.raises(ValueError, match=r"experiment 0: missing column\(s\) \['t'\]"):
        TRUTH.log_likelihood(_good().drop(columns="t"))
    with pytest.raises(ValueError, match="burn_in: expected an integer >= 0"):
        TRUTH.log_likelihood(_good(), burn_in=-1)
    with pytest.raises(ValueError, match=r"x0: expected a finite \(2,\) array"):
        TRUTH.log_likelihood(_good(), x0=[1.0, 2.0, 3.0])


@pytest.mark.parametrize("change, match", [
    ({"a": 1.2}, r"field 'a': must satisfy 0 < a < 1"),
    ({"b_h": -0.1}, r"field 'b_h'"),
    ({"b_c": 0.5}, r"field 'b_c'"),
    ({"Q": [[1.0, 2.0], [2.0, 1.0]]}, r"field 'Q': must be positive definite"),
    ({"Q": [[1.0, 0.1], [0.0, 1.0]]}, r"field 'Q': must be symmetric"),
    ({"Q": np.eye(3)}, r"field 'Q': expected a finite 2x2 matrix"),
    ({"R": 0.0}, r"field 'R'"),
    ({"a": True}, r"field 'a': expected a finite number"),
])
def test_constructor_validates_fields(change, match):
    kw = {"a": 0.4, "b_h": 0.8, "b_c": -2.0, "Q": np.eye(2), "R": 0.01, **change}
    with pytest.raises(ValueError, match=match):
        LinearModel(**kw)


# ---------------------------------------------------------------------------------------------------------
# Save / load
# ---------------------------------------------------------------------------------------------------------


@pytest.fixture()
def saved(tmp_path, fitted, experiments):
    files = [io.write_csv(tmp_path / f"exp{i}.csv", df) for i, df in enumerate(experiments)]
    path = fitted.save(tmp_path / "models" / "linear.json", data_files=files)
    return path, files


def test_save_load_round_trip(saved, fitted):
    path, files = saved
    m = LinearModel.load(path, verify_data=True)
    for name in ("a", "b_h", "b_c", "R", "dt", "burn_in"):
        assert getattr(m, name) == getattr(fitted, name)  # JSON keeps doubles exactly (repr round trip)
    np.testing.assert_array_equal(m.Q, fitted.Q)
    np.testing.assert_array_equal(m.P0, fitted.P0)
    assert m.fit_info == fitted.fit_info
    assert [d["sha256"] for d in m.data_files] == [io.sha256_file(f) for f in files]
    # same content -> same bytes
    again = fitted.save(path.with_name("again.json"), data_files=files)
    assert again.read_bytes() == path.read_bytes()


def test_load_detects_changed_data_file(saved):
    path, files = saved
    files[0].write_text(files[0].read_text() + "0,0,0,0\n")
    LinearModel.load(path)  # without verify_data the hashes are not checked
    with pytest.raises(ValueError, match=r"linear\.json: field 'data_files': .*exp0\.csv changed"):
        LinearModel.load(path, verify_data=True)


def test_save_requires_existing_data_files(tmp_path, fitted):
    with pytest.raises(ValueError, match="data file .*missing.csv' does not exist"):
        fitted.save(tmp_path / "m.json", data_files=[tmp_path / "missing.csv"])


def _edit(path, **changes):
    obj = json.loads(path.read_text())
    for k, v in changes.items():
        if v is KeyError:
            del obj[k]
        else:
            obj[k] = v
    path.write_text(json.dumps(obj))


@pytest.mark.parametrize("changes, match", [
    ({"kind": "tcu_lib.nnarx.NNARXModel"}, r"field 'kind' is 'tcu_lib\.nnarx\.NNARXModel', expected"),
    ({"kind": KeyError}, r"field 'kind' is None"),
    ({"format_version": 99}, r"field 'format_version' is 99"),
    ({"R": KeyError}, r"field 'R' is missing"),
    ({"R": -1.0}, r"field 'R': measurement noise variance must be > 0"),
    ({"a": "0.4"}, r"field 'a': expected a finite number, got '0\.4'"),
    ({"a": 1.0}, r"field 'a': must satisfy 0 < a < 1"),
    ({"Q": [[0.01, 0.002], [0.0, 0.004]]}, r"field 'Q': must be symmetric"),
    ({"Q": [0.01, 0.004]}, r"field 'Q': expected a finite 2x2 matrix"),
    ({"P0": [[1.0, 0.0], [0.0, -1.0]]}, r"field 'P0': must be positive definite"),
    ({"burn_in": 2.5}, r"field 'burn_in': expected an integer"),
    ({"data_files": [{"path": "x.csv"}]}, r"field 'data_files'"),
])
def test_load_rejects_mismatched_fields(saved, changes, match):
    path, _ = saved
    _edit(path, **changes)
    with pytest.raises(ValueError, match=r"linear\.json: " + match):
        LinearModel.load(path)


def test_load_rejects_truncated_and_corrupt_files(saved, tmp_path):
    path, _ = saved
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match=r"linear\.json: not valid JSON \(truncated or corrupt"):
        LinearModel.load(path)
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match=r"linear\.json: not valid JSON"):
        LinearModel.load(path)
    path.write_text("[1, 2, 3]")
    with pytest.raises(ValueError, match=r"linear\.json: expected a JSON object"):
        LinearModel.load(path)
    with pytest.raises(ValueError, match=r"nope\.json: no such model file"):
        LinearModel.load(tmp_path / "nope.json")


# ---------------------------------------------------------------------------------------------------------
# Beyond the paper: an absent cooler (b_c = 0) and the heat-loss term -ell (x1 - T_loss)
# ---------------------------------------------------------------------------------------------------------

# Heat loss of the order of the simulated unit's (18 W/K on ~80 kJ/K: a time constant of about 75 min, i.e.
# ell ~ 1.3e-3 per 6 s step); twice that here so that 4000 samples pin it down to a few percent.
LOSS_TRUTH = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01, ell=0.002, T_loss=22.0)
# a unit without cooling valve, like the plant's heater-only variant (docs/plant.md): only the loss brings the
# temperature down, with a time constant of 25 min, toward the idle temperature (ambient plus pump heat)
HEATER_TRUTH = LinearModel(a=0.4, b_h=0.8, b_c=0.0, Q=np.diag([0.01, 0.004]), R=0.01, ell=0.004, T_loss=30.0)


@pytest.fixture(scope="module")
def loss_experiments() -> list[pd.DataFrame]:
    rng = np.random.default_rng(20250101)
    return [closed_loop(LOSS_TRUTH, 2000, rng), closed_loop(LOSS_TRUTH, 2000, rng)]


@pytest.fixture(scope="module")
def loss_comparison(loss_experiments):
    """Both structures fitted on data with a loss (the paper's model is misspecified: q2 may hit its edge)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the restricted fit's edge notes
        return compare_loss_term(loss_experiments)


def _z_scores(m: LinearModel, truth: LinearModel) -> dict:
    se = m.summary()["std_error"].to_numpy()
    return {n: z for n, z in zip(m.param_names, (m.params - truth.params) / se, strict=True)
            if np.isfinite(z)}


@pytest.mark.slow
def test_loss_fit_recovers_truth_within_4_standard_errors(loss_comparison, loss_experiments):
    m = loss_comparison.full
    info = m.fit_info
    assert m.has_loss and m.param_names == ("a", "b_h", "b_c", "q1", "q2", "R", "ell", "T_loss")
    assert info["structure"]["T_loss"] == "estimated" and info["fixed_parameters"] == {}
    assert info["on_edge"] == [] and info["warnings"] == []
    z = _z_scores(m, LOSS_TRUTH)
    # 4 SE as in the paper's model's test (8 parameters: |z| > 4 somewhere with probability 5e-4); measured
    # |z| <= 1.5 (ell 0.7, T_loss 0.7: ell = 0.00209, T_loss = 23.2 degC)
    assert len(z) == 8 and max(abs(v) for v in z.values()) < 4.0, z
    se = info["std_errors"]
    # informative: SE of ell below 10 % (measured 6.6 %), of T_loss below 3 K (measured 1.75 K): T_loss =
    # d/ell is the poorly determined one, identified only through the variation of x1 around it
    assert se["ell"] < 0.1 * LOSS_TRUTH.ell and se["T_loss"] < 3.0
    ll_hat = m.log_likelihood(loss_experiments)
    assert ll_hat >= LOSS_TRUTH.log_likelihood(loss_experiments)
    assert info["neg_log_likelihood"] == pytest.approx(-ll_hat, rel=1e-12, abs=1e-9)
    cov = np.array(info["covariance"], dtype=float)  # 8x8, T_loss by the delta method
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [se[n] for n in m.param_names], rtol=1e-12)
    assert np.linalg.eigvalsh(cov)[0] > 0


@pytest.mark.slow
def test_loss_fit_with_fixed_T_loss(loss_comparison, loss_experiments):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = fit_mle(loss_experiments, loss=True, T_loss=22.0)
    info = m.fit_info
    assert m.T_loss == 22.0 and info["fixed_parameters"] == {"T_loss": 22.0}
    assert info["structure"]["T_loss"] == "fixed" and info["std_errors"]["T_loss"] is None
    z = _z_scores(m, LOSS_TRUTH)
    # 7 free parameters within 4 SE (measured |z| <= 1.6); a known T_loss makes ell about 2x sharper
    # (measured SE 6.9e-5 against 1.3e-4 with T_loss free)
    assert len(z) == 7 and max(abs(v) for v in z.values()) < 4.0, z
    assert info["std_errors"]["ell"] < 0.7 * loss_comparison.full.fit_info["std_errors"]["ell"]
    # nested in the free-T_loss fit by the interior restriction T_loss = 22: a plain chi2(1) test (no
    # boundary), and T_loss = 22 is the truth, so no rejection (measured LR 0.40, p = 0.53; the Wald z of
    # T_loss, 0.66, squared is 0.43)
    t = likelihood_ratio_test(m, loss_comparison.full, loss_experiments)
    assert t.df == 1 and not t.boundary and t.extra_parameters == ("T_loss",)
    assert t.p_value == t.p_value_chi2 and t.p_value > 0.05
    # the paper's model against ell alone: one parameter on its boundary, 1/2 chi2_0 + 1/2 chi2_1
    t = likelihood_ratio_test(loss_comparison.restricted, m, loss_experiments)
    assert t.df == 1 and t.boundary and t.p_value == pytest.approx(0.5 * t.p_value_chi2, rel=1e-12)


def test_likelihood_ratio_test_rejects_the_paper_model_on_data_with_a_loss(loss_comparison):
    t = loss_comparison.test
    assert t.df == 2 and t.boundary and t.extra_parameters == ("ell", "T_loss")
    assert t.statistic == pytest.approx(2 * (t.log_likelihood_full - t.log_likelihood_restricted), rel=1e-12)
    # measured LR 521 (a loss of ~0.06 K per step at 50 degC is plain in 4000 samples): p = 4e-114
    assert t.statistic > 100 and t.p_value < 1e-20 and t.rejects(0.001)
    # 1/2 chi2_1 + 1/2 chi2_2 lies below chi2_2 (the boundary makes the plain test conservative)
    assert t.p_value <= t.p_value_chi2
    assert t.aic_full == pytest.approx(2 * 8 - 2 * t.log_likelihood_full)
    assert t.aic_restricted == pytest.approx(2 * 6 - 2 * t.log_likelihood_restricted)
    assert loss_comparison.aic_prefers_loss and t.n_samples == 2 * (2000 - BURN_IN_ROWS)


BURN_IN_ROWS = 10  # the default burn-in of fit_mle


@pytest.mark.slow
def test_likelihood_ratio_test_keeps_its_nominal_level_without_a_loss():
    """Data from the paper's model: the LR test of the loss term rejects at about its nominal rate.

    Under the null ell = 0 lies on the edge of ell >= 0 while d = ell T_loss is interior, so the statistic
    follows 1/2 chi2_1 + 1/2 chi2_2 (Self & Liang 1987): ell ends on its edge about half of the time, and the
    p-values of that law are uniform. 30 records of 600 samples (about 30 s: two fits each).
    """
    p, edge = [], 0
    for i in range(30):
        df = closed_loop(TRUTH, 600, np.random.default_rng(7000 + i))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # edge notes of single short records
            c = compare_loss_term(df)
        p.append(c.test.p_value)
        edge += "ell" in c.full.fit_info["on_edge"]
    p = np.array(p)
    # at level 5 %: 1.5 rejections expected; <= 5 fails with probability 0.3 % if the level is exact
    # (measured 2 of 30; a longer run is in docs/linear_loss.md)
    assert (p < 0.05).sum() <= 5, np.sort(p)
    # about half on the edge: binomial(30, 1/2) lies in [8, 22] with probability 0.995 (measured 17)
    assert 8 <= edge <= 22
    # uniform p-values: the mixture law is the right one (the plain chi2_2 would pile them up near 1);
    # measured KS p-value 0.19
    assert stats.kstest(p, "uniform").pvalue > 0.01


def test_heater_only_data_fix_b_c_at_zero():
    # the paper's model on a unit without cooler: only heating (and the random walk) moves x1
    truth = LinearModel(a=0.4, b_h=0.8, b_c=0.0, Q=np.diag([0.01, 0.004]), R=0.01)
    df = heater_only(truth, 1500, np.random.default_rng(3))
    assert (df["u_cool"] == 0.0).all()
    with pytest.warns(UserWarning, match="u_cool not excited: b_c fixed at 0"):
        m = fit_mle(df)
    info = m.fit_info
    assert m.b_c == 0.0 and m.absent_inputs == ("u_cool",) and np.array_equal(m.u_max, [1.0, 0.0])
    assert info["fixed_parameters"] == {"b_c": 0.0} and info["std_errors"]["b_c"] is None
    assert info["warnings"][0].startswith("u_cool not excited: b_c fixed at 0")
    assert np.isnan(m.summary().loc["b_c", "std_error"])
    assert all(v is None for v in info["covariance"][2]) and all(row[2] is None for row in info["covariance"])
    # five free parameters within 4 SE (measured |z| <= 2.3, q1)
    z = _z_scores(m, truth)
    assert set(z) == {"a", "b_h", "q1", "q2", "R"} and max(abs(v) for v in z.values()) < 4.0, z


@pytest.mark.slow
def test_heater_only_unit_with_a_loss_is_identified():
    rng = np.random.default_rng(5)
    exps = [heater_only(HEATER_TRUTH, 2000, rng), heater_only(HEATER_TRUTH, 2000, rng)]
    with pytest.warns(UserWarning, match="u_cool not excited: b_c fixed at 0"):
        m = fit_mle(exps, loss=True)
    assert m.b_c == 0.0 and m.fit_info["fixed_parameters"] == {"b_c": 0.0}
    z = _z_scores(m, HEATER_TRUTH)
    # seven free parameters within 4 SE (measured: ell -2.6, q1 -2.3, b_h -1.8, T_loss -1.7, the others below
    # 1.4; over six other seeds the largest |z| was 2.9 and the mean z of every parameter within +-0.7: no
    # bias, a seed with correlated errors of ell, T_loss and b_h)
    assert len(z) == 7 and max(abs(v) for v in z.values()) < 4.0, z


def test_structures_of_the_model():
    assert TRUTH.absent_inputs == () and not TRUTH.has_loss and TRUTH.param_names == PARAM_NAMES_6
    np.testing.assert_array_equal(TRUTH.c, [0.0, 0.0])
    m = LOSS_TRUTH
    np.testing.assert_array_equal(m.A, [[1.0 - 0.002, 0.0], [0.4, 0.6]])
    np.testing.assert_allclose(m.c, [0.002 * 22.0, 0.0], rtol=1e-15)
    # the loss alone relaxes x1 toward T_loss: (1 - ell) x1 + ell T_loss
    np.testing.assert_allclose(m.step([60.0, 60.0], [0.0, 0.0]), [60.0 - 0.002 * 38.0, 60.0], rtol=1e-15)
    assert LinearModel(a=0.4, b_h=0.8, b_c=-0.0, Q=np.eye(2), R=0.01).b_c == 0.0  # -0.0: absent too
    assert math.copysign(1.0, LinearModel(a=0.4, b_h=0.8, b_c=-0.0, Q=np.eye(2), R=0.01).b_c) == 1.0


PARAM_NAMES_6 = ("a", "b_h", "b_c", "q1", "q2", "R")


def test_loss_model_likelihood_equals_brute_force_and_filterpy():
    """The affine term in the likelihood, the filterpy filter, simulate, python-control and CasADi."""
    m = LOSS_TRUTH
    df = open_loop_record(m, 25, np.random.default_rng(4))
    u = df[["u_heat", "u_cool"]].to_numpy()
    m0, P0 = np.array([44.0, 44.5]), np.array([[4.0, 0.5], [0.5, 1.0]])
    mean, cov = stacked_output_gaussian(m, u, m0, P0)
    # the constant c enters the mean like an input: sum_{j<k} C A^(k-1-j) c
    mean = mean + [sum((m.C @ np.linalg.matrix_power(m.A, k - 1 - j) @ m.c).item() for j in range(k))
                   for k in range(len(u))]
    brute = multivariate_normal(mean, cov).logpdf(df["T_feed"].to_numpy())
    # exact formulas both: 1e-8 on |log L| ~ 10 (round-off)
    assert m.log_likelihood(df, burn_in=0, x0=m0, P0=P0) == pytest.approx(brute, rel=0, abs=1e-8)
    inn = m.innovations(df)[0]
    kf = m.kalman_filter(df["T_feed"].iloc[0])
    e = []
    for k in range(len(df)):
        kf.update(df["T_feed"].iloc[k])
        e.append(kf.y.item())
        kf.predict(u=u[k])  # adds c
    np.testing.assert_allclose(e, inn.e, rtol=0, atol=1e-10)  # the same operations: round-off only
    np.testing.assert_array_equal(kf.x_prior, kf.x)
    x, y = m.simulate(u, m0)
    resp = control.forced_response(m.to_control(), timepts=6.0 * np.arange(len(u)),
                                   inputs=np.column_stack([u, np.ones(len(u))]).T, initial_state=m0)
    np.testing.assert_allclose(resp.outputs[0], y, rtol=0, atol=1e-10)  # two libraries: round-off
    xc = m0
    for k in range(len(u)):
        xc = np.array(m.to_casadi()["f"](xc, u[k])).ravel()
    np.testing.assert_allclose(xc, x[-1], rtol=0, atol=1e-10)


def test_loss_and_no_cooler_models_round_trip(tmp_path, loss_comparison):
    for m in (loss_comparison.full, HEATER_TRUTH, LinearModel(a=0.4, b_h=0.8, b_c=0.0, Q=np.eye(2), R=0.1)):
        path = m.save(tmp_path / "m.json")
        obj = json.loads(path.read_text())
        assert obj["format_version"] == (2 if m.has_loss else 1)
        assert ("loss" in obj) == m.has_loss and obj.get("absent_inputs", []) == list(m.absent_inputs)
        back = LinearModel.load(path)
        np.testing.assert_array_equal(back.params, m.params)
        assert back.fit_info == m.fit_info and back.has_loss == m.has_loss
        assert back.save(tmp_path / "again.json").read_bytes() == path.read_bytes()


@pytest.mark.parametrize("change, match", [
    ({"ell": 0.01}, r"field 'ell': a heat-loss rate needs the loss temperature T_loss"),
    ({"ell": -0.01, "T_loss": 20.0}, r"field 'ell': the heat-loss rate must satisfy 0 <= ell < a = 0\.4"),
    ({"ell": 0.4, "T_loss": 20.0}, r"field 'ell': .*\(ell >= a swaps the roles of the two poles\)"),
    ({"ell": 0.01, "T_loss": np.nan}, r"field 'T_loss': expected a finite number"),
    ({"ell": "0.01", "T_loss": 20.0}, r"field 'ell': expected a finite number"),
    ({"b_c": 1e-300}, r"field 'b_c': cooling must lower the temperature \(b_c < 0\), or be absent"),
])
def test_constructor_validates_the_optional_structures(change, match):
    kw = {"a": 0.4, "b_h": 0.8, "b_c": -2.0, "Q": np.eye(2), "R": 0.01, **change}
    with pytest.raises(ValueError, match=match):
        LinearModel(**kw)


@pytest.mark.parametrize("model, changes, match", [
    (LOSS_TRUTH, {"format_version": 1}, r"field 'loss': format_version 1 has no loss term"),
    (LOSS_TRUTH, {"loss": KeyError}, r"field 'loss': format_version 2 requires the 'loss' object"),
    (LOSS_TRUTH, {"loss": {"ell": 0.002}}, r"field 'loss': expected an object with 'ell' and 'T_loss'"),
    (LOSS_TRUTH, {"loss": {"ell": 0.002, "T_loss": None}}, r"field 'T_loss': expected a finite number"),
    (LOSS_TRUTH, {"loss": {"ell": 0.5, "T_loss": 20.0}}, r"field 'ell': the heat-loss rate must satisfy"),
    (LOSS_TRUTH, {"format_version": True}, r"field 'format_version' is True, expected 1 \(or 2"),
    (HEATER_TRUTH, {"absent_inputs": []}, r"field 'absent_inputs' is \[\], but b_c = 0\.0 means"),
    (TRUTH, {"absent_inputs": ["u_cool"]}, r"field 'absent_inputs' is \['u_cool'\], but b_c = -2\.0"),
])
def test_load_rejects_inconsistent_structures(tmp_path, model, changes, match):
    path = model.save(tmp_path / "linear.json")
    _edit(path, **changes)
    with pytest.raises(ValueError, match=r"linear\.json: " + match):
        LinearModel.load(path)


@pytest.mark.parametrize("kwargs, match", [
    ({"loss": 1}, r"fit_mle: loss must be True or False, got 1"),
    ({"T_loss": 20.0}, r"fit_mle: T_loss = 20\.0 given without loss=True"),
    ({"loss": True, "T_loss": np.inf}, r"fit_mle: field 'T_loss': expected a finite number"),
])
def test_fit_rejects_bad_structure_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit_mle(_good(), **kwargs)


def test_likelihood_ratio_test_rejects_bad_pairs(loss_comparison, loss_experiments):
    r, f = loss_comparison.restricted, loss_comparison.full
    with pytest.raises(ValueError, match="restricted must be a LinearModel fitted by fit_mle .*out fit_info"):
        likelihood_ratio_test(TRUTH, f, loss_experiments)
    with pytest.raises(ValueError, match="full must be a LinearModel fitted by fit_mle .*got str"):
        likelihood_ratio_test(r, "model", loss_experiments)
    with pytest.raises(ValueError, match="not nested: the free parameters of restricted .* proper subset"):
        likelihood_ratio_test(f, r, loss_experiments)
    with pytest.raises(ValueError, match=r"burn_in differs \(restricted 10, full 20\)"):
        likelihood_ratio_test(r, dataclasses.replace(f, burn_in=20), loss_experiments)
    with pytest.raises(ValueError, match="restricted was fitted on 3980 samples, these experiments have 19"):
        likelihood_ratio_test(r, f, loss_experiments[0])
    # not the maximum: a loss model moved away from its optimum, below the paper's model
    worse = dataclasses.replace(f, ell=0.02)
    with pytest.raises(ValueError, match=r"log L of full .* is below that of restricted .*initial=restrict"):
        likelihood_ratio_test(r, worse, loss_experiments)
    with pytest.raises(ValueError, match="compare_loss_term: 'loss' is set by compare_loss_term itself"):
        compare_loss_term(loss_experiments, loss=True)
