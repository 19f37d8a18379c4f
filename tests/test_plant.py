"""Tests of the simulated TCU (tcu_lib.plant): analytic heat balances, invariants, statistics, contracts."""

from __future__ import annotations

import contextlib
import dataclasses
import math
from unittest import mock

import numpy as np
import pytest
import scipy.integrate
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib.plant import (
    HEATER_ONLY,
    LONG_CIRCUIT,
    OIL,
    VARIANTS,
    WATER,
    TCUParams,
    TCUPlant,
    balances,
    cooler_conductance,
    counterflow_effectiveness,
    describe,
    full_power_rates,
    heat_capacity_total,
    hose_delay,
    loop_transit_time,
    steady_duty,
    steady_state_temperature,
)

TEMPS = ("T_feed_true", "T_return_true", "T_heater", "T_element", "T_cooler")


def run(plant: TCUPlant, inputs) -> tuple[np.ndarray, list[dict[str, float]]]:
    """Step the plant through the (ud_heat, ud_cool) pairs; return measurements (incl. t=0) and truths."""
    ys, truths = [plant.measurement], [plant.truth]
    for uh, uc in inputs:
        ys.append(plant.step(uh, uc))
        truths.append(plant.truth)
    return np.array(ys), truths


def balance_residual(e: dict[str, float]) -> tuple[float, float]:
    """(heater + pump - cooler - losses - stored, gross energy throughput) [J]."""
    resid = e["heater"] + e["pump"] - e["cooler"] - e["losses"] - e["stored"]
    return resid, e["heater"] + e["pump"] + abs(e["cooler"]) + abs(e["losses"])


# ---- steady state: integrator vs analytic heat balance ----------------------------------------------------

def closed_form_water(p: TCUParams, u_h: float, u_c: float) -> float:
    """Steady T_feed for constant water properties, solved by hand (a third route).

    With theta = T - T_amb, every hose cell obeys theta_i = theta_{i-1} C_f / (C_f + UA_i), so
    theta_ret = alpha theta_h; the cooler gives theta_c = theta_ret - (u_c K / C_f)(theta_ret - theta_cw), and
    the tank balance C_f (theta_c - theta_h) + P + P_pump - UA_unit theta_h = 0 then yields
    theta_h = (P + P_pump + u_c K theta_cw) / (C_f + UA_unit - (C_f - u_c K) alpha).
    """
    C_f = p.rho_f * p.q * 1e-3 / 60.0 * p.c_f0
    K = cooler_conductance(p, C_f, p.q_cw)
    alpha = 1.0
    for L in (p.L_feed, p.L_return):
        alpha *= (C_f / (C_f + p.UA_hose * L / p.hose_cells)) ** p.hose_cells
    theta_cw = p.T_cw - p.T_amb
    theta = (u_h * p.P_h + p.P_pump + u_c * K * theta_cw) / (C_f + p.UA_unit - (C_f - u_c * K) * alpha)
    return p.T_amb + theta


@pytest.mark.parametrize("u", [(0, 0), (0, 1), (1, 1)], ids=["off-off", "cool", "heat+cool"])
def test_steady_state_helper_matches_closed_form(u):
    # Two algebraic routes (loop marching + root finding vs hand-solved linear balance): round-off only.
    p = WATER.deterministic()
    assert steady_state_temperature(p, *u)["T_feed_true"] == pytest.approx(closed_form_water(p, *u), abs=1e-9)


@pytest.mark.parametrize(
    ("u", "hours"),
    [((0, 0), 8.0), ((0, 1), 1.0), ((1, 1), 1.0)],
    ids=["off-off", "cool", "heat+cool"],
)
def test_plant_settles_to_analytic_steady_state(u, hours):
    p = WATER.deterministic()
    ss = steady_state_temperature(p, *u)
    # Start uniform at the steady feed temperature: the remaining mismatch is the non-uniformity (<~1 K in
    # the element, <0.2 K elsewhere), which decays at the slowest rate of the loop. With the valve closed that
    # is UA_tot / C_tot = 18 W/K / 75 kJ/K (tau ~ 70 min), so 8 h leave < 1 K * exp(-6.9) ~ 1e-3 K of a
    # heat-content error that spreads over all nodes (< 1e-4 K at each); with the valve open tau ~ 2 min and
    # only round-off remains. In steady state the trapezoidal cooling term is exact, so tolerances are tight.
    plant = TCUPlant(p, T0=ss["T_feed_true"])
    n = int(hours * 3600)
    for _ in range(n):
        plant.step(*u)
    tol = 2e-4 if u == (0, 0) else 1e-8
    for key in TEMPS:
        assert plant.truth[key] == pytest.approx(ss[key], abs=tol), key
    # power balance of the steady state itself: heater + pump = cooler + losses
    assert ss["P_heat"] + ss["P_pump"] == pytest.approx(ss["Q_cool"] + ss["losses"], rel=1e-9)
    if u[1]:
        assert plant.truth["Q_cool"] == pytest.approx(ss["Q_cool"], rel=1e-8)


