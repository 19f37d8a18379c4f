"""Tests of the discrete PI controller, eqs. (2)-(3), with anti-windup (tcu_lib.loop.pi)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib.events import Fallback
from tcu_lib.loop.pi import MeasuredOutput, PIController

# Floating-point tolerance for values computed by a handful of additions and products of O(1) numbers:
# a few ulps of 1.0 (2.2e-16 each), so 1e-12 is generous yet fails on any real arithmetic mistake.
TOL = 1e-12


class NaivePI:
    """Eqs. (2)-(3) without anti-windup: the sum always integrates. The reference the anti-windup is judged
    against (written independently of tcu_lib.pi)."""

    def __init__(self, Kp: float, Ki: float) -> None:
        self.Kp, self.Ki, self.S = Kp, Ki, 0.0

    def step(self, y: float, r: float) -> tuple[float, float]:
        e = r - y
        self.S += e
        u = self.Kp * e + self.Ki * self.S
        return float(np.clip(u, 0.0, 1.0)), float(np.clip(-u, 0.0, 1.0))


def first_order_plant(controller, r_of_k, n_steps: int, y0: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """A test plant, explicitly NOT the TCU model: y_{k+1} = y_k + (T_amb - y_k)/tau + g (u_heat - u_cool).

    T_amb = 20 degC, tau = 200 steps, g = 0.4 K/step: full heating settles at T_amb + g*tau = 100 degC, so
    the step to 90 degC used below keeps the heater saturated for about tau*ln(8) = 416 steps.
    Returns the outputs y_1..y_n and the inputs (u_heat, u_cool) of every step.
    """
    T_amb, tau, g = 20.0, 200.0, 0.4
    y = y0
    ys = np.empty(n_steps)
    us = np.empty((n_steps, 2))
    for k in range(n_steps):
        u_heat, u_cool = controller.step(y, r_of_k(k))
        y = y + (T_amb - y) / tau + g * (u_heat - u_cool)
        ys[k], us[k] = y, (u_heat, u_cool)
    return ys, us


# ------------------------------------------------------------------------------------------ eqs. (2)-(3)


def test_hand_computed_steps():
    """Five steps computed by hand with Kp = 0.1 /K, Ki = 0.01 /(K step), r = 50 degC."""
    pi = PIController(Kp=0.1, Ki=0.01)
    # y = 45: e = 5,   S = 5,  u = 0.1*5 + 0.01*5 = 0.55       -> heat 0.55
    # y = 48: e = 2,   S = 7,  u = 0.1*2 + 0.01*7 = 0.27       -> heat 0.27
    # y = 53: e = -3,  S = 4,  u = -0.3 + 0.04 = -0.26         -> cool 0.26
    # y = 70: e = -20, candidate -2 + 0.01*(-16) = -2.16 saturated and e pushes further: S stays 4,
    #         u = -2 + 0.04 = -1.96                               -> cool 1 (saturated)
    # y = 49: e = 1,   S = 5,  u = 0.1 + 0.05 = 0.15           -> heat 0.15
    expected = [
        (45.0, (0.55, 0.0), 5.0, 0.55, ""),
        (48.0, (0.27, 0.0), 7.0, 0.27, ""),
        (53.0, (0.0, 0.26), 4.0, -0.26, ""),
        (70.0, (0.0, 1.0), 4.0, -1.96, "pi:saturated"),
        (49.0, (0.15, 0.0), 5.0, 0.15, ""),
    ]
    for y, u, S, u_pi, event in expected:
        out = pi.step(y, 50.0)
        assert out == pytest.approx(u, abs=TOL)
        assert pi.integral == pytest.approx(S, abs=TOL)
        assert pi.info["pi_integral"] == pytest.approx(S, abs=TOL)
        assert pi.info["u_pi"] == pytest.approx(u_pi, abs=TOL)
        assert pi.event == event


def test_matches_eq2_cumulative_sum_when_unsaturated():
    """Independent route: with small errors the output never saturates, so the controller must equal the
    vectorised eq. (2), u_k = Kp e_k + Ki cumsum(e)_k, split by eq. (3)."""
    rng = np.random.default_rng(0)
    Kp, Ki = 0.05, 0.002
    e = rng.uniform(-2.0, 2.0, 500)  # |u| <= 0.05*2 + 0.002*sum|e| stays < 1 (checked below)
    u_pi = Kp * e + Ki * np.cumsum(e)
    assert np.abs(u_pi).max() < 1.0
    pi = PIController(Kp, Ki)
    y = 40.0 - e  # r = 40, so e = r - y
    out = np.array([pi.step(yk, 40.0) for yk in y])
    # 1e-12: the controller sums the same 500 terms in the same order, up to the rounding of r - y
    np.testing.assert_allclose(out[:, 0], np.clip(u_pi, 0, 1), atol=1e-12)
    np.testing.assert_allclose(out[:, 1], np.clip(-u_pi, 0, 1), atol=1e-12)


def test_split_range_bounds():
    """Eq. (3): u_pi >= 1 -> full heat, <= -1 -> full cool, 0 -> both off."""
    pi = PIController(Kp=1.0, Ki=0.0)
    assert pi.step(20.0, 30.0) == (1.0, 0.0)  # u_pi = 10
    assert pi.step(30.0, 20.0) == (0.0, 1.0)  # u_pi = -10
    assert pi.step(20.0, 20.0) == (0.0, 0.0)  # u_pi = 0
    assert pi.step(20.0, 20.5) == (0.5, 0.0)
    assert pi.step(20.25, 20.0) == (0.0, 0.25)


@pytest.mark.parametrize(("y", "u", "S", "u_pi"),
                         [(49.0, (1.0, 0.0), 1.0, 1.0), (51.0, (0.0, 1.0), -1.0, -1.0)])
def test_output_exactly_at_the_bound_is_not_saturated(y, u, S, u_pi):
    """Kp = Ki = 0.5, e = +-1 K: the candidate 0.5*e + 0.5*(0 + e) = +-1 exactly (binary fractions, no
    rounding). |u| <= 1 is inside the actuator range: the error is integrated, the output is full heat (full
    cool) and the event is not "pi:saturated" (saturation means strictly outside [-1, 1])."""
    pi = PIController(Kp=0.5, Ki=0.5)
    assert pi.step(y, 50.0) == u
    assert pi.integral == S
    assert pi.info == {"pi_integral": S, "u_pi": u_pi}
    assert pi.event == ""


# ------------------------------------------------------------------------------------------ anti-windup


def test_integral_frozen_while_saturated():
    """An unreachable reference keeps the heater saturated: the sum must not move at all."""
    pi = PIController(Kp=0.1, Ki=0.01)
    for _ in range(1000):
        assert pi.step(20.0, 100.0) == (1.0, 0.0)  # e = 80: u = 8 + 0.01*S
        assert pi.event == "pi:saturated"
    assert pi.integral == 0.0  # exact: nothing was ever added


def test_naive_pi_winds_up_in_the_same_situation():
    """The same saturated phase without anti-windup accumulates 1000 * 80 K step (shows the test above can
    fail: the frozen value is a property of the rule, not of the scenario)."""
    naive = NaivePI(0.1, 0.01)
    for _ in range(1000):
        naive.step(20.0, 100.0)
    assert naive.S == pytest.approx(80_000.0, rel=TOL)


def test_unwinds_when_error_reverses_under_saturation():
    """Clamping rule, second clause: saturated by the integral, a negative error is still integrated."""
    pi = PIController(Kp=0.1, Ki=0.01)
    pi.integral = 200.0  # Ki*S = 2: saturated heating
    out = pi.step(51.0, 50.0)  # e = -1: candidate -0.1 + 0.01*199 = 1.89, still saturated, e drives back
    assert out == (1.0, 0.0)
    assert pi.integral == pytest.approx(199.0, abs=TOL)
    assert pi.event == "pi:saturated"


def test_small_error_in_the_direction_of_saturation_is_not_integrated():
    """Clamping rule, first case, with a small error: saturated by the integral (Ki*S = 2), e = +0.1 K still
    pushes further out, so the sum stays frozen however small e is (the large-error tests above cannot tell a
    rule on the sign of e*u from one on its size); the output is Kp e + Ki S_{k-1} = 0.01 + 2 = 2.01."""
    pi = PIController(Kp=0.1, Ki=0.01)
    pi.integral = 200.0
    assert pi.step(49.9, 50.0) == (1.0, 0.0)
    assert pi.integral == 200.0  # exact: nothing was added
    assert pi.info["u_pi"] == pytest.approx(2.01, abs=TOL)
    assert pi.event == "pi:saturated"


def test_recovery_from_saturation_without_overshoot():
    """Step 20 -> 90 degC on the first-order test plant: ~416 steps of saturated heating. The naive PI winds
    up and overshoots by several kelvin; the anti-windup PI must not overshoot (measured: max y - r is
    -6e-14 K, i.e. none)."""
    Kp, Ki, n = 0.1, 0.001, 4000
    r = lambda k: 90.0
    y_aw, _ = first_order_plant(PIController(Kp, Ki), r, n)
    y_naive, _ = first_order_plant(NaivePI(Kp, Ki), r, n)
    overshoot_aw = y_aw.max() - 90.0
    overshoot_naive = y_naive.max() - 90.0
    assert overshoot_naive > 5.0  # the scenario really winds up the naive PI (measured 9.9 K)
    # 1e-3 K: far below a sensor's resolution; a PI that integrated during saturation overshoots by kelvins
    assert overshoot_aw < 1e-3
    # both settle on the reference (integral action); 1e-3 K after 4000 steps (~20 plant time constants)
    assert abs(y_aw[-1] - 90.0) < 1e-3
    assert abs(y_naive[-1] - 90.0) < 1e-3


def test_recovery_after_long_unreachable_reference():
    """1500 steps at an unreachable 150 degC (full heat, plant settles at 100), then r = 60. The naive PI
    keeps heating for hundreds of steps while its sum unwinds; the anti-windup PI cools at once."""
    Kp, Ki, n_sat, n = 0.1, 0.001, 1500, 4000
    r = lambda k: 150.0 if k < n_sat else 60.0
    heat_after = {}
    for name, c in {"aw": PIController(Kp, Ki), "naive": NaivePI(Kp, Ki)}.items():
        _, us = first_order_plant(c, r, n)
        assert np.all(us[:n_sat, 0] == 1.0)  # the first phase really saturates
        heat_after[name] = int(np.argmax(us[n_sat:, 0] < 1.0))  # steps of full heat after the drop
    assert heat_after["aw"] == 0
    assert heat_after["naive"] > 100


# ------------------------------------------------------------------------------------------ robustness


def test_nonfinite_measurement_holds_previous_output():
    pi = PIController(Kp=0.1, Ki=0.01)
    u0 = pi.step(45.0, 50.0)
    S0 = pi.integral
    for bad in (math.nan, math.inf, -math.inf):
        assert pi.step(bad, 50.0) == u0
        assert pi.event == "pi:nonfinite_measurement"
        assert pi.integral == S0
        assert pi.step(45.0, bad) == u0
        assert all(math.isfinite(v) for v in pi.info.values())
    # the loop carries on: the next finite step continues from the same sum (S = 5 + 5, u = 0.5 + 0.1)
    assert pi.step(45.0, 50.0) == pytest.approx((0.6, 0.0), abs=TOL)
    assert pi.event == ""


def test_nonfinite_before_first_step_gives_actuators_off():
    """Nothing to hold yet: both actuators off, and the logged scalars are those of a fresh controller."""
    pi = PIController(Kp=0.1, Ki=0.01)
    assert pi.step(math.nan, 50.0) == (0.0, 0.0)
    assert pi.info == {"pi_integral": 0.0, "u_pi": 0.0}
    assert pi.fallback == Fallback.LOST_MEASUREMENT


@pytest.mark.parametrize(
    ("y", "r", "flags"),
    [
        (math.nan, 50.0, Fallback.LOST_MEASUREMENT),
        (math.inf, 50.0, Fallback.LOST_MEASUREMENT),
        (45.0, math.nan, Fallback.BAD_REFERENCE),
        (45.0, -math.inf, Fallback.BAD_REFERENCE),
        (math.nan, math.inf, Fallback.LOST_MEASUREMENT | Fallback.BAD_REFERENCE),
    ],
)
def test_nonfinite_step_flags_what_was_lost_and_logs_the_held_values(y, r, flags):
    """The fallback code says which input was bad (the measurement, the reference or both: the metrics count
    these codes); ``info`` keeps its two keys and logs the held sum and output (S = 5, u_pi = 0.55 from the
    step before). The next finite step clears the code."""
    pi = PIController(Kp=0.1, Ki=0.01)
    pi.step(45.0, 50.0)
    assert pi.fallback == Fallback.NONE
    pi.step(y, r)
    assert pi.fallback == flags
    assert pi.info == pytest.approx({"pi_integral": 5.0, "u_pi": 0.55}, abs=TOL)
    pi.step(45.0, 50.0)
    assert pi.fallback == Fallback.NONE and pi.event == ""


def test_reset():
    pi = PIController(Kp=0.1, Ki=0.01)
    for _ in range(10):
        pi.step(20.0, 100.0)
    pi.step(45.0, 50.0)
    pi.step(math.nan, 50.0)  # leaves a fallback code and an event behind
    pi.reset()
    assert pi.integral == 0.0 and pi.event == "" and pi.info == {"pi_integral": 0.0, "u_pi": 0.0}
    assert pi.fallback == Fallback.NONE
    assert pi.step(45.0, 50.0) == pytest.approx((0.55, 0.0), abs=TOL)  # as a fresh controller


def test_a_discarded_output_is_taken_out_of_the_sum():
    """applied(): when the loop keeps another input than the PI's output (a discarded tick), the error of
    that step leaves the sum again; an output that was applied keeps it (Kp = 0.1, Ki = 0.01, e = 5 K)."""
    pi = PIController(Kp=0.1, Ki=0.01)
    assert pi.step(45.0, 50.0) == pytest.approx((0.55, 0.0), abs=TOL)  # S = 5
    pi.applied((0.55, 0.0))  # kept
    assert pi.integral == 5.0
    assert pi.step(45.0, 50.0) == pytest.approx((0.6, 0.0), abs=TOL)  # S = 10
    pi.applied((0.55, 0.0))  # discarded: the loop kept the previous input
    assert pi.integral == 5.0
    assert pi.step(45.0, 50.0) == pytest.approx((0.6, 0.0), abs=TOL)  # continues from S = 5


def test_discarding_a_held_output_leaves_the_sum_alone():
    """A non-finite step adds no error, so when the loop discards the held output there is nothing to take
    out: the sum stays at S = 5 (not the sum before the last finite step, 0); the loop continues from it."""
    pi = PIController(Kp=0.1, Ki=0.01)
    u = pi.step(45.0, 50.0)  # S = 5
    pi.applied(u)
    assert pi.step(math.nan, 50.0) == u  # held
    pi.applied((0.0, 0.0))  # the loop applied something else (e.g. a safe input)
    assert pi.integral == 5.0
    assert pi.step(45.0, 50.0) == pytest.approx((0.6, 0.0), abs=TOL)  # S = 10: u = 0.5 + 0.1


def test_reset_forgets_the_sum_before_the_last_step():
    """After reset() a discarded output restores the fresh sum (0), not the one before the last old step."""
    pi = PIController(Kp=0.1, Ki=0.01)
    pi.step(45.0, 50.0)
    pi.step(45.0, 50.0)  # S = 10, the sum before this step was 5
    pi.reset()
    pi.applied((0.3, 0.0))  # differs from the held output (0, 0) of the fresh controller
    assert pi.integral == 0.0


def test_step_takes_the_measured_output_or_the_state_of_its_estimator():
    """The PI's state is [y] (MeasuredOutput); a float works the same, anything longer is refused."""
    a, b = PIController(Kp=0.1, Ki=0.01), PIController(Kp=0.1, Ki=0.01)
    est = a.make_estimator()
    assert a.step(est.step(45.0, np.zeros(2)), 50.0) == b.step(45.0, 50.0)
    with pytest.raises(ValueError, match=r"x must be the measured y \(one number\)"):
        a.step(np.array([45.0, 46.0]), 50.0)


