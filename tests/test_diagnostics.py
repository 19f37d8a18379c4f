"""Residual diagnostics against hand-computed values and known processes."""

import numpy as np
import pytest

from tcu_lib.study.diagnostics import autocorrelation, ljung_box, rmse, rmse_by_step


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