@pytest.mark.parametrize("u", [(0, 1), (1, 1)], ids=["cool", "heat+cool"])
def test_oil_rk4_settles_to_analytic_steady_state(u):
    # T-dependent density and heat capacity: the marching route solves quadratic node balances, the plant
    # integrates the nonlinear ODE with RK4. From a uniform start at the answer the mismatch is mostly the
    # sheath's missing excess heat, C_w P_h / hA_w = 180 kJ, i.e. 4.5 K of loop heat content; with the valve
    # open it decays with C_tot / (K + UA_tot) ~ 40 kJ/K / 290 W/K ~ 140 s, so 1500 s leave
    # 4.5 K * exp(-10.7) ~ 1e-4 K (measured 2e-5 K); RK4 at h = 0.1 s adds < 1e-8 K. Tolerance 5e-4 K.
    p = OIL.deterministic()
    ss = steady_state_temperature(p, *u)
    plant = TCUPlant(p, T0=ss["T_feed_true"])
    assert plant.method == "rk4"
    for _ in range(1500):
        plant.step(*u)
    for key in TEMPS:
        assert plant.truth[key] == pytest.approx(ss[key], abs=5e-4), key


def test_exact_route_agrees_with_rk4():
    # Independent integrators of the same water model under the same random binary inputs. The exact route
    # is exact for the linear part and second order (trapezoid, exact valve mean) in the cooling coupling
    # over h = 0.1 s; RK4 has an O(h^4) error; both are far below 1 mK (measured ~1e-5 K over an hour).
    p = WATER.deterministic()
    inputs = np.random.default_rng(5).integers(0, 2, size=(600, 2))
    a, b = TCUPlant(p, method="exact"), TCUPlant(p, method="rk4")
    ya, ta = run(a, inputs)
    yb, tb = run(b, inputs)
    assert np.max(np.abs(ya - yb)) < 1e-3
    for key in TEMPS:
        assert max(abs(x[key] - y[key]) for x, y in zip(ta, tb, strict=True)) < 1e-3, key
    # the cooling energy agrees to the same relative order
    assert a.energy["cooler"] == pytest.approx(b.energy["cooler"], rel=1e-5)


def test_integrators_converge_at_their_design_order():
    # Heater only (valve closed, so no cooling term): the exact route is exact for any h, so the RK4 error
    # must fall by 2^4 = 16 when h is halved (measured 16.1). With cooling, the exact route treats the
    # cooling power as a per-substep input (trapezoid): second order, error ratio 4 (measured 4.0) against
    # an RK4 reference at h = 0.05 s whose own error (~1e-9 K) is negligible.
    inputs = np.random.default_rng(0).integers(0, 2, size=(120, 2))
    heat_only = np.column_stack([inputs[:, 0], np.zeros(120, dtype=int)])

    def y(h, method, u):
        return run(TCUPlant(dataclasses.replace(WATER.deterministic(), h=h), method=method), u)[0]

    err_rk4 = [np.abs(y(h, "rk4", heat_only) - y(h, "exact", heat_only)).max() for h in (0.2, 0.1)]
    assert 12.0 < err_rk4[0] / err_rk4[1] < 20.0
    ref = y(0.05, "rk4", inputs)
    err_exact = [np.abs(y(h, "exact", inputs) - ref).max() for h in (0.2, 0.1)]
    assert 3.5 < err_exact[0] / err_exact[1] < 4.5
    assert err_exact[1] < 1e-4          # default h = 0.1 s: ~2e-5 K over 2 min of random switching


# ---- energy balance ---------------------------------------------------------------------------------------

@settings(max_examples=10, deadline=None)
@given(
    inputs=st.lists(st.tuples(st.integers(0, 1), st.integers(0, 1)), min_size=1, max_size=400),
    variant=st.sampled_from(["water", "long_circuit"]),
    seed=st.integers(0, 2**31),
)
def test_energy_balance_exact_route(inputs, variant, seed):
    # Losses and cooling are integrated along the trajectory (augmented matrix exponential), the stored
    # energy comes from the state: the continuous model conserves energy exactly and the exact
    # discretization keeps that up to round-off of expm (~1e-13 relative per sample), so 1e-9 of the
    # gross throughput is a generous bound. Noise and drift are on: they must not break the balance.
    plant = TCUPlant(VARIANTS[variant], seed=seed)
    run(plant, inputs)
    resid, gross = balance_residual(plant.energy)
    assert abs(resid) <= 1e-9 * gross + 1e-6


@settings(max_examples=3, deadline=None)
@given(inputs=st.lists(st.tuples(st.integers(0, 1), st.integers(0, 1)), min_size=1, max_size=150))
def test_energy_balance_oil_rk4(inputs):
    # RK4 integrates the T-dependent (cubic) heat content only to O(h^5) per step, not exactly; measured
    # ~2e-10 of the throughput over 20 min, so 1e-8 relative leaves a margin and still catches any
    # missing or double-counted term (those are >= 1e-4 relative).
    plant = TCUPlant(OIL, seed=3)
    run(plant, inputs)
    resid, gross = balance_residual(plant.energy)
    assert abs(resid) <= 1e-8 * gross


def test_energy_terms_have_the_right_sign_and_size():
    # 100 s of full heat: heater energy is exactly sum(P dt); pump energy is P_pump t.
    p = WATER.deterministic()
    plant = TCUPlant(p)
    run(plant, [(1, 0)] * 100)
    e = plant.energy
    assert e["heater"] == pytest.approx(100 * p.P_h, rel=1e-12)
    assert e["pump"] == pytest.approx(100 * p.P_pump, rel=1e-12)
    assert e["cooler"] == 0.0
    assert e["losses"] > 0.0


# ---- rates, nonlinearity of cooling, delays -------------------------------------------------------------

