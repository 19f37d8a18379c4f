"""The simulated TCU itself: :class:`TCUPlant`, binary actuator commands in, measured temperatures out."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..checks import is_real
from .balances import _layout
from .integrators import _ExactStepper, _RK4Stepper
from .params import WATER, TCUParams, _fluid_domain

# ---- the plant -----------------------------------------------------------------------------------------

def _check_binary(name: str, v: Any) -> int:
    """Return v as 0/1; raise ValueError for anything that is not 0, 1, True or False."""
    if type(v) is int and 0 <= v <= 1:  # the closed loop's commands, without the checks below
        return v
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if is_real(v) and (v == 0 or v == 1):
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
        Initial temperature of every mass [degC]; defaults to ``params.T0``. It must lie where the fluid's
        density and heat capacity laws are positive (no limit for water; below 1443.6 degC for :data:`OIL`):
        from there every state the unit reaches stays between the sink temperatures and ``T0`` or the
        interlock limit, a range :class:`TCUParams` has checked.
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
        Defaults 0.0, 1.0 and False: the healthy unit. A unit without a cooler (``params.cooler`` False)
        behaves as if its valve were always stuck closed: ``ud_cool`` is checked but has no effect.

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
        if not is_real(T0) or not math.isfinite(T0):
            raise ValueError(f"TCUPlant: T0 must be a finite temperature in degC, got {T0!r}")
        T_lo, T_hi = _fluid_domain(p)
        if not T_lo < T0 < T_hi:
            raise ValueError(f"TCUPlant: T0={T0!r} degC is outside ({T_lo:g}, {T_hi:g}) degC, where the "
                             f"density and heat capacity laws of {p.name!r} are positive")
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
        self._b0 = (p.bias_a * u[:2]).tolist()  # Python floats: the tick's arithmetic without numpy scalars
        self._b1 = (p.bias_b * u[2:]).tolist()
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
            Heater command and cooling-valve command, held for the whole sample. Without a cooler
            (``params.cooler`` False) ``ud_cool`` has no effect.

        Returns
        -------
        tuple of float
            ``(T_feed, T_return)`` measured at the new time [degC] (also :attr:`measurement`).
        """
        uh = _check_binary("ud_heat", ud_heat)
        uc = _check_binary("ud_cool", ud_cool)   # checked even for a unit without a cooler
        p = self.params
        T_cw, q_cw, T_amb, mains = self._disturbances()
        # heater power with the mains drift, P ~ V^2; the safety latch (evaluated at t) cuts it
        P_el = self.heater_factor * p.P_h * mains * mains if (uh and not self._interlock) else 0.0
        if self.valve_stuck_closed or not p.cooler:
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
        x = self._stepper.x.tolist()
        N = self._N
        T_cw, q_cw, T_amb, _ = self._disturbances()
        S, b0, b1 = x[N + 1: N + 3], self._b0, self._b1
        return {
            "T_feed_true": x[1], "T_return_true": x[self._i_ret],
            "T_heater": x[1], "T_element": x[0], "T_cooler": x[N],
            "T_cw": T_cw, "q_cw": q_cw, "T_amb": T_amb,
            "P_heat": float(self._P_heat), "Q_cool": float(self._Q_cool),
            "interlock": 1.0 if self._interlock else 0.0,
            "T_feed_sensor": S[0], "T_return_sensor": S[1],
            "bias_feed": b0[0] + b1[0] * S[0],
            "bias_return": b0[1] + b1[1] * S[1],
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
        """Current (T_cw [degC], q_cw [L/min], T_amb [degC], mains voltage factor [-]).

        A unit without a cooler has no cooling-water flow (q_cw = 0); its T_cw is reported but unused.
        """
        p = self.params
        o_cw, o_q, o_amb, o_mains = self._ou.tolist()
        # the flow factor is kept >= 5 % of the mean (a 9.5-sigma event at the default 10 %)
        q_cw = p.q_cw * max(1.0 + o_q, 0.05) if p.cooler else 0.0
        return (p.T_cw + self.T_cw_offset + o_cw, q_cw, p.T_amb + o_amb, 1.0 + o_mains)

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
        S, b0, b1, v = self._stepper.x[N + 1: N + 3].tolist(), self._b0, self._b1, z.tolist()
        out = []
        for i in range(2):
            s = S[i]
            y = s + b0[i] + b1[i] * s + p.sigma_y * v[i]
            if p.quant > 0.0:
                # round half up to the reading grid; round(., 9) keeps clean decimals in logs
                y = round(math.floor(y / p.quant + 0.5) * p.quant, 9)
            out.append(y)
        return (out[0], out[1])
