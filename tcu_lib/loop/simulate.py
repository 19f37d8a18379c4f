"""Multi-rate closed-loop simulation: plant and delta modulator every 1 s, the controller at its own period.

The loop, once per simulated second ``t`` (paper Section V: the analog input is computed every
:math:`\\tau_s` by the controller and converted by eq. (1) every :math:`\\Delta t = 1` s)::

    if t is a controller tick:                       # PI: every 1 s; MPC: every 6 s
        x = estimator.step(y, u_prev)                #   state from the measurement (protocols.Estimator)
        u_new = controller.step(x, r)                #   takes effect after the configured delay
    ud = modulator.step(u)                           # eq. (1)
    y = plant.step(*ud)                              # 1 s of physics

around which injected faults (:mod:`tcu_lib.loop.faults`) change what the sensors read, what the plant
does, the reference and the controller's outcome.

Timing convention (the log schema of :mod:`tcu_lib.data.schema`): the row at time ``t`` holds the
measurement ``y(t)`` taken at ``t``, the analog input ``u(t)`` applied over ``[t, t+1)``, its digital form and
``r(t)``. ``u_prev`` is the input the loop kept at the previous controller tick (``u_init`` at the first).

Real-time rules (paper Section V): a tick whose estimation and control together take longer than
``budget_s`` (wall time: the estimator's as measured, plus the controller's own ``info["solve_time"]`` when it
reports one, else as measured), that raises, or that returns a non-finite or out-of-range input is
discarded and the previous input is kept; the event is logged in the ``event`` column, flagged in the
``fallback`` column (:class:`tcu_lib.events.Fallback`) and the experiment carries on. IPOPT checks its own
time limit only between iterations, so this check is what enforces the budget. In strict mode
(:mod:`tcu_lib.events`) a programming error raised by the estimator or the controller stops the run.

An injected ``solver_failure`` models a controller computer that does not run at all during the fault:
neither the estimator nor the controller is called, and the previous input is kept.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..events import Fallback, is_programming_error, resolve_strict
from ..protocols import Controller, Estimator, Plant
from ..settings import BUDGET_S, SAFE_INPUT
from .faults import Fault, FaultInjector
from .modulation import BOUND_TOL, DeltaModulator
from .monitor import PlausibilityMonitor

#: Delay settings: no delay, the measured tick time rounded up to the next 1 s modulator tick, or an int [s].
DELAY_MODES = ("none", "measured")


def _delay_seconds(delay: str | int, solve_time: float) -> int:
    if delay == "none":
        return 0
    if delay == "measured":
        return int(math.ceil(solve_time)) if np.isfinite(solve_time) and solve_time > 0 else 0
    return int(delay)


def _validate_input(u: Any) -> tuple[float, float]:
    if type(u) is tuple and len(u) == 2:  # what the PI and the MPC return: a pair of floats
        a, b = u
        # already inside [0, 1] (and not -0.0, whose clip is numpy's business): the clip below is the identity
        if (type(a) is float and type(b) is float and 0.0 <= a <= 1.0 and 0.0 <= b <= 1.0
                and math.copysign(1.0, a) > 0.0 and math.copysign(1.0, b) > 0.0):
            return a, b
    arr = np.asarray(u, dtype=float).reshape(-1)
    if arr.shape != (2,):
        raise ValueError(f"controller returned {arr.shape[0]} inputs, expected 2 (u_heat, u_cool)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"controller returned a non-finite input {arr.tolist()}")
    if np.any(arr < -BOUND_TOL) or np.any(arr > 1 + BOUND_TOL):
        raise ValueError(f"controller returned an input outside [0, 1]: {arr.tolist()}")
    arr = np.clip(arr, 0.0, 1.0)
    return float(arr[0]), float(arr[1])


def run_closed_loop(plant: Plant, controller: Controller,
                    reference: Callable[[float], float] | Sequence[float], duration_s: int, *,
                    estimator: Estimator | None = None, delay: str | int = "none",
                    budget_s: float | None = BUDGET_S, u_init: tuple[float, float] = (0.0, 0.0),
                    modulator: DeltaModulator | None = None, progress: bool = False,
                    faults: Sequence[Fault] = (), monitor: PlausibilityMonitor | None = None,
                    strict: bool | None = None) -> pd.DataFrame:
    """Run ``controller`` on ``plant`` for ``duration_s`` seconds and log every second.

    Parameters
    ----------
    plant : tcu_lib.protocols.Plant
        The unit (:class:`tcu_lib.plant.TCUPlant`).
    controller : tcu_lib.protocols.Controller
        :class:`tcu_lib.loop.pi.PIController` or :class:`tcu_lib.control.MPC`.
    reference : callable or sequence
        ``r(t)`` [degC] as a function of time [s] (e.g. :class:`tcu_lib.loop.references.Steps`), or one value
        per second.
    duration_s : int
        Number of 1 s steps.
    estimator : tcu_lib.protocols.Estimator, optional
        Turns each measurement into the controller's state; default ``controller.make_estimator()``.
    delay : {"none", "measured"} or int
        Delay between the measurement at a controller tick and the moment its input takes effect: none, the
        measured tick time rounded up to the next 1 s tick, or a fixed number of seconds (< ``period_s``).
    budget_s : float or None
        Real-time budget of one controller tick [s]; a slower tick is discarded (previous input kept).
        ``None`` disables the check.
    u_init : (float, float)
        Analog input applied before the first controller input takes effect (also the first ``u_prev``).
    modulator : DeltaModulator, optional
        A fresh two-channel modulator by default.
    progress : bool
        Show a tqdm progress bar.
    faults : sequence of tcu_lib.loop.faults.Fault
        Faults to inject (sensor, actuator, disturbance, solver, reference); see :mod:`tcu_lib.loop.faults`.
    monitor : tcu_lib.loop.monitor.PlausibilityMonitor, optional
        Checks the readings every second before the controller sees them (reset at the start of the run).
        While it finds the feed sensor implausible the controller reads its substitute; with no plausible
        sensor the controller is skipped and the safe input (0, 0) applied (the estimator coasts on its
        prediction). Adds the ``alarm`` column (the active alarms, comma-separated).
    strict : bool, optional
        Let programming errors of the estimator or controller propagate (default: ``TCU_STRICT``).

    Returns
    -------
    pandas.DataFrame
        One row per second: ``t, r, T_feed, T_return, u_heat, u_cool, ud_heat, ud_cool``, the plant's hidden
        truths (``plant.truth``), the estimator's and controller's ``info`` entries (NaN between ticks), the
        ``fallback`` code (:class:`tcu_lib.events.Fallback`, 0 between ticks), ``alarm`` (with a monitor)
        and ``event``.
    """
    if not (isinstance(duration_s, int | np.integer) and duration_s > 0):
        raise ValueError(f"run_closed_loop: duration_s must be a positive integer, got {duration_s!r}")
    period = getattr(controller, "period_s", 1)
    if not (float(period).is_integer() and period >= 1):
        raise ValueError(f"run_closed_loop: controller.period_s must be a whole number of seconds >= 1, "
                         f"got {period!r}")
    period = int(period)
    if not (delay in DELAY_MODES or (isinstance(delay, int | np.integer) and 0 <= delay < period)):
        raise ValueError(f"run_closed_loop: delay must be one of {DELAY_MODES} or an int in [0, {period}), "
                         f"got {delay!r}")
    if budget_s is not None and not (np.isfinite(budget_s) and budget_s > 0):
        raise ValueError(f"run_closed_loop: budget_s must be positive (or None), got {budget_s!r}")
    if callable(reference):
        r_of_t = reference
    else:
        r_arr = np.asarray(reference, dtype=float)
        if len(r_arr) < duration_s:
            raise ValueError(f"run_closed_loop: reference has {len(r_arr)} values, need {duration_s}")
        r_of_t = lambda t: float(r_arr[int(t)])
    strict = resolve_strict(strict)
    estimator = controller.make_estimator() if estimator is None else estimator
    modulator = modulator or DeltaModulator(("heat", "cool"))
    injector = FaultInjector(faults)
    if monitor is not None:
        monitor.reset()

    u = _validate_input(u_init)  # input acting now
    u_prev = u  # input kept at the last controller tick
    pending: list[tuple[int, tuple[float, float]]] = []  # (time it takes effect, input)
    rows: list[dict] = []
    y_plant = plant.measurement
    for k in tqdm(range(duration_s), disable=not progress, mininterval=1.0, desc="closed loop"):
        t = k  # [s]
        events: list[str] = injector.transitions(t)
        flags = Fallback.NONE
        injector.configure_plant(plant, t)
        r = injector.reference(t, float(r_of_t(t)))
        y_feed, y_ret = injector.measurement(t, y_plant)  # what the sensors read at t
        info: dict = {}
        y_ctrl, safe, alarm = y_feed, False, ""
        if monitor is not None:
            # ---- plausibility: what the controller may read (u: the input of the past second) ----------
            checked = monitor.step(t, y_feed, y_ret, u)
            events += checked.events
            y_ctrl, safe, alarm = checked.y, checked.safe, ",".join(checked.alarms)
            if checked.substituted or safe:
                flags |= Fallback.IMPLAUSIBLE_MEASUREMENT
        if k % period == 0:
            # ---- controller tick: x = estimator.step(y, u_prev); u_new = controller.step(x, r) ------------
            keep = pending[-1][1] if pending else u  # the input that would act without this tick
            injected = injector.solver_outcome(t)
            if injected == "failure" and hasattr(controller, "solver_fault"):
                # a controller with a solver (the MPC) fails inside its own step: its fallback runs
                setattr(controller, "solver_fault", True)  # noqa: B010 - an optional hook of the MPC
                injected = "inside"
            if safe:  # no plausible sensor: the estimator coasts, the controller is skipped
                estimator.step(math.nan, np.array(u_prev))
                u_new, solve_time, injected = SAFE_INPUT, 0.0, "skipped"
                events.append("monitor: controller skipped, safe input (0, 0)")
                flags |= Fallback.SAFE_INPUT
            elif injected == "failure":  # no solver to fail (the PI): the call fails, nothing of it to log
                u_new, solve_time = keep, 0.0
                events.append("controller_error: RuntimeError: injected solver failure (fault); previous "
                              "input kept")
                flags |= Fallback.CONTROLLER_ERROR
            else:
                t0 = time.perf_counter()
                failed, estimated, error, t1 = False, False, "", t0
                try:
                    x = estimator.step(y_ctrl, np.array(u_prev))
                    estimated, t1 = True, time.perf_counter()
                    u_new = _validate_input(controller.step(x, r))
                except Exception as exc:  # a controller never crashes the experiment (but see strict)
                    if strict and is_programming_error(exc):
                        raise
                    u_new, failed = keep, True
                    bug = is_programming_error(exc)
                    flags |= Fallback.PROGRAMMING_ERROR if bug else Fallback.CONTROLLER_ERROR
                    error = (f"{'programming_error' if bug else 'controller_error'}: {type(exc).__name__}: "
                             f"{exc}{'' if estimated else ' (in the estimator)'}; previous input kept")
                t2 = time.perf_counter()
                # the tick's time: the estimator's, plus the controller's as it reports it (a solver's own
                # clock) or as measured here
                reported = (controller.info or {}).get("solve_time", math.nan) if not failed else math.nan
                solve_time = (t1 - t0) + (float(reported) if math.isfinite(reported) else t2 - t1)
                if estimated:  # the estimator's record of this tick
                    if estimator.event:
                        events.append(estimator.event)
                    flags |= estimator.fallback
                    info.update(estimator.info)
                if failed:  # a failed call leaves the controller's record of an earlier tick: not logged
                    events.append(error)
                else:
                    info.update(controller.info)
                    if controller.event:
                        events.append(controller.event)
                    flags |= controller.fallback
                    if "solve_time" in info:
                        info["solve_time"] = solve_time  # the whole tick, as the budget sees it
            if injected == "inside":
                setattr(controller, "solver_fault", False)  # noqa: B010
            discarded = injected in ("failure", "skipped") or failed
            if not discarded and injected == "timeout":
                events.append("budget_overrun: injected solver timeout (fault), previous input kept")
                flags |= Fallback.BUDGET_OVERRUN
                u_new = keep
            elif not discarded and budget_s is not None and solve_time > budget_s:
                events.append(f"budget_overrun: {solve_time:.3f} s > {budget_s} s, previous input kept")
                flags |= Fallback.BUDGET_OVERRUN
                u_new = keep
            controller.applied(u_new)
            u_prev = u_new
            t_eff = t + _delay_seconds(delay, solve_time)
            # a newer input supersedes older ones that would take effect at the same time or later (a slow
            # solve followed by a fast one); the pending effect times stay increasing
            pending = [p for p in pending if p[0] < t_eff]
            pending.append((t_eff, u_new))
        while pending and pending[0][0] <= t:
            u = pending.pop(0)[1]
        # ---- modulator and plant: ud = modulator.step(u); y = plant.step(ud) ---------------------------
        ud_heat, ud_cool = modulator.step(u).tolist()
        row: dict[str, Any] = {"t": float(t), "r": r, "T_feed": y_feed, "T_return": y_ret, "u_heat": u[0],
                               "u_cool": u[1], "ud_heat": ud_heat, "ud_cool": ud_cool}
        row.update(plant.truth)
        row.update(info)
        row["fallback"] = int(flags)
        if monitor is not None:
            row["alarm"] = alarm
        row["event"] = "; ".join(events)
        rows.append(row)
        y_plant = plant.step(ud_heat, ud_cool)
    df = pd.DataFrame(rows)
    front = ["t", "r", "T_feed", "T_return", "u_heat", "u_cool", "ud_heat", "ud_cool"]
    tail = [c for c in ("fallback", "alarm", "event") if c in df.columns]
    rest = [c for c in df.columns if c not in front and c not in tail]
    return df[front + rest + tail]