def test_full_heat_ramp_matches_analytic_rate():
    # In a sustained ramp all nodes rise at the heat-content rate (P_h + P_pump - losses) / C_tot; losses
    # are linear in T, so the mean slope between 45 and 65 degC equals the rate at 55 degC. Remaining
    # differences: the slowly changing node offsets (measured 0.13 %), hence a 1 % tolerance.
    p = WATER.deterministic()
    plant = TCUPlant(p, T0=30.0)
    _, truths = run(plant, [(1, 0)] * 600)
    T = np.array([tr["T_feed_true"] for tr in truths])
    t45, t65 = np.interp([45.0, 65.0], T, np.arange(len(T)))   # T is monotone here
    slope = 20.0 / (t65 - t45) * 60.0
    assert slope == pytest.approx(full_power_rates(p, 55.0)["heat"], rel=0.01)


def test_cooling_power_rises_with_fluid_temperature():
    p = WATER.deterministic()
    C_f = p.rho_f * p.q * 1e-3 / 60.0 * p.c_f0
    K = cooler_conductance(p, C_f, p.q_cw)
    Q = {}
    for T0 in (40.0, 60.0, 80.0):
        plant = TCUPlant(p, T0=T0)
        _, truths = run(plant, [(0, 1)] * 10)
        # analytic power in the 10th second: valve mean over [9, 10] s from s(0) = 0, return temperature
        # (still ~T0: the cooled fluid needs ~14 s to get back) averaged over the second
        s_bar = 1.0 - p.tau_v * (math.exp(-9.0 / p.tau_v) - math.exp(-10.0 / p.tau_v))
        T_ret = 0.5 * (truths[-2]["T_return_true"] + truths[-1]["T_return_true"])
        # tolerance: trapezoid in T_ret (curvature over 1 s << 1 mK) -> 1e-4 relative
        assert truths[-1]["Q_cool"] == pytest.approx(s_bar * K * (T_ret - p.T_cw), rel=1e-4)
        Q[T0] = truths[-1]["Q_cool"]
    # cooling power is proportional to (T - T_cw): 80 degC cools (80-15)/(40-15) = 2.6 x harder than 40
    assert Q[80.0] / Q[40.0] == pytest.approx(65.0 / 25.0, rel=0.01)
    rates = {T: full_power_rates(p, T) for T in (40.0, 60.0, 80.0)}
    assert rates[80.0]["cool"] < 2.0 * rates[40.0]["cool"] < 0.0          # strongly T-dependent
    assert abs(rates[80.0]["heat"] / rates[40.0]["heat"] - 1.0) < 0.1       # heating barely depends on T


def test_transport_delay_equals_hose_transit_time():
    # Moment identity: T_return is the hose's response to T_feed (both sensors have the same lag), and the
    # centroid of a convolution is the sum of the centroids, so centroid(dT_ret) - centroid(dT_feed) is the
    # mean hose transit time C_hose / C_f exactly for a lossless loop; the derivatives decay to 0 within
    # 800 s as the loop mixes. Discretization by 1-s differences shifts both centroids alike (measured
    # agreement 2e-10 s); 1e-3 s tolerance.
    p = dataclasses.replace(WATER.deterministic(), UA_hose=0.0, UA_unit=0.0, P_pump=0.0)
    plant = TCUPlant(p, T0=40.0)
    y, _ = run(plant, [(1, 0)] * 5 + [(0, 0)] * 795)
    d = np.diff(y, axis=0)
    t = np.arange(len(d)) + 0.5
    centroid = (t[:, None] * d).sum(axis=0) / d.sum(axis=0)
    assert centroid[1] - centroid[0] == pytest.approx(hose_delay(p), abs=1e-3)

    # With losses and pump heat: the pulse peaks at T_return one hose transit after T_feed (peak of a
    # near-Gaussian 40-cell response: within +-3 s), and about one loop transit after the pulse.
    plant = TCUPlant(WATER.deterministic(), T0=40.0)
    y, _ = run(plant, [(1, 0)] * 5 + [(0, 0)] * 55)
    lag = int(np.argmax(y[:, 1])) - int(np.argmax(y[:, 0]))
    assert abs(lag - hose_delay(WATER)) <= 3.0
    assert 0.7 * loop_transit_time(WATER) <= np.argmax(y[:, 1]) <= 1.3 * loop_transit_time(WATER)
    assert loop_transit_time(LONG_CIRCUIT) > loop_transit_time(WATER) + 15.0


def test_counterflow_effectiveness_against_exchanger_ode():
    # Independent route: integrate the counter-flow exchanger (hot stream along x, cold stream against it)
    # and shoot on the unknown cold outlet temperature (the problem is linear: two shots suffice).
    def eps_ode(NTU: float, C_r: float) -> float:
        C_h, C_c, UA = 1.0, C_r, NTU * C_r   # hot stream is C_max, cold stream C_min

        def f(_x, T):
            q = UA * (T[0] - T[1])
            return [-q / C_h, -q / C_c]

        ends = [scipy.integrate.solve_ivp(f, (0.0, 1.0), [1.0, th], rtol=1e-11, atol=1e-13).y[:, -1]
                for th in (0.0, 1.0)]
        th = -ends[0][1] / (ends[1][1] - ends[0][1])     # cold inlet T_c(1) = 0
        T_h_out = ends[0][0] + th * (ends[1][0] - ends[0][0])
        return C_h * (1.0 - T_h_out) / min(C_h, C_c)

    for NTU, C_r in [(0.5, 0.3), (2.14, 0.253), (3.0, 0.9), (1.0, 1.0)]:
        assert counterflow_effectiveness(NTU, C_r) == pytest.approx(eps_ode(NTU, C_r), rel=1e-7)
    assert counterflow_effectiveness(1.3, 0.0) == pytest.approx(1.0 - math.exp(-1.3), rel=1e-12)


