"""Constants of the simulated TCU: :class:`TCUParams`, the named variants and the fluid properties.

Every field of :class:`TCUParams` carries its unit and its source (or the reason for its value) as dataclass
metadata; :func:`describe` lists them. ``docs/plant.md`` (section 4) gives the sources in full.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from ..checks import is_real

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


def _fluid_domain(p: TCUParams) -> tuple[float, float]:
    """Open interval of temperatures [degC] on which the fluid's property laws give rho > 0 and c > 0.

    The density law :math:`\\rho(T) = \\rho_f\\,[1 - \\beta_f (T - T_{\\rho,ref})]` [kg/m^3] is positive only
    below :math:`T_{\\rho,ref} + 1/\\beta_f` and the heat capacity :math:`c(T) = c_{f0} + c_{f1} T`
    [J/(kg K)] only above :math:`-c_{f0}/c_{f1}` (``beta_f, c_f1 >= 0`` by validation). Beyond either end
    the mass flow :math:`\\dot m = \\rho q` [kg/s] and the capacity rate :math:`C_f = \\dot m c` [W/K]
    change sign and the model means nothing. For constant properties (water) the interval is unbounded.
    For :data:`OIL` (``beta_f = 7e-4 1/K``) it ends at 15 + 1/7e-4 = 1443.6 degC: far above anything the
    unit reaches (:class:`TCUParams` checks the laws up to ``T_max + 50``), but not above every trial
    temperature a root finder may try. Inside it the laws are extrapolations beyond the data behind them
    (docs/plant.md §4.3); the interval only marks where the model is defined at all.
    """
    lo = -p.c_f0 / p.c_f1 if p.c_f1 > 0.0 else -math.inf
    hi = p.T_rho_ref + 1.0 / p.beta_f if p.beta_f > 0.0 else math.inf
    return lo, hi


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

    The defaults are the water unit :data:`WATER`, grounded in ``docs/plant.md`` sections 3-4. Use
    :func:`dataclasses.replace` for variants, :meth:`deterministic` for analytic work and :func:`describe`
    for a table of the fields with units and sources. Volumes are in litres and flows in L/min because
    that is how datasheets give them; the code converts to SI internally.
    """

    name: str = _p("water", "-", "variant name")

    # --- timing -------------------------------------------------------------------------------------
    dt: float = _p(1.0, "s", "Delta t of the paper, Sec. II: inputs held and outputs sampled every 1 s")
    h: float = _p(0.1, "s", "internal substep; docs/plant.md §2 (0.05-0.1 s); dt/h must be an integer")

    # --- circulating fluid: rho(T) = rho_f (1 - beta_f (T - T_rho_ref)), c(T) = c_f0 + c_f1 T ----------
    rho_f: float = _p(988.0, "kg/m^3", "water at 50 degC (IAPWS-95: 988.0); held constant, see c_f1")
    T_rho_ref: float = _p(50.0, "degC", "reference temperature of rho_f")
    beta_f: float = _p(0.0, "1/K", "water: 0, rho*c varies by only 2 % over 30-80 degC: held constant")
    c_f0: float = _p(4181.0, "J/(kg K)", "water at 50 degC (IAPWS-95: 4180.6)")
    c_f1: float = _p(0.0, "J/(kg K^2)", "water: 0 (c_p varies < 0.5 % over 30-80 degC)")
    q: float = _p(40.0, "L/min", "circulation flow; docs/plant.md §3 nominal (OPC UA 40082-1 example: 45)")

    # --- heater (B1) --------------------------------------------------------------------------------
    P_h: float = _p(9000.0, "W", "heater power; docs/plant.md §3 nominal (OPC UA example 8 kW; 6-24 kW)")
    C_w: float = _p(2000.0, "J/K", "heater sheath thermal mass; docs/plant.md §3 (1-5 kJ/K)")
    hA_w: float = _p(400.0, "W/K", "sheath-to-fluid conductance; docs/plant.md §3, tau_w = C_w/hA_w = 5 s")
    V_heater: float = _p(6.0, "L", "heater-tank fluid volume; docs/plant.md §3 (2-15 L)")
    C_heater_metal: float = _p(4000.0, "J/K", "tank, pump and piping steel lumped with the tank fluid; §2.3")
    P_pump: float = _p(400.0, "W", "pump shaft power dissipated in the fluid; docs/plant.md §3 (0.2-1.5 kW)")

    # --- cooler (B2) --------------------------------------------------------------------------------
    cooler: bool = _p(True, "-", "the unit has a cooling valve and coil (B2). False: heater only, ud_cool "
                                 "has no effect, UA_hx, tau_v and the cooling-water fields are unused and "
                                 "the cooler node (V_cooler, C_cooler_metal) is plain return piping")
    V_cooler: float = _p(1.5, "L", "cooler shell fluid volume; docs/plant.md §3 (0.5-3 L)")
    C_cooler_metal: float = _p(500.0, "J/K", "copper coil and shell, about 1.3 kg Cu at 385 J/(kg K)")
    UA_hx: float = _p(1500.0, "W/K", "coil conductance; docs/plant.md §3 (500-3000 W/K)")
    tau_v: float = _p(2.0, "s", "valve/coil lag: coil water (~0.3 L) flushed at 10 L/min; §2.2: 1-5 s")
    T_cw: float = _p(15.0, "degC", "mean cooling-water temperature, city water/chiller; docs/plant.md §2.5")
    q_cw: float = _p(10.0, "L/min", "mean cooling-water flow with the valve open; docs/plant.md §3 (5-20)")
    rho_cw: float = _p(999.1, "kg/m^3", "water at 15 degC (IAPWS-95)")
    c_cw: float = _p(4186.0, "J/(kg K)", "water at 15 degC (IAPWS-95: 4185.5)")

    # --- external closed circuit (B3) ---------------------------------------------------------------
    hose_d: float = _p(0.0254, "m", "1 inch hose bore; gives 0.51 L/m")
    L_feed: float = _p(7.9, "m", "feed hose length: 4.0 L, so 8 L in both hoses as in docs/plant.md §3")
    L_return: float = _p(7.9, "m", "return hose length (closed circuit: the two hoses are joined)")
    hose_cells: int = _p(20, "-", "mixing cells per hose; docs/plant.md §2.3 (10-30); see Notes of TCUPlant")
    C_hose_wall: float = _p(300.0, "J/(K m)", "effective EPDM wall mass: ~1/3 of 0.55 kg/m at 1.7 kJ/(kg K), "
                                              "the depth a thermal wave reaches in ~20 s, plus couplings")
    UA_hose: float = _p(0.75, "W/(K m)", "bare 1 inch rubber hose, outer film ~10 W/(m^2 K); 12 W/K for 16 m")
    UA_unit: float = _p(6.0, "W/K", "insulated TCU cabinet (tank, pump, cooler); total loss 18 W/K, §2.3")
    T_amb: float = _p(22.0, "degC", "mean ambient temperature; docs/plant.md §2.5 (20-30 degC)")

    # --- sensors (B4): Pt100 at the heater outlet (feed) and at the return inlet --------------------
    tau_s: float = _p(2.5, "s", "Pt100 lag, E+H TST310 in water: t90 = 5-8 s, tau = t90/2.3; §2.2.4")
    sigma_y: float = _p(0.03, "K", "white measurement noise; docs/plant.md §3")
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

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("name", "hose_cells", "cooler"):
                continue
            if not is_real(v) or not math.isfinite(v):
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
        if not isinstance(self.cooler, bool):
            raise ValueError(f"TCUParams.cooler: expected True or False, got {self.cooler!r}")
        if not isinstance(self.hose_cells, int) or isinstance(self.hose_cells, bool) or self.hose_cells < 1:
            raise ValueError(f"TCUParams.hose_cells: expected an integer >= 1, got {self.hose_cells!r}")
        n_sub = self.dt / self.h
        if abs(n_sub - round(n_sub)) > 1e-9:
            raise ValueError(f"TCUParams.h: dt/h must be an integer, got dt={self.dt!r}, h={self.h!r}")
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


