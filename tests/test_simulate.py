"""Multi-rate closed loop: schema, timing, determinism, delays, real-time budget and fallbacks."""

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tcu_lib.events import Fallback
from tcu_lib.loop.modulation import BOUND_TOL, delta_modulate
from tcu_lib.loop.pi import MeasuredOutput, PIController
from tcu_lib.loop.references import Steps
from tcu_lib.loop.simulate import _validate_input, run_closed_loop
from tcu_lib.plant import TCUPlant

REF = Steps((0.0, 120.0), (45.0, 55.0), 300.0)


class Scripted:
    """A test controller (not one of the study's): returns a scripted input sequence, one per call."""

    def __init__(self, inputs, period_s=6, solve_times=None, raise_at=()):
        self.inputs, self.period_s = list(inputs), period_s
        self.solve_times, self.raise_at = solve_times or {}, set(raise_at)
        self.calls, self.applied_inputs, self.event, self.info = [], [], "", {}
        self.fallback = Fallback.NONE

    def reset(self):
        self.calls = []

    def make_estimator(self):
        return MeasuredOutput()

    def step(self, x, r):
        n = len(self.calls)
        self.calls.append((r, float(x[0])))
        self.info = {"solve_time": self.solve_times.get(n, 0.01)}
        if n in self.raise_at:
            raise RuntimeError("solver exploded")
        return self.inputs[n]

    def applied(self, u):
        self.applied_inputs.append(u)


def pi_run(seed, duration=300):
    return run_closed_loop(TCUPlant(seed=seed, T0=45.0), PIController(Kp=0.25, Ki=0.004), REF, duration)


def test_schema_and_timing_convention():
    log = pi_run(0)
    assert list(log.columns[:8]) == ["t", "r", "T_feed", "T_return", "u_heat", "u_cool", "ud_heat", "ud_cool"]
    assert log.columns[-1] == "event"
    np.testing.assert_array_equal(log.t, np.arange(300.0))
    assert log.r.iloc[119] == 45.0 and log.r.iloc[120] == 55.0
    # the digital columns are the delta modulation of the analog columns, eq. (1)
    np.testing.assert_array_equal(delta_modulate(log[["u_heat", "u_cool"]].to_numpy()),
                                  log[["ud_heat", "ud_cool"]].to_numpy())
    # the first row holds the measurement taken at t = 0, before any input acts
    plant = TCUPlant(seed=0, T0=45.0)
    assert log.T_feed.iloc[0] == plant.measurement[0]


def test_same_seed_same_frame_different_seed_differs():
    a, b, c = pi_run(3), pi_run(3), pi_run(4)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert not np.array_equal(a.T_feed.to_numpy(), c.T_feed.to_numpy())


def test_controller_period_and_fixed_delay():
    u = [(0.1 * i, 0.0) for i in range(10)]
    ctrl = Scripted(u, period_s=6)
    log = run_closed_loop(TCUPlant(seed=0), ctrl, REF, 60, delay=2, u_init=(0.0, 0.0))
    assert len(ctrl.calls) == 10  # ticks at 0, 6, ..., 54
    # input of the tick at 6k acts from 6k + 2 to 6k + 7
    for k in range(1, 9):
        assert log.u_heat.iloc[6 * k + 2] == pytest.approx(0.1 * k)
        assert log.u_heat.iloc[6 * k + 1] == pytest.approx(0.1 * (k - 1))
    # the controller saw the measurement of its tick time
    assert [c[1] for c in ctrl.calls] == log.T_feed.iloc[::6].tolist()


def test_measured_delay_rounds_solve_time_up_to_the_tick():
    ctrl = Scripted([(0.5, 0.0), (0.2, 0.0)], period_s=6, solve_times={0: 0.3, 1: 1.2})
    log = run_closed_loop(TCUPlant(seed=0), ctrl, REF, 12, delay="measured")
    assert log.u_heat.iloc[0] == 0.0 and log.u_heat.iloc[1] == 0.5  # 0.3 s -> 1 s
    assert log.u_heat.iloc[7] == 0.5 and log.u_heat.iloc[8] == 0.2  # 1.2 s -> 2 s


def test_budget_overrun_keeps_previous_input_and_is_logged():
    ctrl = Scripted([(0.5, 0.0), (0.9, 0.0), (0.3, 0.0)], solve_times={1: 3.5})
    log = run_closed_loop(TCUPlant(seed=0), ctrl, REF, 18, budget_s=3.0)
    assert log.u_heat.iloc[6:12].eq(0.5).all() and log.u_heat.iloc[12] == 0.3
    assert "budget_overrun: 3.500 s > 3.0 s" in log.event.iloc[6]
    assert ctrl.applied_inputs == [(0.5, 0.0), (0.5, 0.0), (0.3, 0.0)]
    # the tick's time: the controller's own 3.5 s plus the estimator's microseconds
    assert log.solve_time.iloc[6] == pytest.approx(3.5, abs=1e-3) and np.isnan(log.solve_time.iloc[7])
    assert log.fallback.iloc[6] == Fallback.BUDGET_OVERRUN and log.fallback.iloc[[0, 7, 12]].eq(0).all()


@pytest.mark.parametrize(("bad", "match"), [((np.nan, 0.0), "non-finite"), ((1.5, 0.0), "outside"),
                                            ((0.1, 0.1, 0.1), "expected 2")])
def test_bad_controller_output_falls_back(bad, match):
    ctrl = Scripted([(0.4, 0.0), bad, (0.2, 0.1)])
    log = run_closed_loop(TCUPlant(seed=0), ctrl, REF, 18)
    assert log.u_heat.iloc[6:12].eq(0.4).all()
    assert "controller_error: ValueError" in log.event.iloc[6] and match in log.event.iloc[6]
    assert log.u_heat.iloc[12] == 0.2