# ---- sensors, noise, disturbances -----------------------------------------------------------------------

def quantized_error_moments(x: np.ndarray, sigma: float, q: float) -> tuple[np.ndarray, ...]:
    """Exact mean, variance and 4th central moment of quant(x + v) - x, v ~ N(0, sigma^2), grid q."""
    m = np.arange(-60, 61)[None, :] + np.round(x / q)[:, None]
    levels = m * q
    prob = (scipy.stats.norm.cdf((levels + q / 2 - x[:, None]) / sigma)
            - scipy.stats.norm.cdf((levels - q / 2 - x[:, None]) / sigma))
    err = levels - x[:, None]
    mean = (prob * err).sum(axis=1)
    var = (prob * (err - mean[:, None]) ** 2).sum(axis=1)
    m4 = (prob * (err - mean[:, None]) ** 4).sum(axis=1)
    return mean, var, m4


@pytest.mark.parametrize("quant", [0.0, 0.1], ids=["no-quantization", "0.1K-grid"])
def test_sensor_noise_statistics(quant):
    # Drift off (so the truth is constant in steady state), noise, bias and quantization on. The reading
    # before noise is x = T_sensor + bias; e = y - x are then iid with known moments.
    p = dataclasses.replace(WATER, T_cw_sigma=0.0, q_cw_sigma=0.0, T_amb_sigma=0.0, mains_sigma=0.0,
                            quant=quant)
    T_ss = steady_state_temperature(p, 1, 1)["T_feed_true"]
    plant = TCUPlant(p, seed=11, T0=T_ss)
    run(plant, [(1, 1)] * 1200)                   # settle (tau ~ 2 min)
    y, truths = run(plant, [(1, 1)] * 4000)
    y = y[1:]
    truths = truths[1:]
    n = len(y)
    for i, side in enumerate(("feed", "return")):
        x = np.array([tr[f"T_{side}_sensor"] + tr[f"bias_{side}"] for tr in truths])
        e = y[:, i] - x
        if quant == 0.0:
            mu, var, m4 = np.zeros(n), np.full(n, p.sigma_y**2), np.full(n, 3 * p.sigma_y**4)
        else:
            mu, var, m4 = quantized_error_moments(x, p.sigma_y, quant)
        # sample mean: CLT, 4.5 sigma (two-sided false-alarm rate ~7e-6 per check)
        assert abs(e.mean() - mu.mean()) <= 4.5 * math.sqrt(var.mean() / n)
        # sample variance: its std is sqrt((m4 - var^2) / n) (exact for iid samples, to O(1/n))
        s2 = np.mean((e - mu) ** 2)
        assert abs(s2 - var.mean()) <= 4.5 * math.sqrt(np.mean(m4 - var**2) / n)
        if quant == 0.0:
            # and against the configured sigma directly: chi-square quantiles at 1e-5 / 1 - 1e-5
            chi = n * s2 / p.sigma_y**2
            assert scipy.stats.chi2.ppf(1e-5, n) < chi < scipy.stats.chi2.ppf(1 - 1e-5, n)
        else:
            assert np.allclose(np.round(y[:, i] / quant), y[:, i] / quant, atol=1e-6)   # on the grid


def test_calibration_bias_within_iec_class_a():
    biases = []
    for seed in range(200):
        tr = TCUPlant(WATER, seed=seed).truth
        for side in ("feed", "return"):
            T = tr[f"T_{side}_sensor"]
            b = tr[f"bias_{side}"]
            assert abs(b) <= WATER.bias_a + WATER.bias_b * abs(T)
            biases.append(b)
    # a per-run bias, not a constant: uniform over the band has std (0.15 + 0.002*30)/sqrt(3) ~ 0.1 K
    # (offset and slope parts add in quadrature: ~0.087 K); require at least half of that
    assert np.std(biases) > 0.04


def test_disturbances_are_ou_with_configured_moments():
    # Short correlation times so that 20000 samples hold ~2000 independent ones. For an AR(1) with
    # coefficient phi: n_eff = n (1 - phi) / (1 + phi); tolerances are ~4.5 standard errors.
    tau = 5.0
    p = dataclasses.replace(WATER, T_cw_tau=tau, q_cw_tau=tau, T_amb_tau=tau, mains_tau=tau,
                            mains_sigma=0.02)
    plant = TCUPlant(p, seed=2)
    _, truths = run(plant, [(1, 1)] * 20000)
    truths = truths[1:]
    phi = math.exp(-1.0 / tau)
    n_eff = len(truths) * (1 - phi) / (1 + phi)
    series = {
        "T_cw": (np.array([t["T_cw"] for t in truths]) - p.T_cw, p.T_cw_sigma),
        "q_cw": (np.array([t["q_cw"] for t in truths]) / p.q_cw - 1.0, p.q_cw_sigma),
        "T_amb": (np.array([t["T_amb"] for t in truths]) - p.T_amb, p.T_amb_sigma),
        # P = P_h (1 + dV)^2 (heater on, far below T_max, so never latched)
        "mains": (np.sqrt(np.array([t["P_heat"] for t in truths]) / p.P_h) - 1.0, p.mains_sigma),
    }
    for name, (x, sigma) in series.items():
        assert abs(x.mean()) <= 4.5 * sigma / math.sqrt(n_eff), name
        assert x.std() == pytest.approx(sigma, rel=0.07), name     # rel. s.e. ~1.2 % here
        r1 = np.corrcoef(x[:-1], x[1:])[0, 1]
        assert r1 == pytest.approx(phi, abs=0.02), name            # s.e. sqrt((1 - phi^2) / n) ~ 0.004


