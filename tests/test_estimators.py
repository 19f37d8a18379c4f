"""State estimators of the MPC (tcu_lib.control.estimators): the Kalman filter of eq. (4), the NNARX window.

Independent routes: filterpy run by hand in the same order, the NNARX's own state builder and its torch
one-step prediction.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tcu_lib.control import HistoryEstimator, KalmanEstimator
from tcu_lib.events import Fallback
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX, state_from_history

#: Same filterpy operations in the same order: equal to round-off of a handful of 2x2 products.
ATOL = 1e-12


@pytest.fixture(scope="module")
def lin() -> LinearModel:
    return LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)


@pytest.fixture(scope="module")
def nn() -> NNARX:
    """An untrained but real NNARX (seeded weights, identity scaling): the estimator only records data."""
    return NNARX(N=4, hidden=5, seed=0)


def test_kalman_timing_matches_filterpy_by_hand(lin):
    """step(y_k, u_{k-1}): predict with the input the loop kept, then update with y_k; a lost sample skips
    the update."""
    est = KalmanEstimator(lin)
    kf = lin.kalman_filter(40.0)
    ys = [40.0, 40.1, 40.5, 41.2, math.nan, 42.9, 43.6]
    us = [(0.0, 0.0), (1.0, 0.0), (0.5, 0.0), (0.0, 0.2), (1.0, 0.0), (0.3, 0.0), (0.0, 0.0)]
    for k, (y, u_prev) in enumerate(zip(ys, us, strict=True)):
        x = est.step(y, np.array(u_prev))
        if k:
            kf.predict(u=np.asarray(u_prev))
        if math.isfinite(y):
            kf.update(y)
        np.testing.assert_allclose(x, kf.x.ravel(), rtol=0, atol=ATOL)
        np.testing.assert_allclose([est.info["x1_hat"], est.info["x2_hat"]], kf.x.ravel(), rtol=0, atol=ATOL)
        if math.isfinite(y):
            assert est.event == "" and est.fallback == Fallback.NONE
        else:
            assert est.event.startswith("nonfinite_measurement") and "Kalman update skipped" in est.event
            assert est.fallback == Fallback.LOST_MEASUREMENT


def test_kalman_covariances_of_the_estimator_replace_the_models(lin):
    """KalmanEstimator(model, Q=, R=) filters with those covariances: a larger R trusts y less."""
    trusting, doubting = KalmanEstimator(lin), KalmanEstimator(lin, R=100.0)
    for est in (trusting, doubting):
        est.step(40.0, np.zeros(2))
    x_t, x_d = trusting.step(45.0, np.zeros(2)), doubting.step(45.0, np.zeros(2))
    assert x_d[1] < x_t[1] < 45.0 and x_d[1] - 40.0 < 0.5 * (x_t[1] - 40.0)  # measured 1.3 K vs 5.0 K
    assert doubting.kf.R[0, 0] == 100.0 and trusting.kf.R[0, 0] == lin.R
    np.testing.assert_array_equal(doubting.kf.Q, lin.Q)  # only R was given


def test_kalman_without_a_finite_measurement_has_no_state_yet(lin):
    est = KalmanEstimator(lin)
    assert est.step(math.nan, np.zeros(2)) is None and est.kf is None
    assert est.fallback == Fallback.LOST_MEASUREMENT and est.info == {}
    np.testing.assert_array_equal(est.step(41.0, np.zeros(2)), [41.0, 41.0])  # x_{0|-1} = [y0, y0], updated


# filterpy warns while it computes with the inf input: the point of the test
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_kalman_state_reset_when_the_estimate_is_not_finite(lin):
    """A non-finite estimate (here forced: an input of inf) restarts the filter from the measurement."""
    est = KalmanEstimator(lin)
    est.step(40.0, np.zeros(2))
    x = est.step(40.5, np.array([math.inf, 0.0]))
    assert est.fallback == Fallback.STATE_RESET and est.event.startswith("state_reset")
    np.testing.assert_allclose(x, lin.kalman_filter(40.5).x.ravel(), atol=0)  # fresh filter, updated with y
    # with the measurement lost as well there is nothing to restart from: no state until the next one
    est.step(40.0, np.zeros(2))
    assert est.step(math.nan, np.array([math.inf, 0.0])) is None
    assert est.fallback == Fallback.LOST_MEASUREMENT | Fallback.STATE_RESET
    assert "restarts at the next measurement" in est.event and est.kf is None


def test_history_is_the_record_of_outputs_and_kept_inputs(nn):
    est = HistoryEstimator(nn)
    rng = np.random.default_rng(0)
    ys = 40.0 + 0.1 * np.arange(10)
    us = rng.uniform(0.0, 1.0, (10, 2))
    for k, (y, u_prev) in enumerate(zip(ys, us, strict=True)):
        x = est.step(y, u_prev)
        if k == 0:
            # first measurement: the window filled with y0 and the input before the first tick
            np.testing.assert_array_equal(x, state_from_history([y] * nn.N, np.tile(u_prev, (nn.N, 1))))
            assert est.event.startswith("history_initialised") and est.fallback == Fallback.NONE
        elif k >= nn.N:
            window = slice(k - nn.N + 1, k + 1)
            np.testing.assert_array_equal(x, state_from_history(ys[window], us[window]))
            assert est.event == ""


def test_history_replaces_a_lost_sample_by_the_one_step_prediction(nn):
    est = HistoryEstimator(nn)
    u = np.array([0.3, 0.0])
    for y in (40.0, 40.2, 40.4, 40.6, 40.8):
        x_prev = est.step(y, u)
    x = est.step(math.inf, u)
    with torch.no_grad():
        y_pred = float(nn.eta(torch.as_tensor(x_prev), torch.as_tensor(u)))
    # CasADi's eta (the estimator's) against torch's: the same float64 arithmetic up to summation order
    assert x[-3] == pytest.approx(y_pred, abs=1e-9)
    assert "replaced by the one-step prediction" in est.event and est.fallback == Fallback.LOST_MEASUREMENT


def test_history_without_a_finite_measurement_has_no_state_yet(nn):
    est = HistoryEstimator(nn)
    assert est.step(math.nan, np.zeros(2)) is None
    assert est.fallback == Fallback.LOST_MEASUREMENT
    assert est.step(40.0, np.zeros(2)) is not None


def test_history_resets_when_the_prediction_is_not_finite(nn):
    """A lost sample whose one-step prediction is not finite (NaN in the input record) resets the window."""
    est = HistoryEstimator(nn)
    est.step(40.0, np.zeros(2))
    est.step(40.0, np.array([math.nan, 0.0]))  # a broken input enters the record
    assert est.step(math.nan, np.zeros(2)) is None
    assert est.fallback == Fallback.LOST_MEASUREMENT | Fallback.STATE_RESET and "state_reset" in est.event
    x = est.step(41.0, np.zeros(2))  # restarts like a fresh estimator
    np.testing.assert_array_equal(x, state_from_history([41.0] * nn.N, np.zeros((nn.N, 2))))


def test_estimators_refuse_the_other_model(lin, nn):
    with pytest.raises(ValueError, match="KalmanEstimator: model must be a LinearModel"):
        KalmanEstimator(nn)
    with pytest.raises(ValueError, match="HistoryEstimator: model must be an NNARX"):
        HistoryEstimator(lin)
