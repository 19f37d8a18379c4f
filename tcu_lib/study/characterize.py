"""Measured character of a simulated TCU: the numbers notebook 01 shows, obtained by running the plant.

Every number here comes from simulating :class:`tcu_lib.plant.TCUPlant` (the deterministic variant of the
parameters, so drift and noise do not blur it), independently of the analytic helpers of
:mod:`tcu_lib.plant`; the tests compare the two routes.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .. import plant
from ..loop.pi import PIController
from ..loop.references import Steps
from ..loop.simulate import run_closed_loop
from ..plant import TCUParams, TCUPlant


def _hold_at(params: TCUParams, T: float, seconds: int = 600) -> TCUPlant:
    """A deterministic plant settled at about ``T`` degC under a stiff PI (so the whole loop is at ``T``)."""
    plant = TCUPlant(params.deterministic(), seed=0, T0=T)
    run_closed_loop(plant, PIController(Kp=0.4, Ki=0.002), lambda t: T, seconds, budget_s=None)
    return plant


def rate_at(params: TCUParams, T: float, heat: int, cool: int, approach_K: float = 15.0) -> float:
    """Rate of the true feed temperature [K/min] as a full-power ramp passes ``T``.

    The loop is first held ``approach_K`` below ``T`` (heating) or above it (cooling; at most up to the
    interlock's release temperature), then the binary
    inputs are held until the feed temperature crosses ``T``; the rate is the slope of a least-squares line
    through the 21 s around the crossing. Where the ramp has run for a minute or more by then, every node
    of the loop moves at about the same rate (compare :func:`tcu_lib.plant.full_power_rates`, the analytic
    rate of the heat-content-weighted mean temperature).
    """
    if heat == cool:
        raise ValueError("rate_at: give exactly one of heat=1 (full heating) or cool=1 (full cooling)")
    direction = 1.0 if heat else -1.0
    start = T - direction * approach_K
    if direction < 0:
        # the unit cannot hold a temperature above its interlock: approach from just below the limit
        start = min(start, params.T_max - params.T_hyst)
    plant = _hold_at(params, start)
    T_true = [plant.truth["T_feed_true"]]
    for _ in range(3600):
        plant.step(heat, cool)
        T_true.append(plant.truth["T_feed_true"])
        if direction * (T_true[-1] - T) > 0 and len(T_true) > 11:
            break
    for _ in range(10):
        plant.step(heat, cool)
        T_true.append(plant.truth["T_feed_true"])
    window = np.asarray(T_true[-21:])
    return 60.0 * float(np.polyfit(np.arange(21.0), window, 1)[0])


def loop_delay(params: TCUParams, T: float = 50.0, pulse_s: int = 10, seconds: int = 240) -> dict:
    """Transit times of a heat pulse: feed sensor -> return sensor, measured on the true temperatures.

    Returns the time [s] between the peak of the feed-temperature pulse and the peak of the return-
    temperature pulse, and the time until the return temperature first rises by 10 % of its peak.
    """
    plant = _hold_at(params, T)
    base_f, base_r = plant.truth["T_feed_true"], plant.truth["T_return_true"]
    f, r = np.empty(seconds), np.empty(seconds)
    for k in range(seconds):
        plant.step(1 if k < pulse_s else 0, 0)
        f[k] = plant.truth["T_feed_true"] - base_f
        r[k] = plant.truth["T_return_true"] - base_r
    first = int(np.argmax(r > 0.1 * r.max()))
    return {"feed_to_return_peak_s": float(np.argmax(r) - np.argmax(f)), "return_10pct_s": float(first + 1)}


def noise_level(params: TCUParams, seed: int = 0, seconds: int = 1200, T: float = 50.0) -> dict:
    """Measurement minus truth of T_feed over a steady run of the noisy plant: mean (bias) and std [K]."""
    plant = TCUPlant(params, seed=seed, T0=T)
    err = np.empty(seconds)
    for k in range(seconds):
        y, _ = plant.step(0, 0)
        err[k] = y - plant.truth["T_feed_true"]
    return {"bias_K": float(err.mean()), "std_K": float(err.std(ddof=1))}


def plant_character(params: TCUParams, temperatures=(40.0, 60.0, 80.0), seed: int = 0) -> pd.DataFrame:
    """Table of the plant's character: heating/cooling rates, loop delay, steady duties, noise.

    Returns
    -------
    pandas.DataFrame
        Columns ``quantity``, ``simulated`` (measured on the simulated plant), ``analytic`` (from the
        closed-form helpers of :mod:`tcu_lib.plant`, where one exists), ``unit``.
    """
    nan = float("nan")
    rows = []
    for T in temperatures:
        rows.append((f"full-heat rate at {T:g} degC", rate_at(params, T, 1, 0),
                     plant.full_power_rates(params, T)["heat"], "K/min"))
    for T in temperatures:
        rows.append((f"full-cool rate at {T:g} degC", rate_at(params, T, 0, 1),
                     plant.full_power_rates(params, T)["cool"], "K/min"))
    d = loop_delay(params)
    rows.append(("transit feed sensor -> return sensor (pulse peaks)", d["feed_to_return_peak_s"],
                 plant.hose_delay(params), "s"))
    rows.append(("transit once around the loop", nan, plant.loop_transit_time(params), "s"))
    for T in temperatures:
        duty = plant.steady_duty(params, T)
        rows.append((f"steady heater duty at {T:g} degC", nan, 100 * duty["heat"], "%"))
        rows.append((f"steady cooler duty at {T:g} degC", nan, 100 * duty["cool"], "%"))
    n = noise_level(params, seed=seed)
    rows.append(("T_feed measurement bias (this seed)", n["bias_K"], nan, "K"))
    # Sheppard's correction: rounding to a grid of width q adds variance q^2 / 12 to the Gaussian noise
    rows.append(("T_feed measurement noise std (with quantization)", n["std_K"],
                 float(np.hypot(params.sigma_y, params.quant / np.sqrt(12.0))), "K"))
    return pd.DataFrame(rows, columns=["quantity", "simulated", "analytic", "unit"])


def pi_gain_grid(params: TCUParams, Kp_values, Ki_values, duration_s: int = 2400,
                 levels=(40.0, 60.0, 75.0, 50.0, 35.0, 65.0)) -> pd.DataFrame:
    """Closed-loop step sequence of the deterministic plant under a grid of PI gains.

    Each level of ``levels`` is held for ``duration_s / len(levels)`` seconds. Reported per gain pair: IAE
    [K s], the largest overshoot beyond a new level in the direction of the step [K], the number of
    zero-crossings of the error after settling within 1 K (0 means no oscillation), and the total variation
    of the analog input (how hard the actuators work).
    """
    hold = duration_s // len(levels)
    ref = Steps(tuple(float(i * hold) for i in range(len(levels))), tuple(levels), float(hold * len(levels)))
    rows = []
    for Kp in Kp_values:
        for Ki in Ki_values:
            plant = TCUPlant(params.deterministic(), seed=0, T0=levels[0])
            log = run_closed_loop(plant, PIController(Kp=Kp, Ki=Ki), ref, int(ref.duration), budget_s=None)
            e = (log.r - log.T_feed).to_numpy()
            over, crossings = 0.0, 0
            for i in range(1, len(levels)):
                seg = slice(i * hold, (i + 1) * hold)
                direction = np.sign(levels[i] - levels[i - 1])
                over = max(over, float(np.max(-direction * e[seg])))
                es = e[seg]
                settled = np.flatnonzero(np.abs(es) < 1.0)
                if settled.size:
                    tail = es[settled[0]:]
                    crossings += int(np.sum(np.diff(np.sign(tail[np.abs(tail) > 0.2])) != 0))
            u_pi = (log.u_heat - log.u_cool).to_numpy()
            rows.append({"Kp": Kp, "Ki": Ki, "IAE [K s]": float(np.abs(e).sum()), "overshoot [K]": over,
                         "oscillations": crossings, "input variation": float(np.abs(np.diff(u_pi)).sum())})
    return pd.DataFrame(rows)