@pytest.mark.parametrize("x", [45.0, 45, np.float64(45.0), np.array(45.0), [45.0], np.array([45.0]),
                               np.array([[45.0]])])
def test_step_accepts_any_single_number(x):
    """A float, an int, a 0-d or a one-element array (of any shape) are the same measurement y = 45 degC."""
    assert PIController(Kp=0.1, Ki=0.01).step(x, 50.0) == pytest.approx((0.55, 0.0), abs=TOL)


@pytest.mark.parametrize(("x", "shape"), [(np.array([45.0, 46.0]), r"\(2,\)"), ([], r"\(0,\)"),
                                          (np.zeros((1, 2)), r"\(1, 2\)")])
def test_step_refuses_several_numbers_naming_the_shape(x, shape):
    """The message gives the shape that was passed (e.g. a whole state vector of an MPC estimator)."""
    pi = PIController(Kp=0.1, Ki=0.01)
    with pytest.raises(ValueError, match=rf"x must be the measured y \(one number\), got shape {shape}$"):
        pi.step(x, 50.0)
    assert pi.integral == 0.0 and pi.info == {"pi_integral": 0.0, "u_pi": 0.0}  # nothing happened


def test_measured_output_passes_the_measurement_through():
    """MeasuredOutput follows the Estimator protocol: no event ("", not None), no fallback, nothing to log,
    and a lost measurement (NaN) passes through for the PI to handle."""
    est = MeasuredOutput()
    assert est.event == "" and est.fallback == Fallback.NONE and est.info == {}
    np.testing.assert_array_equal(est.step(45.0, np.zeros(2)), [45.0])
    assert np.isnan(est.step(math.nan)).tolist() == [True]
    est.reset()
    assert est.event == "" and est.fallback == Fallback.NONE and est.info == {}


