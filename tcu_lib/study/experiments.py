"""Closed-loop experiments of the paper's Section V: PI vs linear MPC vs NN-MPC on the same simulated TCU.

One 56-minute reference profile (:func:`experiment_profile`, piecewise constant, steps up and down across the
operating range, not one of the identification references) is run with each controller on a plant with the
same seed, so all three meet the same noise, drift and calibration bias. The MPCs run every 6 s on the 1 s
modulated plant with the 3 s real-time budget; the PI runs every second, as in data collection.

Computation delay (a fixed setting, so that the results table reproduces byte for byte and never depends on
measured wall times): an MPC input computed from the measurement at :math:`t_k` acts from the next modulator
tick, :math:`t_k + 1` s (:data:`~tcu_lib.settings.MPC_DELAY_S`); the PI's input acts at once (its computation
takes microseconds). :func:`delay_study` reruns the NN-MPC with other delays to test the paper's remark that
computation delay hurt NN-MPC tracking.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from ..control import MPC, DisturbanceModel
from ..control.estimators import detectable
from ..loop.monitor import LinearPredictor, MonitorLimits, PlausibilityMonitor
from ..loop.pi import PIController
from ..loop.references import Steps
from ..loop.simulate import run_closed_loop
from ..models.linear import LinearModel
from ..models.linear.als import VARIANCE_FLOOR, steady_predictor_gain
from ..models.nnarx import NNARX
from ..plant import VARIANTS, TCUParams, TCUPlant
from ..protocols import Controller, Estimator
from ..settings import BUDGET_S, COST_WINDOW_MIN, HORIZON, LAMBDA, MPC_DELAY_S
from . import metrics

#: The paper's linear MPC: eq. (16), its Kalman filter with the maximum-likelihood noise model (III-B).
LINEAR_MLE = "Linear MPC, MLE noise model"
#: The linear MPC as deployed (beyond the paper): eq. (4) with the heat-loss term where the identification
#: data's likelihood-ratio test asks for it, its filter's Q and R from ALS on the same data
#: (:func:`tcu_lib.models.linear.deploy.deployed_linear_model`).
LINEAR_ALS = "Linear MPC, deployed"
#: Controllers of Table 1, the paper's three in its order, the deployed linear MPC after its reference row.
CONTROLLERS = ("PI", LINEAR_MLE, LINEAR_ALS, "NN-MPC")
#: The offset-free MPCs (beyond the paper; :mod:`tcu_lib.control.mpc`, module notes): the deployed linear MPC
#: and the NN-MPC with an integrating disturbance in the estimator and the target calculation. Rows of their
#: own beside the paper's, never in place of them.
LINEAR_ALS_OF = "Linear MPC, deployed, offset-free"
NNARX_OF = "NN-MPC, offset-free"
OFFSET_FREE = (LINEAR_ALS_OF, NNARX_OF)
#: Every controller a study can run: Table 1's rows and the offset-free ones.
ALL_CONTROLLERS = (*CONTROLLERS, *OFFSET_FREE)


def experiment_profile(quick: bool = False) -> Steps:
    """The 56-minute test profile [degC]: steps of 8 to 20 K up and down between 40 and 65 degC.

    The first level is held 5 minutes (the costs are averaged from 10 minutes on, as in the paper); each
    later level 6 to 9 minutes, long enough to settle after the longest ramp (20 K at about 7 K/min). With
    ``quick`` a 14-minute version with three steps (for ``make test``).
    """
    if quick:
        return Steps((0.0, 240.0, 480.0, 660.0), (50.0, 58.0, 46.0, 52.0), 840.0)
    minutes = (0, 5, 13, 21, 28, 36, 43, 50)
    levels = (50.0, 60.0, 52.0, 65.0, 45.0, 55.0, 40.0, 48.0)
    return Steps(tuple(60.0 * m for m in minutes), levels, 56 * 60.0)


def controller_factories(linear: LinearModel, nnarx: NNARX, Kp: float, Ki: float, horizon: int = HORIZON,
                         lam: float = LAMBDA, deployed: LinearModel | None = None, cooler: bool = True,
                         offset_free: bool = False) -> dict[str, Callable[[], Controller]]:
    """One function per controller of the comparison that builds it fresh (the PI of data collection and
    the MPC with either model); a study builds only the controllers it runs.

    ``deployed`` is the deployed linear model (notebook 02's ``linear_deployed.json``): it adds the row
    :data:`LINEAR_ALS` (the dynamics the identification data choose, with or without the heat-loss term,
    and the ALS noise model; with ``deployed_structure="paper"`` in notebook 02 the same dynamics as
    ``linear``, so that the two linear MPCs differ only in their Kalman filter). Without it the comparison
    has the paper's three rows. ``cooler=False`` (a heater-only unit) makes the PI heat only; the MPCs keep
    an actuator whose model gain is 0 at 0. ``offset_free=True`` adds the rows of :data:`OFFSET_FREE` after
    them (the deployed linear one only where its model supports it, :func:`~tcu_lib.control.estimators.
    detectable`: with the heat-loss term).
    """
    out: dict[str, Callable[[], Controller]] = {
        "PI": lambda: PIController(Kp=Kp, Ki=Ki, cooler=cooler),
        LINEAR_MLE: lambda: MPC(linear, horizon=horizon, lam=lam)}
    if deployed is not None:
        out[LINEAR_ALS] = lambda: MPC(deployed, horizon=horizon, lam=lam)
    out["NN-MPC"] = lambda: MPC(nnarx, horizon=horizon, lam=lam)
    if offset_free:
        if deployed is not None and detectable(deployed):
            out[LINEAR_ALS_OF] = lambda: MPC(deployed, horizon=horizon, lam=lam,
                                             disturbance=DisturbanceModel())
        out[NNARX_OF] = lambda: MPC(nnarx, horizon=horizon, lam=lam, disturbance=DisturbanceModel())
    return out


def make_controllers(linear: LinearModel, nnarx: NNARX, Kp: float, Ki: float, horizon: int = HORIZON,
                     lam: float = LAMBDA, deployed: LinearModel | None = None,
                     cooler: bool = True, offset_free: bool = False) -> dict[str, Controller]:
    """Fresh controllers of the comparison (all of :func:`controller_factories`, built now)."""
    return {name: make() for name, make in controller_factories(
        linear, nnarx, Kp, Ki, horizon=horizon, lam=lam, deployed=deployed, cooler=cooler,
        offset_free=offset_free).items()}


def make_monitor(model: LinearModel, limits: MonitorLimits | None = None) -> PlausibilityMonitor:
    """The plausibility monitor of the study: all checks of :mod:`tcu_lib.loop.monitor`, the model check with
    eq. (4) of ``model`` (its dynamics, with the heat-loss term if it has one, and the steady predictor gain
    of its noise model)."""
    L = steady_predictor_gain(model, model.Q, max(model.R, VARIANCE_FLOOR))
    return PlausibilityMonitor(limits, LinearPredictor(model.A, model.B, model.C, L, int(model.dt),
                                                       c=np.asarray(model.c, dtype=float).reshape(2)))


def unit(variant: str | TCUParams) -> TCUParams:
    """The plant parameters of ``variant``: a name of :data:`tcu_lib.plant.VARIANTS` or the parameters
    themselves (e.g. :func:`tcu_lib.data.dataset.plant_params` of a data set's manifest)."""
    if isinstance(variant, TCUParams):
        return variant
    if variant not in VARIANTS:
        raise ValueError(f"run: unknown plant variant {variant!r}; expected one of {sorted(VARIANTS)}")
    return VARIANTS[variant]


def run(controller: Controller, profile: Steps, seed: int, variant: str | TCUParams = "water",
        delay: int | str | None = None, budget_s: float = BUDGET_S, faults=(),
        progress: bool = False, estimator: Estimator | None = None,
        monitor: PlausibilityMonitor | None = None) -> pd.DataFrame:
    """One closed-loop experiment on a fresh plant of ``variant`` (all fluid at the first reference level);
    ``estimator`` replaces the controller's own (:meth:`make_estimator`); ``monitor`` checks the readings
    (it is reset first, so one monitor serves run after run)."""
    params = unit(variant)
    if delay is None:
        delay = 0 if controller.period_s == 1 else MPC_DELAY_S
    plant = TCUPlant(params, seed=seed, T0=profile.levels[0])
    log = run_closed_loop(plant, controller, profile, int(profile.duration), delay=delay, budget_s=budget_s,
                          faults=faults, progress=progress, estimator=estimator, monitor=monitor)
    if monitor is not None:
        log.attrs["peak_cusum"] = monitor.peak_cusum  # how close the run came to a model alarm [K]
    return log


def run_all(controllers: dict, profile: Steps, seed: int, **kwargs) -> dict[str, pd.DataFrame]:
    """:func:`run` for every controller, on plants with the same seed."""
    return {name: run(c, profile, seed, **kwargs) for name, c in controllers.items()}


def alarm_rows(log: pd.DataFrame) -> int:
    """Seconds of a log with an active plausibility alarm (0 for a run without a monitor)."""
    return int((log["alarm"] != "").sum()) if "alarm" in log else 0


def results_table(logs: dict[str, pd.DataFrame], lam: float = LAMBDA, t0_min: float = COST_WINDOW_MIN[0],
                  t_end_min: float = COST_WINDOW_MIN[1], budget_s: float = BUDGET_S) -> pd.DataFrame:
    """Table 1: tracking, energy and total cost per controller, with the paper's numbers beside ours.

    Only quantities that do not depend on wall times enter (so the table is byte-reproducible), plus the
    flag ``near_budget`` that says whether any solve took more than half of the budget, and ``alarms``
    (:func:`alarm_rows`: on a fault-free run any alarm is a false one).
    """
    rows = []
    for name, log in logs.items():
        c = metrics.costs(log, lam=lam, t0_min=t0_min, t_end_min=t_end_min)
        s = metrics.solver_statistics(log, budget_s=budget_s)
        paper = metrics.PAPER_TABLE.get(name, {})
        rows.append({"controller": name, "tracking": c["tracking"], "energy": c["energy"],
                     "total": c["total"], "paper_tracking": paper.get("tracking", np.nan),
                     "paper_energy": paper.get("energy", np.nan), "paper_total": paper.get("total", np.nan),
                     "fallbacks": s["fallbacks"],
                     "budget_overruns": s["budget_overruns"], "near_budget": s["near_budget"],
                     "alarms": alarm_rows(log)})
    return pd.DataFrame(rows)


def solver_table(logs: dict[str, pd.DataFrame], budget_s: float = BUDGET_S) -> pd.DataFrame:
    """Per-controller solver statistics (wall times: these vary from run to run and machine to machine)."""
    return pd.DataFrame([{"controller": name, **metrics.solver_statistics(log, budget_s=budget_s)}
                         for name, log in logs.items()])



def plateau_offsets(logs: dict[str, pd.DataFrame], profile: Steps, window_s: float = 120.0) -> pd.DataFrame:
    """Where each controller ends each plateau of ``profile``: the mean of :math:`T^{feed} - r` over the last
    ``window_s`` seconds of every level, measured (``offset``, what the controller can act on) and true
    (``offset_true``, the true feed temperature, which also carries the sensor's calibration bias).

    Returns one row per controller and plateau: ``controller``, ``plateau`` (0, 1, ...), ``level`` [degC],
    ``end_min`` [min], ``offset``, ``offset_true`` [K].
    """
    ends = [*profile.times[1:], profile.duration]
    rows = []
    for name, log in logs.items():
        for i, (level, end) in enumerate(zip(profile.levels, ends, strict=True)):
            w = log[(log.t >= end - window_s) & (log.t < end)]
            rows.append({"controller": name, "plateau": i, "level": float(level), "end_min": end / 60.0,
                         "offset": float((w.T_feed - w.r).mean()),
                         "offset_true": float((w.T_feed_true - w.r).mean())})
    return pd.DataFrame(rows)


def delay_study(nnarx: NNARX, profile: Steps, seed: int, delays=(0, 1, 3), t0_min: float = COST_WINDOW_MIN[0],
                t_end_min: float = COST_WINDOW_MIN[1], horizon: int = HORIZON, lam: float = LAMBDA,
                **kwargs) -> pd.DataFrame:
    """NN-MPC costs for several fixed computation delays [s] (the paper's Section V remark)."""
    rows = []
    for d in delays:
        log = run(MPC(nnarx, horizon=horizon, lam=lam), profile, seed, delay=d, **kwargs)
        rows.append({"delay_s": d, **metrics.costs(log, lam=lam, t0_min=t0_min, t_end_min=t_end_min)})
    return pd.DataFrame(rows)


def seed_study(linear: LinearModel, nnarx: NNARX, Kp: float, Ki: float, profile: Steps, seeds,
               t0_min: float = COST_WINDOW_MIN[0], t_end_min: float = COST_WINDOW_MIN[1],
               horizon: int = HORIZON, lam: float = LAMBDA, deployed: LinearModel | None = None,
               cooler: bool = True, offset_free: bool = False, **kwargs) -> pd.DataFrame:
    """Costs of every controller on plants with several seeds (noise, drift, calibration bias).

    Returns one row per (seed, controller) with the costs, ``alarms`` (:func:`alarm_rows`; pass ``monitor=``
    to check the readings) and ``peak_cusum`` (the largest CUSUM of the monitor's model check [K], NaN without
    a monitor); :func:`paired_summary` turns it into means and paired differences.
    """
    rows = []
    for s in seeds:
        controllers = make_controllers(linear, nnarx, Kp, Ki, horizon=horizon, lam=lam, deployed=deployed,
                                       cooler=cooler, offset_free=offset_free)
        for name, log in run_all(controllers, profile, int(s), **kwargs).items():
            rows.append({"seed": int(s), "controller": name,
                         **metrics.costs(log, lam=lam, t0_min=t0_min, t_end_min=t_end_min),
                         "alarms": alarm_rows(log), "peak_cusum": log.attrs.get("peak_cusum", np.nan)})
    return pd.DataFrame(rows)


def paired_summary(study: pd.DataFrame, baseline: str = "PI") -> pd.DataFrame:
    """Mean and standard deviation of each cost over seeds, and the mean paired difference to ``baseline``.

    The difference is paired (same seed, same noise), so its spread is much smaller than the spread of the
    costs themselves; ``wins`` counts the seeds on which the controller beat the baseline.
    """
    rows = []
    base = study[study.controller == baseline].set_index("seed")
    for name, g in study.groupby("controller", sort=False):
        g = g.set_index("seed")
        row = {"controller": name, "seeds": len(g)}
        for c in ("tracking", "energy", "total"):
            d = g[c] - base[c]
            row[f"{c} mean"] = g[c].mean()
            row[f"{c} sd"] = g[c].std(ddof=1) if len(g) > 1 else np.nan
            row[f"{c} - {baseline}"] = d.mean()
            row[f"{c} wins"] = int((d < 0).sum())
        rows.append(row)
    return pd.DataFrame(rows)