def test_deterministic_params_give_ideal_sensors():
    p = WATER.deterministic()
    plant = TCUPlant(p, seed=123)
    for uh, uc in [(1, 0)] * 30 + [(0, 1)] * 30:
        y = plant.step(uh, uc)
        tr = plant.truth
        assert y == (tr["T_feed_sensor"], tr["T_return_sensor"])
        assert (tr["T_cw"], tr["q_cw"], tr["T_amb"]) == (p.T_cw, p.q_cw, p.T_amb)


# ---- reproducibility ------------------------------------------------------------------------------------

def test_same_seed_same_bytes_different_seed_differs():
    inputs = np.random.default_rng(99).integers(0, 2, size=(500, 2))
    ya, ta = run(TCUPlant(WATER, seed=7), inputs)
    yb, tb = run(TCUPlant(WATER, seed=7), inputs)
    yc, _ = run(TCUPlant(WATER, seed=8), inputs)
    assert ya.tobytes() == yb.tobytes()
    assert ta == tb                                    # every hidden truth, bit for bit
    assert not np.array_equal(ya, yc)


# ---- safety interlock -----------------------------------------------------------------------------------

def test_interlock_limits_temperature_and_uses_hysteresis():
    p = WATER
    plant = TCUPlant(p, seed=4, T0=80.0)
    _, truths = run(plant, [(1, 0)] * 1200)            # heater forced on, no cooling
    T_h = np.array([t["T_heater"] for t in truths])
    latch = np.array([t["interlock"] for t in truths])
    P = np.array([t["P_heat"] for t in truths])
    # Overshoot bound: after the last sample with T_h < T_max the tank can still receive one sample of
    # full heater power and the sheath's stored excess heat (at most C_w P / hA_w), even if none of it left
    # with the flow: dT <= (P dt + C_w P / hA_w) / C_tank = 1.9 K at 9 kW (+5 sigma mains). Measured 0.2 K.
    P_max = p.P_h * (1 + 5 * p.mains_sigma) ** 2
    C_tank = p.V_heater * 1e-3 * p.rho_f * p.c_f0 + p.C_heater_metal
    assert T_h.max() <= p.T_max + (P_max * p.dt + p.C_w * P_max / p.hA_w) / C_tank
    assert T_h.max() >= p.T_max                          # it did get there
    # latch rule at every sample: trip at T_max, release only below T_max - T_hyst
    for k in range(1, len(truths)):
        if latch[k - 1] == 0.0:
            assert latch[k] == float(T_h[k] >= p.T_max)
        else:
            assert latch[k] == float(T_h[k] >= p.T_max - p.T_hyst)
        if latch[k - 1] == 1.0:
            assert P[k] == 0.0                           # no heat in a latched sample
        else:
            assert P[k] > 0.0
    assert np.sum(np.diff(latch) < 0) >= 1               # released at least once
    assert T_h[latch > 0].min() >= p.T_max - p.T_hyst


# ---- variants, calibration targets, contracts -----------------------------------------------------------

@pytest.mark.parametrize("name", list(VARIANTS))
def test_variants_run_and_stay_finite(name):
    p = VARIANTS[name]
    assert p.name == name
    plant = TCUPlant(p, seed=1)
    inputs = np.random.default_rng(3).integers(0, 2, size=(900, 2))
    y, truths = run(plant, inputs)
    assert np.all(np.isfinite(y))
    temps = np.array([[t[k] for k in TEMPS] for t in truths])
    assert np.all(np.isfinite(temps))
    assert temps.min() > p.T_cw - 10.0 and temps.max() < p.T_max + 5.0
    assert all(math.isfinite(v) for v in plant.energy.values())
    assert plant.t == 900.0


def test_water_meets_calibration_targets():
    # Targets of docs/plant.md §5 (inferred from the paper's costs and plots).
    p = WATER
    r = {T: full_power_rates(p, T) for T in (40.0, 60.0, 80.0)}
    assert 6.0 <= r[60.0]["heat"] <= 8.0                                   # ~ +7 K/min
    assert -25.0 <= r[60.0]["cool"] <= -15.0                               # ~ -20 K/min from 60 degC
    assert abs(r[40.0]["cool"]) < 0.6 * abs(r[80.0]["cool"])
    assert 20.0 <= loop_transit_time(p) <= 30.0
    for T in (60.0, 80.0):
        d = steady_duty(p, T)
        assert d["cool"] == 0.0 and 0.01 <= d["heat"] <= 0.10              # a few percent
    d40 = steady_duty(p, 40.0)
    assert d40["heat"] == 0.0 and 0.0 < d40["cool"] < 0.02                 # pump heat needs a little cooling
    assert p.sigma_y == 0.03 and p.quant == 0.1
    assert 70e3 < heat_capacity_total(p, 50.0) < 85e3                      # docs/plant.md §5: 75 kJ/K


def test_steady_duty_reproduces_the_target():
    p = WATER
    for T in (40.0, 60.0, 80.0):
        d = steady_duty(p, T)
        ss = steady_state_temperature(p, d["heat"], d["cool"])
        assert ss["T_feed_true"] == pytest.approx(T, abs=1e-8)


