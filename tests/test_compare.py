"""Open-loop predictions of both models agree with each model's own simulation route."""

import numpy as np
import pandas as pd
import pytest

from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.study import compare
from tcu_lib.study.compare import filtered_states, open_loop_errors, open_loop_predictions


@pytest.fixture(scope="module")
def experiment():
    rng = np.random.default_rng(5)
    n = 120
    u = np.column_stack([rng.uniform(0, 1, n) * (rng.uniform(size=n) < 0.5), rng.uniform(0, 0.3, n)])
    truth = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01)
    _, y = truth.simulate(u, [50.0, 50.0], rng=rng)
    return pd.DataFrame({"t": 6.0 * np.arange(n), "T_feed": y, "u_heat": u[:, 0], "u_cool": u[:, 1]})


def test_filtered_states_follow_filterpy_update_then_predict(experiment):
    m = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01)
    xs = filtered_states(m, experiment)
    kf = m.kalman_filter(experiment.T_feed[0])
    for k in range(5):
        kf.update(experiment.T_feed[k])
        np.testing.assert_allclose(xs[k], kf.x[:, 0], atol=1e-12)
        kf.predict(u=experiment[["u_heat", "u_cool"]].to_numpy()[k])


def test_linear_predictions_equal_model_simulation(experiment):
    m = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01)
    starts, y_hat = open_loop_predictions(m, experiment, 10, starts=[8, 50])
    u = experiment[["u_heat", "u_cool"]].to_numpy()
    xs = filtered_states(m, experiment)
    for k, row in zip(starts, y_hat, strict=True):
        x, _ = m.simulate(u[k:k + 10], xs[k])
        np.testing.assert_allclose(row, x[1:, 1], atol=1e-12)


def test_nnarx_predictions_equal_model_predict(experiment):
    model = NNARX(N=4, hidden=5, seed=3).fit_scaling([experiment])
    starts, y_hat = open_loop_predictions(model, experiment, 7, starts=[4, 30, 100])
    for k, row in zip(starts, y_hat, strict=True):
        np.testing.assert_allclose(row, model.predict(experiment, int(k), 7), atol=1e-12)
    _, err = open_loop_errors(model, experiment, 7, starts=[30])
    np.testing.assert_allclose(err[0], experiment.T_feed.to_numpy()[31:38] - y_hat[1], atol=1e-12)


def test_an_nnarx_reads_its_own_column_names(experiment):
    """A unit's logs may name the columns otherwise: the comparison reads the model's input_names and
    output_names, and says which column is missing."""
    model = NNARX(N=4, hidden=5, seed=3).fit_scaling([experiment])
    renamed = experiment.rename(columns={"T_feed": "TT101", "u_heat": "heater", "u_cool": "valve"})
    other = NNARX(N=4, hidden=5, seed=3, output_names=["TT101"], input_names=["heater", "valve"])
    other.fit_scaling([renamed])
    _, a = open_loop_errors(model, experiment, 7, starts=[4, 30])
    _, b = open_loop_errors(other, renamed, 7, starts=[4, 30])
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['TT101', 'heater', 'valve'\] that the NNARX"):
        open_loop_predictions(other, experiment, 7, starts=[4])


def test_default_starts_cover_every_full_window(experiment):
    m = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01)
    starts, err = open_loop_errors(m, experiment, 20)
    assert starts[0] == 8 and starts[-1] == len(experiment) - 21 and err.shape == (len(starts), 20)


def test_bad_arguments(experiment):
    m = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01)
    with pytest.raises(ValueError, match="horizon must be an integer"):
        open_loop_predictions(m, experiment, 0)
    with pytest.raises(ValueError, match="start rows must lie in"):
        open_loop_predictions(m, experiment, 10, starts=[115])
    with pytest.raises(ValueError, match="needs 4 past rows"):
        open_loop_predictions(NNARX(N=4, hidden=5).fit_scaling([experiment]), experiment, 5, starts=[2])
    with pytest.raises(TypeError, match="LinearModel or an NNARX"):
        open_loop_predictions(object(), experiment, 5)


def test_window_starts_are_common_to_both_models():
    """From the largest NNARX history on (a linear model needs none), to the last row a full window fits."""
    df = pd.DataFrame({"t": 6.0 * np.arange(50), "T_feed": 40.0, "u_heat": 0.0, "u_cool": 0.0})
    nn2, nn8 = NNARX(N=2, hidden=3, seed=0), NNARX(N=8, hidden=3, seed=0)
    lin = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    np.testing.assert_array_equal(compare.window_starts([lin, nn2], df, 10), np.arange(2, 40))
    np.testing.assert_array_equal(compare.window_starts([nn2, nn8], df, 10), np.arange(8, 40))
    np.testing.assert_array_equal(compare.window_starts([lin], df, 10), np.arange(0, 40))


def test_a_heat_loss_model_predicts_its_own_heater_only_record():
    """The open-loop comparison runs the model with its affine term c = [ell T_loss, 0]': on a heater-only
    record of a model with the heat loss (ell = 0.01 toward 45 degC: 0.45 K per step) the 30-step RMSE of that
    model itself is about the noise (measured 0.15 K), far below persistence (7.6 K); without c the free runs
    drift by the loss term (measured 10.6 K, worse than persistence)."""
    truth = LinearModel(a=0.3, b_h=0.9, b_c=0.0, Q=np.diag([1e-3, 4e-4]), R=1e-2, ell=0.01, T_loss=45.0)
    rng = np.random.default_rng(11)
    n, u, k = 400, np.zeros((400, 2)), 0
    while k < n:  # heater held at a random duty (or off) for 20-60 steps
        hold = int(rng.integers(20, 60))
        u[k:k + hold, 0] = rng.uniform(0, 1) * (rng.uniform() < 0.7)
        k += hold
    _, y = truth.simulate(u, [50.0, 50.0], rng=rng)
    df = pd.DataFrame({"t": 6.0 * np.arange(n), "T_feed": y, "u_heat": u[:, 0], "u_cool": u[:, 1]})
    starts, err = open_loop_errors(truth, df, 30)
    persistence = y[starts + 30] - y[starts]
    rmse, rmse_persistence = np.sqrt(np.mean(err[:, -1] ** 2)), np.sqrt(np.mean(persistence ** 2))
    assert rmse < 0.3 and rmse < 0.05 * rmse_persistence, (rmse, rmse_persistence)