#: Default water unit (docs/plant.md §3).
WATER = TCUParams()

#: Oil unit: temperature-dependent density and heat capacity, weaker heat transfer, higher limit.
OIL = dataclasses.replace(
    WATER,
    name="oil",
    rho_f=870.0,        # kg/m^3 at 15 degC, mineral heat-transfer oil (docs/plant.md §4.1: 0.8-0.87 g/cm^3)
    T_rho_ref=15.0,     # degC, reference of rho_f
    beta_f=7e-4,        # 1/K, thermal expansion (docs/plant.md §2.6)
    c_f0=1800.0,        # J/(kg K) at 0 degC (docs/plant.md §2.6)
    c_f1=3.5,           # J/(kg K^2): c = 1.80 + 0.0035 T kJ/(kg K) (docs/plant.md §2.6)
    hA_w=150.0,         # W/K, viscous oil film on the sheath, ~2.7x weaker than water (§2.2.6: 3-10x)
    C_w=3000.0,         # J/K, oil heaters use larger, lower-loaded elements to avoid cracking the oil
    UA_hx=400.0,        # W/K, docs/plant.md §3 oil range 200-800 W/K
    T_max=160.0,        # degC, OPC UA 40082-1 example maximum temperature (docs/plant.md §4.1)
    T0=40.0,            # degC
)

