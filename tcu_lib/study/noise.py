r"""Hold experiments: what a controller spends holding one temperature, against what the plant needs.

Holding a constant reference, the unit needs only the duty that balances its losses
(:func:`tcu_lib.plant.steady_duty`). Everything a controller uses beyond it is spent on noise: for the linear
MPC of eq. (16) the mechanism is its Kalman filter together with the model's lack of losses. :math:`x^1` of
eq. (4) is an integrator, so an estimated deviation of :math:`\hat x^1` never decays in the model; the
terminal equality then makes the MPC undo it within the horizon whatever :math:`\lambda` is, and with a
large gain on :math:`x^1` (a large :math:`q_1/R`) every sensor fluctuation is such a deviation. Without
losses the model can lower :math:`x^1` only with the cooler, so a deviation upward is undone by cooling and
the heater pays for it afterwards: the noise is rectified into energy. With the heat-loss term of the
deployed model (:func:`tcu_lib.models.linear.deploy.deployed_linear_model`) the model lowers :math:`x^1` by
holding the heater back, and the same deviations cost nothing on average. Notebook 05's sweep measures both
on the study's models (``results/noise_sweep.csv``; the README's block says what it found), and
``tests/test_noise.py`` on the test models.

:func:`hold_energy` runs one hold and measures the energy of eq. (14) over it, :func:`hold_table` for several
controllers and temperatures; :func:`noise_sweep` repeats it for a range of :math:`q_1/R` of the filter
(everything else fixed) and shows where the energy leaves the plant's need. That sweep is an audit, not a
tuning: the deployed model takes its structure and its covariances from the identification data
(:func:`tcu_lib.models.linear.deploy.deployed_linear_model`), never from this curve.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from ..checks import positive
from ..control import MPC, KalmanEstimator
from ..loop.references import Steps
from ..models.linear import LinearModel
from ..models.linear.als import steady_kalman_gain
from ..plant import TCUParams, steady_duty
from ..protocols import Controller, Estimator
from ..settings import HORIZON, LAMBDA
from . import metrics
from .experiments import run, unit

#: Length of a hold [s] and the part at its start left out of the average [s]: 20 minutes measured after 5
#: minutes in which the controller's state settles (the filter starts from the first measurement).
HOLD_S, SETTLE_S = 1500.0, 300.0


def hold_energy(controller: Controller, T: float, seed: int, *, variant: str | TCUParams = "water",
                duration_s: float = HOLD_S, settle_s: float = SETTLE_S, lam: float = LAMBDA,
                estimator: Estimator | None = None) -> dict:
    r"""Hold ``T`` [degC] with ``controller`` from a unit already at ``T``; energy against the plant's need.

    Returns
    -------
    dict
        ``energy``, ``heat``, ``cool``: :math:`\lambda` times the mean analog input(s) over
        ``settle_s <= t < duration_s`` (eq. 14's energy term); ``need``: :math:`\lambda` times the steady duty
        of the plant at ``T`` (disturbances at their means); ``ratio`` = energy / need; ``tracking_true``:
        the mean of :math:`(T^{feed}_{true} - r)^2` [K^2] (the true feed temperature, not the noisy
        measurement, so that a filter that ignores the sensor is not credited with the sensor's noise);
        ``offset``: the mean of the measured :math:`T^{feed} - r` [K] (what a controller can remove),
        ``offset_true``: of the true feed temperature [K], and ``bias``: the feed sensor's mean calibration
        error [K] (so ``offset_true`` is about ``offset - bias``: the part no controller that reads the sensor
        can remove).
    """
    duration_s = positive(duration_s, "hold_energy: duration_s")
    if not 0 <= settle_s < duration_s:
        raise ValueError(f"hold_energy: settle_s must be in [0, duration_s = {duration_s:g}) s, "
                         f"got {settle_s!r}")
    duty = steady_duty(unit(variant), T)
    log = run(controller, Steps((0.0,), (float(T),), float(duration_s)), seed, variant=variant,
              estimator=estimator)
    w = log[log.t >= settle_s]
    need = lam * (duty["heat"] + duty["cool"])
    heat, cool = lam * float(w.u_heat.mean()), lam * float(w.u_cool.mean())
    return {"energy": heat + cool, "heat": heat, "cool": cool, "need": need, "ratio": (heat + cool) / need,
            "tracking_true": float(np.mean((w.T_feed_true - w.r) ** 2)),
            "offset": float(np.mean(w.T_feed - w.r)),
            "offset_true": float(np.mean(w.T_feed_true - w.r)), "bias": float(np.mean(w.bias_feed))}


def hold_table(factories: dict[str, Callable[[], Controller]], temperatures, seed: int,
               **kwargs) -> pd.DataFrame:
    """:func:`hold_energy` of every controller (a fresh one from its factory, as
    :func:`tcu_lib.study.experiments.controller_factories` gives them) at every temperature [degC].

    Returns one row per controller and temperature: ``controller``, ``T``, and :func:`hold_energy`'s
    ``ratio``, ``heat``, ``cool``, ``need``, ``tracking_true``, ``offset``, ``offset_true`` and ``bias``;
    ``kwargs`` go to :func:`hold_energy`.
    """
    rows = []
    for T in temperatures:
        for name, make in factories.items():
            h = hold_energy(make(), float(T), seed, **kwargs)
            rows.append({"controller": name, "T": float(T),
                         **{k: h[k] for k in ("ratio", "heat", "cool", "need", "tracking_true", "offset",
                                               "offset_true", "bias")}})
    return pd.DataFrame(rows)


def _filter_Q(model: LinearModel, ratio: float, R: float | None = None,
              q2: float | None = None) -> np.ndarray:
    r"""The filter's Q with :math:`q_1 = ` ``ratio`` :math:`\cdot R` and :math:`q_2` (both the model's
    unless given)."""
    R = model.R if R is None else R
    return np.diag([float(ratio) * R, model.Q[1, 1] if q2 is None else q2])


def noise_sweep(model: LinearModel, q1_over_R, T: float, seeds, *, horizon: int = HORIZON,
                lam: float = LAMBDA, R: float | None = None, q2: float | None = None,
                **kwargs) -> pd.DataFrame:
    r"""Hold energy of the linear MPC for filters with several :math:`q_1 / R` (R and :math:`q_2` of
    ``model`` unless given, e.g. the deployed filter's for the paper's model, whose own R may sit on its
    bound; the MPC itself unchanged), averaged over ``seeds``.

    Returns one row per ratio: ``q1``, ``q1/R``, ``K1`` and ``K2`` (the steady Kalman gain on
    :math:`x^1, x^2`), and the means of :func:`hold_energy`'s ``ratio``, ``heat``, ``cool`` and
    ``tracking_true`` over the seeds.
    """
    R = model.R if R is None else positive(R, "noise_sweep: R")
    q2 = None if q2 is None else positive(q2, "noise_sweep: q2", allow_zero=True)
    rows = []
    for ratio in q1_over_R:
        Q = _filter_Q(model, ratio, R, q2)
        K = steady_kalman_gain(model, Q, R)[:, 0]
        runs = [hold_energy(MPC(model, horizon=horizon, lam=lam), T, int(s), lam=lam,
                            estimator=KalmanEstimator(model, Q=Q, R=R), **kwargs) for s in seeds]
        rows.append({"q1": Q[0, 0], "q1/R": float(ratio), "K1": K[0], "K2": K[1],
                     **{k: float(np.mean([r[k] for r in runs])) for k in ("ratio", "heat", "cool",
                                                                          "tracking_true")}})
    return pd.DataFrame(rows)


def profile_sweep(model: LinearModel, q1_over_R, profile: Steps, seed: int, *, t0_min: float,
                  t_end_min: float, horizon: int = HORIZON, lam: float = LAMBDA, **kwargs) -> pd.DataFrame:
    r"""Table 1's costs of the linear MPC on ``profile`` for filters with several :math:`q_1 / R` (as
    :func:`noise_sweep`: R and :math:`q_2` of ``model``, the MPC unchanged): under which noise model would
    the linear MPC land where the paper found it? One row per ratio: ``q1/R``, ``tracking``, ``energy``,
    ``total`` (:func:`tcu_lib.study.metrics.costs`)."""
    rows = []
    for ratio in q1_over_R:
        Q = _filter_Q(model, ratio)
        log = run(MPC(model, horizon=horizon, lam=lam), profile, int(seed),
                  estimator=KalmanEstimator(model, Q=Q, R=model.R), **kwargs)
        c = metrics.costs(log, lam=lam, t0_min=t0_min, t_end_min=t_end_min)
        rows.append({"q1/R": float(ratio), **{k: c[k] for k in ("tracking", "energy", "total")}})
    return pd.DataFrame(rows)
