"""Residual diagnostics against hand-computed values and known processes."""

import dataclasses
import math

import numpy as np
import pytest
from synthetic import linear_closed_loop

from tcu_lib.models.linear import LinearModel
from tcu_lib.study.diagnostics import autocorrelation, filter_whiteness, ljung_box, rmse, rmse_by_step


def test_autocorrelation_hand_computed():
    # x = [1, 2, 3, 4]: mean 2.5, d = [-1.5, -0.5, 0.5, 1.5], sum d^2 = 5
    # lag 1: (-0.5*-1.5 + 0.5*-0.5 + 1.5*0.5) / 5 = 1.25 / 5 ; lag 2: (0.5*-1.5 + 1.5*-0.5) / 5 = -1.5 / 5
    np.testing.assert_allclose(autocorrelation([1.0, 2.0, 3.0, 4.0], 2), [1.0, 0.25, -0.3], atol=1e-15)


def test_ar1_autocorrelation_and_whiteness():
    rng = np.random.default_rng(0)
    n, phi = 20000, 0.8
    e = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = e[0]
    for k in range(1, n):
        x[k] = phi * x[k - 1] + e[k]
    rho = autocorrelation(x, 3)
    # rho_l = phi^l for AR(1); the estimate's sd is about sqrt((1 + phi^2) / (1 - phi^2) / n) ~ 0.011
    np.testing.assert_allclose(rho[1:], [phi, phi**2, phi**3], atol=0.05)
    assert ljung_box(x, 10)[1] < 1e-10  # AR(1) is far from white


def test_ljung_box_rejects_white_noise_at_its_nominal_rate():
    # 400 seeded white sequences: at the 5 % level about 20 rejections are expected; a binomial(400, 0.05)
    # lies in [8, 34] with probability > 0.999, so a miscalibrated statistic (wrong n(n+2) weighting or
    # degrees of freedom) fails here.
    rng = np.random.default_rng(1)
    rejections = sum(ljung_box(rng.standard_normal(500), 10)[1] < 0.05 for _ in range(400))
    assert 8 <= rejections <= 34


def test_ljung_box_statistic_formula():
    x = np.array([0.3, -1.2, 0.8, 0.1, -0.4, 1.5, -0.9, 0.2])
    n, h = len(x), 2
    rho = autocorrelation(x, h)[1:]
    Q, p = ljung_box(x, h)
    assert Q == pytest.approx(n * (n + 2) * (rho[0] ** 2 / (n - 1) + rho[1] ** 2 / (n - 2)), rel=1e-14)
    assert 0.0 < p < 1.0


def test_rmse_ignores_nan_and_rmse_by_step():
    assert rmse([1.0, 2.0, np.nan], [1.0, 4.0, 3.0]) == pytest.approx(np.sqrt(2.0))
    table = rmse_by_step(np.array([[1.0, 2.0], [3.0, np.nan]]))
    np.testing.assert_allclose(table.rmse, [np.sqrt(5.0), 2.0])


def test_errors():
    with pytest.raises(ValueError, match="longer than nlags=5"):
        autocorrelation([1.0, 2.0], 5)
    with pytest.raises(ValueError, match="constant"):
        autocorrelation([1.0] * 10, 2)
    with pytest.raises(ValueError, match="no finite pairs"):
        rmse([np.nan], [1.0])


def test_pooled_autocorrelation_pairs_within_segments_only():
    """[1, 2] and [3, 4]: pooled mean 2.5, deviations [-1.5, -0.5], [0.5, 1.5], sum of squares 5; lag 1 pairs
    (-0.5)(-1.5) + (1.5)(0.5) = 1.5 -> 0.3 (the concatenation would add the pair across the join, 0.5 x -0.5,
    and give 0.25); lag 2 has no pair within a segment."""
    np.testing.assert_allclose(autocorrelation([np.array([1.0, 2.0]), np.array([3.0, 4.0])], 2),
                               [1.0, 0.3, 0.0], atol=1e-15)
    Q, _ = ljung_box([np.array([1.0, 2.0]), np.array([3.0, 4.0])], 1)
    assert Q == pytest.approx(4 * 6 * 0.3**2 / 3)  # n (n + 2) rho_1^2 / (n - 1), n = 4 samples in all
    with pytest.raises(ValueError, match="need finite 1-D sequences"):
        autocorrelation([np.array([1.0, np.nan]), np.array([3.0, 4.0])], 1)


def test_filter_whiteness_of_the_true_model_and_of_a_wrong_one():
    """On data from eq. (4) itself (tests/synthetic.py), the true model's normalized innovations have unit
    standard deviation (2000 samples: SE 1.6 %, so 6 % is ~4 SE) and pass Ljung-Box, as a whole and in the
    settled holds; a filter with R 100x too large over-predicts its errors (std far below 1)."""
    true = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([1e-2, 4e-3]), R=1e-2)
    df = linear_closed_loop(true, 2000, np.random.default_rng(3))
    df["r"] = np.repeat(np.arange(20.0), 100)  # the closed loop's reference changes every 100 steps
    w = filter_whiteness(true, df, burn_in=10, n_lags=20, settle_s=60.0)
    assert w["holds"] == 20 and w["std whole"] == pytest.approx(1.0, abs=0.06)
    assert w["Ljung-Box p whole"] > 0.01 and w["Ljung-Box p holds"] > 0.01
    assert w["rho holds"][0] == 1.0 and len(w["rho holds"]) == 11
    wrong = filter_whiteness(dataclasses.replace(true, R=1.0), df, burn_in=10, n_lags=20, settle_s=60.0)
    assert wrong["std whole"] < 0.5
    none = filter_whiteness(true, df.assign(r=np.arange(2000.0)), burn_in=10, n_lags=20)  # never constant
    assert none["holds"] == 0 and math.isnan(none["std holds"]) and none["rho holds"] is None
