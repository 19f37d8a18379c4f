"""Fault-injection study: every fault of :mod:`tcu_lib.faults` against every controller of the comparison.

Each scenario holds one reference level, injects one fault for a while and steps the reference up in the
middle of it, then steps back down after the fault has cleared, so the table shows both how a controller
rides through the fault and whether it comes back to normal tracking afterwards. Costs use the *true* feed
temperature (``T_feed_true``): during a sensor fault the logged measurement is what the controller believed,
not what the process did.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from . import experiments, metrics
from .faults import KINDS, Fault
from .plant import WATER
from .references import Steps

#: Fault kinds that are brief by nature: their duration [s] in the study instead of the full fault window.
BRIEF_FAULTS = {"sensor_spike": 5}


def scenario_profile(fault_start_s: int, fault_end_s: int, recovery_s: int = 360, step_K: float = 6.0,
                     level: float = 50.0) -> Steps:
    """Hold ``level``; step up by ``step_K`` halfway through the fault, so the fault meets a transient; step
    back down 60 s after the fault has cleared and hold ``recovery_s``, so recovery is tested on a step too.
    """
    t_up = fault_start_s + (fault_end_s - fault_start_s) // 2
    t_down = fault_end_s + 60
    return Steps((0.0, float(t_up), float(t_down)), (level, level + step_K, level),
                 float(t_down + recovery_s))


def _true_tracking(log: pd.DataFrame, t_from: float, t_to: float) -> float:
    w = log[(log.t >= t_from) & (log.t < t_to)]
    return float(np.mean((w.T_feed_true - w.r) ** 2))


def fault_study(make_controllers: Callable[[], dict], kinds=tuple(KINDS), seed: int = 0,
                fault_start_s: int = 120, fault_end_s: int = 420) -> pd.DataFrame:
    """Run every (fault kind, controller) pair and tabulate how the loop held up.

    Parameters
    ----------
    make_controllers : callable
        Returns a dict of fresh controllers by name (e.g. a partial of
        :func:`tcu_lib.experiments.make_controllers`); called once per scenario.
    kinds : sequence of str
        Fault kinds (default: all of :data:`tcu_lib.faults.KINDS`).
    seed : int
        Plant seed, the same for every run (the default water unit, as in :func:`experiments.run`).
    fault_start_s, fault_end_s : int
        Active interval of the fault [s] (shorter for the kinds of :data:`BRIEF_FAULTS`: a spike is a spike).

    Returns
    -------
    DataFrame
        One row per (fault, controller): ``completed`` (the loop ran to the end), ``inputs_in_bounds``,
        ``max_T_true`` [degC] and ``T_max`` (the interlock limit), ``fallbacks`` (ticks with a fallback
        event, :data:`tcu_lib.metrics.FALLBACK_PATTERN`), ``tracking_during`` and ``tracking_after``
        [K^2] (true temperature; after = from the reference step to the end), and ``tracking_after_nofault``
        (the same controller without the fault), so recovery can be read off the last two columns.
    """
    profile = scenario_profile(fault_start_s, fault_end_s)
    t_step = profile.times[2]  # the step after the fault has cleared
    baseline = {name: experiments.run(c, profile, seed) for name, c in make_controllers().items()}
    rows = []
    for kind in kinds:
        end = min(fault_end_s, fault_start_s + BRIEF_FAULTS.get(kind, fault_end_s))
        fault = Fault(kind, fault_start_s, end)
        for name, controller in make_controllers().items():
            log = experiments.run(controller, profile, seed, faults=[fault])
            u = log[["u_heat", "u_cool"]].to_numpy()
            ev = log.event.fillna("").astype(str)
            rows.append({
                "fault": kind, "controller": name, "completed": len(log) == int(profile.duration),
                "inputs_in_bounds": bool(np.all((u >= 0) & (u <= 1))),
                "max_T_true": float(log.T_feed_true.max()),  # = the heater tank, where the interlock sits
                "T_max": WATER.T_max,
                "fallbacks": int(ev.str.contains(metrics.FALLBACK_PATTERN, regex=True).sum()),
                "tracking_during": _true_tracking(log, fault_start_s, fault_end_s),
                "tracking_after": _true_tracking(log, t_step, profile.duration),
                "tracking_after_nofault": _true_tracking(baseline[name], t_step, profile.duration)})
    return pd.DataFrame(rows)