#: Water unit on a long external circuit: 2 x 20 m of hose (20 L), so a larger transport delay.
LONG_CIRCUIT = dataclasses.replace(WATER, name="long_circuit", L_feed=20.0, L_return=20.0, hose_cells=40)

#: Small heater-only water unit on a short circuit: no cooler, it cools through its losses to ambient only.
#: Passive cool-down time constant C_tot / UA_tot = 27.5 kJ/K / 18 W/K = 25 min (80 -> 40 degC in ~40 min);
#: idle (heater off) at T_amb + P_pump / UA_tot = 30.3 degC; docs/plant.md §4.3.
HEATER_ONLY = dataclasses.replace(
    WATER,
    name="heater_only",
    cooler=False,        # no cooling valve, coil or cooling water: lab heating circulators, heat-only TCUs
    P_h=3000.0,          # W, fits a single-phase 230 V / 16 A supply (3.68 kW) with room for pump, controls
    q=20.0,              # L/min, small circulation pump: bottom of the 20-80 L/min range (docs/plant.md §3)
    P_pump=150.0,        # W, hydraulic 20 L/min x 2 bar = 67 W at ~45 % efficiency, all of it heats the fluid
    V_heater=3.0,        # L, small tank, low end of the 2-15 L range (docs/plant.md §3)
    C_heater_metal=2000.0,  # J/K, ~4.3 kg of steel (tank, pump, piping) at 0.46 kJ/(kg K), half of WATER's
    V_cooler=0.3,        # L, no cooler shell: ~0.6 m of 1 inch return pipe from the inlet to the pump
    C_cooler_metal=300.0,   # J/K, that pipe: ~0.65 kg of thin-wall steel at 0.46 kJ/(kg K)
    L_feed=2.0,          # m, short circuit next to the unit: 1.0 L per hose
    L_return=2.0,        # m, return hose (closed circuit, as for WATER)
    hose_cells=10,       # -, 0.2 m cells (WATER: 0.4 m); low end of the usual 10-30, see TCUPlant Notes
    UA_unit=15.0,        # W/K, uninsulated: ~1.25 m^2 bare metal (tank, pump, piping, flange, housing) at
                         # ~12 W/(m^2 K) = natural convection ~5 + radiation 4 eps sigma T^3 ~6.5 (eps 0.9)
    T_cw_sigma=0.0,      # K, no cooling-water supply, so no drift of its temperature
    q_cw_sigma=0.0,      # -, nor of its flow (the random draws still happen, see TCUPlant Notes)
)

#: Named variants (the notebooks select one by name).
VARIANTS: dict[str, TCUParams] = {"water": WATER, "oil": OIL, "long_circuit": LONG_CIRCUIT,
                                  "heater_only": HEATER_ONLY}


def describe(params: TCUParams) -> list[dict[str, Any]]:
    """Rows ``{"name", "value", "unit", "source"}`` for every field of ``params`` (for a parameter table)."""
    return [
        {"name": f.name, "value": getattr(params, f.name), "unit": f.metadata.get("unit", ""),
         "source": f.metadata.get("source", "")}
        for f in dataclasses.fields(params)
    ]
