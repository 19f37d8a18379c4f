"""One controller tick of the closed loop: ``x = estimator.step(y, u_prev)``, ``u = controller.step(x, r)``.

:class:`ControllerTick` is the part of :func:`tcu_lib.loop.simulate.run_closed_loop` that a real unit needs
as well: given the measurement the controller may read and the reference of this tick, it returns the input
to keep and what happened (:class:`Tick`), with the real-time rules of the paper's Section V:

* a tick whose estimation and control together take longer than ``budget_s`` (wall time: the estimator's
  as measured, plus the controller's own ``info["solve_time"]`` when it reports one, else as measured), that
  raises, or that returns a non-finite or out-of-range input (:func:`validate_input`) is discarded and the
  previous input is kept; the event is named and flagged (:class:`tcu_lib.events.Fallback`);
* in strict mode (:mod:`tcu_lib.events`) a programming error raised by the estimator or the controller
  propagates;
* ``safe`` (no plausible sensor, :class:`~tcu_lib.loop.monitor.PlausibilityMonitor`): the estimator coasts on
  its prediction, the controller is skipped and :data:`~tcu_lib.settings.SAFE_INPUT` applied;
* injected solver faults (:mod:`tcu_lib.loop.faults`): ``"failure"`` fails inside the step of a controller
  with a solver (the MPC's ``solver_fault`` hook: its own fallback runs), otherwise the call fails and the
  previous input is kept; ``"timeout"`` discards the tick as a budget overrun.

The tick keeps the input of the last tick (``u_prev``: the estimator's input over the past period, and the
input kept when a tick is discarded) and reports every kept input to the controller (``applied``). When the
input acts (the computation delay) is the caller's business.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..events import Fallback, is_programming_error, resolve_strict
from ..protocols import Controller, Estimator
from ..settings import BUDGET_S, SAFE_INPUT
from .modulation import BOUND_TOL

#: Injected solver outcomes a tick takes (:meth:`tcu_lib.loop.faults.FaultInjector.solver_outcome`).
FAULTS = (None, "failure", "timeout")


def validate_input(u: Any) -> tuple[float, float]:
    """A controller's output as ``(u_heat, u_cool)``, two floats in [0, 1] (within :data:`~tcu_lib.loop.
    modulation.BOUND_TOL`, then clipped); ``ValueError`` for another count, a non-finite or an out-of-range
    input."""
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


def check_budget(budget_s: float | None, where: str) -> None:
    """``ValueError`` naming ``where`` unless ``budget_s`` is None or a finite number > 0 [s]."""
    if budget_s is not None and not (np.isfinite(budget_s) and budget_s > 0):
        raise ValueError(f"{where}: budget_s must be positive (or None), got {budget_s!r}")


@dataclass
class Tick:
    """What one controller tick decided.

    Attributes
    ----------
    u : (float, float)
        The input kept from this tick, in [0, 1]^2: the controller's, or the previous one when the tick was
        discarded, or the safe input.
    solve_time : float
        Wall time of estimation and control as the budget sees it [s]; 0 for a tick without a call.
    info : dict of float
        The estimator's and the controller's ``info`` of this tick (the controller's ``solve_time`` replaced
        by ``solve_time``); empty when nothing was called.
    events : list of str
        What happened out of the ordinary, in order (the estimator's, the controller's, the tick's own).
    fallback : Fallback
        The same as flags.
    """

    u: tuple[float, float]
    solve_time: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    fallback: Fallback = Fallback.NONE


class ControllerTick:
    """The controller tick of the closed loop: estimator and controller under the real-time rules.

    Parameters
    ----------
    controller : tcu_lib.protocols.Controller
        :class:`tcu_lib.loop.pi.PIController` or :class:`tcu_lib.control.MPC`.
    estimator : tcu_lib.protocols.Estimator, optional
        Turns each measurement into the controller's state; default ``controller.make_estimator()``.
    budget_s : float or None
        Real-time budget of one tick [s] (paper: 3 s, :data:`~tcu_lib.settings.BUDGET_S`); a slower tick is
        discarded. None disables the check.
    strict : bool, optional
        Let programming errors of the estimator or controller propagate (default: ``TCU_STRICT``).
    u_init : (float, float)
        The input before the first tick (the first ``u_prev``).

    Attributes
    ----------
    u_prev : (float, float)
        The input kept at the last tick (``u_init`` before the first).

    Examples
    --------
    >>> from tcu_lib.loop.pi import PIController
    >>> tick = ControllerTick(PIController(Kp=0.4, Ki=0.002), u_init=(0.0, 0.0))
    >>> out = tick.step(50.0, 52.0)  # measured 50 degC, reference 52 degC: e = 2 K
    >>> out.u, out.events, tick.u_prev == out.u  # eq. (2): Kp e + Ki e = 0.8 + 0.004 of full heat
    ((0.804, 0.0), [], True)
    """

    def __init__(self, controller: Controller, estimator: Estimator | None = None, *,
                 budget_s: float | None = BUDGET_S, strict: bool | None = None,
                 u_init: tuple[float, float] = (0.0, 0.0)) -> None:
        check_budget(budget_s, "ControllerTick")
        self.controller = controller
        self.estimator = controller.make_estimator() if estimator is None else estimator
        self.budget_s = budget_s
        self.strict = resolve_strict(strict)
        self.u_prev = validate_input(u_init)

    def step(self, y: float, r: float, *, safe: bool = False, fault: str | None = None) -> Tick:
        """One tick: the state from the measurement ``y``, the input for the reference ``r``.

        Parameters
        ----------
        y : float
            The feed temperature the controller may read [degC] (NaN: none; the estimator's business).
        r : float
            The reference of this tick [degC].
        safe : bool
            No plausible sensor: the estimator coasts, the controller is skipped, the safe input applies.
        fault : {None, "failure", "timeout"}
            An injected solver outcome of this tick (module notes).

        Returns
        -------
        Tick
            The input kept (also the next ``u_prev``, reported to ``controller.applied``) and the record.
        """
        if fault not in FAULTS:
            raise ValueError(f"ControllerTick.step: fault must be one of {FAULTS}, got {fault!r}")
        controller, keep = self.controller, self.u_prev  # keep: the input that acts without this tick
        out = Tick(keep)
        injected = fault
        if injected == "failure" and hasattr(controller, "solver_fault"):
            # a controller with a solver (the MPC) fails inside its own step: its fallback runs
            setattr(controller, "solver_fault", True)  # noqa: B010 - an optional hook of the MPC
            injected = "inside"
        failed = False
        if safe:  # no plausible sensor: the estimator coasts, the controller is skipped
            self.estimator.step(math.nan, np.array(self.u_prev))
            out.u, injected = SAFE_INPUT, "skipped"
            out.events.append("monitor: controller skipped, safe input (0, 0)")
            out.fallback |= Fallback.SAFE_INPUT
        elif injected == "failure":  # no solver to fail (the PI): the call fails, nothing of it to log
            out.events.append("controller_error: RuntimeError: injected solver failure (fault); previous "
                              "input kept")
            out.fallback |= Fallback.CONTROLLER_ERROR
        else:
            failed = not self._call(y, r, out)
        if injected == "inside":
            setattr(controller, "solver_fault", False)  # noqa: B010
        discarded = injected in ("failure", "skipped") or failed
        if not discarded and injected == "timeout":
            out.events.append("budget_overrun: injected solver timeout (fault), previous input kept")
            out.fallback |= Fallback.BUDGET_OVERRUN
            out.u = keep
        elif not discarded and self.budget_s is not None and out.solve_time > self.budget_s:
            out.events.append(f"budget_overrun: {out.solve_time:.3f} s > {self.budget_s} s, previous input "
                              f"kept")
            out.fallback |= Fallback.BUDGET_OVERRUN
            out.u = keep
        controller.applied(out.u)
        self.u_prev = out.u
        return out

    def _call(self, y: float, r: float, out: Tick) -> bool:
        """``x = estimator.step(y, u_prev)``, ``u = controller.step(x, r)`` into ``out``; False if either
        raised (``out.u`` then stays the previous input)."""
        controller, estimator = self.controller, self.estimator
        t0 = time.perf_counter()
        failed, estimated, error, t1 = False, False, "", t0
        try:
            x = estimator.step(y, np.array(self.u_prev))
            estimated, t1 = True, time.perf_counter()
            out.u = validate_input(controller.step(x, r))
        except Exception as exc:  # a controller never crashes the experiment (but see strict)
            if self.strict and is_programming_error(exc):
                raise
            failed = True
            bug = is_programming_error(exc)
            out.fallback |= Fallback.PROGRAMMING_ERROR if bug else Fallback.CONTROLLER_ERROR
            error = (f"{'programming_error' if bug else 'controller_error'}: {type(exc).__name__}: "
                     f"{exc}{'' if estimated else ' (in the estimator)'}; previous input kept")
        t2 = time.perf_counter()
        # the tick's time: the estimator's, plus the controller's as it reports it (a solver's own clock) or
        # as measured here
        reported = (controller.info or {}).get("solve_time", math.nan) if not failed else math.nan
        out.solve_time = (t1 - t0) + (float(reported) if math.isfinite(reported) else t2 - t1)
        if estimated:  # the estimator's record of this tick
            if estimator.event:
                out.events.append(estimator.event)
            out.fallback |= estimator.fallback
            out.info.update(estimator.info)
        if failed:  # a failed call leaves the controller's record of an earlier tick: not logged
            out.events.append(error)
        else:
            out.info.update(controller.info)
            if controller.event:
                out.events.append(controller.event)
            out.fallback |= controller.fallback
            if "solve_time" in out.info:
                out.info["solve_time"] = out.solve_time  # the whole tick, as the budget sees it
        return not failed
