"""Fault-injection study: every fault of :mod:`tcu_lib.faults` against every controller of the comparison.

Each scenario holds one reference level, injects one fault for a while and steps the reference in the
middle of it (up, or down for the cooling faults), then steps back after the fault has cleared, so the
table shows both how a controller rides through the fault and whether it comes back to normal tracking
afterwards. Costs use the *true* feed temperature (``T_feed_true``) against the scenario's nominal
reference: during a sensor fault the logged measurement is what the controller believed, not what the
process did, and during an unreachable-reference fault the injected reference is not what was wanted.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pandas as pd

from ..events import describe, is_programming_error, resolve_strict
from ..loop.faults import KINDS, Fault
from ..loop.monitor import PlausibilityMonitor
from ..loop.references import Steps
from ..plant import TCUParams
from ..protocols import Controller
from . import experiments

#: Fault kinds that are brief by nature: their duration [s] in the study instead of the full fault window.
BRIEF_FAULTS = {"sensor_spike": 5}
#: Fault kinds that only matter while the unit cools: their scenario steps the reference down in the fault.
COOLING_FAULTS = ("cooling_water_step", "valve_stuck_closed")


def scenario_profile(fault_start_s: int, fault_end_s: int, recovery_s: int = 360, step_K: float = 6.0,
                     level: float = 50.0) -> Steps:
    """Hold ``level``; step by ``step_K`` halfway through the fault (up for a positive ``step_K``, down for a
    negative one), so the fault meets a transient; step back 60 s after the fault has cleared and hold
    ``recovery_s``, so recovery is tested on a step too.
    """
    t_mid = fault_start_s + (fault_end_s - fault_start_s) // 2
    t_back = fault_end_s + 60
    return Steps((0.0, float(t_mid), float(t_back)), (level, level + step_K, level),
                 float(t_back + recovery_s))


def _true_tracking(log: pd.DataFrame, t_from: float, t_to: float) -> float:
    w = log[(log.t >= t_from) & (log.t < t_to)]
    return float(np.mean((w.T_feed_true - w.r) ** 2))


def detection(log: pd.DataFrame, start_s: float) -> tuple[float, str]:
    """When and how the loop first noticed something at or after ``start_s``: the first row with an active
    monitor alarm or a nonzero ``fallback`` code. Returns (seconds after ``start_s``, what: the alarms or
    the fallback flags of that row), or (NaN, "") if nothing was noticed."""
    w = log[log.t >= start_s]
    alarm = w["alarm"].to_numpy(dtype=str) if "alarm" in w else np.full(len(w), "")
    code = w["fallback"].to_numpy()
    hit = np.flatnonzero((alarm != "") | (code != 0))
    if not hit.size:
        return math.nan, ""
    i = int(hit[0])
    what = alarm[i] if alarm[i] else describe(int(code[i]))
    return float(w.t.iloc[i] - start_s), what


def fault_study(factories: dict[str, Callable[[], Controller]], kinds=tuple(KINDS), seed: int = 0,
                fault_start_s: int = 120, fault_end_s: int = 420, strict: bool | None = None,
                monitor: PlausibilityMonitor | None = None, variant: str | TCUParams = "water"
                ) -> pd.DataFrame:
    """Run every (fault kind, controller) pair and tabulate how the loop held up.

    Parameters
    ----------
    factories : dict of callables
        One function per controller name that builds it fresh (:func:`tcu_lib.study.experiments.
        controller_factories`); each run builds only the controller it needs.
    kinds : sequence of str
        Fault kinds (default: all of :data:`tcu_lib.faults.KINDS`).
    seed : int
        Plant seed, the same for every run.
    variant : str or TCUParams
        The unit (:func:`experiments.unit`), the water unit by default.
    strict : bool, optional
        Let a programming error of a run propagate instead of recording it (default: ``TCU_STRICT``).
    monitor : PlausibilityMonitor, optional
        Checks the readings in every run, with and without the fault (:func:`experiments.make_monitor`).
    fault_start_s, fault_end_s : int
        Active interval of the fault [s] (shorter for the kinds of :data:`BRIEF_FAULTS`: a spike is a spike).

    Returns
    -------
    DataFrame
        One row per (fault, controller): ``completed`` (False, with ``error``, if the run raised: the study
        carries on, and the caller must show the failures; notebook 06 stops on any), ``max_T_true`` [degC]
        against ``T_max`` (the interlock limit; the tank may overshoot it by a fraction of a kelvin in the
        second the interlock trips), ``fallbacks`` (rows with a nonzero ``fallback`` code,
        :class:`tcu_lib.events.Fallback`), and the tracking cost [K^2] of the true feed temperature against
        the *nominal* reference, ``during`` the fault window and ``after`` (from the step back on), each
        beside the same controller's run without the fault (``*_nofault``); ``max_deviation_K``, the largest
        :math:`|T^{feed}_{true} - r|` during the fault window (nominal reference), beside
        ``max_deviation_nofault_K``; ``detected_after_s`` and ``detected_by`` (:func:`detection` from the
        fault's start: the first monitor alarm or fallback), and ``nofault_alarms``, the rows with an alarm in
        the run without the fault (false alarms: must be 0). The scenario steps the reference up during the
        fault, or down for :data:`COOLING_FAULTS`.
    """
    strict = resolve_strict(strict)
    params = experiments.unit(variant)
    rows = []
    baselines: dict = {}
    for kind in kinds:
        step_K = -6.0 if kind in COOLING_FAULTS else 6.0
        profile = scenario_profile(fault_start_s, fault_end_s, step_K=step_K)
        t_back = profile.times[2]
        end = min(fault_end_s, fault_start_s + BRIEF_FAULTS.get(kind, fault_end_s))
        fault = Fault(kind, fault_start_s, end)
        for name, make in factories.items():
            if (name, step_K) not in baselines:
                baselines[(name, step_K)] = experiments.run(make(), profile, seed, variant=params,
                                                            monitor=monitor)
            base = baselines[(name, step_K)]
            row = {"fault": kind, "controller": name, "completed": True, "error": ""}
            try:
                log = experiments.run(make(), profile, seed, variant=params, faults=[fault], monitor=monitor)
            except Exception as exc:  # the study records a crash instead of stopping (but see strict)
                if strict and is_programming_error(exc):
                    raise
                rows.append({**row, "completed": False, "error": f"{type(exc).__name__}: {exc}"})
                continue
            nominal = log.assign(r=profile.sample(1.0))  # score against the reference of the scenario
            window = (nominal.t >= fault_start_s) & (nominal.t < fault_end_s)
            during = nominal[window]
            base_during = base[window.to_numpy()]
            delay, by = detection(log, fault_start_s)
            rows.append({**row, "max_T_true": float(log.T_feed_true.max()), "T_max": params.T_max,
                         "fallbacks": int(np.count_nonzero(log["fallback"].to_numpy())),
                         "tracking_during": _true_tracking(nominal, fault_start_s, fault_end_s),
                         "tracking_during_nofault": _true_tracking(base, fault_start_s, fault_end_s),
                         "tracking_after": _true_tracking(nominal, t_back, profile.duration),
                         "tracking_after_nofault": _true_tracking(base, t_back, profile.duration),
                         "max_deviation_K": float(np.max(np.abs(during.T_feed_true - during.r))),
                         "max_deviation_nofault_K": float(np.max(np.abs(base_during.T_feed_true
                                                                        - base_during.r))),
                         "detected_after_s": delay, "detected_by": by,
                         "nofault_alarms": int((base["alarm"] != "").sum()) if "alarm" in base else 0})
    return pd.DataFrame(rows)
