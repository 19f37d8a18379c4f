"""Autocovariance least squares (tcu_lib.models.linear.als): recovery of known noise covariances, data cuts.

Recovery is checked on data simulated from eq. (4) itself with known Q and R, under the closed-loop
controller of tests/synthetic.py (so inputs and noise are correlated, as in identification data).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.linalg
from synthetic import linear_closed_loop

from tcu_lib import byo, paths
from tcu_lib.data import dataset, resample
from tcu_lib.data.dataset import collect
from tcu_lib.loop.references import Steps
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.linear.als import (
    VARIANCE_FLOOR,
    als,
    als_fixed_point,
    autocovariance_map,
    centred_map,
    deployed_noise_model,
    hold_innovations,
    innovations,
    measurement_noise_floor,
    settled_holds,
    steady_kalman_gain,
    steady_predictor_gain,
)
from tcu_lib.plant.params import WATER

REFERENCE = paths.ROOT / "tests" / "reference"
#: The truth of the recovery tests: plant-like numbers of eq. (4), clearly non-zero q1, q2 and R [K^2].
TRUE = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([1e-2, 4e-3]), R=1e-2)
#: 20000 samples at 6 s (33 h). Tolerances from a Monte Carlo of 6 seeds of this test (fixed point): q1 mean
#: 0.98e-2, SD 0.04e-2 (4 %); q2 mean 4.2e-3, SD 0.17e-3 (4 %, a bias of +5 %); R mean 0.983e-2, SD 0.005e-2
#: (bias -1.7 %). The bounds are about 4 SD plus the bias: 15 %, 25 % and 5 %.
N, RTOL = 20000, {"q1": 0.15, "q2": 0.25, "R": 0.05}


@pytest.fixture(scope="module")
def simulated() -> pd.DataFrame:
    return linear_closed_loop(TRUE, N, np.random.default_rng(0))


def test_the_fixed_point_recovers_q_and_r(simulated):
    res = als_fixed_point(TRUE, simulated)
    for name, true in (("q1", 1e-2), ("q2", 4e-3), ("R", 1e-2)):
        assert getattr(res, name) == pytest.approx(true, rel=RTOL[name]), name
    assert res.n_samples == N - 10 and not res.R_fixed


def test_one_pass_with_a_wrong_gain_is_consistent_too(simulated):
    """Any stable predictor gives consistent estimates (Odelson et al. 2006), a poor one less precise ones.
    Monte Carlo of 6 seeds with this gain: means q1 0.98e-2, q2 4.2e-3, R 0.98e-2 (unbiased), SDs 8 %, 33 %
    and 10 %; the bounds are 4 SD: 30 %, 130 % (q2 only positive and below 2.3x) and 40 %."""
    L = steady_predictor_gain(TRUE, np.diag([1e-3, 1e-3]), 1e-1)  # trusts the measurement far too little
    res = als(TRUE, simulated, L=L)
    assert res.q1 == pytest.approx(1e-2, rel=0.3) and res.R == pytest.approx(1e-2, rel=0.4)
    assert 0 < res.q2 < 2.3 * 4e-3


def test_with_r_given_only_q_is_estimated(simulated):
    res = als_fixed_point(TRUE, simulated, R=1e-2)
    assert res.R == 1e-2 and res.R_fixed
    assert res.q1 == pytest.approx(1e-2, rel=RTOL["q1"]) and res.q2 == pytest.approx(4e-3, rel=RTOL["q2"])


def test_the_optimal_filter_has_white_innovations(simulated):
    """At the true covariances and their Kalman gain the innovations are white: the map gives lags >= 1 of
    zero (analytically; 1e-12 of lag 0 is round-off) and lag 0 = C P C' + R with P of the Riccati equation,
    and the sample lags of the simulated data are within 4 standard errors (C0 / sqrt(N) = 1.4e-4 K^2)."""
    L = steady_predictor_gain(TRUE, TRUE.Q, TRUE.R)
    c = autocovariance_map(TRUE, L, 8) @ [1e-2, 4e-3, 1e-2]
    P = scipy.linalg.solve_discrete_are(TRUE.A.T, TRUE.C.T, TRUE.Q, np.array([[TRUE.R]]))  # prior covariance
    assert c[0] == pytest.approx((TRUE.C @ P @ TRUE.C.T).item() + TRUE.R, rel=1e-9)
    assert np.all(np.abs(c[1:]) < 1e-12 * c[0])
    res = als(TRUE, simulated, L=L)
    assert np.all(np.abs(res.autocovariance[1:]) < 4 * res.autocovariance[0] / np.sqrt(N))


def test_the_centred_map_equals_the_covariance_of_centred_segments():
    """centred_map's closed form against the brute force: P Gamma P with the Toeplitz Gamma of the
    autocovariances and P = I - 11'/n, lag-j sums pooled over two segments (round-off only)."""
    L = steady_predictor_gain(TRUE, np.diag([1e-3, 1e-3]), 1e-1)
    full = autocovariance_map(TRUE, L, 40)
    num, den = np.zeros((6, 3)), np.zeros(6)
    for n in (20, 35):
        P = np.eye(n) - np.ones((n, n)) / n
        idx = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
        for c in range(3):
            S = P @ full[idx, c] @ P
            num[:, c] += [np.trace(S, offset=j) for j in range(6)]
        den += n - np.arange(6)
    np.testing.assert_allclose(centred_map(TRUE, L, 6, [20, 35]), num / den[:, None], rtol=0, atol=1e-13)