def test_interface_and_T0_override():
    plant = TCUPlant()
    assert plant.params is WATER and plant.dt == 1.0 and plant.t == 0.0 and plant.method == "exact"
    assert isinstance(plant.measurement, tuple) and all(isinstance(v, float) for v in plant.measurement)
    y = plant.step(True, np.int64(0))
    assert y == plant.measurement and plant.t == 1.0
    tr = plant.truth
    for key in ("T_feed_true", "T_return_true", "T_heater", "T_element", "T_cooler", "T_cw", "q_cw", "T_amb",
                "P_heat", "Q_cool", "interlock"):
        assert isinstance(tr[key], float), key
    assert set(plant.energy) == {"heater", "pump", "cooler", "losses", "stored"}
    hot = TCUPlant(WATER.deterministic(), T0=55.0)
    assert all(hot.truth[k] == 55.0 for k in TEMPS)
    assert TCUPlant(OIL).method == "rk4"
    rows = describe(WATER)
    assert len(rows) == len(dataclasses.fields(TCUParams))
    assert all(r["unit"] and r["source"] for r in rows)


@pytest.mark.parametrize(
    ("args", "match"),
    [((0.5, 0), r"ud_heat.*0\.5"), ((0, 2), r"ud_cool.*2"), (("1", 0), r"ud_heat.*'1'"),
     ((float("nan"), 0), r"ud_heat.*nan"), ((1, None), r"ud_cool.*None"), ((-1, 0), r"ud_heat.*-1"),
     ((0, 10**30), r"ud_cool.*1000000000000000000000000000000")],
)
def test_step_rejects_non_binary_inputs(args, match):
    with pytest.raises(ValueError, match=match):
        TCUPlant().step(*args)


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match=r"TCUParams\.q: must be > 0"):
        dataclasses.replace(WATER, q=-1.0)
    with pytest.raises(ValueError, match=r"TCUParams\.hose_cells"):
        dataclasses.replace(WATER, hose_cells=0)
    with pytest.raises(ValueError, match=r"dt/h must be an integer"):
        dataclasses.replace(WATER, h=0.3)
    with pytest.raises(ValueError, match=r"TCUParams\.P_h: expected a finite number"):
        dataclasses.replace(WATER, P_h=float("inf"))
    with pytest.raises(ValueError, match=r"T0 must be a finite"):
        TCUPlant(T0=float("nan"))
    with pytest.raises(ValueError, match=r"seed must be a non-negative integer"):
        TCUPlant(seed=-1)
    with pytest.raises(ValueError, match=r"method='exact' needs constant fluid properties"):
        TCUPlant(OIL, method="exact")
    with pytest.raises(ValueError, match=r"method must be"):
        TCUPlant(method="euler")
    with pytest.raises(ValueError, match=r"params must be a TCUParams"):
        TCUPlant(params={"P_h": 1.0})
    with pytest.raises(ValueError, match=r"heater_on must be in \[0, 1\]"):
        steady_state_temperature(WATER, 2, 0)
    with pytest.raises(ValueError, match=r"NTU >= 0"):
        counterflow_effectiveness(-1.0, 0.5)
    with pytest.raises(ValueError, match=r"below the full-cooling steady state"):
        steady_duty(WATER, 5.0)


# ---- every variant: steady states, duties, cooler effectiveness, short runs ------------------------------

#: Setpoint range of each variant [degC]: the study's 30-80 degC for the water units, 40-140 degC for the oil
#: unit (docs/plant.md §3), and for the heater-only unit from just above its idle temperature (30.3 degC,
#: the lowest it can hold) to 80 degC.
OPERATING = {"water": (30.0, 80.0), "long_circuit": (30.0, 80.0), "oil": (40.0, 140.0),
             "heater_only": (31.0, 80.0)}


@contextlib.contextmanager
def effectiveness_calls():
    """Record ``(NTU, C_r, eps)`` of every call of counterflow_effectiveness while the block runs.

    The cooler conductance (steady-state helpers and both integrators) looks the function up in
    :mod:`tcu_lib.plant.balances` at each call, so patching it there sees every cooler state.
    """
    calls: list[tuple[float, float, float]] = []
    original = balances.counterflow_effectiveness

    def spy(NTU: float, C_r: float) -> float:
        eps = original(NTU, C_r)
        calls.append((NTU, C_r, eps))
        return eps

    with mock.patch.object(balances, "counterflow_effectiveness", spy):
        yield calls


def assert_valid_effectiveness(calls, p: TCUParams) -> None:
    """Every recorded cooler state had NTU >= 0, C_r in [0, 1] and eps in [0, 1]; none without a cooler."""
    if not p.cooler:
        assert calls == []
        return
    a = np.array(calls, dtype=float)
    assert a.shape[0] > 0 and np.all(np.isfinite(a))
    NTU, C_r, eps = a.T
    assert NTU.min() >= 0.0
    assert C_r.min() >= 0.0 and C_r.max() <= 1.0
    assert eps.min() >= 0.0 and eps.max() <= 1.0


def test_operating_ranges_cover_every_variant():
    assert set(OPERATING) == set(VARIANTS)
    for name, (lo, hi) in OPERATING.items():
        p = VARIANTS[name]
        lowest = steady_state_temperature(p, 0, 1 if p.cooler else 0)["T_feed_true"]
        highest = steady_state_temperature(p, 1, 0)["T_feed_true"]
        assert lowest < lo and hi < min(highest, p.T_max), name     # the unit can hold its whole range


