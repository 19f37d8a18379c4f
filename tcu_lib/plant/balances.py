"""Analytic heat balances of the simulated TCU, independent of the integrators.

The cooler's counter-flow effectiveness (B2), the loop layout (fluid nodes, metal, losses), heat capacities
and transit times, full-power rates and the steady states of the deterministic heat balance. The tests
compare these closed-form routes with simulations of :class:`tcu_lib.plant.TCUPlant`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.optimize

from ..checks import is_real
from .params import LITRE, LPM, TCUParams, _c, _fluid_domain, _h, _rho


def counterflow_effectiveness(NTU: float, C_r: float) -> float:
    """Effectiveness of a counter-flow heat exchanger (docs/plant.md §2.2).

    .. math::

        \\varepsilon = \\frac{1 - e^{-NTU(1-C_r)}}{1 - C_r e^{-NTU(1-C_r)}}, \\qquad
        \\varepsilon = \\frac{NTU}{1 + NTU} \\ \\text{for}\\ C_r = 1.

    Parameters
    ----------
    NTU : float
        Number of transfer units, ``UA / C_min`` [-] (>= 0).
    C_r : float
        Capacity-rate ratio ``C_min / C_max`` [-] in [0, 1].

    Returns
    -------
    float
        Effectiveness in [0, 1]: the heat flow over the largest possible one, :math:`C_{min}` times the
        inlet temperature difference. It falls with :math:`C_r` from :math:`1 - e^{-NTU}` to
        :math:`NTU / (1 + NTU)`.

    Raises
    ------
    ValueError
        If ``NTU < 0`` or ``C_r`` is outside [0, 1] (or NaN): a negative capacity rate upstream, see
        :func:`cooler_conductance`.
    """
    if NTU < 0 or not 0.0 <= C_r <= 1.0:
        raise ValueError(f"counterflow_effectiveness: need NTU >= 0 and 0 <= C_r <= 1, got NTU={NTU}, "
                         f"C_r={C_r}")
    if abs(1.0 - C_r) < 1e-9:
        return NTU / (1.0 + NTU)
    e = math.exp(-NTU * (1.0 - C_r))
    return (1.0 - e) / (1.0 - C_r * e)


def cooler_conductance(params: TCUParams, C_f: float, q_cw: float) -> float:
    """Full-open cooler conductance :math:`K = \\varepsilon C_{min}` [W/K], so that
    :math:`\\dot Q_{cool} = s K (T_{ret} - T_{cw})` (docs/plant.md §2.2).

    The two streams of the coil are the circulating fluid, :math:`C_f = \\dot m\\,c(T_c)` with
    :math:`\\dot m = \\rho(T_c)\\,q` [kg/s] (volume flow set at the pump inlet, the cooler outlet), and the
    cooling water, :math:`C_{cw} = \\rho_{cw}\\,q_{cw}\\,c_{cw}` [W/K]. With
    :math:`C_{min} = \\min(C_f, C_{cw})`, :math:`C_{max} = \\max(C_f, C_{cw})` [W/K], the exchanger has
    :math:`NTU = UA_{hx} / C_{min} \\ge 0` and :math:`C_r = C_{min} / C_{max} \\in (0, 1]` [-], the inputs
    :func:`counterflow_effectiveness` needs, as long as both capacity rates are positive. ``C_f`` is
    positive wherever the fluid's density and heat capacity laws are (docs/plant.md §2.6); a non-positive
    ``C_f`` means a property was evaluated outside that range and is an error here, not a number to clip.

    Parameters
    ----------
    params : TCUParams
        A unit without a cooler (``params.cooler`` False) has :math:`K = 0` whatever the other arguments.
    C_f : float
        Capacity rate of the circulating fluid, :math:`\\dot m c` [W/K], > 0.
    q_cw : float
        Cooling-water flow [L/min]; zero or less means no flow, :math:`K = 0`.

    Raises
    ------
    ValueError
        If ``C_f`` is not > 0 (or NaN) for a unit with a cooler.
    """
    if not params.cooler:
        return 0.0
    if not C_f > 0.0:
        raise ValueError(f"cooler_conductance: C_f (capacity rate m_dot c of the circulating fluid) must be "
                         f"> 0 W/K, got {C_f!r} for {params.name!r}")
    C_cw = params.rho_cw * q_cw * LPM * params.c_cw
    if C_cw <= 0.0:
        return 0.0
    C_min, C_max = (C_f, C_cw) if C_f < C_cw else (C_cw, C_f)
    return counterflow_effectiveness(params.UA_hx / C_min, C_min / C_max) * C_min


# ---- loop layout ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Layout:
    """Fluid nodes in loop order: heater tank, feed-hose cells, return-hose cells, cooler (N = 2n + 2).

    Arrays per fluid node: volume ``V`` [m^3], metal capacity ``Cm`` [J/K] (same temperature as the fluid),
    loss conductance ``UA`` [W/K]. ``i_ret`` is the last return-hose cell (the return sensor reads it);
    the feed sensor reads node 0 (the tank outlet); the cooler is the last node.
    """

    N: int
    V: np.ndarray
    Cm: np.ndarray
    UA: np.ndarray
    i_ret: int
    q_si: float


@lru_cache(maxsize=64)
def _layout(p: TCUParams) -> _Layout:
    n = p.hose_cells
    area = math.pi * p.hose_d**2 / 4.0
    V = np.concatenate([[p.V_heater * LITRE], np.full(n, area * p.L_feed / n),
                        np.full(n, area * p.L_return / n), [p.V_cooler * LITRE]])
    Cm = np.concatenate([[p.C_heater_metal], np.full(n, p.C_hose_wall * p.L_feed / n),
                         np.full(n, p.C_hose_wall * p.L_return / n), [p.C_cooler_metal]])
    UA = np.concatenate([[p.UA_unit], np.full(n, p.UA_hose * p.L_feed / n),
                         np.full(n, p.UA_hose * p.L_return / n), [0.0]])
    for a in (V, Cm, UA):
        a.setflags(write=False)
    return _Layout(N=2 * n + 2, V=V, Cm=Cm, UA=UA, i_ret=2 * n, q_si=p.q * LPM)


def heat_capacity_total(params: TCUParams, T: float | None = None) -> float:
    """Total heat capacity of the unit and circuit [J/K] (fluid, metal, hose walls, element) at uniform T."""
    T = params.T0 if T is None else T
    lay = _layout(params)
    return float(params.C_w + np.sum(lay.V * _rho(params, T) * _c(params, T) + lay.Cm))


def hose_delay(params: TCUParams, T: float | None = None) -> float:
    """Thermal transit time feed sensor -> return sensor [s]: hose heat capacity over C_f = m_dot c.

    For n mixing cells in series this is the mean of the impulse response (B3); its standard deviation
    is ``hose_delay / sqrt(2 n)`` for two equal hoses.
    """
    T = params.T0 if T is None else T
    lay = _layout(params)
    C_f = _rho(params, T) * lay.q_si * _c(params, T)
    hose = slice(1, lay.N - 1)
    return float(np.sum(lay.V[hose] * _rho(params, T) * _c(params, T) + lay.Cm[hose]) / C_f)


def loop_transit_time(params: TCUParams, T: float | None = None) -> float:
    """Thermal transit time once around the loop [s]: all fluid-node heat capacity over C_f."""
    T = params.T0 if T is None else T
    lay = _layout(params)
    C_f = _rho(params, T) * lay.q_si * _c(params, T)
    return float(np.sum(lay.V * _rho(params, T) * _c(params, T) + lay.Cm) / C_f)


# ---- analytic helpers (independent of the integrators) --------------------------------------------------

def full_power_rates(params: TCUParams, T: float) -> dict[str, float]:
    """Initial rates of the mean loop temperature [K/min] at uniform temperature T, disturbances at means.

    .. math::

        \\dot{\\bar T}_{heat} = \\frac{P_h + P_{pump} - UA_{tot}(T - T_{amb})}{C_{tot}(T)}, \\qquad
        \\dot{\\bar T}_{cool} = \\frac{P_{pump} - K(T)(T - T_{cw}) - UA_{tot}(T - T_{amb})}{C_{tot}(T)}

    ``heat``: heater on, valve closed; ``cool``: heater off, valve fully open. :math:`\\bar T` is the
    heat-content-weighted mean temperature; in a sustained ramp every node moves at this rate.
    """
    lay = _layout(params)
    C_tot = heat_capacity_total(params, T)
    losses = float(np.sum(lay.UA)) * (T - params.T_amb)
    C_f = _rho(params, T) * lay.q_si * _c(params, T)
    K = cooler_conductance(params, C_f, params.q_cw)
    heat = (params.P_h + params.P_pump - losses) / C_tot
    cool = (params.P_pump - K * (T - params.T_cw) - losses) / C_tot
    return {"heat": 60.0 * heat, "cool": 60.0 * cool}


def _solve_node(p: TCUParams, m_dot: float, h_in: float, UA: float, T_amb: float, src: float) -> float:
    """Steady node balance m_dot (h_in - h(T)) - UA (T - T_amb) + src = 0 for T (a quadratic in T)."""
    a = 0.5 * m_dot * p.c_f1
    b = m_dot * p.c_f0 + UA
    cc = -(m_dot * h_in + UA * T_amb + src)
    if a == 0.0:
        return -cc / b
    # a T^2 + b T + cc = 0, the root on the branch where h is increasing; cancellation-free form
    return -2.0 * cc / (b + math.sqrt(b * b - 4.0 * a * cc))


def steady_state_temperature(params: TCUParams, heater_on: float, cooler_on: float, *,
                             T_amb: float | None = None, T_cw: float | None = None,
                             q_cw: float | None = None) -> dict[str, float]:
    """Steady state of the deterministic heat balance for constant inputs (interlock ignored).

    Marches the algebraic steady balances around the loop for a trial cooler temperature :math:`T_c`
    (tank, then each hose cell, each a quadratic in its temperature) and finds the :math:`T_c` that closes
    the cooler balance with a scalar root finder. This route shares no code with the integrators.

    The trial temperatures stay where the fluid model holds. The bracket of :math:`T_c` is widened
    geometrically from ``max(T_amb, T_cw) + 50`` degC; a widening that would reach the end of the fluid's
    property laws (for :data:`OIL` the density law gives :math:`\\rho \\le 0` above 1443.6 degC, hence
    :math:`\\dot m \\le 0` and a negative :math:`C_{min}` in the cooler) is replaced by the energy bound

    .. math::

        T_c < \\max(T_{amb}, T_{cw}) + \\frac{P + P_{pump}}{UA_{tot}} \\quad \\text{[degC]},

    with :math:`P = ` ``heater_on`` :math:`P_h` [W] and :math:`UA_{tot}` [W/K] all losses to ambient: in a
    steady state above both sink temperatures every node downstream of the tank only loses heat, so the
    cooler outlet is the coldest node, and the losses, at least :math:`UA_{tot} (T_c - T_{amb})`, cannot
    exceed the heat input. The bound's residual is checked to have the right sign before it is used.
    Fluids with constant properties (water) never reach that branch, so their bracket is unchanged.

    Parameters
    ----------
    params : TCUParams
    heater_on, cooler_on : float
        Inputs in [0, 1]; 0/1 (or bool) for the binary unit, a fraction for a duty-averaged input.
    T_amb, T_cw, q_cw : float, optional
        Disturbance values; default to the means in ``params``.

    Returns
    -------
    dict
        ``T_feed_true``, ``T_return_true``, ``T_heater``, ``T_element``, ``T_cooler`` [degC],
        ``P_heat``, ``Q_cool``, ``losses``, ``P_pump`` [W]. Note that ``heater_on=1`` with the cooler off
        gives a temperature far above ``T_max`` that the plant never reaches (its interlock cycles); for a
        T-dependent fluid it extrapolates the property laws far beyond the data behind them.

    Raises
    ------
    ValueError
        If an input is outside [0, 1], or no steady state exists inside the fluid's property range (for
        instance a T-dependent fluid with almost no losses to ambient).
    """
    for nm, v in (("heater_on", heater_on), ("cooler_on", cooler_on)):
        if not (is_real(v) or isinstance(v, bool)) or not 0.0 <= float(v) <= 1.0:
            raise ValueError(f"steady_state_temperature: {nm} must be in [0, 1], got {v!r}")
    p = params
    lay = _layout(p)
    T_amb = p.T_amb if T_amb is None else T_amb
    T_cw = p.T_cw if T_cw is None else T_cw
    q_cw = p.q_cw if q_cw is None else q_cw
    P = float(heater_on) * p.P_h
    u_c = float(cooler_on)

    def march(T_c: float) -> tuple[float, list[float], float, float]:
        m_dot = _rho(p, T_c) * lay.q_si          # pump inlet = cooler outlet
        K = cooler_conductance(p, m_dot * _c(p, T_c), q_cw)
        T = [_solve_node(p, m_dot, _h(p, T_c), lay.UA[0], T_amb, P + p.P_pump)]   # heater tank
        for i in range(1, lay.N - 1):                                              # hose cells
            T.append(_solve_node(p, m_dot, _h(p, T[-1]), lay.UA[i], T_amb, 0.0))
        T_ret = T[-1]
        # cooler balance: m_dot (h(T_ret) - h(T_c)) - u_c K (T_ret - T_cw) = 0
        res = m_dot * (_h(p, T_ret) - _h(p, T_c)) - u_c * K * (T_ret - T_cw)
        return res, T, K, m_dot

    T_top = _fluid_domain(p)[1]           # inf for constant properties
    lo = min(T_amb, T_cw) - 1.0
    hi = max(T_amb, T_cw) + 50.0
    for _ in range(60):   # widen the bracket until the residual changes sign
        if hi >= T_top:   # beyond the fluid's property laws: the energy bound brackets the root instead
            UA_tot = float(np.sum(lay.UA))
            bound = max(T_amb, T_cw) + (P + p.P_pump) / UA_tot if UA_tot > 0.0 else math.inf
            if not bound < T_top or march(bound)[0] >= 0.0:
                raise ValueError(f"steady_state_temperature: no steady state of {p.name!r} below {T_top:.1f} "
                                 f"degC, where its density law rho_f (1 - beta_f (T - T_rho_ref)) reaches 0 "
                                 f"(heater_on={heater_on!r}, cooler_on={cooler_on!r}, losses to ambient "
                                 f"UA_tot={UA_tot:g} W/K)")
            hi = bound
            break
        if march(hi)[0] < 0.0:
            break
        hi = hi + 2.0 * (hi - lo)
    else:  # pragma: no cover - only for absurd parameter sets
        raise ValueError("steady_state_temperature: no steady state found (check the parameters)")
    T_c = scipy.optimize.brentq(lambda T: march(T)[0], lo, hi, xtol=1e-12, rtol=1e-14, maxiter=200)
    _, T, K, m_dot = march(T_c)
    T_nodes = np.array(T + [T_c])
    out = {
        "T_feed_true": T[0], "T_return_true": T[-1], "T_heater": T[0],
        "T_element": T[0] + P / p.hA_w, "T_cooler": T_c,
        "P_heat": P, "Q_cool": u_c * K * (T[-1] - T_cw), "P_pump": p.P_pump,
        "losses": np.sum(lay.UA * (T_nodes - T_amb)),
    }
    return {k: float(v) for k, v in out.items()}


def steady_duty(params: TCUParams, T_feed: float) -> dict[str, float]:
    """Heater or cooler duty (time fraction) that holds a steady feed temperature, disturbances at means.

    Solves :func:`steady_state_temperature` for the duty with a root finder. Exactly one of the two duties
    is non-zero: where pump heat exceeds the losses (low temperatures) the unit must cool to hold T_feed.
    A duty above 1 means the setpoint cannot be held.

    Parameters
    ----------
    params : TCUParams
    T_feed : float
        Feed temperature to hold [degC].

    Returns
    -------
    dict
        ``heat`` and ``cool``, time fractions in [0, 1] (``heat`` is ``inf`` above the full-heat steady
        state).

    Raises
    ------
    ValueError
        If ``T_feed`` is not a finite number, or lies below the lowest temperature the unit can hold: the
        full-cooling steady state, or, for a unit without a cooler (``params.cooler`` False), the idle
        steady state (heater off, held above ambient by the pump heat). The message names the reachable
        range, from that temperature up to the full-heat steady state or ``T_max``, whichever is lower.
    """
    if not is_real(T_feed) or not math.isfinite(T_feed):
        raise ValueError(f"steady_duty: T_feed must be a finite temperature in degC, got {T_feed!r}")

    def T_of(u_h: float, u_c: float) -> float:
        return steady_state_temperature(params, u_h, u_c)["T_feed_true"]

    def reachable(T_low: float) -> str:
        return f"[{T_low:.2f}, {min(T_of(1.0, 0.0), params.T_max):.2f}] degC"

    T_idle = T_of(0.0, 0.0)
    if T_feed >= T_idle:
        # heater power is linear in the duty and the balance is monotone: bracket [0, big]
        f = lambda d: steady_state_temperature(params, min(d, 1.0), 0.0)["T_feed_true"] - T_feed
        if f(1.0) >= 0.0:
            return {"heat": scipy.optimize.brentq(f, 0.0, 1.0, xtol=1e-14), "cool": 0.0}
        return {"heat": math.inf, "cool": 0.0}
    if not params.cooler:
        raise ValueError(f"steady_duty: T_feed={T_feed} degC is below the idle steady state "
                         f"{T_idle:.2f} degC of {params.name!r}, which has no cooler and can only heat; "
                         f"reachable steady feed temperatures: {reachable(T_idle)}")
    T_cold = T_of(0.0, 1.0)
    if T_feed < T_cold:
        raise ValueError(f"steady_duty: T_feed={T_feed} degC is below the full-cooling steady state "
                         f"{T_cold:.2f} degC; reachable steady feed temperatures: {reachable(T_cold)}")
    g = lambda d: T_of(0.0, d) - T_feed
    return {"heat": 0.0, "cool": scipy.optimize.brentq(g, 0.0, 1.0, xtol=1e-14)}