@pytest.mark.slow
def test_centring_removes_a_steady_model_error_per_hold():
    """Eq. (4) with a constant term in x^1, redrawn per hold of 100 steps in +-0.05 K per step (a model error
    steady at each operating point, as the missing heat losses): with the innovations centred per hold ALS
    still recovers (q1, q2, R); uncentred it books the error as process noise. Monte Carlo of 6 seeds
    (centred / uncentred, ratio to the truth): q1 0.98 (SD 0.04) / 1.71 (all 6 above 1.67), q2 1.04 (SD
    0.15) / 0.14, R 0.98 (SD 0.03) / 1.17. The bounds are about 4 SD: 15 %, 60 %, 15 %, and 1.5x."""
    df = linear_closed_loop(TRUE, N, np.random.default_rng(0), drift=0.05)
    holds = [df.iloc[i:i + 100].reset_index(drop=True) for i in range(0, N, 100)]
    res = als_fixed_point(TRUE, holds)
    assert res.q1 == pytest.approx(1e-2, rel=0.15) and res.R == pytest.approx(1e-2, rel=0.15)
    assert res.q2 == pytest.approx(4e-3, rel=0.6)
    raw = als_fixed_point(TRUE, holds, center=False)
    assert raw.q1 > 1.5e-2


@pytest.mark.slow
def test_damping_finds_the_fixed_point_that_the_plain_iteration_circles(tmp_path):
    """The example heater-only logs of tcu_lib.byo, imported as its command does, with the loss model that
    notebook 02's quick run fits to them (its parameters, rounded) and that run's settle_s of 120 s: the plain
    iteration alternates between q1 = 0 and about 2e-4 and never settles; the damped one converges, to a
    fixed point: ALS run with the filter of the result gives the result back (to 1e-5: the iteration stops
    when a step changes the estimate by less than 1e-6, and the map's slope there is about -7)."""
    files = byo.write_example(tmp_path / "logs")
    byo.import_logs(files, tmp_path / "data", input_scale=100.0, absent=("u_cool",))
    logs = list(dataset.load_dataset(tmp_path / "data").train.values())
    model = LinearModel(a=0.9999939, b_h=0.6517, b_c=0.0, ell=0.00396, T_loss=31.55,
                        Q=np.diag([3.6e-4, 3e-10]), R=1.6e-3)
    holds = [h for log in logs for h in settled_holds(resample(log, period_s=6.0), 120.0)]
    R = float(np.mean([measurement_noise_floor(log, 120.0) for log in logs
                       if settled_holds(resample(log, period_s=6.0), 120.0)]))
    with pytest.raises(ValueError, match=r"no fixed point within 200 iterations with dampings \(1.0,\)"):
        als_fixed_point(model, holds, R=R, dampings=(1.0,))
    res = als_fixed_point(model, holds, R=R)
    L = steady_predictor_gain(model, np.diag([max(res.q1, VARIANCE_FLOOR), max(res.q2, VARIANCE_FLOOR)]), R)
    again = als(model, holds, L=L, R=R)
    np.testing.assert_allclose([again.q1, again.q2], [res.q1, res.q2], rtol=1e-5, atol=1e-12)
    assert res.q1 > 0
    with pytest.raises(ValueError, match=r"dampings must be factors in \(0, 1\], got \(1.0, 0.0\)"):
        als_fixed_point(model, holds, R=R, dampings=(1.0, 0.0))


