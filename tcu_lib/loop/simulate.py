"""Multi-rate closed-loop simulation: plant and delta modulator every 1 s, the controller at its own period.

The loop, once per simulated second ``t`` (paper Section V: the analog input is computed every
:math:`\\tau_s` by the controller and converted by eq. (1) every :math:`\\Delta t = 1` s)::

    if t is a controller tick:                       # PI: every 1 s; MPC: every 6 s
        x = estimator.step(y, u_prev)                #   state from the measurement (protocols.Estimator)
        u_new = controller.step(x, r)                #   takes effect after the configured delay
    ud = modulator.step(u)                           # eq. (1)
    y = plant.step(*ud)                              # 1 s of physics

around which injected faults (:mod:`tcu_lib.loop.faults`) change what the sensors read, what the plant
does, the reference and the controller's outcome. The controller tick itself, estimator and controller under
the real-time rules below, is :class:`~tcu_lib.loop.tick.ControllerTick` (``out = tick.step(y, r)``); the
loop adds the plant, the modulator, the faults, the monitor and the delay.

Timing convention (the log schema of :mod:`tcu_lib.data.schema`): the row at time ``t`` holds the
measurement ``y(t)`` taken at ``t``, the analog input ``u(t)`` applied over ``[t, t+1)``, its digital form and
``r(t)``. ``u_prev`` is the input the loop kept at the previous controller tick (``u_init`` at the first).

Real-time rules (paper Section V): a tick whose estimation and control together take longer than
``budget_s`` (wall time: the estimator's as measured, plus the controller's own ``info["solve_time"]`` when it
reports one, else as measured), that raises, or that returns a non-finite or out-of-range input is
discarded and the previous input is kept; the event is logged in the ``event`` column, flagged in the
``fallback`` column (:class:`tcu_lib.events.Fallback`) and the experiment carries on (:mod:`tcu_lib.loop.
tick`). IPOPT checks its own
time limit only between iterations, so this check is what enforces the budget. In strict mode
(:mod:`tcu_lib.events`) a programming error raised by the estimator or the controller stops the run.

An injected ``solver_failure`` fails inside the step of a controller with a solver (the MPC's
``solver_fault`` hook: its own fallback runs); a controller without one (the PI) is not called at all during
the fault and the previous input is kept (:mod:`tcu_lib.loop.tick`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..events import Fallback
from ..protocols import Controller, Estimator, Plant
from ..settings import BUDGET_S
from .faults import Fault, FaultInjector
from .modulation import DeltaModulator
from .monitor import PlausibilityMonitor
from .tick import ControllerTick, check_budget
from .tick import validate_input as _validate_input  # noqa: F401 - the name tests/test_simulate.py imports

#: Delay settings: no delay, the measured tick time rounded up to the next 1 s modulator tick, or an int [s].
DELAY_MODES = ("none", "measured")


def _delay_seconds(delay: str | int, solve_time: float) -> int:
    if delay == "none":
        return 0
    if delay == "measured":
        return int(math.ceil(solve_time)) if np.isfinite(solve_time) and solve_time > 0 else 0
    return int(delay)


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
    check_budget(budget_s, "run_closed_loop")
    if callable(reference):
        r_of_t = reference
    else:
        r_arr = np.asarray(reference, dtype=float)
        if len(r_arr) < duration_s:
            raise ValueError(f"run_closed_loop: reference has {len(r_arr)} values, need {duration_s}")
        r_of_t = lambda t: float(r_arr[int(t)])
    modulator = modulator or DeltaModulator(("heat", "cool"))
    injector = FaultInjector(faults)
    if monitor is not None:
        monitor.reset()

    tick = ControllerTick(controller, estimator, budget_s=budget_s, strict=strict, u_init=u_init)
    u = tick.u_prev  # input acting now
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
            out = tick.step(y_ctrl, r, safe=safe, fault=injector.solver_outcome(t))
            events += out.events
            flags |= out.fallback
            info = out.info
            t_eff = t + _delay_seconds(delay, out.solve_time)
            # a newer input supersedes older ones that would take effect at the same time or later (a slow
            # solve followed by a fast one); the pending effect times stay increasing
            pending = [p for p in pending if p[0] < t_eff]
            pending.append((t_eff, out.u))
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
