"""Plausibility monitor (tcu_lib.loop.monitor): each check on hand-made readings, reactions, the predictor.

The first tests drive the monitor directly with readings whose answer is known; the last ones run it in the
closed loop on the small models of tests/reference: no false alarm on the study's profile, a stuck logger
and a spike noticed and handled.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from synthetic import reference_models

from tcu_lib.events import Fallback
from tcu_lib.loop.faults import Fault
from tcu_lib.loop.monitor import LinearPredictor, MonitorLimits, PlausibilityMonitor
from tcu_lib.models.linear import LinearModel
from tcu_lib.study import experiments, robustness

LIM = MonitorLimits()
GAINS = {"Kp": 0.4, "Ki": 0.002}


def feed(mon: PlausibilityMonitor, ys, rets=None, u=(0.0, 0.0), t0: int = 0):
    """Step the monitor through readings (return = feed - 2 K unless given); the steps, in order."""
    rets = [y - 2.0 for y in ys] if rets is None else rets
    return [mon.step(t0 + i, y, r, u) for i, (y, r) in enumerate(zip(ys, rets, strict=True))]


def test_noise_within_one_quantization_step_at_full_power_is_stuck():
    """Sensor noise that flickers between two levels 0.1 K apart does not make a reading live: at full
    power the unit moves several kelvin a minute, so this reading is stuck by the definition."""
    ys = [50.0, 50.1, 50.1, 50.0] * 30
    out = feed(PlausibilityMonitor(), ys, u=(1.0, 0.0))
    assert "feed_stuck" in out[LIM.stuck_window_s - 1].alarms


def test_a_moving_reading_at_full_power_is_not_stuck():
    ys = [40.0 + 0.05 * k for k in range(300)]  # 3 K per minute, as at full heat
    out = feed(PlausibilityMonitor(), ys, u=(1.0, 0.0))
    assert all(not s.alarms and s.y == y and not s.safe for s, y in zip(out, ys, strict=True))
    assert not any(s.events for s in out)


def test_stuck_feed_and_return_at_full_power_give_the_safe_input():
    """Both readings frozen while the heater works: after stuck_window_s (60 s of mean duty >= 0.5) both
    stuck alarms, no plausible sensor, safe input; the alarms clear when the readings move again."""
    mon = PlausibilityMonitor()
    out = feed(mon, [50.0] * 90, u=(1.0, 0.0))
    first = next(i for i, s in enumerate(out) if s.alarms)
    assert first == LIM.stuck_window_s - 1  # the window is full at the 60th reading
    assert out[first].alarms == ("feed_stuck", "return_stuck") and out[first].safe
    assert any("safe input (heater and cooler off)" in e for e in out[first].events)
    after = feed(mon, [50.5], t0=90)[0]  # both move by 0.5 K > one quantization step
    assert after.alarms == () and not after.safe and after.y == 50.5
    assert "monitor: feed_stuck cleared" in after.events and "control resumes" in after.events[-1]


def test_a_reading_that_does_not_move_at_low_duty_is_not_stuck():
    out = feed(PlausibilityMonitor(), [50.0] * 200, u=(0.3, 0.0))  # below stuck_duty: nothing must move
    assert not any(s.alarms for s in out)


def test_stuck_feed_with_a_live_return_reads_the_return_sensor_plus_the_healthy_difference():
    mon = PlausibilityMonitor()
    # 100 s healthy (feed - return = 2 K), then the feed freezes at 50 while both rise at full heat
    ys = [40.0 + 0.1 * k for k in range(100)]
    feed(mon, ys, u=(1.0, 0.0))
    rising = [50.0 + 0.1 * k for k in range(100)]
    out = feed(mon, [50.0] * 100, rets=[r - 2.0 for r in rising], u=(1.0, 0.0), t0=100)
    hit = next(i for i, s in enumerate(out) if "feed_stuck" in s.alarms)
    s = out[hit]
    assert not s.safe and s.y == pytest.approx(rising[hit], abs=1e-9)  # return + the 2 K difference
    assert any("read the return sensor + the healthy feed-return difference +2.00 K" in e for e in s.events)


def test_a_spike_is_a_rate_alarm_bridged_by_the_return_sensor():
    mon = PlausibilityMonitor()
    feed(mon, [50.0 + 0.01 * k for k in range(120)])
    ys = [51.2 + 20.0] * 5 + [51.25 + 0.01 * k for k in range(60)]  # +20 K for 5 s, then healthy again
    rets = [49.2 + 0.01 * k for k in range(65)]
    out = feed(mon, ys, rets=rets, t0=120)
    assert "feed_rate" in out[0].alarms and "gap" in out[0].alarms and not out[0].safe
    assert out[0].y == pytest.approx(rets[0] + 2.0, abs=1e-6)  # the substitute, not the spike
    assert all(s.y < 60 for s in out)  # the controller never sees the spike
    # the rate alarm clears clear_s after the sensors agree again (from t = 125 s on)
    clear = next(i for i, s in enumerate(out) if any("feed_rate cleared" in e for e in s.events))
    assert clear == 5 + LIM.clear_s and out[clear].y == ys[clear]


def test_rate_across_a_dropout_is_judged_over_the_elapsed_time():
    """After 300 s of NaN the reading is 6 K higher: 0.02 K/s, no alarm."""
    mon = PlausibilityMonitor()
    feed(mon, [50.0] * 10)
    feed(mon, [math.nan] * 300, rets=[math.nan] * 300, t0=10)
    s = feed(mon, [56.0], t0=310)[0]
    assert "feed_rate" not in s.alarms and s.y == 56.0


def _model() -> LinearModel:
    return LinearModel(a=0.5, b_h=0.7, b_c=-1.5, Q=np.diag([1e-3, 1e-4]), R=1e-2)


def test_linear_predictor_by_hand():
    """x0 = [40, 40]; with L = 0 the prediction is eq. (4) itself: x1 = [40.7, 40] after full heat, so the
    reading 40 has innovation 0; x2 = [41.4, 40.35]: a reading of 40 has innovation -0.35."""
    m = _model()
    p = LinearPredictor(m.A, m.B, m.C, np.zeros((2, 1)), period_s=6)
    assert math.isnan(p.innovation(40.0, np.zeros(2)))
    assert p.innovation(40.0, np.array([1.0, 0.0])) == pytest.approx(0.0, abs=1e-12)
    assert p.innovation(40.0, np.array([1.0, 0.0])) == pytest.approx(-0.35, abs=1e-12)
    assert math.isnan(p.innovation(math.nan, np.zeros(2)))  # coasts


def test_linear_predictor_with_the_heat_loss_term_is_the_models_step():
    """With the loss term (ell = 0.01 toward 50 degC) and L = 0 the prediction is the model's own step,
    affine term included: from [40, 40] at zero input x^1 rises by ell (50 - 40) = 0.1 K in one period and
    x^2 by a * 0.1 = 0.05 K in the next, so readings of 40 have innovations 0, -0.05, ...; without the term
    they would all be 0. make_monitor passes the model's term on (zero for the paper's eq. 4)."""
    m = LinearModel(a=0.5, b_h=0.7, b_c=-1.5, Q=np.diag([1e-3, 1e-4]), R=1e-2, ell=0.01, T_loss=50.0)
    p = LinearPredictor(m.A, m.B, m.C, np.zeros((2, 1)), period_s=6, c=m.c)
    x = np.array([40.0, 40.0])
    assert math.isnan(p.innovation(40.0, np.zeros(2)))
    for _ in range(3):
        x = m.step(x, np.zeros(2))
        assert p.innovation(40.0, np.zeros(2)) == pytest.approx(40.0 - x[1], abs=1e-12)
    assert x[1] == pytest.approx(40.0 + 0.05 + 0.5 * (0.199 - 0.05), abs=1e-12)  # the model's x^2 after 3
    np.testing.assert_array_equal(experiments.make_monitor(m).predictor.c, m.c)
    np.testing.assert_array_equal(experiments.make_monitor(_model()).predictor.c, np.zeros(2))


def test_model_check_alarms_on_a_reading_that_ignores_the_heater():
    """The reading stays at 40 while the model, driven at full heat, predicts 0.7 K more each period: the
    innovations grow, the CUSUM passes its limit; with the predictor's L = 0 the first alarm is at the k-th
    tick where sum(|e| - drift) > limit."""
    m = _model()
    p = LinearPredictor(m.A, m.B, m.C, np.zeros((2, 1)), period_s=6)
    mon = PlausibilityMonitor(limits=MonitorLimits(stuck_window_s=10_000), predictor=p)  # no stuck check
    out = feed(mon, [40.0 + 0.0001 * k for k in range(600)], rets=[38.0 + 0.0001 * k for k in range(600)],
               u=(1.0, 0.0))
    ticks = [i for i, s in enumerate(out) if "model" in s.alarms]
    assert ticks and ticks[0] % 6 == 0
    # hand recursion of the CUSUM with the same e_k
    x, S, k_alarm = np.array([40.0, 40.0]), 0.0, None
    for k in range(1, 100):
        x = m.A @ x + m.B @ np.array([1.0, 0.0])
        S = max(0.0, S - (40.0 + 0.0001 * 6 * k - x[1]) - LIM.cusum_drift_K)
        if S > LIM.cusum_limit_K:
            k_alarm = k
            break
    assert ticks[0] == 6 * k_alarm
    assert not out[ticks[0]].safe and out[ticks[0]].y == pytest.approx(40.0 + 0.0001 * ticks[0])


def test_peak_cusum_is_the_largest_cusum_since_the_reset():
    """The reading of the test above with a limit it never reaches: peak_cusum is the maximum of the CUSUM
    read after every step, the CUSUM grows (the model climbs 0.7 K per period at full heat), and a reset
    clears it."""
    m = _model()
    p = LinearPredictor(m.A, m.B, m.C, np.zeros((2, 1)), period_s=6)
    mon = PlausibilityMonitor(limits=MonitorLimits(stuck_window_s=10_000, cusum_limit_K=1e9), predictor=p)
    seen = []
    for k in range(120):
        mon.step(k, 40.0, 38.0, (1.0, 0.0))
        seen.append(mon.cusum)
    assert mon.peak_cusum == max(seen) > 10.0 and not mon.alarms
    mon.reset()
    assert mon.peak_cusum == 0.0 and mon.cusum == 0.0


def test_bad_limits():
    with pytest.raises(ValueError, match="MonitorLimits: max_rate_K_s"):
        MonitorLimits(max_rate_K_s=0.0)
    with pytest.raises(ValueError, match="MonitorLimits: stuck_window_s"):
        MonitorLimits(stuck_window_s=0)


# ------------------------------------------------------------------------------------------ in the loop
@pytest.fixture(scope="module")
def models() -> dict:
    return reference_models()


@pytest.fixture(scope="module")
def monitor(models) -> PlausibilityMonitor:
    return experiments.make_monitor(models["deployed"])


@pytest.mark.parametrize("name", experiments.CONTROLLERS)
@pytest.mark.slow
def test_no_false_alarm_on_the_study_profile(models, monitor, name):
    """The whole Table 1 profile (steps of up to 20 K at full power) without a fault: no alarm, and the run
    is the run without the monitor, bit for bit (apart from the alarm column and wall times)."""
    make = experiments.controller_factories(**models, **GAINS)[name]
    profile = experiments.experiment_profile()
    log = experiments.run(make(), profile, 7, monitor=monitor)
    assert (log.alarm == "").all(), log.loc[log.alarm != "", ["t", "alarm", "event"]].head()
    # the model check's margin: the limit is set at twice the largest CUSUM of the study's runs
    assert 0.0 < log.attrs["peak_cusum"] < LIM.cusum_limit_K / 1.5, log.attrs
    bare = experiments.run(make(), profile, 7)
    wall = [c for c in ("solve_time", "ipopt_time") if c in log]
    pd.testing.assert_frame_equal(log.drop(columns=["alarm", *wall]), bare.drop(columns=wall),
                                  check_exact=True)


def _scenario(kind: str):
    profile = robustness.scenario_profile(120, 420)  # 50 degC, a 6 K step at 270 s inside the fault
    end = 125 if kind == "sensor_spike" else 420
    return profile, Fault(kind, 120, end)


@pytest.mark.parametrize("name", experiments.CONTROLLERS)
def test_a_stuck_logger_is_noticed_after_the_step_and_the_heater_goes_off(models, monitor, name):
    """Both sensors freeze at 120 s; the step up at 270 s makes every controller heat hard; within a
    minute and a half of the step both stuck alarms are up, the controller is skipped for the safe input
    (0, 0), flagged; the alarms clear when the readings move again after the fault."""
    profile, fault = _scenario("sensor_stuck")
    ctrl = experiments.controller_factories(**models, **GAINS)[name]()
    log = experiments.run(ctrl, profile, 11, faults=[fault], monitor=monitor)
    safe = log.alarm.str.contains("feed_stuck") & log.alarm.str.contains("return_stuck")
    first = float(log.t[safe].min())
    assert 270 < first <= 360, first
    # the safe input from the next controller tick on (an MPC ticks every 6 s and acts 1 s later), to the
    # fault's end; every second of it flagged
    after = log[(log.t > first + ctrl.period_s + 1) & (log.t < 420)]
    assert (after.u_heat == 0).all() and (after.u_cool == 0).all()
    flagged = log[(log.t >= first) & (log.t < 420)].fallback.to_numpy()
    assert ((flagged & int(Fallback.IMPLAUSIBLE_MEASUREMENT)) != 0).all()
    assert log.event.str.contains("monitor: controller skipped, safe input").any()
    assert (log.alarm[log.t >= 480] == "").all()  # cleared once the readings move again


@pytest.mark.parametrize("name", experiments.CONTROLLERS)
@pytest.mark.slow
def test_a_spike_never_reaches_the_controller(models, monitor, name):
    """+20 K for 5 s: the rate and gap alarms are up at once, the controller reads the return sensor; over
    the following minute its heater input departs from the run without the spike by less than half as much
    as without the monitor (measured: 0.01-0.11 against 0.08-0.51 on average; the linear MPCs react to the
    return sensor's own noise)."""
    profile, fault = _scenario("sensor_spike")
    make = experiments.controller_factories(**models, **GAINS)[name]
    log = experiments.run(make(), profile, 11, faults=[fault], monitor=monitor)
    assert log.alarm[log.t == 120].str.contains("feed_rate").all()
    base = experiments.run(make(), profile, 11)
    w = (log.t >= 120) & (log.t < 180)
    blind = experiments.run(make(), profile, 11, faults=[fault])
    departs = {n: float(np.mean(np.abs(run.u_heat[w] - base.u_heat[w]))) for n, run in (("monitor", log),
                                                                                         ("blind", blind))}
    assert departs["monitor"] < 0.5 * departs["blind"], departs
    flagged = log.fallback[(log.t >= 120) & (log.t < 155)].to_numpy()
    assert ((flagged & int(Fallback.IMPLAUSIBLE_MEASUREMENT)) != 0).all()
