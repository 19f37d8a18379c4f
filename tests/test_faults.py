"""Fault injection: each fault acts as documented, is logged, and the loop runs to the end."""

import numpy as np
import pytest

from tcu_lib.loop.faults import KINDS, Fault, FaultInjector
from tcu_lib.loop.pi import PIController
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.plant import TCUPlant

GAINS = {"Kp": 0.4, "Ki": 0.002}


def pi_loop(faults, r=55.0, duration=600, seed=0, T0=55.0):
    plant = TCUPlant(seed=seed, T0=T0)
    return run_closed_loop(plant, PIController(**GAINS), lambda t: r, duration, faults=faults)


def test_fault_events_are_logged_at_begin_and_end():
    log = pi_loop([Fault("sensor_spike", 100, 103)])
    assert "fault:sensor_spike begins" in log.event.iloc[100]
    assert "fault:sensor_spike ends" in log.event.iloc[103]


def test_sensor_dropout_reads_nan_and_pi_holds_its_output():
    log = pi_loop([Fault("sensor_dropout", 200, 260)])
    assert log.T_feed.iloc[200:260].isna().all() and log.T_feed.iloc[199:200].notna().all()
    assert log.T_feed_true.notna().all()
    # the PI holds its last output while it sees NaN (tcu_lib.pi), and says so
    assert (log.u_heat.iloc[200:260] == log.u_heat.iloc[199]).all()
    assert log.event.iloc[200:260].str.contains("pi:nonfinite_measurement").all()


def test_sensor_stuck_repeats_the_reading_then_recovers():
    log = pi_loop([Fault("sensor_stuck", 100, 150)], r=60.0)
    # frozen for the whole fault while the true temperature keeps moving
    assert log.T_feed.iloc[100:150].nunique() == 1 and log.T_feed_true.iloc[100:150].nunique() > 1
    assert abs(log.T_feed.iloc[-60:].mean() - 60.0) < 0.5  # tracking recovered


def test_sensor_spike_adds_its_value():
    clean = pi_loop([])
    spiked = pi_loop([Fault("sensor_spike", 300, 301, value=20.0)])
    # same seed: identical up to the spike, then the measured value is 20 K higher at t = 300
    np.testing.assert_array_equal(clean.T_feed.iloc[:300], spiked.T_feed.iloc[:300])
    assert spiked.T_feed.iloc[300] == pytest.approx(clean.T_feed.iloc[300] + 20.0)


def test_plant_faults_cooling_water_heater_and_valve():
    log = pi_loop([Fault("cooling_water_step", 0, 600, value=10.0)])
    ref = pi_loop([])
    np.testing.assert_allclose(log.T_cw, ref.T_cw + 10.0, atol=1e-12)
    # half heater power: the same heat pulse raises the temperature about half as much
    p_full, p_half = TCUPlant(seed=0, T0=50.0), TCUPlant(seed=0, T0=50.0)
    inj = FaultInjector([Fault("heater_degraded", 0, 100)])
    inj.configure_plant(p_half, 0)
    for _ in range(60):
        p_full.step(1, 0)
        p_half.step(1, 0)
    rise_full = p_full.energy["heater"]
    rise_half = p_half.energy["heater"]
    assert rise_half == pytest.approx(0.5 * rise_full, rel=1e-12)
    # a stuck valve removes no heat even when commanded open
    plant = TCUPlant(seed=0, T0=70.0)
    FaultInjector([Fault("valve_stuck_closed", 0, 100)]).configure_plant(plant, 0)
    for _ in range(30):
        plant.step(0, 1)
    assert plant.energy["cooler"] == 0.0


def test_solver_faults_keep_the_previous_input_and_are_logged():
    log = pi_loop([Fault("solver_failure", 100, 110), Fault("solver_timeout", 200, 210)])
    assert (log.u_heat.iloc[100:110] == log.u_heat.iloc[99]).all()
    assert log.event.iloc[100:110].str.contains("injected solver failure").all()
    assert log.event.iloc[200:210].str.contains("injected solver timeout").all()
    assert (log.u_heat.iloc[200:210] == log.u_heat.iloc[199]).all()


def test_unreachable_reference_is_applied_and_interlock_holds():
    log = pi_loop([Fault("reference_unreachable", 0, 900, value=150.0)], duration=900)
    assert (log.r == 150.0).all()
    plant_max = TCUPlant().params.T_max
    assert log.T_feed_true.max() < plant_max + 1.0  # the interlock caps the heater


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"kind": "gremlins", "start_s": 0, "end_s": 1}, "unknown kind 'gremlins'"),
    ({"kind": "sensor_spike", "start_s": 5, "end_s": 5}, "0 <= start_s < end_s"),
    ({"kind": "sensor_dropout", "start_s": 0, "end_s": 1, "value": 3.0}, "takes no value"),
    ({"kind": "heater_degraded", "start_s": 0, "end_s": 1, "value": 2.0}, r"power fraction in \[0, 1\]"),
    ({"kind": "sensor_spike", "start_s": 0, "end_s": 1, "value": float("nan")}, "must be finite"),
])
def test_bad_faults_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Fault(**kwargs)


def test_every_kind_has_a_default_or_none():
    for kind, default in KINDS.items():
        assert Fault(kind, 0, 1).value == default


def test_no_faults_acts_as_faults_that_are_not_active():
    """An injector without faults (its short route) does what one whose faults are all inactive at t does:
    the same plant settings (values and types), readings, reference and controller outcome."""
    idle = FaultInjector([Fault(kind, 10**6, 10**6 + 1) for kind in KINDS])
    plants = [TCUPlant(seed=0), TCUPlant(seed=0)]
    settings = []
    for injector, plant in zip((FaultInjector(), idle), plants, strict=True):
        # leftovers of a fault, which both must undo
        plant.T_cw_offset, plant.heater_factor, plant.valve_stuck_closed = 3.0, 0.5, True
        injector.configure_plant(plant, 7)
        settings.append([(type(v), v) for v in (plant.T_cw_offset, plant.heater_factor,
                                                 plant.valve_stuck_closed)])
    assert settings[0] == settings[1]
    for injector in (FaultInjector(), idle):
        assert injector.measurement(7, (50.5, 48.0)) == (50.5, 48.0)
        assert injector.reference(7, 55.0) == 55.0 and injector.solver_outcome(7) is None
        assert injector.transitions(7) == []