def test_attributes():
    pi = PIController(Kp=0.2, Ki=0.003, dt=1.0)
    assert (pi.Kp, pi.Ki, pi.period_s) == (0.2, 0.003, 1.0)
    assert "Kp=0.2" in repr(pi)
    # the default call period is the paper's Delta t = 1 s (Ki is per step, so the default fixes its meaning)
    assert PIController(Kp=0.2, Ki=0.003).period_s == 1.0
    assert repr(PIController(Kp=0.2, Ki=0.003, dt=0.5)) == "PIController(Kp=0.2, Ki=0.003, dt=0.5)"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"Kp": -0.1, "Ki": 0.01}, "Kp must be a finite number >= 0"),
        ({"Kp": math.nan, "Ki": 0.01}, "Kp must be a finite number >= 0"),
        ({"Kp": "fast", "Ki": 0.01}, "Kp must be a finite number >= 0"),
        ({"Kp": 0.1, "Ki": -1e-3}, "Ki must be a finite number >= 0"),
        ({"Kp": 0.1, "Ki": math.inf}, "Ki must be a finite number >= 0"),
        ({"Kp": 0.1, "Ki": 0.01, "dt": 0.0}, "dt must be a finite period > 0"),
        ({"Kp": 0.1, "Ki": 0.01, "dt": math.nan}, "dt must be a finite period > 0"),
    ],
)
def test_invalid_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PIController(**kwargs)