def test_innovations_of_the_predictor_by_hand():
    """Two steps of x_{k+1} = A x + B u + L e, from x_0 = [y_0, y_0]."""
    m = LinearModel(a=0.5, b_h=1.0, b_c=-1.0, Q=np.eye(2), R=1.0)
    L = np.array([[0.2], [0.5]])
    y, u = np.array([10.0, 11.0, 11.5]), np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    e = innovations(m, L, y, u)
    # x0 = [10, 10], e0 = 0; x1 = A x0 + B u0 = [11, 10]; e1 = 11 - 10 = 1; x2 = A x1 + L e1 = [11.2, 11.0]
    np.testing.assert_allclose(e, [0.0, 1.0, 0.5], atol=1e-12)


def _hold_log(n_holds: int, seconds: int, rng: np.random.Generator, sigma: float) -> pd.DataFrame:
    """A 1 s log of constant references with white measurement noise of ``sigma`` around a slow ramp."""
    t = np.arange(n_holds * seconds, dtype=float)
    r = np.repeat(40.0 + 5.0 * np.arange(n_holds), seconds)
    y = r + 0.0001 * (t % seconds) + sigma * rng.standard_normal(len(t))
    return pd.DataFrame({"t": t, "r": r, "T_feed": y, "u_heat": 0.1, "u_cool": 0.0})


def test_measurement_noise_floor_of_white_noise():
    """Half the variance of 1 s differences is sigma^2 for white noise (the 1e-4 K/s drift adds 5e-9 K^2);
    over 3 holds of 10 min minus 3 min settling (1257 differences) the estimate's relative SD is about
    sqrt(3/1257) = 5 %, so 20 % is 4 SD."""
    log = _hold_log(3, 600, np.random.default_rng(1), sigma=0.05)
    assert measurement_noise_floor(log) == pytest.approx(0.05**2, rel=0.2)


def test_settled_holds_cut_after_each_step():
    df = pd.DataFrame({"t": 6.0 * np.arange(200), "r": np.repeat([40.0, 50.0, 45.0, 60.0], 50)})
    holds = settled_holds(df, settle_s=180.0, min_rows=10)
    # each level holds 50 rows = 300 s; the first 180 s (30 rows) after each change are dropped
    assert [len(h) for h in holds] == [20, 20, 20, 20]
    assert [h.r.iloc[0] for h in holds] == [40.0, 50.0, 45.0, 60.0] and holds[1].t.iloc[0] == 6.0 * 80
    assert settled_holds(df, settle_s=180.0, min_rows=21) == []


@pytest.fixture(scope="module")
def plant_logs() -> list[pd.DataFrame]:
    """Two 1 s PI logs of the simulated water unit with 15 min holds (40 min of plant time)."""
    refs = [Steps((0.0, 900.0), (45.0, 55.0), 1800.0), Steps((0.0,), (60.0,), 600.0)]
    return collect("water", refs, [3, 4], Kp=0.4, Ki=0.002)


def test_deployed_noise_model_on_plant_logs(plant_logs):
    """R is the 1 s floor of the logs; the dynamics are kept. The floor is at least the sensor's own noise,
    sigma_y^2 + quant^2 / 12 = 1.73e-3 K^2 (white noise plus rounding to 0.1 K), and above it only by the
    process's motion within one second under the pulsing heater (2.35e-3 K^2 on the study's data: 1.36x);
    1.7x bounds that."""
    model = LinearModel.load(REFERENCE / "linear.json")
    dep, res = deployed_noise_model(model, plant_logs)
    floors = [measurement_noise_floor(log) for log in plant_logs]
    assert dep.R == res.R == pytest.approx(np.mean(floors), rel=1e-12) and res.R_fixed
    sensor = WATER.sigma_y**2 + WATER.quant**2 / 12
    assert sensor < dep.R < 1.7 * sensor
    assert (dep.a, dep.b_h, dep.b_c) == (model.a, model.b_h, model.b_c)
    assert dep.Q[0, 0] == max(res.q1, VARIANCE_FLOOR) and dep.Q[1, 1] == max(res.q2, VARIANCE_FLOOR)
    info = dep.fit_info["noise_model"]
    assert info["n_segments"] == 3 and info["n_samples"] == res.n_samples and info["R"] == res.R
    assert np.linalg.eigvalsh(dep.Q).min() > 0