_EDGES = [0.0, -0.0, 1.0, -BOUND_TOL, 1.0 + BOUND_TOL, -2 * BOUND_TOL, 1.0 + 2 * BOUND_TOL, 5e-324, -5e-324,
          math.nextafter(1.0, 2.0), math.nan, math.inf, -math.inf]


_VALUES = st.one_of(st.sampled_from(_EDGES), st.floats(-0.5, 1.5),
                    st.floats(0.0, 1.0).map(np.float64), st.sampled_from([0, 1, True, False]))


@given(st.tuples(_VALUES, _VALUES))
def test_validate_input_pair_of_floats_as_the_array_route(u):
    """A tuple of two floats (what the PI and the MPC return) skips numpy when the clip is the identity; it
    must give what the numpy route gives a list of the same values: Python floats of the same values, to the
    sign of a zero, or the same error (numpy floats, ints and bools take the numpy route)."""
    def outcome(v):
        try:
            return tuple((type(x), x, math.copysign(1.0, x)) for x in _validate_input(v))
        except ValueError as exc:
            return str(exc)
    assert outcome(u) == outcome(list(u))


def test_controller_exception_does_not_stop_the_loop():
    ctrl = Scripted([(0.4, 0.0), None, (0.2, 0.1)], raise_at={1})
    log = run_closed_loop(TCUPlant(seed=0), ctrl, REF, 18)
    assert len(log) == 18 and "RuntimeError: solver exploded" in log.event.iloc[6]
    assert log.u_heat.iloc[6:12].eq(0.4).all()
    assert log.fallback.iloc[6] == Fallback.CONTROLLER_ERROR


class Reporting(Scripted):
    """A scripted controller that reports a tick number and an event on success only (a raising call leaves
    its record of the previous call in place, as a real controller's would)."""

    def step(self, x, r):
        n = len(self.calls)
        u = super().step(x, r)
        self.info = {"solve_time": 0.01, "tick": float(n)}
        self.event = f"note {n}"
        return u


def test_a_failed_call_logs_no_stale_info_or_event():
    ctrl = Reporting([(0.4, 0.0), None, (0.2, 0.1)], raise_at={1})
    log = run_closed_loop(TCUPlant(seed=0), ctrl, REF, 18)
    assert log.tick.iloc[0] == 0.0 and log.tick.iloc[12] == 2.0 and "note 0" in log.event.iloc[0]
    assert np.isnan(log.tick.iloc[6]) and np.isnan(log.solve_time.iloc[6])  # not tick 0's numbers again
    assert "note" not in log.event.iloc[6] and "controller_error" in log.event.iloc[6]


class Buggy(Scripted):
    """A controller with a programming error in its second call."""

    def step(self, x, r):
        if len(self.calls) == 1:
            self.calls.append((r, float(x[0])))
            return None + 1  # TypeError
        return super().step(x, r)


def test_strict_mode_lets_a_programming_error_through():
    with pytest.raises(TypeError, match="unsupported operand"):
        run_closed_loop(TCUPlant(seed=0), Buggy([(0.4, 0.0)] * 3), REF, 18, strict=True)


def test_without_strict_mode_a_programming_error_is_flagged_not_hidden():
    log = run_closed_loop(TCUPlant(seed=0), Buggy([(0.4, 0.0)] * 3), REF, 18, strict=False)
    assert log.fallback.iloc[6] == Fallback.PROGRAMMING_ERROR
    assert log.event.iloc[6].startswith("programming_error: TypeError")
    assert log.u_heat.iloc[6:12].eq(0.4).all()  # the previous input was kept


class CountingEstimator(MeasuredOutput):
    """The measurement as state, recording the inputs the loop reports as kept."""

    def __init__(self):
        super().__init__()
        self.u_prev = []

    def step(self, y, u_prev=None):
        self.u_prev.append(tuple(u_prev))
        return super().step(y, u_prev)


def test_the_estimator_gets_the_input_the_loop_kept():
    est = CountingEstimator()
    ctrl = Scripted([(0.5, 0.0), (0.9, 0.0), (0.3, 0.0)], solve_times={1: 3.5})
    run_closed_loop(TCUPlant(seed=0), ctrl, REF, 18, budget_s=3.0, estimator=est, u_init=(0.1, 0.0))
    # u_init before the first tick; the tick at 6 s was discarded, so the previous input was kept
    assert est.u_prev == [(0.1, 0.0), (0.5, 0.0), (0.5, 0.0)]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"duration_s": 0}, "duration_s must be a positive integer"),
    ({"delay": 6}, "delay must be one of"),
    ({"delay": "sometimes"}, "delay must be one of"),
    ({"budget_s": -1.0}, "budget_s must be positive"),
    ({"reference": [50.0] * 5}, "reference has 5 values, need 18"),
])
def test_bad_arguments_raise(kwargs, match):
    args = {"plant": TCUPlant(seed=0), "controller": Scripted([(0, 0)] * 3), "reference": REF,
            "duration_s": 18, **kwargs}
    with pytest.raises(ValueError, match=match):
        run_closed_loop(**args)


def test_a_fast_solve_supersedes_a_slower_earlier_one():
    # tick 0 solves in 7.5 s (acts at 8 s), tick 6 in 0.2 s (acts at 7 s): the newer input wins from 7 s on
    # and the stale one is never applied (no budget, so neither is discarded)
    ctrl = Scripted([(0.5, 0.0), (0.2, 0.0), (0.2, 0.0)], solve_times={0: 7.5, 1: 0.2, 2: 0.2})
    log = run_closed_loop(TCUPlant(seed=0), ctrl, REF, 14, delay="measured", budget_s=None)
    assert log.u_heat.tolist() == [0.0] * 7 + [0.2] * 7