def test_gains_are_required():
    with pytest.raises(TypeError, match="Kp"):
        PIController()  # type: ignore[call-arg]


# ------------------------------------------------------------------------------------------ properties

temperature = st.one_of(
    st.floats(min_value=-1e4, max_value=1e4, allow_nan=False),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)


@settings(max_examples=300, deadline=None)
@given(
    Kp=st.floats(min_value=0.0, max_value=100.0),
    Ki=st.floats(min_value=0.0, max_value=10.0),
    ry=st.lists(st.tuples(temperature, temperature), min_size=1, max_size=60),
)
def test_outputs_in_bounds_and_never_heat_and_cool(Kp, Ki, ry):
    """For any gains and any measurement sequence (including NaN/inf): u in [0,1]^2, u_heat*u_cool == 0,
    the logged scalars are finite, and the sum never grows while the output is saturated further out."""
    pi = PIController(Kp, Ki)
    for r, y in ry:
        S_before = pi.integral
        u_heat, u_cool = pi.step(y, r)
        assert 0.0 <= u_heat <= 1.0 and 0.0 <= u_cool <= 1.0
        assert u_heat * u_cool == 0.0
        assert all(math.isfinite(v) for v in pi.info.values())
        if pi.event == "pi:saturated":
            # anti-windup: a saturated step never moves the sum in the direction of the saturation
            assert (pi.integral - S_before) * pi.info["u_pi"] <= 0.0