def test_hold_innovations_by_hand(plant_logs):
    """The table of each hold's mean innovation against the same numbers computed here from
    :func:`innovations` with the model's own steady gain, and the pooled autocorrelation of the centred
    innovations against numpy's products (lag 0 is 1)."""
    model = LinearModel.load(REFERENCE / "linear_deployed.json")
    table, rho = hold_innovations(model, plant_logs, n_lags=5)
    L = steady_predictor_gain(model, model.Q, model.R)
    segs = [s for log in plant_logs for s in settled_holds(resample(log), 180.0)]
    E = [innovations(model, L, s["T_feed"].to_numpy(), s[["u_heat", "u_cool"]].to_numpy())[10:] for s in segs]
    assert list(table["log"]) == [0, 0, 1] and list(table["samples"]) == [len(e) for e in E]
    np.testing.assert_allclose(table["mean_K"], [e.mean() for e in E], rtol=1e-12)
    np.testing.assert_allclose(table["z"], [e.mean() / (e.std() / np.sqrt(len(e))) for e in E], rtol=1e-12)
    C = [e - e.mean() for e in E]
    lag2 = sum(float(np.sum(c[2:] * c[:-2])) for c in C) / sum(len(c) - 2 for c in C)
    lag0 = sum(float(np.sum(c * c)) for c in C) / sum(len(c) for c in C)
    assert rho[0] == 1.0 and rho[2] == pytest.approx(lag2 / lag0, rel=1e-12) and len(rho) == 5
    with pytest.raises(ValueError, match=r"hold_innovations: no settled hold after settle_s = 2000 s in"):
        hold_innovations(model, plant_logs, settle_s=2000.0)


def test_deployed_noise_model_needs_a_settled_hold(plant_logs):
    model = LinearModel.load(REFERENCE / "linear.json")
    with pytest.raises(ValueError, match=r"no settled hold of 240 s or more after settle_s = 900 s in any of "
                                         r"the 2 logs; use a smaller settle_s"):
        deployed_noise_model(model, plant_logs, settle_s=900.0)


def test_bad_arguments():
    df = linear_closed_loop(TRUE, 30, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"als: segment 0: too few samples \(30 rows\); need at least 40"):
        als(TRUE, df, n_lags=30)
    with pytest.raises(ValueError, match="must make A - L C stable"):
        als(TRUE, df, L=np.array([[0.0], [-5.0]]))
    with pytest.raises(ValueError, match=r"als: n_lags: expected an integer >= 2"):
        als(TRUE, df, n_lags=1)
    with pytest.raises(ValueError, match="no reference column 'r'"):
        settled_holds(df)
    with pytest.raises(ValueError, match="no settled hold of a minute or more"):
        measurement_noise_floor(df.assign(r=np.arange(30.0)))


def test_steady_kalman_gain_is_filterpys_converged_gain():
    """An independent route: filterpy's KalmanFilter iterated to convergence on eq. (4) reaches the gain of
    the Riccati solution (1e-9: 400 steps contract the covariance error far below that)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F, kf.H, kf.Q, kf.R, kf.P = TRUE.A, TRUE.C, TRUE.Q, np.array([[TRUE.R]]), np.eye(2)
    for _ in range(400):
        kf.predict()
        kf.update(np.array([0.0]))
    np.testing.assert_allclose(kf.K, steady_kalman_gain(TRUE, TRUE.Q, TRUE.R), rtol=1e-9)
    np.testing.assert_allclose(steady_predictor_gain(TRUE, TRUE.Q, TRUE.R), TRUE.A @ kf.K, rtol=1e-9)
