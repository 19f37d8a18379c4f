r"""Physics-based simulator of a temperature control unit (TCU) with its external circuit.

The simulated unit stands in for the real TCU of the paper (Section II): two binary actuators, a heater
``ud_heat`` and a cooling-water valve ``ud_cool``, each held for :math:`\Delta t = 1` s, and two measured
temperatures, :math:`T^{feed}` and :math:`T^{return}`. The physics follows the proposal of
``background.md`` section 2; the tags (B1)-(B7) below refer to its items 2.2.1-2.2.7.

Loop topology (the fluid circulates in this order; the pump sits between cooler and heater)::

    cooler (coil, valve s) ─► pump ─► heater tank (element T_w) ─► [T_feed sensor] ─► feed hose (n cells)
      ▲                                                                                       │
      └────────── [T_return sensor] ◄── return hose (n cells) ◄── external closed circuit ◄──┘

Model, per fluid node :math:`i` with heat capacity :math:`C_i(T_i)`, mass flow :math:`\dot m` and
sources :math:`S_i` (element and pump heat into the tank, :math:`-\dot Q_{cool}` in the cooler):

.. math::

    C_w \dot T_w &= P_{el}\,\tilde u_h - (hA)_w (T_w - T_h)                             && (B1)\\
    C_i \dot T_i &= \dot m\,[h(T_{i-1}) - h(T_i)] - UA_i (T_i - T_{amb}) + S_i       && (B1, B3)\\
    \dot Q_{cool} &= s\,\varepsilon(NTU, C_r)\,C_{min}\,(T_{ret} - T_{cw}), \quad
        \tau_v \dot s = \tilde u_c - s                                                  && (B2)\\
    \tau_s \dot T_s &= T - T_s, \quad y = \mathrm{quant}(T_s + b(T_s) + v), \quad
        v \sim N(0, \sigma_y^2)                                                         && (B4)

with :math:`h(T)` the fluid's specific enthalpy (for water :math:`h = c\,T`, so the advection term is the
familiar :math:`C_f (T_{i-1} - T_i)`). Cooling-water temperature and flow, ambient temperature and mains
voltage drift as Ornstein-Uhlenbeck processes (B5). A safety thermostat on the heater tank cuts the heater
at ``T_max`` and releases it only below ``T_max - T_hyst`` (B7).

Two integrators, chosen by :class:`TCUPlant` (``method="auto"``):

* ``"exact"`` (fluids with constant properties, i.e. water): with flows, valve state and disturbances held
  over a substep, the model is affine-linear in the temperatures. Its zero-order-hold discretization over the
  substep ``h`` is computed once per parameter set (matrix exponential, cached), and the 10 substeps of one
  second are composed into one matrix product. The cooling power enters as a piecewise-constant input per
  substep (valve opening averaged exactly over the substep, return temperature by the trapezoidal rule).
* ``"rk4"`` (any fluid; required for oil, whose density and heat capacity depend on temperature): classic
  fourth-order Runge-Kutta on the nonlinear model at step ``h``. It also serves as the independent
  baseline for the exact route in tests and in ``benchmarks/bench_plant.py``.

No wall clock is used anywhere; one seeded :class:`numpy.random.Generator` drives every random process.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

__all__ = [
    "TCUParams",
    "TCUPlant",
    "WATER",
    "OIL",
    "LONG_CIRCUIT",
    "VARIANTS",
    "counterflow_effectiveness",
    "cooler_conductance",
    "steady_state_temperature",
    "steady_duty",
    "full_power_rates",
    "hose_delay",
    "loop_transit_time",
    "heat_capacity_total",
    "describe",
]

#: Litres per minute to cubic metres per second.
LPM = 1e-3 / 60.0
#: Litres to cubic metres.
LITRE = 1e-3


# ---- fluid properties (B6) -----------------------------------------------------------------------------

def _rho(p: TCUParams, T: Any) -> Any:
    """Fluid density [kg/m^3] at T [degC]: rho = rho_f (1 - beta_f (T - T_rho_ref))."""
    return p.rho_f * (1.0 - p.beta_f * (T - p.T_rho_ref))


def _c(p: TCUParams, T: Any) -> Any:
    """Fluid specific heat capacity [J/(kg K)] at T [degC]: c = c_f0 + c_f1 T."""
    return p.c_f0 + p.c_f1 * T


def _h(p: TCUParams, T: Any) -> Any:
    """Fluid specific enthalpy [J/kg] relative to 0 degC: h = int_0^T c dT = c_f0 T + c_f1 T^2 / 2."""
    return (p.c_f0 + 0.5 * p.c_f1 * T) * T


def _Hv(p: TCUParams, T: Any) -> Any:
    """Heat content per volume [J/m^3] relative to 0 degC: int_0^T rho(T') c(T') dT' (a cubic in T)."""
    a0 = p.rho_f * (1.0 + p.beta_f * p.T_rho_ref)   # rho(T) = a0 + a1 T
    a1 = -p.rho_f * p.beta_f
    # rho c = a0 c_f0 + (a0 c_f1 + a1 c_f0) T + a1 c_f1 T^2
    return T * (a0 * p.c_f0 + T * ((a0 * p.c_f1 + a1 * p.c_f0) / 2.0 + T * (a1 * p.c_f1 / 3.0)))


def _p(default: Any, unit: str, source: str) -> Any:
    """A dataclass field with its unit and its source (or reason) as metadata (see :func:`describe`)."""
    return field(default=default, metadata={"unit": unit, "source": source})