def test_heater_only_pi_never_cools_and_does_not_wind_up_below_zero():
    """Without a cooler eq. (3) projects onto [0, 1]. y = 55 > r = 50: e = -5, the candidate
    0.1 * -5 + 0.01 * -5 = -0.55 is below the lower bound 0 and the error pushes further down, so the sum
    stays 0 (frozen) and the output is (0, 0), flagged as saturated; the same PI with a cooler cools 0.55.
    Back at y = 49 (e = +1) the sum integrates at once: u = 0.1 + 0.01 = 0.11."""
    pi = PIController(Kp=0.1, Ki=0.01, cooler=False)
    assert pi.step(55.0, 50.0) == (0.0, 0.0) and pi.integral == 0.0 and pi.event == "pi:saturated"
    assert PIController(Kp=0.1, Ki=0.01).step(55.0, 50.0) == (0.0, pytest.approx(0.55))
    assert pi.step(49.0, 50.0) == (pytest.approx(0.11), 0.0) and pi.integral == 1.0
    assert repr(pi) == "PIController(Kp=0.1, Ki=0.01, dt=1.0, cooler=False)"
    with pytest.raises(ValueError, match="PIController: cooler must be True or False, got 'no'"):
        PIController(Kp=0.1, Ki=0.01, cooler="no")
