"""The controller tick as a unit (tcu_lib.loop.tick.ControllerTick): the loop's tick, outside the loop.

Checks: a loop written here around ControllerTick (do-mpc style: ``u = tick.step(y, r).u``,
``y = plant.step(*modulator.step(u))``) reproduces run_closed_loop's log with the PI and with the MPC (two
routes); every real-time rule and fault path gives the documented input, events and flags; bad arguments are
refused naming them.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from tcu_lib.control import MPC, snap_inputs
from tcu_lib.events import Fallback
from tcu_lib.loop.modulation import DeltaModulator
from tcu_lib.loop.pi import MeasuredOutput, PIController
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.loop.tick import ControllerTick, Tick, validate_input
from tcu_lib.models.linear import LinearModel
from tcu_lib.plant import TCUPlant
from tcu_lib.settings import SAFE_INPUT

LIN = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)


class Scripted:
    """A test controller: returns a scripted input per call, reports a scripted solve time, may raise."""

    def __init__(self, inputs, solve_times=None, raise_at=(), error=RuntimeError, event=""):
        self.inputs, self.solve_times = list(inputs), solve_times or {}
        self.raise_at, self.error = set(raise_at), error
        self.period_s, self.calls, self.applied_inputs = 6, [], []
        self.event, self.info, self.fallback, self.ev = "", {}, Fallback.NONE, event

    def reset(self):
        self.calls = []

    def make_estimator(self):
        return MeasuredOutput()

    def step(self, x, r):
        n = len(self.calls)
        self.calls.append((float(x[0]), r))
        self.info = {"solve_time": self.solve_times.get(n, 0.01), "objective": float(n)}
        self.event, self.fallback = self.ev, Fallback.PLAN if self.ev else Fallback.NONE
        if n in self.raise_at:
            raise self.error("solver exploded")
        return self.inputs[n]

    def applied(self, u):
        self.applied_inputs.append(u)


class WithSolverFault(Scripted):
    """A controller with the MPC's ``solver_fault`` hook: it records the hook's value at each call."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.solver_fault, self.seen = False, []

    def step(self, x, r):
        self.seen.append(self.solver_fault)
        return super().step(x, r)


class Noting(MeasuredOutput):
    """An estimator with a record of its own (as the Kalman filter logs its estimate)."""

    def step(self, y, u_prev):
        self.info = {"y_seen": float(y)}
        return super().step(y, u_prev)


class Broken(MeasuredOutput):
    """An estimator that raises."""

    def step(self, y, u_prev):
        raise RuntimeError("sensor bus down")


def by_hand(plant, controller, r, duration, period):
    """The closed loop written around the tick (delay 0): u = tick.step(y, r).u; y = plant.step(ud)."""
    tick, modulator = ControllerTick(controller), DeltaModulator(("heat", "cool"))
    u, y, rows = tick.u_prev, plant.measurement, []
    for t in range(duration):
        info = {}
        if t % period == 0:
            out = tick.step(y[0], r(t))
            u, info = out.u, out.info
        rows.append((t, y[0], *u, info.get("objective", math.nan)))
        y = plant.step(*modulator.step(u).tolist())
    return np.array(rows)


@pytest.mark.parametrize("which", ["PI", "MPC"])
def test_a_loop_around_the_tick_is_run_closed_loops(which):
    r = lambda t: 45.0 if t < 60 else 49.0
    make = (lambda: PIController(Kp=0.25, Ki=0.004)) if which == "PI" else (lambda: MPC(LIN, horizon=10))
    period = 1 if which == "PI" else 6
    ours = by_hand(TCUPlant(seed=2, T0=45.0), make(), r, 180, period)
    log = run_closed_loop(TCUPlant(seed=2, T0=45.0), make(), r, 180)
    cols = ["t", "T_feed", "u_heat", "u_cool"] + (["objective"] if which == "MPC" else [])
    np.testing.assert_array_equal(ours[:, :len(cols)], log[cols].to_numpy())
    assert (log.u_heat > 0).any() and (log.u_heat.iloc[60:] != log.u_heat.iloc[60]).any()  # it acted