@dataclass(frozen=True)
class TCUParams:
    """All constants of the simulated TCU; every field carries its unit and source in its metadata.

    The defaults are the water unit :data:`WATER`, grounded in ``background.md`` §1.2 / §2.3. Use
    :func:`dataclasses.replace` for variants, :meth:`deterministic` for analytic work and :func:`describe`
    for a table of the fields with units and sources. Volumes are in litres and flows in L/min because
    that is how datasheets give them; the code converts to SI internally.
    """

    name: str = _p("water", "-", "variant name")

    # --- timing -------------------------------------------------------------------------------------
    dt: float = _p(1.0, "s", "Delta t of the paper, Sec. II: inputs held and outputs sampled every 1 s")
    h: float = _p(0.1, "s", "internal substep; background §2.2 asks for 0.05-0.1 s; dt/h must be an integer")

    # --- circulating fluid: rho(T) = rho_f (1 - beta_f (T - T_rho_ref)), c(T) = c_f0 + c_f1 T ----------
    rho_f: float = _p(988.0, "kg/m^3", "water at 50 degC (IAPWS-95: 988.0); held constant, see c_f1")
    T_rho_ref: float = _p(50.0, "degC", "reference temperature of rho_f")
    beta_f: float = _p(0.0, "1/K", "water: 0, rho*c varies by only 2 % over 30-80 degC: held constant")
    c_f0: float = _p(4181.0, "J/(kg K)", "water at 50 degC (IAPWS-95: 4180.6)")
    c_f1: float = _p(0.0, "J/(kg K^2)", "water: 0 (c_p varies < 0.5 % over 30-80 degC)")
    q: float = _p(40.0, "L/min", "circulation flow; background §2.3 nominal (OPC UA 40082-1 example: 45)")

    # --- heater (B1) --------------------------------------------------------------------------------
    P_h: float = _p(9000.0, "W", "heater power; background §2.3 nominal (OPC UA example 8 kW; 6-24 kW)")
    C_w: float = _p(2000.0, "J/K", "heater sheath thermal mass; background §2.3 (1-5 kJ/K)")
    hA_w: float = _p(400.0, "W/K", "sheath-to-fluid conductance; background §2.3, tau_w = C_w/hA_w = 5 s")
    V_heater: float = _p(6.0, "L", "heater-tank fluid volume; background §2.3 (2-15 L)")
    C_heater_metal: float = _p(4000.0, "J/K", "tank, pump and piping steel lumped with the tank fluid; §2.3")
    P_pump: float = _p(400.0, "W", "pump shaft power dissipated in the fluid; background §2.3 (0.2-1.5 kW)")

    # --- cooler (B2) --------------------------------------------------------------------------------
    V_cooler: float = _p(1.5, "L", "cooler shell fluid volume; background §2.3 (0.5-3 L)")
    C_cooler_metal: float = _p(500.0, "J/K", "copper coil and shell, about 1.3 kg Cu at 385 J/(kg K)")
    UA_hx: float = _p(1500.0, "W/K", "coil conductance; background §2.3 (500-3000 W/K)")
    tau_v: float = _p(2.0, "s", "valve/coil lag: coil water (~0.3 L) flushed at 10 L/min; §2.2: 1-5 s")
    T_cw: float = _p(15.0, "degC", "mean cooling-water temperature, city water/chiller; background §2.2.5")
    q_cw: float = _p(10.0, "L/min", "mean cooling-water flow with the valve open; background §2.3 (5-20)")
    rho_cw: float = _p(999.1, "kg/m^3", "water at 15 degC (IAPWS-95)")
    c_cw: float = _p(4186.0, "J/(kg K)", "water at 15 degC (IAPWS-95: 4185.5)")

    # --- external closed circuit (B3) ---------------------------------------------------------------
    hose_d: float = _p(0.0254, "m", "1 inch hose bore; gives 0.51 L/m")
    L_feed: float = _p(7.9, "m", "feed hose length: 4.0 L, so 8 L in both hoses as in background §2.3")
    L_return: float = _p(7.9, "m", "return hose length (closed circuit: the two hoses are joined)")
    hose_cells: int = _p(20, "-", "mixing cells per hose; background §2.2.3 (10-30); see Notes of TCUPlant")
    C_hose_wall: float = _p(300.0, "J/(K m)", "effective EPDM wall mass: ~1/3 of 0.55 kg/m at 1.7 kJ/(kg K), "
                                              "the depth a thermal wave reaches in ~20 s, plus couplings")
    UA_hose: float = _p(0.75, "W/(K m)", "bare 1 inch rubber hose, outer film ~10 W/(m^2 K); 12 W/K for 16 m")
    UA_unit: float = _p(6.0, "W/K", "insulated TCU cabinet (tank, pump, cooler); total loss 18 W/K, §2.3")
    T_amb: float = _p(22.0, "degC", "mean ambient temperature; background §2.2.5 (20-30 degC)")

    # --- sensors (B4): Pt100 at the heater outlet (feed) and at the return inlet --------------------
    tau_s: float = _p(2.5, "s", "Pt100 lag, E+H TST310 in water: t90 = 5-8 s, tau = t90/2.3; §2.2.4")
    sigma_y: float = _p(0.03, "K", "white measurement noise; background §2.3")
    quant: float = _p(0.1, "K", "reading resolution: TCU displays/interfaces give 0.1 K; 0 disables")
    bias_a: float = _p(0.15, "K", "IEC 60751 class A offset tolerance; per-run bias |b| <= a + b|T|")
    bias_b: float = _p(0.002, "1/K", "IEC 60751 class A slope tolerance")

    # --- disturbances (B5): Ornstein-Uhlenbeck, exact discretization at dt ---------------------------
    T_cw_sigma: float = _p(1.0, "K", "cooling-water temperature drift, stationary std; §2.2.5 (0.5-2 K)")
    T_cw_tau: float = _p(900.0, "s", "its correlation time; §2.2.5 (5-30 min)")
    q_cw_sigma: float = _p(0.10, "-", "relative cooling-water flow drift (supply pressure); §2.2.5 (5-20 %)")
    q_cw_tau: float = _p(300.0, "s", "its correlation time; §2.2.5 (1-10 min)")
    T_amb_sigma: float = _p(1.0, "K", "slow ambient drift, stationary std [inf]")
    T_amb_tau: float = _p(3600.0, "s", "its correlation time [inf]")
    mains_sigma: float = _p(0.01, "-", "relative mains-voltage drift; P ~ V^2: 2 % power per sd")
    mains_tau: float = _p(600.0, "s", "its correlation time (EN 50160 assesses 10-min means)")

    # --- safety (B7) and study conventions -----------------------------------------------------------
    T_max: float = _p(90.0, "degC", "heater cut-off on the tank: open water systems stay <= 90 degC; §1.2")
    T_hyst: float = _p(5.0, "K", "heater re-enabled only below T_max - T_hyst")
    T0: float = _p(30.0, "degC", "initial temperature of all masses: ambient + 8 K (pump heat warms a unit)")
    operating_range: tuple[float, float] = _p((30.0, 80.0), "degC", "setpoint range the study uses for water")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("name", "hose_cells", "operating_range"):
                continue
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"TCUParams.{f.name}: expected a finite number, got {v!r}")
        positive = ("dt", "h", "rho_f", "c_f0", "q", "P_h", "C_w", "hA_w", "V_heater", "V_cooler", "UA_hx",
                    "q_cw", "rho_cw", "c_cw", "hose_d", "L_feed", "L_return", "tau_s", "T_cw_tau", "q_cw_tau",
                    "T_amb_tau", "mains_tau")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"TCUParams.{name}: must be > 0, got {getattr(self, name)!r}")
        nonneg = ("beta_f", "c_f1", "C_heater_metal", "P_pump", "C_cooler_metal", "tau_v", "C_hose_wall",
                  "UA_hose", "UA_unit", "sigma_y", "quant", "bias_a", "bias_b", "T_cw_sigma", "q_cw_sigma",
                  "T_amb_sigma", "mains_sigma", "T_hyst")
        for name in nonneg:
            if getattr(self, name) < 0:
                raise ValueError(f"TCUParams.{name}: must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.hose_cells, int) or isinstance(self.hose_cells, bool) or self.hose_cells < 1:
            raise ValueError(f"TCUParams.hose_cells: expected an integer >= 1, got {self.hose_cells!r}")
        n_sub = self.dt / self.h
        if abs(n_sub - round(n_sub)) > 1e-9:
            raise ValueError(f"TCUParams.h: dt/h must be an integer, got dt={self.dt!r}, h={self.h!r}")
        r = self.operating_range
        if not (isinstance(r, tuple) and len(r) == 2 and all(isinstance(x, numbers.Real) for x in r)
                and r[0] < r[1]):
            raise ValueError(f"TCUParams.operating_range: need a tuple (low, high), low < high, got {r!r}")
        # The fluid properties must stay physical up to well above the interlock temperature.
        for T in (min(self.T_cw, self.T_amb) - 20.0, self.T_max + 50.0):
            if _rho(self, T) <= 0 or _c(self, T) <= 0:
                raise ValueError(f"TCUParams.beta_f/c_f1: density or heat capacity <= 0 at {T} degC")

    @property
    def n_sub(self) -> int:
        """Number of internal substeps per sample, ``dt / h``."""
        return int(round(self.dt / self.h))

    def deterministic(self) -> TCUParams:
        """A copy with every random or per-run effect switched off.

        No measurement noise, no calibration bias, no quantization (ideal reading of the lagged sensor),
        and all drifting disturbances frozen at their means. Physics, lags and the interlock are unchanged.
        """
        return dataclasses.replace(
            self, sigma_y=0.0, quant=0.0, bias_a=0.0, bias_b=0.0,
            T_cw_sigma=0.0, q_cw_sigma=0.0, T_amb_sigma=0.0, mains_sigma=0.0,
        )


#: Default water unit (background.md §2.3).
WATER = TCUParams()

#: Oil unit: temperature-dependent density and heat capacity, weaker heat transfer, higher limit.
OIL = dataclasses.replace(
    WATER,
    name="oil",
    rho_f=870.0,        # kg/m^3 at 15 degC, mineral heat-transfer oil (background §1.2: 0.8-0.87 g/cm^3)
    T_rho_ref=15.0,     # degC, reference of rho_f
    beta_f=7e-4,        # 1/K, thermal expansion (background §2.2.6)
    c_f0=1800.0,        # J/(kg K) at 0 degC (background §2.2.6)
    c_f1=3.5,           # J/(kg K^2): c = 1.80 + 0.0035 T kJ/(kg K) (background §2.2.6)
    hA_w=150.0,         # W/K, viscous oil film on the sheath, ~2.7x weaker than water (§2.2.6: 3-10x)
    C_w=3000.0,         # J/K, oil heaters use larger, lower-loaded elements to avoid cracking the oil
    UA_hx=400.0,        # W/K, background §2.3 oil range 200-800 W/K
    T_max=160.0,        # degC, OPC UA 40082-1 example maximum temperature (background §1.2)
    T0=40.0,            # degC
    operating_range=(40.0, 140.0),
)

#: Water unit on a long external circuit: 2 x 20 m of hose (20 L), so a larger transport delay.
LONG_CIRCUIT = dataclasses.replace(WATER, name="long_circuit", L_feed=20.0, L_return=20.0, hose_cells=40)

#: Named variants (the notebooks select one by name).
VARIANTS: dict[str, TCUParams] = {"water": WATER, "oil": OIL, "long_circuit": LONG_CIRCUIT}


def describe(params: TCUParams) -> list[dict[str, Any]]:
    """Rows ``{"name", "value", "unit", "source"}`` for every field of ``params`` (for a parameter table)."""
    return [
        {"name": f.name, "value": getattr(params, f.name), "unit": f.metadata.get("unit", ""),
         "source": f.metadata.get("source", "")}
        for f in dataclasses.fields(params)
    ]


def counterflow_effectiveness(NTU: float, C_r: float) -> float:
    """Effectiveness of a counter-flow heat exchanger (background §2.2.2).

    .. math::

        \\varepsilon = \\frac{1 - e^{-NTU(1-C_r)}}{1 - C_r e^{-NTU(1-C_r)}}, \\qquad
        \\varepsilon = \\frac{NTU}{1 + NTU} \\ \\text{for}\\ C_r = 1.

    Parameters
    ----------
    NTU : float
        Number of transfer units, ``UA / C_min`` (>= 0).
    C_r : float
        Capacity-rate ratio ``C_min / C_max`` in [0, 1].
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
    :math:`\\dot Q_{cool} = s K (T_{ret} - T_{cw})` (background §2.2.2).

    Parameters
    ----------
    params : TCUParams
    C_f : float
        Capacity rate of the circulating fluid, :math:`\\dot m c` [W/K].
    q_cw : float
        Cooling-water flow [L/min].
    """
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
        gives a temperature far above ``T_max`` that the plant never reaches (its interlock cycles).
    """
    for nm, v in (("heater_on", heater_on), ("cooler_on", cooler_on)):
        if not isinstance(v, numbers.Real) or not 0.0 <= float(v) <= 1.0:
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

    lo = min(T_amb, T_cw) - 1.0
    hi = max(T_amb, T_cw) + 50.0
    for _ in range(60):   # widen the bracket until the residual changes sign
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
    A duty above 1 means the setpoint cannot be held. Raises ValueError below the reachable range.
    """
    def T_of(u_h: float, u_c: float) -> float:
        return steady_state_temperature(params, u_h, u_c)["T_feed_true"]

    T_idle = T_of(0.0, 0.0)
    if T_feed >= T_idle:
        # heater power is linear in the duty and the balance is monotone: bracket [0, big]
        f = lambda d: steady_state_temperature(params, min(d, 1.0), 0.0)["T_feed_true"] - T_feed
        if f(1.0) >= 0.0:
            return {"heat": scipy.optimize.brentq(f, 0.0, 1.0, xtol=1e-14), "cool": 0.0}
        return {"heat": math.inf, "cool": 0.0}
    if T_feed < T_of(0.0, 1.0):
        raise ValueError(f"steady_duty: T_feed={T_feed} degC is below the full-cooling steady state "
                         f"{T_of(0.0, 1.0):.2f} degC")
    g = lambda d: T_of(0.0, d) - T_feed
    return {"heat": 0.0, "cool": scipy.optimize.brentq(g, 0.0, 1.0, xtol=1e-14)}


# ---- integrators ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _ExactDisc:
    """Cached discretization of the affine-linear (constant-property) model over one sample ``dt``.

    State ``x`` (length n = N + 3): ``[T_w, T_fluid[0..N-1], S_feed, S_ret]``; inputs held over the sample
    ``w = [P_el, P_pump, T_amb]``; cooling powers ``Q_j`` per substep j = 0..m-1 (m = dt/h). With
    ``xw = [x, w]`` and the loss energy appended as row n:

    * ``[x(dt); E_loss] = M @ xw + G @ Q``
    * trapezoidal substep means of the return temperature: ``T_ret_bar = Rb @ xw + L @ Q``
      (``L`` is lower-triangular: the cooling of substep j reaches the return sensor only later, and in
      practice only after a full loop, so ``L`` is ~0; it is kept so the composition is exact).
    * valve opening averaged over substep j: ``s_bar_j = u + (s0 - u) a_j``; at the end ``u + (s0 - u) e1``.
    """

    n: int
    M: np.ndarray
    G: np.ndarray
    Rb: np.ndarray
    L: np.ndarray
    a: np.ndarray
    e1: float
    C_nodes: np.ndarray   # heat capacity of each state (0 for the massless sensors) [J/K]
    C_f: float


def _linear_model(p: TCUParams) -> tuple[np.ndarray, ...]:
    """Continuous-time affine model for constant fluid properties (evaluated at T_rho_ref / 0 degC).

    dx/dt = A x + B w + g Q, loss power = ell @ x + ell_w @ w; returns (A, B, g, ell, ell_w, C_nodes).
    """
    lay = _layout(p)
    N = lay.N
    n = N + 3
    rho, c = _rho(p, 0.0), _c(p, 0.0)   # constant for this route (beta_f == c_f1 == 0)
    C_f = rho * lay.q_si * c
    C = np.concatenate([[p.C_w], lay.V * rho * c + lay.Cm])
    A = np.zeros((n, n))
    B = np.zeros((n, 3))
    g = np.zeros(n)
    # (B1) element: C_w dT_w/dt = P_el - hA_w (T_w - T_h)
    A[0, 0], A[0, 1] = -p.hA_w / C[0], p.hA_w / C[0]
    B[0, 0] = 1.0 / C[0]
    # fluid nodes: C_i dT_i/dt = C_f (T_up - T_i) - UA_i (T_i - T_amb) + sources
    for i in range(N):
        k = 1 + i
        up = 1 + (i - 1) % N   # node 0 (tank) is fed by the cooler, node N-1
        A[k, k] -= (C_f + lay.UA[i]) / C[k]
        A[k, up] += C_f / C[k]
        B[k, 2] = lay.UA[i] / C[k]
    # tank: + hA_w (T_w - T_h) + P_pump
    A[1, 1] -= p.hA_w / C[1]
    A[1, 0] += p.hA_w / C[1]
    B[1, 1] = 1.0 / C[1]
    # cooler: - Q
    g[N] = -1.0 / C[N]
    # (B4) sensors: tau_s dT_s/dt = T - T_s, feed at the tank outlet, return at the last return cell
    for k, src in ((N + 1, 1), (N + 2, 1 + lay.i_ret)):
        A[k, k], A[k, src] = -1.0 / p.tau_s, 1.0 / p.tau_s
    ell = np.concatenate([[0.0], lay.UA, [0.0, 0.0]])
    ell_w = np.array([0.0, 0.0, -float(np.sum(lay.UA))])
    C_nodes = np.concatenate([C, [0.0, 0.0]])
    return A, B, g, ell, ell_w, C_nodes


@lru_cache(maxsize=16)
def _exact_disc(p: TCUParams) -> _ExactDisc:
    """Build (once per parameter set) the per-sample matrices of :class:`_ExactDisc`."""
    A, B, g, ell, ell_w, C_nodes = _linear_model(p)
    n = A.shape[0]
    m = p.n_sub
    # Augmented system z = [x, E_loss] with inputs v = [P_el, P_pump, T_amb, Q]; its ZOH discretization
    # over h is the upper blocks of expm([[F, H], [0, 0]] h) (C. Van Loan, IEEE TAC 23(3), 1978).
    F = np.zeros((n + 1, n + 1))
    F[:n, :n] = A
    F[n, :n] = ell
    H = np.zeros((n + 1, 4))
    H[:n, :3] = B
    H[:n, 3] = g
    H[n, :3] = ell_w
    big = np.zeros((n + 5, n + 5))
    big[: n + 1, : n + 1] = F
    big[: n + 1, n + 1:] = H
    E = scipy.linalg.expm(big * p.h)
    Phi, Gam = E[: n + 1, : n + 1], E[: n + 1, n + 1:]
    Gw, Gq = Gam[:, :3], Gam[:, 3]
    # Compose the m substeps. Loss energy starts at 0 each sample, so only the x-columns of Phi matter.
    powers = [np.eye(n + 1)]
    for _ in range(m):
        powers.append(Phi @ powers[-1])
    Phi_m = powers[m]
    Gw_m = sum(powers[j] @ Gw for j in range(m))
    G = np.column_stack([powers[m - 1 - j] @ Gq for j in range(m)])
    M = np.hstack([Phi_m[:, :n], Gw_m])
    # Return temperature at the substep boundaries j = 0..m (Q-free part and Q-response part).
    i_ret = 1 + _layout(p).i_ret
    R = np.zeros((m + 1, n + 3))
    RQ = np.zeros((m + 1, m))
    for j in range(m + 1):
        R[j, :n] = powers[j][i_ret, :n]
        R[j, n:] = sum(powers[j - 1 - i][i_ret] @ Gw for i in range(j)) if j else 0.0
        for i in range(j):
            RQ[j, i] = powers[j - 1 - i][i_ret] @ Gq
    Rb = 0.5 * (R[:-1] + R[1:])
    L = 0.5 * (RQ[:-1] + RQ[1:])
    # valve: s(t) = u + (s0 - u) exp(-t / tau_v); mean over [jh, (j+1)h] is u + (s0 - u) a_j
    if p.tau_v > 0.0:
        r = math.exp(-p.h / p.tau_v)
        a = r ** np.arange(m) * (1.0 - r) * p.tau_v / p.h
        e1 = math.exp(-p.dt / p.tau_v)
    else:
        a, e1 = np.zeros(m), 0.0
    rho, c = _rho(p, 0.0), _c(p, 0.0)
    for arr in (M, G, Rb, L, a, C_nodes):
        arr.setflags(write=False)
    return _ExactDisc(n=n, M=M, G=G, Rb=Rb, L=L, a=a, e1=e1, C_nodes=C_nodes, C_f=rho * _layout(p).q_si * c)


class _ExactStepper:
    """Exact-discretization integrator (constant fluid properties); see :class:`_ExactDisc`."""

    def __init__(self, p: TCUParams, T0: float) -> None:
        self.p = p
        self.d = _exact_disc(p)
        self.N = _layout(p).N
        n = self.d.n
        self.xw = np.empty(n + 3)        # [x, P_el, P_pump, T_amb]
        self.xw[:n] = T0
        self.xw[n + 1] = p.P_pump
        self.s = 0.0                     # valve opening in [0, 1]
        self._eye = np.eye(p.n_sub)
        self._zeros = np.zeros(p.n_sub)
        # The cooling of a substep changes the return temperature of the same second only through the
        # whole loop, so |diag(k) L| is far below machine epsilon for any realistic circuit (~1e-30 for the
        # defaults). As k = s eps C_min <= C_f, the bound C_f max|L| row-sum < 1e-17 means the linear solve
        # below would return its right-hand side exactly; skip it then.
        self._coupled = self.d.C_f * float(np.abs(self.d.L).sum(axis=1).max()) >= 1e-17

    @property
    def x(self) -> np.ndarray:
        return self.xw[: self.d.n]

    def heat_content(self) -> float:
        return float(self.d.C_nodes @ self.xw[: self.d.n])

    def advance(self, P_el: float, u_c: int, T_amb: float, T_cw: float, q_cw: float) -> tuple[float, float]:
        """Advance one sample; returns (cooling energy, loss energy) over it [J]."""
        d, xw, n = self.d, self.xw, self.d.n
        xw[n] = P_el
        xw[n + 2] = T_amb
        ds0 = self.s - u_c
        s_bar = u_c + ds0 * d.a
        self.s = u_c + ds0 * d.e1
        K = cooler_conductance(self.p, d.C_f, q_cw)
        if K == 0.0 or not s_bar.any():
            Q = self._zeros
        else:
            k = K * s_bar
            # Q_j = k_j (T_ret_bar_j - T_cw), T_ret_bar = Rb xw + L Q -> (I - diag(k) L) Q = k (Rb xw - T_cw)
            Q = k * (d.Rb @ xw - T_cw)
            if self._coupled:
                Q = np.linalg.solve(self._eye - k[:, None] * d.L, Q)
        z = d.M @ xw + d.G @ Q
        xw[:n] = z[:n]
        return self.p.h * float(Q.sum()), float(z[n])


class _RK4Stepper:
    """Classic RK4 on the nonlinear model (T-dependent properties), step h.

    State ``y = [T_w, T_fluid[0..N-1], S_feed, S_ret, s, E_loss, E_cool]``; the two energy integrals are
    reset at the start of each sample and integrated with the same stages as the temperatures.
    """

    def __init__(self, p: TCUParams, T0: float) -> None:
        self.p = p
        lay = _layout(p)
        self.lay = lay
        self.N = lay.N
        N = lay.N
        self.y = np.zeros(N + 6)
        self.y[: N + 3] = T0
        self._flux = np.empty(N)

    @property
    def x(self) -> np.ndarray:
        return self.y[: self.N + 3]

    @property
    def s(self) -> float:
        return float(self.y[self.N + 3])

    def heat_content(self) -> float:
        p, lay, N = self.p, self.lay, self.N
        Tf = self.y[1: N + 1]
        return float(p.C_w * self.y[0] + np.sum(lay.V * _Hv(p, Tf) + lay.Cm * Tf))

    def _rhs(self, y: np.ndarray, P_el: float, u_c: float, T_amb: float, T_cw: float,
             q_cw: float) -> np.ndarray:
        """Time derivative of y (see the class docstring) for inputs held over the sample."""
        p, lay, N = self.p, self.lay, self.N
        T_w = y[0]
        Tf = y[1: N + 1]
        rho = p.rho_f * (1.0 - p.beta_f * (Tf - p.T_rho_ref))
        c = p.c_f0 + p.c_f1 * Tf
        C = lay.V * rho * c + lay.Cm
        m_dot = rho[-1] * lay.q_si                       # pump inlet = cooler outlet
        hf = (p.c_f0 + 0.5 * p.c_f1 * Tf) * Tf
        flux = self._flux
        flux[0] = hf[-1] - hf[0]                         # tank fed by the cooler
        np.subtract(hf[:-1], hf[1:], out=flux[1:])
        loss = lay.UA * (Tf - T_amb)
        q_w = p.hA_w * (T_w - Tf[0])
        K = cooler_conductance(p, m_dot * c[-1], q_cw)
        Q = y[N + 3] * K * (Tf[lay.i_ret] - T_cw)
        net = m_dot * flux - loss
        net[0] += q_w + p.P_pump
        net[-1] -= Q
        dy = np.empty_like(y)
        dy[0] = (P_el - q_w) / p.C_w
        dy[1: N + 1] = net / C
        dy[N + 1] = (Tf[0] - y[N + 1]) / p.tau_s
        dy[N + 2] = (Tf[lay.i_ret] - y[N + 2]) / p.tau_s
        dy[N + 3] = (u_c - y[N + 3]) / p.tau_v if p.tau_v > 0.0 else 0.0
        dy[N + 4] = loss.sum()
        dy[N + 5] = Q
        return dy

    def advance(self, P_el: float, u_c: int, T_amb: float, T_cw: float, q_cw: float) -> tuple[float, float]:
        """Advance one sample; returns (cooling energy, loss energy) over it [J]."""
        N, h, y = self.N, self.p.h, self.y
        y[N + 4] = y[N + 5] = 0.0
        if self.p.tau_v == 0.0:
            y[N + 3] = u_c
        args = (P_el, u_c, T_amb, T_cw, q_cw)
        for _ in range(self.p.n_sub):
            k1 = self._rhs(y, *args)
            k2 = self._rhs(y + 0.5 * h * k1, *args)
            k3 = self._rhs(y + 0.5 * h * k2, *args)
            k4 = self._rhs(y + h * k3, *args)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self.y = y
        return float(y[N + 5]), float(y[N + 4])


# ---- the plant -----------------------------------------------------------------------------------------

def _check_binary(name: str, v: Any) -> int:
    """Return v as 0/1; raise ValueError for anything that is not 0, 1, True or False."""
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, numbers.Real) and (v == 0 or v == 1):
        return int(v)
    raise ValueError(f"TCUPlant.step: {name} must be 0 or 1 (or True/False), got {v!r}")