@pytest.mark.parametrize("name", list(VARIANTS))
def test_steady_states_on_a_duty_grid(name):
    # Every duty pair of a grid over [0, 1]^2, corners included: heater_on = 1 with the cooler off is the
    # steady state far above T_max (~550 degC) whose bracket search crashed the oil unit: the root finder's
    # trial temperatures went beyond 1443.6 degC, where the oil's density law gives rho < 0, so m_dot,
    # C_min, NTU and C_r turned negative. The power balance of each steady state closes to the root finder's
    # tolerance (1e-12 K on T_c, i.e. ~1e-9 W of 1e4 W); 1e-9 relative.
    p = VARIANTS[name]
    grid = np.linspace(0.0, 1.0, 6)
    T = np.empty((6, 3))
    with effectiveness_calls() as calls:
        for i, u_h in enumerate(grid):
            for j, u_c in enumerate((0.0, 0.5, 1.0)):
                ss = steady_state_temperature(p, float(u_h), u_c)
                assert all(math.isfinite(v) for v in ss.values())
                assert ss["P_heat"] + ss["P_pump"] == pytest.approx(ss["Q_cool"] + ss["losses"], rel=1e-9)
                assert ss["Q_cool"] >= 0.0
                T[i, j] = ss["T_feed_true"]
    assert_valid_effectiveness(calls, p)
    assert np.all(np.diff(T, axis=0) > 0.0)                 # more heat, warmer
    if p.cooler:
        assert np.all(np.diff(T, axis=1) < 0.0)             # more cooling, colder
    else:
        assert np.all(T == T[:, :1])                         # no cooler: u_c changes nothing, bit for bit


def test_oil_steady_state_at_full_heat_stays_in_the_density_range():
    # The reported crash: steady_state_temperature(OIL, 1, 0). The energy bound puts the steady cooler outlet
    # below T_amb + (P_h + P_pump) / UA_tot = 22 + 9400 / 17.85 = 548.6 degC, inside the density law's range.
    ss = steady_state_temperature(OIL, 1, 0)
    UA_tot = OIL.UA_unit + OIL.UA_hose * (OIL.L_feed + OIL.L_return)
    bound = OIL.T_amb + (OIL.P_h + OIL.P_pump) / UA_tot
    assert OIL.T_max < ss["T_cooler"] < bound < OIL.T_rho_ref + 1.0 / OIL.beta_f
    assert ss["Q_cool"] == 0.0 and ss["losses"] == pytest.approx(OIL.P_h + OIL.P_pump, rel=1e-9)
    d = steady_duty(OIL, 100.0)
    assert d["cool"] == 0.0 and 0.0 < d["heat"] < 1.0


@settings(max_examples=40, deadline=None)
@given(name=st.sampled_from(sorted(VARIANTS)), x=st.floats(0.0, 1.0))
def test_steady_duty_round_trip(name, x):
    # steady_duty inverts steady_state_temperature with brentq (xtol 1e-14 on the duty); the feed temperature
    # moves by at most ~P_h / UA_tot = 500 K (heat) or K (T - T_cw) / UA_tot ~ 1000 K (cool) per unit duty,
    # so ~2e-11 K, plus twice the inner solve for T_c (1e-12 K + 1e-14 T). Measured <= 8e-12 K; 1e-9 K.
    p = VARIANTS[name]
    lo, hi = OPERATING[name]
    T = lo + x * (hi - lo)
    with effectiveness_calls() as calls:
        d = steady_duty(p, T)
        ss = steady_state_temperature(p, d["heat"], d["cool"])
    assert_valid_effectiveness(calls, p)
    assert 0.0 <= d["heat"] <= 1.0 and 0.0 <= d["cool"] <= 1.0
    assert d["heat"] == 0.0 or d["cool"] == 0.0              # never both
    assert ss["T_feed_true"] == pytest.approx(T, abs=1e-9)
    if not p.cooler:
        assert d["cool"] == 0.0


@settings(max_examples=200, deadline=None)
@given(NTU=st.floats(0.0, 50.0), C_r=st.floats(0.0, 1.0))
def test_counterflow_effectiveness_is_bounded(NTU, C_r):
    # 0 <= eps <= 1 for any valid input; more precisely the counter-flow effectiveness falls with C_r from
    # 1 - exp(-NTU) (C_r = 0, one stream of infinite capacity) to NTU / (1 + NTU) (C_r = 1). Round-off 1e-12.
    eps = counterflow_effectiveness(NTU, C_r)
    assert 0.0 <= eps <= 1.0
    assert NTU / (1.0 + NTU) - 1e-12 <= eps <= 1.0 - math.exp(-NTU) + 1e-12


SHORT_RUNS = {"heat": (1, 0), "cool": (0, 1), "idle": (0, 0)}


@pytest.mark.parametrize("phase", list(SHORT_RUNS))
@pytest.mark.parametrize("name", list(VARIANTS))
def test_short_runs_stay_finite_and_conserve_energy(name, phase):
    # 300 s from the bottom (heat), top (cool) or middle (idle) of the operating range, noise and drift on.
    # Energy balance as in test_energy_balance_exact_route (exact route: 1e-9 of the gross throughput) and
    # test_energy_balance_oil_rk4 (RK4: 1e-8); every cooler state the run visits gives a valid eps-NTU input.
    p = VARIANTS[name]
    lo, hi = OPERATING[name]
    T0 = {"heat": lo, "cool": hi, "idle": 0.5 * (lo + hi)}[phase]
    with effectiveness_calls() as calls:
        plant = TCUPlant(p, seed=17, T0=T0)
        y, truths = run(plant, [SHORT_RUNS[phase]] * 300)
    assert np.all(np.isfinite(y))
    temps = np.array([[t[k] for k in TEMPS] for t in truths])
    assert np.all(np.isfinite(temps))
    resid, gross = balance_residual(plant.energy)
    if plant.method == "exact":
        assert abs(resid) <= 1e-9 * gross + 1e-6
    else:
        assert abs(resid) <= 1e-8 * gross
    assert_valid_effectiveness(calls, p)
    T_end = truths[-1]["T_feed_true"]
    if phase == "heat":
        assert T_end > T0 + 10.0                              # >= 4 K/min for every variant
    elif phase == "cool":
        assert T_end < T0 - 0.5                               # passive only for heater_only: ~2 K/min
    if not p.cooler:
        assert all(t["Q_cool"] == 0.0 and t["valve"] == 0.0 for t in truths)
        assert plant.energy["cooler"] == 0.0


