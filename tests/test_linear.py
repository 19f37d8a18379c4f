"""Tests of tcu_lib.linear: the eq. (4) model, its Kalman likelihood, the MLE fit and the model files.

Routes that must agree: the CasADi Kalman recursion vs filterpy's KalmanFilter (innovations, log L); the
innovations likelihood vs a brute-force Gaussian density of the stacked outputs (scipy multivariate_normal);
simulate/predict vs python-control's forced_response. Statistical check: the fit recovers known parameters
of closed-loop data simulated from eq. (4) within 4 standard errors.
"""

from __future__ import annotations

import json
import warnings

import control
import numpy as np
import pandas as pd
import pytest
from scipy.stats import multivariate_normal
from synthetic import linear_closed_loop as closed_loop

from tcu_lib import io
from tcu_lib.models.linear import FitError, LinearModel, fit_mle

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