def test_a_normal_tick_returns_the_controllers_input_and_record():
    c = Scripted([(0.3, 0.0), (0.6, 0.1)], solve_times={1: 0.2}, event="note")
    tick = ControllerTick(c, Noting(), u_init=(0.1, 0.0))
    assert tick.u_prev == (0.1, 0.0)
    first = tick.step(44.0, 45.0)
    assert isinstance(first, Tick) and first.u == (0.3, 0.0) and tick.u_prev == (0.3, 0.0)
    assert first.events == ["note"] and first.fallback == Fallback.PLAN
    assert c.calls == [(44.0, 45.0)] and c.applied_inputs == [(0.3, 0.0)]
    # the tick's time: the estimator's, plus the controller's own report; it replaces the controller's
    second = tick.step(44.5, 46.0)
    assert 0.2 <= second.solve_time < 0.25 and second.info["solve_time"] == second.solve_time
    assert second.info["objective"] == 1.0 and second.u == (0.6, 0.1)
    assert second.info["y_seen"] == 44.5 and set(second.info) == {"y_seen", "solve_time", "objective"}


def test_a_controller_without_a_reported_time_is_timed_here():
    c = Scripted([(0.3, 0.0)])
    c.solve_times = {0: math.nan}
    out = ControllerTick(c).step(44.0, 45.0)
    assert 0.0 < out.solve_time < 0.5 and out.info["solve_time"] == out.solve_time


@pytest.mark.parametrize(("error", "flag", "prefix"), [
    (RuntimeError, Fallback.CONTROLLER_ERROR, "controller_error"),
    (TypeError, Fallback.PROGRAMMING_ERROR, "programming_error")])
def test_a_raising_controller_keeps_the_previous_input(error, flag, prefix):
    c = Scripted([(0.3, 0.0), None], raise_at={1}, error=error)
    tick = ControllerTick(c, Noting(), strict=False)
    tick.step(44.0, 45.0)
    out = tick.step(44.2, 45.0)
    assert out.u == (0.3, 0.0) and out.fallback == flag
    assert out.events == [f"{prefix}: {error.__name__}: solver exploded; previous input kept"]
    assert out.info == {"y_seen": 44.2}  # the estimator's only: the controller's is of an earlier tick
    assert c.applied_inputs == [(0.3, 0.0), (0.3, 0.0)]


def test_strict_mode_lets_a_programming_error_through():
    tick = ControllerTick(Scripted([None], raise_at={0}, error=TypeError), strict=True)
    with pytest.raises(TypeError, match="solver exploded"):
        tick.step(44.0, 45.0)


def test_a_raising_estimator_is_named():
    c = Scripted([(0.3, 0.0)])
    out = ControllerTick(c, Broken(), u_init=(0.2, 0.0)).step(44.0, 45.0)
    assert out.u == (0.2, 0.0) and c.calls == [] and out.fallback == Fallback.CONTROLLER_ERROR
    assert out.events == ["controller_error: RuntimeError: sensor bus down (in the estimator); previous "
                          "input kept"]


@pytest.mark.parametrize(("bad", "message"), [((0.5, 0.5, 0.5), "controller returned 3 inputs, expected 2"),
                                              ((math.nan, 0.0), "controller returned a non-finite input"),
                                              ((1.5, 0.0), r"controller returned an input outside \[0, 1\]")])
def test_an_invalid_output_is_discarded(bad, message):
    out = ControllerTick(Scripted([bad]), u_init=(0.2, 0.0)).step(44.0, 45.0)
    assert out.u == (0.2, 0.0) and out.fallback == Fallback.CONTROLLER_ERROR
    assert len(out.events) == 1 and out.events[0].startswith("controller_error: ValueError: ")
    with pytest.raises(ValueError, match=message):
        validate_input(bad)


