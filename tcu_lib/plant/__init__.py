r"""Physics-based simulator of a temperature control unit (TCU) with its external circuit.

The simulated unit stands in for the real TCU of the paper (Section II): two binary actuators, a heater
``ud_heat`` and a cooling-water valve ``ud_cool``, each held for :math:`\Delta t = 1` s, and two measured
temperatures, :math:`T^{feed}` and :math:`T^{return}`. ``docs/plant.md`` states the physics and the source of
every constant; the tags (B1)-(B7) in the code refer to its sections 2.1-2.7.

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
at ``T_max`` and releases it only below ``T_max - T_hyst`` (B7). Variants (:data:`VARIANTS`): the water
unit :data:`WATER`, the mineral-oil unit :data:`OIL`, :data:`LONG_CIRCUIT` and the small heater-only unit
:data:`HEATER_ONLY`, which has no cooler (``TCUParams.cooler`` False, :math:`\dot Q_{cool} \equiv 0`).

Modules: :mod:`~tcu_lib.plant.params` (constants, variants, fluid properties), :mod:`~tcu_lib.plant.balances`
(closed-form heat balances), :mod:`~tcu_lib.plant.integrators` (exact discretization and RK4),
:mod:`~tcu_lib.plant.unit` (:class:`TCUPlant`). No wall clock is used anywhere; one seeded
:class:`numpy.random.Generator` drives every random process.
"""

from .balances import (
    cooler_conductance,
    counterflow_effectiveness,
    full_power_rates,
    heat_capacity_total,
    hose_delay,
    loop_transit_time,
    steady_duty,
    steady_state_temperature,
)
from .params import HEATER_ONLY, LONG_CIRCUIT, OIL, VARIANTS, WATER, TCUParams, describe
from .unit import TCUPlant

__all__ = [
    "TCUParams",
    "TCUPlant",
    "WATER",
    "OIL",
    "LONG_CIRCUIT",
    "HEATER_ONLY",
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