class TCUPlant:
    """Simulated TCU: binary heater and valve commands in, measured feed and return temperatures out.

    Parameters
    ----------
    params : TCUParams, optional
        Plant constants; ``None`` selects :data:`WATER`.
    seed : int
        Seed of the one :class:`numpy.random.Generator` behind every random process (calibration bias,
        drifts, measurement noise). The same seed gives the same run bit for bit.
    T0 : float, optional
        Initial temperature of every mass [degC]; defaults to ``params.T0``.
    method : {"auto", "exact", "rk4"}
        Integrator. ``"auto"`` picks ``"exact"`` when the fluid properties are constant
        (``beta_f == c_f1 == 0``) and ``"rk4"`` otherwise. ``"exact"`` is refused for T-dependent fluids.

    Attributes
    ----------
    dt : float
        Sample time [s] (1.0).
    t : float
        Simulated time [s], 0 at construction.
    measurement : tuple of float
        ``(T_feed, T_return)`` measured at time ``t`` [degC].
    truth : dict
        Hidden truths at time ``t`` (see :meth:`truth`).
    energy : dict
        Cumulative energies since t = 0 [J] (see :meth:`energy`).
    T_cw_offset, heater_factor, valve_stuck_closed : float, float, bool
        Fault injection (set by :mod:`tcu_lib.faults`): a step of the cooling-water supply temperature
        [K], the fraction of the rated heater power the element delivers, and a valve that stays closed.
        Defaults 0.0, 1.0 and False: the healthy unit.

    Notes
    -----
    Private state (both integrators): temperatures ``[T_w, T_fluid[0..N-1], S_feed, S_ret]`` with the fluid
    nodes in loop order (heater tank, ``hose_cells`` feed-hose cells, ``hose_cells`` return-hose cells,
    cooler), the valve opening ``s``, the interlock latch, four OU states ``[T_cw, q_cw, T_amb, mains]``
    (deviations from their means) and the per-run bias coefficients ``b(T) = b0 + b1 T`` of each sensor.

    Order of one :meth:`step` over [t, t+1): the held disturbances and the interlock latch (evaluated at
    t) define the heater power ``P_h (1 + dV)^2`` and the cooling-water state; the physics is integrated;
    the OU processes advance to t+1 (exact discretization); the interlock is re-evaluated on the new tank
    temperature; the measurement at t+1 is drawn. Random draws per step: 4 OU + 2 noise normals, always
    (also when a sigma is 0), so switching one process off does not reshuffle the others.

    Dispersion: 20 cells per hose give a transit-time spread of ~1.3 s per 8 m hose, more than turbulent
    Taylor dispersion alone (~0.3 s) but far below the sensor lag and the 1 s sampling, so the choice does
    not matter for the study; fittings and the external manifold add real mixing.
    """

    dt: float

    def __init__(self, params: TCUParams | None = None, seed: int = 0, T0: float | None = None,
                 method: str = "auto") -> None:
        p = WATER if params is None else params
        if not isinstance(p, TCUParams):
            raise ValueError(f"TCUPlant: params must be a TCUParams or None, got {type(p).__name__}")
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"TCUPlant: seed must be a non-negative integer, got {seed!r}")
        T0 = p.T0 if T0 is None else T0
        if not isinstance(T0, numbers.Real) or not math.isfinite(T0):
            raise ValueError(f"TCUPlant: T0 must be a finite temperature in degC, got {T0!r}")
        constant_props = p.beta_f == 0.0 and p.c_f1 == 0.0
        if method == "auto":
            method = "exact" if constant_props else "rk4"
        if method not in ("exact", "rk4"):
            raise ValueError(f"TCUPlant: method must be 'auto', 'exact' or 'rk4', got {method!r}")
        if method == "exact" and not constant_props:
            raise ValueError(f"TCUPlant: method='exact' needs constant fluid properties (beta_f = c_f1 = 0); "
                             f"params {p.name!r} has beta_f={p.beta_f}, c_f1={p.c_f1}")
        self.params = p
        self.seed = int(seed)
        self.method = method
        self.dt = p.dt
        self._k = 0
        self._stepper: _ExactStepper | _RK4Stepper = (_ExactStepper if method == "exact" else _RK4Stepper)(
            p, float(T0))
        self._N = _layout(p).N
        self._i_ret = 1 + _layout(p).i_ret
        self._rng = np.random.default_rng(self.seed)
        # per-run calibration (B4): b(T) = b0 + b1 T with |b0| <= bias_a, |b1| <= bias_b, so that
        # |b(T)| <= bias_a + bias_b |T| (the IEC 60751 class band); one pair per sensor (feed, return)
        u = self._rng.uniform(-1.0, 1.0, size=4)
        self._b0 = p.bias_a * u[:2]
        self._b1 = p.bias_b * u[2:]
        # (B5) OU deviations [T_cw (K), q_cw (rel.), T_amb (K), mains voltage (rel.)], stationary start
        sig = np.array([p.T_cw_sigma, p.q_cw_sigma, p.T_amb_sigma, p.mains_sigma])
        tau = np.array([p.T_cw_tau, p.q_cw_tau, p.T_amb_tau, p.mains_tau])
        self._ou_phi = np.exp(-p.dt / tau)
        self._ou_std = sig * np.sqrt(1.0 - self._ou_phi**2)
        self._ou = sig * self._rng.standard_normal(4)
        self._energy = {"heater": 0.0, "pump": 0.0, "cooler": 0.0, "losses": 0.0}
        self._H0 = self._stepper.heat_content()
        self._P_heat = 0.0
        self._Q_cool = 0.0
        self._interlock = False
        # fault injection (tcu_lib.faults sets these; defaults are the healthy unit)
        self.T_cw_offset = 0.0  # K added to the cooling-water supply temperature
        self.heater_factor = 1.0  # fraction of the rated heater power that the element delivers
        self.valve_stuck_closed = False  # the cooling valve stays closed whatever the command
        self._update_interlock()
        self._y = self._measure(self._rng.standard_normal(2))

    # -- public interface ---------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._k * self.dt

    @property
    def measurement(self) -> tuple[float, float]:
        """``(T_feed, T_return)`` measured at the current time [degC]."""
        return self._y

    def step(self, ud_heat: Any, ud_cool: Any) -> tuple[float, float]:
        """Apply the binary inputs over [t, t + dt) and return the measurement at t + dt.

        Parameters
        ----------
        ud_heat, ud_cool : {0, 1, True, False}
            Heater command and cooling-valve command, held for the whole sample.

        Returns
        -------
        tuple of float
            ``(T_feed, T_return)`` measured at the new time [degC] (also :attr:`measurement`).
        """
        uh = _check_binary("ud_heat", ud_heat)
        uc = _check_binary("ud_cool", ud_cool)
        p = self.params
        T_cw, q_cw, T_amb, mains = self._disturbances()
        # heater power with the mains drift, P ~ V^2; the safety latch (evaluated at t) cuts it
        P_el = self.heater_factor * p.P_h * mains * mains if (uh and not self._interlock) else 0.0
        if self.valve_stuck_closed:
            uc = 0
        E_cool, E_loss = self._stepper.advance(P_el, uc, T_amb, T_cw, q_cw)
        e = self._energy
        e["heater"] += P_el * self.dt
        e["pump"] += p.P_pump * self.dt
        e["cooler"] += E_cool
        e["losses"] += E_loss
        self._P_heat = P_el
        self._Q_cool = E_cool / self.dt
        self._k += 1
        z = self._rng.standard_normal(6)
        # (B5) exact OU step: x <- phi x + sigma sqrt(1 - phi^2) z
        self._ou = self._ou_phi * self._ou + self._ou_std * z[:4]
        self._update_interlock()
        self._y = self._measure(z[4:])
        return self._y

    @property
    def truth(self) -> dict[str, float]:
        """Hidden truths at the current time.

        ``T_feed_true`` (= ``T_heater``: the feed sensor sits at the tank outlet), ``T_return_true``,
        ``T_heater``, ``T_element``, ``T_cooler``, ``T_cw``, ``T_amb`` [degC], ``q_cw`` [L/min],
        ``P_heat``, ``Q_cool`` [W] (means over the last sample), ``interlock`` (1.0 while the heater is cut,
        for the coming sample), plus ``T_feed_sensor``, ``T_return_sensor`` (lagged sensor temperatures),
        ``bias_feed``, ``bias_return`` [K] (calibration error at the sensor temperature) and ``valve`` (s).
        """
        x = self._stepper.x
        N = self._N
        T_cw, q_cw, T_amb, _ = self._disturbances()
        S = x[N + 1: N + 3]
        return {
            "T_feed_true": float(x[1]), "T_return_true": float(x[self._i_ret]),
            "T_heater": float(x[1]), "T_element": float(x[0]), "T_cooler": float(x[N]),
            "T_cw": T_cw, "q_cw": q_cw, "T_amb": T_amb,
            "P_heat": float(self._P_heat), "Q_cool": float(self._Q_cool),
            "interlock": 1.0 if self._interlock else 0.0,
            "T_feed_sensor": float(S[0]), "T_return_sensor": float(S[1]),
            "bias_feed": float(self._b0[0] + self._b1[0] * S[0]),
            "bias_return": float(self._b0[1] + self._b1[1] * S[1]),
            "valve": float(self._stepper.s),
        }

    @property
    def energy(self) -> dict[str, float]:
        """Cumulative energies since t = 0 [J]: ``heater``, ``pump``, ``cooler``, ``losses``, ``stored``.

        ``stored`` is the change of the heat content (fluid, metal, hose walls, element), computed from the
        state; the others are integrated along the trajectory, so ``heater + pump - cooler - losses ==
        stored`` is a check of the integration, not an identity.
        """
        out = dict(self._energy)
        out["stored"] = self._stepper.heat_content() - self._H0
        return out

    # -- internals ----------------------------------------------------------------------------------------
    def _disturbances(self) -> tuple[float, float, float, float]:
        """Current (T_cw [degC], q_cw [L/min], T_amb [degC], mains voltage factor [-])."""
        p, o = self.params, self._ou
        # the flow factor is kept >= 5 % of the mean (a 9.5-sigma event at the default 10 %)
        return (p.T_cw + self.T_cw_offset + float(o[0]), p.q_cw * max(1.0 + float(o[1]), 0.05),
                p.T_amb + float(o[2]), 1.0 + float(o[3]))

    def _update_interlock(self) -> None:
        """(B7) Safety thermostat on the tank: trip at T_max, release only below T_max - T_hyst."""
        T_h = float(self._stepper.x[1])
        p = self.params
        if self._interlock:
            if T_h < p.T_max - p.T_hyst:
                self._interlock = False
        elif T_h >= p.T_max:
            self._interlock = True

    def _measure(self, z: np.ndarray) -> tuple[float, float]:
        """(B4) y = quant(T_s + b(T_s) + sigma_y v) for both sensors."""
        p, N = self.params, self._N
        S = self._stepper.x[N + 1: N + 3]
        out = []
        for i in range(2):
            s = float(S[i])
            y = s + float(self._b0[i]) + float(self._b1[i]) * s + p.sigma_y * float(z[i])
            if p.quant > 0.0:
                # round half up to the reading grid; round(., 9) keeps clean decimals in logs
                y = round(math.floor(y / p.quant + 0.5) * p.quant, 9)
            out.append(y)
        return (out[0], out[1])