def test_a_tick_over_budget_is_discarded():
    c = Scripted([(0.3, 0.0), (0.9, 0.0)], solve_times={1: 3.5})
    tick = ControllerTick(c, budget_s=3.0)
    tick.step(44.0, 45.0)
    out = tick.step(44.0, 45.0)
    assert out.u == (0.3, 0.0) and out.fallback == Fallback.BUDGET_OVERRUN
    assert len(out.events) == 1
    assert re.fullmatch(r"budget_overrun: 3\.50\d s > 3\.0 s, previous input kept", out.events[0])
    assert out.info["objective"] == 1.0  # the record of the discarded tick is kept
    assert c.applied_inputs[-1] == (0.3, 0.0) and tick.u_prev == (0.3, 0.0)
    free = ControllerTick(Scripted([(0.9, 0.0)], solve_times={0: 100.0}), budget_s=None)
    assert free.step(44.0, 45.0).u == (0.9, 0.0)


def test_injected_faults():
    # a timeout: the call runs, its input is discarded
    c = Scripted([(0.9, 0.0)])
    out = ControllerTick(c, u_init=(0.2, 0.0)).step(44.0, 45.0, fault="timeout")
    assert out.u == (0.2, 0.0) and c.calls and out.fallback == Fallback.BUDGET_OVERRUN
    assert out.events == ["budget_overrun: injected solver timeout (fault), previous input kept"]
    # a failure of a controller without a solver: no call
    c = Scripted([(0.9, 0.0)])
    out = ControllerTick(c, u_init=(0.2, 0.0)).step(44.0, 45.0, fault="failure")
    assert out.u == (0.2, 0.0) and not c.calls and out.fallback == Fallback.CONTROLLER_ERROR
    assert out.events == ["controller_error: RuntimeError: injected solver failure (fault); previous input "
                          "kept"]
    assert out.solve_time == 0.0 and c.applied_inputs == [(0.2, 0.0)]
    # a failure of a controller with a solver: it is called with its hook set, the hook reset afterwards
    s = WithSolverFault([(0.9, 0.0), (0.8, 0.0)])
    tick = ControllerTick(s)
    assert tick.step(44.0, 45.0, fault="failure").u == (0.9, 0.0) and s.solver_fault is False
    tick.step(44.0, 45.0)
    assert s.seen == [True, False]


def test_no_plausible_sensor_skips_the_controller():
    class Recording(MeasuredOutput):
        def step(self, y, u_prev):
            self.seen = (y, tuple(u_prev))
            return super().step(y, u_prev)

    c, est = Scripted([(0.9, 0.0)]), Recording()
    out = ControllerTick(c, est, u_init=(0.4, 0.1)).step(44.0, 45.0, safe=True)
    assert out.u == SAFE_INPUT and not c.calls and out.fallback == Fallback.SAFE_INPUT
    assert out.events == ["monitor: controller skipped, safe input (0, 0)"] and out.solve_time == 0.0
    assert math.isnan(est.seen[0]) and est.seen[1] == (0.4, 0.1)  # the estimator coasts on u_prev
    assert c.applied_inputs == [SAFE_INPUT]


def test_the_mpcs_own_fallback_runs_inside_an_injected_failure():
    mpc = MPC(LIN, horizon=10)
    tick = ControllerTick(mpc)
    first = tick.step(40.0, 45.0)
    assert first.fallback == Fallback.NONE and first.u[0] > 0.9
    first_plan = mpc.last.u_plan.copy()
    out = tick.step(40.0, 45.0, fault="failure")
    assert out.fallback == Fallback.CONTROLLER_ERROR | Fallback.PLAN and mpc.solver_fault is False
    assert "mpc_error: RuntimeError: injected solver failure (fault)" in out.events[0]
    assert out.events == [mpc.event] and mpc.event.endswith("fallback: input 1 of the last successful plan")
    assert out.u == tuple(snap_inputs(first_plan[1])) and out.info["success"] == 0.0  # the plan's next input


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match=r"ControllerTick: budget_s must be positive \(or None\), got 0"):
        ControllerTick(Scripted([]), budget_s=0)
    with pytest.raises(ValueError, match=r"controller returned 1 inputs, expected 2"):
        ControllerTick(Scripted([]), u_init=(0.1,))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"ControllerTick.step: fault must be one of \(None, 'failure', "
                                         r"'timeout'\), got 'crash'"):
        ControllerTick(Scripted([])).step(44.0, 45.0, fault="crash")
