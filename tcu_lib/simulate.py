"""Multi-rate closed-loop simulation: plant and delta modulator every 1 s, the controller at its own period.

The loop, once per simulated second ``t`` (paper Section V: the analog input is computed every
:math:`\\tau_s` by the controller and converted by eq. (1) every :math:`\\Delta t = 1` s)::

    if t is a controller tick:  u_new = controller.step(r(t), y(t))    # PI: every 1 s; MPC: every 6 s
                                (u_new takes effect after the configured delay)
    ud = modulator.step(u)                                              # eq. (1)
    y = plant.step(*ud)                                                 # 1 s of physics

Timing convention (the log schema of :mod:`tcu_lib.data`): the row at time ``t`` holds the measurement
``y(t)`` taken at ``t``, the analog input ``u(t)`` applied over ``[t, t+1)``, its digital form and ``r(t)``.

Real-time rules (paper Section V): a controller solve that takes longer than ``budget_s`` (measured wall time,
reported by the controller as ``info["solve_time"]``), that raises, or that returns a non-finite or
out-of-range input is discarded and the previous input is kept; the event is logged in the ``event`` column
and the experiment carries on. IPOPT checks its own time limit only between iterations, so this check is
what enforces the budget.

Controller protocol (duck-typed): ``period_s`` (int, seconds between calls), ``step(r, y) -> (u_heat,
u_cool)``, and optionally ``event`` (str, read after each step), ``info`` (dict of scalars logged per step as
columns), ``applied(u)`` (called with the input the loop actually keeps after each tick, so a controller that
records its input history — the NN-MPC — stays consistent when a solve was discarded).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from .faults import FaultInjector
from .modulation import BOUND_TOL, DeltaModulator

#: Delay settings: no delay, the measured solve time rounded up to the next 1 s modulator tick, or an int [s].
DELAY_MODES = ("none", "measured")


def _delay_seconds(delay: str | int, solve_time: float) -> int:
    if delay == "none":
        return 0
    if delay == "measured":
        return int(math.ceil(solve_time)) if np.isfinite(solve_time) and solve_time > 0 else 0
    return int(delay)


def _validate_input(u) -> tuple[float, float]:
    arr = np.asarray(u, dtype=float).reshape(-1)
    if arr.shape != (2,):
        raise ValueError(f"controller returned {arr.shape[0]} inputs, expected 2 (u_heat, u_cool)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"controller returned a non-finite input {arr.tolist()}")
    if np.any(arr < -BOUND_TOL) or np.any(arr > 1 + BOUND_TOL):
        raise ValueError(f"controller returned an input outside [0, 1]: {arr.tolist()}")
    arr = np.clip(arr, 0.0, 1.0)
    return float(arr[0]), float(arr[1])


def run_closed_loop(plant, controller, reference: Callable[[float], float] | Sequence[float],
                    duration_s: int, *, delay: str | int = "none", budget_s: float | None = 3.0,
                    u_init: tuple[float, float] = (0.0, 0.0), modulator: DeltaModulator | None = None,
                    progress: bool = False, clock: Callable[[], float] = time.perf_counter,
                    faults=()) -> pd.DataFrame:
    """Run ``controller`` on ``plant`` for ``duration_s`` seconds and log every second.

    Parameters
    ----------
    plant : tcu_lib.plant.TCUPlant
        The simulated unit (anything with ``measurement``, ``truth`` and ``step(ud_heat, ud_cool)``).
    controller : object
        See the module docstring for the protocol (PI: ``tcu_lib.pi.PIController``).
    reference : callable or sequence
        ``r(t)`` [degC] as a function of time [s] (e.g. :class:`tcu_lib.references.Steps`), or one value per
        second.
    duration_s : int
        Number of 1 s steps.
    delay : {"none", "measured"} or int
        Delay between the measurement at a controller tick and the moment its input takes effect: none, the
        measured solve time rounded up to the next 1 s tick, or a fixed number of seconds (< ``period_s``).
    budget_s : float or None
        Real-time budget of one controller call [s]; a slower solve is discarded (previous input kept).
        ``None`` disables the check.
    u_init : (float, float)
        Analog input applied before the first controller input takes effect.
    modulator : DeltaModulator, optional
        A fresh two-channel modulator by default.
    progress : bool
        Show a tqdm progress bar.
    clock : callable
        Wall clock used only to time controller calls when the controller does not report ``solve_time``.
    faults : sequence of tcu_lib.faults.Fault
        Faults to inject (sensor, actuator, disturbance, solver, reference); see :mod:`tcu_lib.faults`.

    Returns
    -------
    pandas.DataFrame
        One row per second: ``t, r, T_feed, T_return, u_heat, u_cool, ud_heat, ud_cool``, the plant's hidden
        truths (``plant.truth``), the controller's ``info`` entries (NaN between ticks) and ``event``.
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
    modulator = modulator or DeltaModulator(("heat", "cool"))
    injector = FaultInjector(faults)

    u = _validate_input(u_init)  # input acting now
    pending: list[tuple[int, tuple[float, float]]] = []  # (time it takes effect, input)
    rows: list[dict] = []
    y_plant = plant.measurement
    for k in tqdm(range(duration_s), disable=not progress, mininterval=1.0, desc="closed loop"):
        t = k  # [s]
        events: list[str] = injector.transitions(t)
        injector.configure_plant(plant, t)
        r = injector.reference(t, float(r_of_t(t)))
        y_feed, y_ret = injector.measurement(t, y_plant)  # what the sensors read at t
        info: dict = {}
        if k % period == 0:
            # ---- controller tick: u_new = controller.step(r, y) ------------------------------------------
            keep = pending[-1][1] if pending else u  # the input that would act without this tick
            injected = injector.solver_outcome(t)
            t0 = clock()
            try:
                if injected == "failure":
                    raise RuntimeError("injected solver failure (fault)")
                u_new = _validate_input(controller.step(r, y_feed))
                failed = False
            except Exception as exc:  # a controller never crashes the experiment
                u_new, failed = keep, True
                events.append(f"controller_error: {type(exc).__name__}: {exc}; previous input kept")
            elapsed = clock() - t0
            if injected == "failure":  # the controller was not called: nothing of it to log
                info, solve_time = {}, elapsed
            else:
                info = dict(getattr(controller, "info", {}) or {})
                solve_time = float(info.get("solve_time", elapsed))  # logged only if reported
                ev = getattr(controller, "event", "")
                if ev:
                    events.append(ev)
            if not failed and injected == "timeout":
                events.append("budget_overrun: injected solver timeout (fault), previous input kept")
                u_new = keep
            elif not failed and budget_s is not None and solve_time > budget_s:
                events.append(f"budget_overrun: {solve_time:.3f} s > {budget_s} s, previous input kept")
                u_new = keep
            if hasattr(controller, "applied"):
                controller.applied(u_new)
            t_eff = t + _delay_seconds(delay, solve_time)
            # a newer input supersedes older ones that would take effect at the same time or later (a slow
            # solve followed by a fast one); the pending effect times stay increasing
            pending = [p for p in pending if p[0] < t_eff]
            pending.append((t_eff, u_new))
        while pending and pending[0][0] <= t:
            u = pending.pop(0)[1]
        # ---- modulator and plant: ud = modulator.step(u); y = plant.step(ud) ---------------------------
        ud = modulator.step(u)
        row = {"t": float(t), "r": r, "T_feed": y_feed, "T_return": y_ret, "u_heat": u[0], "u_cool": u[1],
               "ud_heat": int(ud[0]), "ud_cool": int(ud[1])}
        row.update(plant.truth)
        row.update(info)
        row["event"] = "; ".join(events)
        rows.append(row)
        y_plant = plant.step(int(ud[0]), int(ud[1]))
    df = pd.DataFrame(rows)
    front = ["t", "r", "T_feed", "T_return", "u_heat", "u_cool", "ud_heat", "ud_cool"]
    rest = [c for c in df.columns if c not in front and c != "event"]
    return df[front + rest + ["event"]]