@pytest.mark.parametrize("method", ["exact", "rk4"])
def test_heater_only_ignores_the_cooling_command(method):
    # No valve, no coil: with the same seed and heater commands, u_cool = 1 (or random) gives the very same
    # bytes as u_cool = 0: measurements, every hidden truth and the energy account.
    u_h = np.random.default_rng(8).integers(0, 2, size=300)
    u_c = np.random.default_rng(9).integers(0, 2, size=300)
    results = []
    for cool in (np.zeros(300, dtype=int), np.ones(300, dtype=int), u_c):
        plant = TCUPlant(HEATER_ONLY, seed=21, T0=50.0, method=method)
        y, truths = run(plant, zip(u_h.tolist(), cool.tolist(), strict=True))
        results.append((y.tobytes(), truths, plant.energy))
    assert results[0] == results[1] == results[2]
    assert all(t["Q_cool"] == 0.0 and t["q_cw"] == 0.0 for t in results[0][1])
    assert cooler_conductance(HEATER_ONLY, 1377.0, 10.0) == 0.0
    rates = full_power_rates(HEATER_ONLY, 60.0)
    assert -2.0 < rates["cool"] < 0.0 < rates["heat"]          # passive cooling only: ~ -1.2 K/min at 60 degC


def test_heater_only_cools_down_passively():
    # Heater off, no cooler: the heat content relaxes to the idle temperature T_amb + P_pump / UA_tot with
    # tau = C_tot / UA_tot (constant water properties, losses linear in T). The feed temperature differs from
    # that mean by the small node offsets (measured <= 0.026 K), so 0.05 K; 80 -> 40.7 degC in 40 min.
    p = HEATER_ONLY.deterministic()
    UA_tot = p.UA_unit + p.UA_hose * (p.L_feed + p.L_return)
    tau = heat_capacity_total(p) / UA_tot
    T_idle = p.T_amb + p.P_pump / UA_tot
    assert T_idle == pytest.approx(steady_state_temperature(p, 0, 0)["T_feed_true"], abs=0.01)
    assert 15 * 60 < tau < 35 * 60                             # cools down in reasonable time
    plant = TCUPlant(p, T0=80.0)
    _, truths = run(plant, [(0, 1)] * 2400)
    for k in (600, 1200, 2400):
        expected = T_idle + (80.0 - T_idle) * math.exp(-k / tau)
        assert truths[k]["T_feed_true"] == pytest.approx(expected, abs=0.05), k
    assert truths[-1]["T_feed_true"] < 41.0


def test_plant_error_paths_of_the_variants():
    with pytest.raises(ValueError, match=r"below the idle steady state 30\.33 degC of 'heater_only', which "
                                         r"has no cooler.*reachable steady feed temperatures: "
                                         r"\[30\.33, 90\.00\] degC"):
        steady_duty(HEATER_ONLY, 25.0)
    with pytest.raises(ValueError, match=r"below the full-cooling steady state 15\.84 degC; reachable steady "
                                         r"feed temperatures: \[15\.84, 90\.00\] degC"):
        steady_duty(WATER, 5.0)
    for bad in (float("nan"), "60", None):
        with pytest.raises(ValueError, match=r"steady_duty: T_feed must be a finite temperature in degC"):
            steady_duty(WATER, bad)
    for bad_C_f in (-1.0, 0.0, float("nan")):
        with pytest.raises(ValueError, match=r"cooler_conductance: C_f .* must be > 0 W/K, got .* "
                                             r"for 'water'"):
            cooler_conductance(WATER, bad_C_f, 10.0)
    with pytest.raises(ValueError, match=r"NTU >= 0 and 0 <= C_r <= 1, got NTU=1\.0, C_r=1\.5"):
        counterflow_effectiveness(1.0, 1.5)
    with pytest.raises(ValueError, match=r"TCUPlant: T0=1500\.0 degC is outside \(-514\.286, 1443\.57\) "
                                         r"degC, where the density and heat capacity laws of 'oil' are "
                                         r"positive"):
        TCUPlant(OIL, T0=1500.0)
    with pytest.raises(ValueError, match=r"TCUParams\.cooler: expected True or False, got 0"):
        dataclasses.replace(WATER, cooler=0)
    # An oil unit with (almost) no losses has no steady state under full heat inside its density range.
    for UA_unit in (0.0, 2.0):
        sealed = dataclasses.replace(OIL, UA_unit=UA_unit, UA_hose=0.0)
        with pytest.raises(ValueError, match=r"no steady state of 'oil' below 1443\.6 degC, where its "
                                             r"density law .* reaches 0 .*UA_tot=" + f"{UA_unit:g} W/K"):
            steady_state_temperature(sealed, 1, 0)
