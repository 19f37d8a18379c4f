r"""Economic MPC of the TCU (paper Section IV, eqs. 14-18) with the linear model or the NNARX.

Equation numbers are those of ``paper.tex`` as LaTeX numbers them: (14) stage cost, (15) economic
equilibrium, (16) optimal control problem, (17)-(18) control law. The models: eq. (4)/(5) for
:class:`~tcu_lib.linear.LinearModel`, eqs. (6)-(10)/(12) for :class:`~tcu_lib.nnarx.NNARX`.

* **Stage cost** (eq. 14), tracking plus energy, with :math:`\lambda` = 50:

  .. math::  l(y, u, r) = (y - r)^2 + \lambda \, (u^{heat} + u^{cool})

* **Economic equilibrium** (eq. 15), the steady state that minimises the stage cost for the reference:

  .. math::  (x^{eq}, u^{eq}, y^{eq}) = \arg\min_{x, u, y} \ l(y, u, r) \quad
             \text{s.t.} \quad x = f(x, u), \ y = g(x), \ u \in \mathcal U = [0, 1]^2

  (:func:`equilibrium`, :class:`EquilibriumSolver`).
* **OCP** (eq. 16), horizon :math:`N_p` = 30 steps of 6 s:

  .. math::  \min_{\bar u, \bar x} \sum_{i=0}^{N_p-1} l(g(\bar x_i), \bar u_i, r) \quad \text{s.t.} \quad
             \bar x_0 = x, \ \bar x_{i+1} = f(\bar x_i, \bar u_i), \ \bar u_i \in \mathcal U, \
             \bar x_{N_p} = x^{eq}

* **Control law** (eqs. 17-18): :math:`u_k = \pi_{MPC}(x_k, r_k, x^{eq}_k) = \bar u_0`, every
  :math:`\tau_s` = 6 s (:meth:`MPC.step`), with the state from the Kalman filter (linear model, Section IV-C)
  or from the measured past inputs and outputs (NNARX, eq. 7).

Both controllers share one code path (:class:`MPC`); only f and g differ, as in the paper. IPOPT with MUMPS
solves every problem through CasADi; each OCP is built once per model, horizon and formulation and re-solved
with new parameters :math:`p = (x, r, x^{eq}, \rho, w)`.

Formulations (``MPC(model, formulation=...)``), all the same optimisation problem:

* ``"multiple_shooting"`` (the paper's form, kept as the reference): every state
  :math:`\bar x_0..\bar x_{N_p}` is a decision variable, with :math:`\bar x_0 = x` and
  :math:`\bar x_{i+1} = f(\bar x_i, \bar u_i)` as equality constraints (852 variables for the NNARX).
* ``"lifted"`` (default, chosen for speed). NNARX: the state of eq. (7) is a window of past outputs and
  inputs, so the shift part of eq. (8) is bookkeeping. Only :math:`\bar u_0..\bar u_{N_p-1}` and
  :math:`\bar y_1..\bar y_{N_p}` are variables, with the :math:`N_p` equalities
  :math:`\bar y_{i+1} = \eta(\bar x_i, \bar u_i)` in which :math:`\bar x_i` is a *selection* of measured past
  data and variables; the terminal state is the last N planned outputs and inputs. Its exact first and second
  derivatives are written in matrix form (:func:`_lifted_jacobian`, :func:`_lifted_hessian`; the tests
  compare them with CasADi's). Linear model: the states are linear in :math:`(x, \bar u)` and are eliminated
  (the condensed form, i.e. single shooting), leaving a QP in the 60 inputs.
* ``"single_shooting"``: states eliminated by the recursion :math:`\bar x_{i+1} = f(\bar x_i, \bar u_i)`,
  for either model (the same as ``"lifted"`` for the linear model).

Terminal constraint and large steps
-----------------------------------
With the terminal equality, a reference step larger than the heater (or the cooler) can cover within
:math:`N_p` steps makes eq. (16) infeasible. The default ``terminal="soft"`` replaces
:math:`\bar x_{N_p} = x^{eq}` on the temperature entries of the state by

.. math::  \bar x_{N_p} - x^{eq} = s^+ - s^-, \quad s^\pm \ge 0, \quad
           \text{cost} \mathrel{+}= \rho \textstyle\sum_j (s^+_j + s^-_j),

an *exact* l1 penalty: whenever the hard problem is feasible and :math:`\rho` exceeds the magnitude of its
terminal multipliers, the soft problem has the same solutions, with :math:`s = 0` (Nocedal & Wright,
*Numerical Optimization*, 2nd ed., Thm. 17.3). :data:`RHO` = 1e4 K^2/K lies well above the multipliers of
feasible solves (at most a few hundred in the tests and benchmarks/bench_mpc.py, which report them); only at
the very edge of feasibility do they grow beyond it, and there the soft problem trades a terminal violation
of a fraction of a kelvin for tracking. When the hard problem is infeasible the soft one still returns the
plan that ends as close to :math:`x^{eq}` as the actuators allow, i.e. full heating or cooling toward the
target: the MPC keeps acting instead of freezing its input. The input entries of the NNARX terminal state
(the last N planned inputs, to equal :math:`u^{eq} \in \mathcal U`) can always be met and stay hard.
Every solution reports ``terminal_violation`` and ``terminal_relaxed``; ``terminal="hard"`` solves the
paper's problem unchanged (the slacks fixed to 0). :func:`largest_feasible_step` finds, by bisection on the
hard problem's feasibility, the largest step the terminal equality allows.

Closed loop and fallbacks
-------------------------
:meth:`MPC.step` follows the :mod:`tcu_lib.simulate` protocol (``period_s`` = 6, ``step(r, y)``, ``info``,
``event``, ``applied(u)``). It never raises into the loop; trouble is handled as below and named in
:attr:`MPC.event` (several events are joined by ``"; "``):

============================== ========================================================================
situation                      what the MPC does (event prefix)
============================== ========================================================================
r NaN or infinite              fallback input, no solve (``nonfinite_reference``)
r outside ``r_range``          r clipped into the range, solved as usual (``reference_out_of_range``)
r not reachable (eq. 15)       targets the least-cost steady state, the nearest one
                               (``unreachable_reference``)
y NaN or infinite              linear: Kalman update skipped, :math:`\hat x_{k|k} = \hat x_{k|k-1}`;
                               NNARX: the model's one-step prediction replaces the lost sample
                               (``nonfinite_measurement``); before any finite measurement: fallback
state estimate not finite      estimator restarted from the measurement (``state_reset``)
terminal equality infeasible   soft constraint: the relaxed plan's first input (``terminal_relaxed``)
IPOPT failure, non-finite      fallback input; warm start and multipliers discarded, so the next solve
model output or solution       starts cold (``solver_failed``)
any other exception            fallback input, warm start discarded (``mpc_error``)
============================== ========================================================================

The *fallback input* is the next input of the last successful plan while that plan is younger than the
horizon (what the last optimisation planned for this instant), otherwise :data:`SAFE_INPUT` = (0, 0): heater
and cooling valve off, no energy spent, the unit drifts slowly toward the ambient and cooling-water
temperatures and never toward the interlock.

Real time: IPOPT stops itself at ``max_wall_time`` (default 2.5 s, under the paper's 3 s budget) or
``max_iter``. IPOPT checks the clock only between iterations, so the 3 s budget itself is enforced by the
simulator (:func:`tcu_lib.simulate.run_closed_loop`) from ``info["solve_time"]``, the wall time of the whole
:meth:`MPC.step` (estimation, equilibrium and solve).

Warm start (Section IV-D: the other components of the optimal solution are the next initial guess): the
previous solution shifted by one step with the equilibrium appended. With ``dual_warm_start=True`` (default)
the shifted multipliers go to IPOPT as well (``warm_start_init_point``, ``mu_init`` = 1e-9, bound pushes
1e-9: the previous solution is already near the end of the central path). After a change of the target the
multipliers are stale, so the shifted primal is solved cold and, with ``second_guess=True``, also the
equilibrium-based guess (u = u_eq over the horizon); the lower cost wins (the NNARX problem is nonconvex).
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import torch

from .linear import LinearModel
from .nnarx import NNARX, state_from_history

#: Weight of the energy term of the stage cost, eq. (14) [K^2 per unit input] (paper: lambda = 50).
LAMBDA = 50.0
#: Prediction horizon N_p [steps of 6 s] (paper Section IV-D).
HORIZON = 30
#: Controller period tau_s [s] (paper Section V).
PERIOD_S = 6
#: Weight rho of the exact l1 penalty on the terminal slacks [K^2 per K]; see the module notes.
RHO = 1.0e4
#: Analog inputs closer than this to 0 or 1 are snapped to the bound before they reach the modulator.
INPUT_SNAP = 1e-7
#: Input applied when no better fallback exists: heater and cooling valve off.
SAFE_INPUT = (0.0, 0.0)
#: The terminal equality counts as satisfied when max |x_Np - x_eq| is at most this [K, or input units].
TERMINAL_TOL = 1e-6
#: A reference is reachable when some u in [0, 1]^2 has it as steady output to within this [K].
REACH_TOL = 1e-6
#: IPOPT return statuses accepted as a solution.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Formulations of eq. (16); see the module notes.
FORMULATIONS = ("lifted", "multiple_shooting", "single_shooting")
#: Numeric codes of the statuses, logged as ``info["status_code"]``: IPOPT's ApplicationReturnStatus values,
#: and codes >= 100 for this module's own checks.
STATUS_CODES = {
    "Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 1, "Infeasible_Problem_Detected": 2,
    "Search_Direction_Becomes_Too_Small": 3, "Diverging_Iterates": 4, "User_Requested_Stop": 5,
    "Feasible_Point_Found": 6, "Maximum_Iterations_Exceeded": -1, "Restoration_Failed": -2,
    "Error_In_Step_Computation": -3, "Maximum_CpuTime_Exceeded": -4, "Maximum_WallTime_Exceeded": -5,
    "Not_Enough_Degrees_Of_Freedom": -10, "Invalid_Problem_Definition": -11, "Invalid_Option": -12,
    "Invalid_Number_Detected": -13, "Unrecoverable_Exception": -100, "NonIpopt_Exception_Thrown": -101,
    "Insufficient_Memory": -102, "Internal_Error": -199,
    "nonfinite_state": 101, "nonfinite_model_output": 102, "nonfinite_solution": 103, "exception": 104,
    "not_solved": 105, "unknown": 199,
}

_IPOPT_QUIET = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}


def stage_cost(y, u, r, lam: float = LAMBDA):
    r"""Stage cost of eq. (14), :math:`l(y, u, r) = (y - r)^2 + \lambda (u^{heat} + u^{cool})`.

    Works on floats, numpy arrays (``u`` with last dimension 2, broadcast against ``y``) and CasADi
    expressions (``u`` a 2-vector).
    """
    if isinstance(u, ca.SX | ca.MX | ca.DM):
        return (y - r) ** 2 + lam * (u[0] + u[1])
    u = np.asarray(u, dtype=float)
    return (np.asarray(y, dtype=float) - r) ** 2 + lam * (u[..., 0] + u[..., 1])


# ----------------------------------------------------------------------------------------------------------
# The two models behind one interface
# ----------------------------------------------------------------------------------------------------------
class _Model:
    """What the MPC needs from a model: CasADi f, g (and eta), sizes, steady-state structure, weights."""

    def __init__(self, model):
        if isinstance(model, LinearModel):
            self.kind = "linear"
        elif isinstance(model, NNARX):
            self.kind = "nnarx"
            if model.n_y != 1 or model.n_u != 2:
                raise ValueError(f"MPC: the NNARX must have n_y = 1 (T_feed) and n_u = 2 (u_heat, u_cool), "
                                 f"got n_y={model.n_y}, n_u={model.n_u}")
        else:
            raise ValueError(f"MPC: model must be a tcu_lib.linear.LinearModel or a tcu_lib.nnarx.NNARX, got "
                             f"{type(model).__name__}")
        if not math.isclose(float(model.dt), PERIOD_S):
            raise ValueError(f"MPC: model.dt must be {PERIOD_S} s (the controller period), got {model.dt!r}")
        self.model = model
        fns = model.to_casadi()
        self.f, self.g, self.eta = fns["f"], fns["g"], fns.get("eta")
        self.nx, self.nu = int(model.nx), 2
        self.N = model.N if self.kind == "nnarx" else None
        # entries of the terminal state the soft terminal constraint may relax: the whole state of eq. (4);
        # the outputs y_{k-N+1..k} of eq. (7) (its input entries can always be met, see _OCP)
        self.soft_entries = list(range(self.nx)) if self.kind == "linear" else list(range(0, self.nx, 3))
        self.default_r_range = (-math.inf, math.inf)
        if self.kind == "nnarx" and model.scaling_fitted:
            # the output range of the training data (the min-max scaling): outside it the network extrapolates
            *_, yb, ys = self.weights()
            self.default_r_range = (yb - ys, yb + ys)

    def weights(self) -> tuple:
        """NNARX weights and scaling as float64 numpy: W1, U1, b1, U0 (flat), b0, x_bias, x_scale, u_bias,
        u_scale, y_bias, y_scale (the last two and b0 as floats: one output)."""
        mdl = self.model
        a = lambda t: t.detach().to(dtype=torch.float64).cpu().numpy().copy()
        return (a(mdl.W1), a(mdl.U1), a(mdl.b1), a(mdl.U0).ravel(), float(a(mdl.b0)[0]), a(mdl.x_bias),
                a(mdl.x_scale), a(mdl.u_bias), a(mdl.u_scale), float(a(mdl.y_bias)[0]),
                float(a(mdl.y_scale)[0]))

    def x_of(self, y: float, u) -> np.ndarray:
        """State of the steady state with output y and input u (eq. 4: [y, y]; eq. 7: [y; u] N times)."""
        if self.kind == "linear":
            return np.array([y, y], dtype=float)
        return np.tile(np.concatenate([[y], np.asarray(u, dtype=float)]), self.N)

    def y_of(self, x) -> float:
        """Output g(x)."""
        return float(self.g(np.asarray(x, dtype=float)))

    def steady_residual(self, y: float, u) -> float:
        """eta([y; u; ...; y; u], u) - y: zero iff y is a steady output for the input u (NNARX)."""
        return float(self.eta(self.x_of(y, u), np.asarray(u, dtype=float))) - y


def _as_model(model) -> _Model:
    return model if isinstance(model, _Model) else _Model(model)


# ----------------------------------------------------------------------------------------------------------
# Economic equilibrium, eq. (15)
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Equilibrium:
    r"""A solution of eq. (15).

    Attributes
    ----------
    r : float
        Reference [degC].
    x : ndarray (nx,)
        Steady state :math:`x^{eq}`.
    u : ndarray (2,)
        Steady input :math:`u^{eq}`.
    y : float
        Steady output :math:`y^{eq} = g(x^{eq})` [degC]. It differs from r by the economic offset (eq. 15
        trades tracking against energy: a few hundredths of a kelvin for the TCU), or by about the gap when r
        is unreachable.
    cost : float
        :math:`l(y^{eq}, u^{eq}, r)` [K^2].
    reachable : bool
        Some u in [0, 1]^2 holds the output exactly at r (gap <= :data:`REACH_TOL`).
    gap : float
        :math:`\min_{u \in \mathcal U}` |steady output at u - r| [K]; 0 when reachable.
    residual : float
        max :math:`|x^{eq} - f(x^{eq}, u^{eq})|`, a check of the fixed point.
    method : str
        ``"analytic"`` (linear model), ``"structured"`` (NNARX, 3 variables) or ``"nlp"`` (full state).
    """

    r: float
    x: np.ndarray
    u: np.ndarray
    y: float
    cost: float
    reachable: bool
    gap: float
    residual: float
    method: str


class Unreachable(ValueError):
    """The reference has no steady state with u in [0, 1]^2 (no u makes r a fixed point of the model).

    Attributes
    ----------
    r : float
        The reference [degC].
    nearest : Equilibrium
        The solution of eq. (15) anyway: the steady state of least stage cost, for an unreachable r a steady
        output near the closest one (an actuator saturated or the network's extreme). The MPC targets it.
    """

    def __init__(self, r: float, nearest: Equilibrium):
        self.r, self.nearest = r, nearest
        super().__init__(f"equilibrium: reference r = {r:g} degC is not reachable with u in [0, 1]^2: the "
                         f"closest steady output is {nearest.gap:.3g} K away; the least-cost steady state is "
                         f"y = {nearest.y:.4g} degC at u = ({nearest.u[0]:.3g}, {nearest.u[1]:.3g})")


class EquilibriumSolver:
    r"""Eq. (15) for one model, built once and solved for any reference.

    * Linear model (eq. 4): :math:`x = f(x, u)` means :math:`b_h u^{heat} + b_c u^{cool} = 0` and
      :math:`x^1 = x^2`, so every temperature is a steady state with u = 0, and the unique minimiser of
      :math:`l \ge 0` is :math:`x^{eq} = [r, r]`, :math:`u^{eq} = 0`, :math:`y^{eq} = r` (cost 0). Returned in
      closed form (``method="analytic"``); every r is reachable.
    * NNARX (eq. 7): a steady state repeats one block, :math:`x^{eq} = [y; u; \dots; y; u]`, so eq. (15) is
      the 3-variable NLP

      .. math::  \min_{y,\ u \in \mathcal U} (y - r)^2 + \lambda (u^{heat} + u^{cool}) \quad
                 \text{s.t.} \quad y = \eta([y; u; \dots; y; u], u)

      (``method="structured"``), solved by IPOPT from several starts since it is nonconvex (y = r with
      u = (0, 0), (0.3, 0), (0, 0.3), and the input of the steady state closest to r); the lowest cost wins.
      Reachability is a second small problem, :math:`\min_{u \in \mathcal U,\ t} t` s.t.
      :math:`|\eta([r; u; \dots], u) - r| \le t`, from five starts: r is reachable iff the smallest residual
      found is at most :data:`REACH_TOL`.
    * ``method="nlp"`` (either model): eq. (15) with the full state as variables,
      :math:`\min_{x, u} l(g(x), u, r)` s.t. :math:`x = f(x, u)`, from the same starts: the independent check
      of the two routes above.

    Parameters
    ----------
    model : LinearModel or NNARX
    lam : float
        :math:`\lambda` of eq. (14).
    method : {"auto", "nlp"}
        ``"auto"``: analytic (linear) or structured (NNARX); ``"nlp"``: the full-state NLP.
    """

    #: starts of the economic NLP (u_heat, u_cool), with y = r
    STARTS = ((0.0, 0.0), (0.3, 0.0), (0.0, 0.3))
    #: starts of the reachability problem
    REACH_STARTS = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.3, 0.0), (0.0, 0.3))

    def __init__(self, model, lam: float = LAMBDA, method: str = "auto"):
        self.m = m = _as_model(model)
        self.lam = _positive(lam, "lam", allow_zero=True)
        if method not in ("auto", "nlp"):
            raise ValueError(f"EquilibriumSolver: method must be 'auto' or 'nlp', got {method!r}")
        self.method = "nlp" if method == "nlp" else ("analytic" if m.kind == "linear" else "structured")
        # tight tolerance on the unscaled problem (K and inputs in [0, 1] are well scaled): the result is a
        # target the MPC must hit to TERMINAL_TOL. bound_relax_factor 0: u stays inside [0, 1]^2, so no
        # clipping afterwards moves the fixed point (which _polish then refines to round-off)
        opts = {**_IPOPT_QUIET, "ipopt.tol": 1e-12, "ipopt.max_iter": 300, "ipopt.nlp_scaling_method": "none",
                "ipopt.bound_relax_factor": 0.0}
        r = ca.SX.sym("r")
        if self.method == "structured":
            v = ca.SX.sym("v", 3)  # (y, u_heat, u_cool)
            # min l(y, u, r) s.t. y = eta([y; u; ...; y; u], u)   (eq. 15 at the steady state of eq. 7)
            self._econ = ca.nlpsol("eq15_structured", "ipopt", {
                "x": v, "p": r, "f": stage_cost(v[0], v[1:3], r, self.lam),
                "g": v[0] - m.eta(ca.repmat(v, m.N, 1), v[1:3])}, opts)
        elif self.method == "nlp":
            w = ca.SX.sym("w", m.nx + 2)  # (x, u)
            x, u = w[:m.nx], w[m.nx:]
            # min l(g(x), u, r) s.t. x = f(x, u)   (eq. 15)
            self._econ = ca.nlpsol("eq15_nlp", "ipopt", {
                "x": w, "p": r, "f": stage_cost(m.g(x), u, r, self.lam), "g": x - m.f(x, u)}, opts)
        if m.kind == "nnarx":
            ys, us = ca.SX.sym("y"), ca.SX.sym("u", 2)
            h = m.eta(ca.repmat(ca.vertcat(ys, us), m.N, 1), us) - ys
            # h(y) = eta([y; u; ...], u) - y and dh/dy, for the Newton polish of the fixed point
            self._h = ca.Function("steady_residual", [ys, us], [h, ca.jacobian(h, ys)])
            q = ca.SX.sym("q", 3)  # (u_heat, u_cool, t)
            e = m.eta(ca.repmat(ca.vertcat(r, q[0:2]), m.N, 1), q[0:2]) - r
            # min t s.t. -t <= eta([r; u; ...], u) - r <= t
            self._reach = ca.nlpsol("eq15_reach", "ipopt", {
                "x": q, "p": r, "f": q[2], "g": ca.vertcat(q[2] + e, q[2] - e)}, opts)

    def reach_gap(self, r: float) -> tuple[float, np.ndarray]:
        """:math:`\\min_{u \\in \\mathcal U}` |steady output at u - r| [K] and the minimising u."""
        r = _finite(r, "r")
        if self.m.kind == "linear":
            return 0.0, np.zeros(2)  # u = 0 holds any temperature (eq. 4)
        best_t, best_u = math.inf, np.zeros(2)
        for u0 in self.REACH_STARTS:
            t0 = abs(self.m.steady_residual(r, u0))
            sol = self._reach(x0=[*u0, t0 + 1.0], p=r, lbx=[0.0, 0.0, 0.0], ubx=[1.0, 1.0, math.inf],
                              lbg=0.0, ubg=math.inf)
            u = np.clip(np.array(sol["x"]).ravel()[:2], 0.0, 1.0)
            # the true residual at the returned u (not the solver's t, loose if IPOPT failed)
            t = abs(self.m.steady_residual(r, u)) if np.all(np.isfinite(u)) else math.inf
            if t < best_t:
                best_t, best_u = t, u
            if best_t <= REACH_TOL:
                break
        return best_t, best_u

    def _polish(self, y: float, u: np.ndarray) -> float:
        """Newton on h(y) = eta([y; u; ...], u) - y for fixed u: the steady output to round-off (~1e-13 K)."""
        for _ in range(8):
            h, dh = (float(v) for v in self._h(y, u))
            if abs(h) <= 1e-13 * max(1.0, abs(y)) or dh == 0.0:
                break
            y -= h / dh
        return y

    def solve(self, r: float) -> Equilibrium:
        """Solve eq. (15) for reference ``r`` [degC]; an unreachable r is reported, not raised."""
        r = _finite(r, "r")
        m = self.m
        gap, u_near = self.reach_gap(r)
        if self.method == "analytic":
            # eq. (4): x = f(x, u) <=> b_h u_h + b_c u_c = 0 and x1 = x2; l >= 0 vanishes at x = [r, r], u = 0
            x, u = np.array([r, r]), np.zeros(2)
        else:
            best_f, best_w = math.inf, None
            for u0 in (*self.STARTS, tuple(u_near)):
                if self.method == "structured":
                    w0, lbx, ubx = [r, *u0], [-math.inf, 0.0, 0.0], [math.inf, 1.0, 1.0]
                else:
                    w0 = [*m.x_of(r, u0), *u0]
                    lbx, ubx = [-math.inf] * m.nx + [0.0, 0.0], [math.inf] * m.nx + [1.0, 1.0]
                sol = self._econ(x0=w0, p=r, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
                w, f = np.array(sol["x"]).ravel(), float(sol["f"])
                if self._econ.stats()["success"] and np.all(np.isfinite(w)) and f < best_f - 1e-12:
                    best_f, best_w = f, w
            if best_w is None:
                # no start converged (not seen in practice): the steady state closest to r, not a wrong point
                u = u_near
                x = m.x_of(r if m.kind == "linear" else self._polish(r, u), u)
            elif self.method == "structured":
                u = np.clip(best_w[1:3], 0.0, 1.0)
                x = m.x_of(self._polish(best_w[0], u), u)
            else:
                u = np.clip(best_w[m.nx:], 0.0, 1.0)
                x = best_w[:m.nx]
        y = m.y_of(x)
        # max |x - f(x, u)|: the fixed-point check of the result
        residual = float(np.max(np.abs(x - np.array(m.f(x, u)).ravel())))
        return Equilibrium(r=r, x=np.asarray(x, dtype=float), u=np.asarray(u, dtype=float), y=y,
                           cost=float(stage_cost(y, u, r, self.lam)), reachable=bool(gap <= REACH_TOL),
                           gap=float(gap), residual=residual, method=self.method)


def equilibrium(model, r: float, lam: float = LAMBDA) -> tuple[np.ndarray, np.ndarray, float]:
    r"""The economic equilibrium of eq. (15) for reference ``r``.

    Parameters
    ----------
    model : LinearModel or NNARX
    r : float
        Reference temperature [degC].
    lam : float
        :math:`\lambda` of eq. (14).

    Returns
    -------
    x_eq : ndarray (nx,)
    u_eq : ndarray (2,)
    y_eq : float
        See :class:`Equilibrium`; :class:`EquilibriumSolver` describes the method (and is the class to use
        for many references: it builds the problems once).

    Raises
    ------
    Unreachable
        (a ``ValueError``) when no u in [0, 1]^2 makes r a steady output; ``exc.nearest`` holds the
        least-cost steady state.
    ValueError
        Non-finite ``r`` or ``lam``, or an unsupported model.

    Examples
    --------
    >>> import numpy as np
    >>> from tcu_lib.linear import LinearModel
    >>> lin = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    >>> equilibrium(lin, 55.0)
    (array([55., 55.]), array([0., 0.]), 55.0)
    """
    eq = EquilibriumSolver(model, lam).solve(r)
    if not eq.reachable:
        raise Unreachable(eq.r, eq)
    return eq.x, eq.u, eq.y


# ----------------------------------------------------------------------------------------------------------
# The OCP of eq. (16), built once per model / horizon / formulation
# ----------------------------------------------------------------------------------------------------------
class _Blocks:
    """Named blocks of a flat vector (decision variables or constraints): offsets, packing, unpacking."""

    def __init__(self):
        self.slices: dict[str, slice] = {}
        self.shapes: dict[str, tuple[int, int]] = {}
        self.n = 0

    def add(self, name: str, rows: int, cols: int = 1) -> None:
        self.slices[name] = slice(self.n, self.n + rows * cols)
        self.shapes[name] = (rows, cols)
        self.n += rows * cols

    def get(self, v: np.ndarray, name: str) -> np.ndarray:
        """Block ``name`` of the flat vector ``v`` as a (rows, cols) array (CasADi's column-major order)."""
        return np.reshape(v[self.slices[name]], self.shapes[name], order="F")

    def put(self, v: np.ndarray, name: str, value) -> None:
        v[self.slices[name]] = np.reshape(np.asarray(value, dtype=float), self.shapes[name]).ravel(order="F")


class _OCP:
    r"""One NLP of eq. (16), built once; parameters p = [x (nx), r, x_eq (nx), rho, w] (w: stage-cost factor).

    Decision blocks: ``U`` (2, Np) always; ``Y`` (1, Np) = :math:`\bar y_1..\bar y_{N_p}` (lifted NNARX) or
    ``X`` (nx, Np+1) (multiple shooting) or nothing (single shooting / condensed); the terminal slacks ``sp``,
    ``sm`` (one per *softened* entry of :math:`\bar x_{N_p}`). Constraint blocks: ``dyn`` (the model) and
    ``term`` (:math:`\bar x_{N_p} - x^{eq} = s^+ - s^-` on the softened entries, ``= 0`` on the others).

    Softened entries: all of the linear model's state; the *output* entries of the NNARX state. The input
    entries of the NNARX terminal state are the last N planned inputs, and :math:`u^{eq} \in \mathcal U`, so
    they can always be met: they stay hard (in the lifted form as bounds :math:`\bar u_i = u^{eq}` for
    :math:`i \ge N_p - N`, which IPOPT removes from the problem).
    """

    def __init__(self, m: _Model, Np: int, lam: float, formulation: str, derivatives: str = "auto"):
        self.m, self.Np, self.lam, self.formulation = m, Np, lam, formulation
        nx, nu = m.nx, m.nu
        self.soft = m.soft_entries  # indices of the softened entries of x_Np
        ns = len(self.soft)
        self.np_ = 2 * nx + 3
        p = ca.SX.sym("p", self.np_)
        x0, r, x_eq, rho, w_cost = p[0:nx], p[nx], p[nx + 1:2 * nx + 1], p[2 * nx + 1], p[2 * nx + 2]
        self.lifted = formulation == "lifted" and m.kind == "nnarx"
        V = _Blocks()
        V.add("U", nu, Np)
        if self.lifted:
            V.add("Y", 1, Np)
        elif formulation == "multiple_shooting":
            V.add("X", nx, Np + 1)
        V.add("sp", ns)
        V.add("sm", ns)
        self.V = V
        w = ca.SX.sym("w", V.n)
        blk = {name: ca.reshape(w[s], *V.shapes[name]) for name, s in V.slices.items()}
        U, sp, sm = blk["U"], blk["sp"], blk["sm"]

        if self.lifted:
            # z_i = [x_i; u_i] as indices into [w; p]: x_i = [y_{i-N+1}; u_{i-N}; ...; y_i; u_{i-1}] (eq. 7)
            # is a selection of measured past data (in p, from x) and decision variables (Y, U)
            self.z_index = _lifted_z_index(m.N, Np, V, V.n)
            wp = ca.vertcat(w, p)
            y_path = [x0[nx - 3]] + [blk["Y"][i] for i in range(Np)]  # y_0 (measured) .. y_Np
            # y_{i+1} = eta(x_i, u_i), i = 0..Np-1  (eq. 6; the shift part of eq. 8 is the selection above)
            dyn = ca.vertcat(*[blk["Y"][i] - m.eta(wp[idx[:nx]], wp[idx[nx:]]) for i, idx in
                               enumerate(self.z_index)])
            x_N = wp[_lifted_x_index(m.N, Np, V, V.n)]
            # input entries of x_Np: bounds (see bounds()); output entries: rows with slacks
            term = x_N[self.soft] - x_eq[self.soft] - sp + sm
        else:
            if formulation == "multiple_shooting":
                X = blk["X"]
                # x_0 = x (16b); x_{i+1} = f(x_i, u_i) (16c)
                dyn = ca.vertcat(X[:, 0] - x0, *[X[:, i + 1] - m.f(X[:, i], U[:, i]) for i in range(Np)])
                xs = [X[:, i] for i in range(Np + 1)]
            else:  # single shooting / condensed: x_{i+1} = f(x_i, u_i) substituted
                xs = [x0]
                for i in range(Np):
                    xs.append(m.f(xs[-1], U[:, i]))
                dyn = ca.SX(0, 1)
            y_path = [m.g(xi) for xi in xs]
            x_N = xs[-1]
            E = np.zeros((nx, ns))
            E[self.soft, np.arange(ns)] = 1.0
            # (16e), softened entries: x_Np - x_eq = s+ - s-
            term = x_N - x_eq - ca.DM(E) @ (sp - sm)
        G = _Blocks()
        # dyn as (rows, stages): one output per stage (lifted), [x_0 - x, x_{i+1} - f] (multiple shooting)
        G.add("dyn", *((1, Np) if self.lifted else (nx, Np + 1) if formulation == "multiple_shooting"
                       else (0, 0)))
        G.add("term", term.numel())
        self.G = G
        # (16a): sum_{i=0}^{Np-1} l(g(x_i), u_i, r), eq. (14)
        stage = sum(stage_cost(y_path[i], U[:, i], r, lam) for i in range(Np))
        penalty = rho * (ca.sum1(sp) + ca.sum1(sm))
        self.nlp = {"x": w, "p": p, "f": w_cost * stage + penalty, "g": ca.vertcat(dyn, term)}
        # evaluation of a solution: outputs y_0..y_Np, terminal state, both cost parts
        self.evaluate = ca.Function("ocp_evaluate", [w, p], [ca.vertcat(*y_path), x_N, stage, penalty],
                                    ["w", "p"], ["y", "x_N", "stage", "penalty"])
        # open-loop rollout x_1..x_Np under a given input sequence (for consistent initial guesses)
        self.rollout = m.f.mapaccum("rollout", Np)
        self.outputs = m.g.map(Np)
        # hand-written derivatives of the lifted NNARX problem (matrix form; the tests compare them with
        # CasADi's own derivatives of self.nlp); derivatives="casadi" keeps CasADi's
        self.options: dict = {}
        if self.lifted and derivatives == "auto":
            self.options = {"jac_g": _lifted_jacobian(m, self), "hess_lag": _lifted_hessian(m, self)}

    # -- vectors for nlpsol ---------------------------------------------------------------------------------
    def param(self, x0, r, x_eq, rho, w_cost) -> np.ndarray:
        return np.concatenate([x0, [r], x_eq, [rho, w_cost]])

    def bounds(self, hard: bool, eq: Equilibrium) -> tuple[np.ndarray, np.ndarray]:
        V = self.V
        lbx = np.full(V.n, -np.inf)
        ubx = np.full(V.n, np.inf)
        lo, hi = np.zeros((2, self.Np)), np.ones((2, self.Np))  # (16d): u in [0, 1]^2
        if self.lifted:
            # input entries of x_Np = x_eq: the last N inputs equal u_eq (bounds lb = ub)
            lo[:, self.Np - self.m.N:] = hi[:, self.Np - self.m.N:] = eq.u[:, None]
        lbx[V.slices["U"]], ubx[V.slices["U"]] = lo.ravel(order="F"), hi.ravel(order="F")
        for s in ("sp", "sm"):
            lbx[V.slices[s]] = 0.0
            ubx[V.slices[s]] = 0.0 if hard else np.inf  # hard: slacks fixed to 0, eq. (16e) exactly
        return lbx, ubx

    def guess(self, x0: np.ndarray, U: np.ndarray, eq: Equilibrium, hard: bool) -> np.ndarray:
        """Primal guess from an input plan U (Np, 2): the model's rollout from x0 fills the states/outputs."""
        U = np.clip(np.asarray(U, dtype=float), 0.0, 1.0).copy()
        if self.lifted:
            U[self.Np - self.m.N:] = eq.u  # the fixed terminal inputs
        X = np.array(self.rollout(x0, U.T))  # (nx, Np): x_1 .. x_Np
        w = np.zeros(self.V.n)
        self.V.put(w, "U", U.T)
        if "Y" in self.V.slices:
            self.V.put(w, "Y", np.array(self.outputs(X)))
        if "X" in self.V.slices:
            self.V.put(w, "X", np.column_stack([x0, X]))
        if not hard:
            d = (X[:, -1] - eq.x)[self.soft]
            self.V.put(w, "sp", np.maximum(d, 0.0))
            self.V.put(w, "sm", np.maximum(-d, 0.0))
        return w

    def shift(self, prev: MPCSolution, x0: np.ndarray, eq: Equilibrium) -> tuple[np.ndarray, ...]:
        """The previous solution shifted by one step with the equilibrium appended (primal, multipliers)."""
        V, G = self.V, self.G
        w, lam_x, lam_g = prev.w.copy(), prev.lam_x.copy(), prev.lam_g.copy()

        def shift_cols(vec, blocks, name, last=None):
            A = blocks.get(vec, name)
            blocks.put(vec, name, np.column_stack([A[:, 1:], A[:, -1] if last is None else last]))

        shift_cols(w, V, "U", eq.u)
        shift_cols(lam_x, V, "U")
        if "Y" in V.slices:
            shift_cols(w, V, "Y", [eq.y])
            shift_cols(lam_g, G, "dyn")
        if "X" in V.slices:
            shift_cols(w, V, "X", eq.x)
            X = V.get(w, "X")
            X[:, 0] = x0  # so that x_0 = x (16b) holds at the guess
            V.put(w, "X", X)
            # dyn = [x_0 - x, x_1 - f(x_0, u_0), ...]: shift the per-step blocks after the first
            D = G.get(lam_g, "dyn")
            D[:, 1:] = np.column_stack([D[:, 2:], D[:, -1]])
            G.put(lam_g, "dyn", D)
        return w, lam_x, lam_g


def _lifted_x_index(N: int, i: int, V: _Blocks, n: int) -> list[int]:
    """Indices into [w; p] of the lifted NNARX state x_i (p starts with the measured state x, eq. 7).

    Sequence position mp = i + j (block j of x_i) holds y_{mp-N+1} and u_{mp-N}: measured (block mp of x) for
    mp < N, else the decision variables Y[mp-N] and U[:, mp-N].
    """
    Y0, U0 = V.slices["Y"].start, V.slices["U"].start
    idx = []
    for j in range(N):
        mp = i + j
        if mp < N:
            idx += [n + 3 * mp, n + 3 * mp + 1, n + 3 * mp + 2]
        else:
            idx += [Y0 + mp - N, U0 + 2 * (mp - N), U0 + 2 * (mp - N) + 1]
    return idx


def _lifted_z_index(N: int, Np: int, V: _Blocks, n: int) -> list[list[int]]:
    """Indices into [w; p] of z_i = [x_i; u_i], i = 0..Np-1, the arguments of eta in stage i."""
    U0 = V.slices["U"].start
    return [_lifted_x_index(N, i, V, n) + [U0 + 2 * i, U0 + 2 * i + 1] for i in range(Np)]


def _first_layer(m: _Model, ocp: _OCP) -> tuple:
    """Symbols and the first layer of every stage at once: a_i = A z_i + c (10 x Np), h = tanh(a).

    A = [U_1 / x_scale, W_1 / u_scale] and c = b_1 - U_1 x_bias / x_scale - W_1 u_bias / u_scale carry the
    min-max scaling, so that z is in plant units (eq. 10 as :meth:`NNARX.to_casadi` builds it).
    """
    W1, U1, b1, U0, _b0, xb, xs, ub, us, _yb, ys = m.weights()
    A = np.hstack([U1 / xs, W1 / us])
    c = b1 - U1 @ (xb / xs) - W1 @ (ub / us)
    w, p = ca.MX.sym("x", ocp.V.n), ca.MX.sym("p", ocp.np_)
    Zm = ca.reshape(ca.vertcat(w, p)[[k for idx in ocp.z_index for k in idx]], A.shape[1], ocp.Np)
    h = ca.tanh(ca.mtimes(ca.DM(A), Zm) + ca.repmat(ca.DM(c), 1, ocp.Np))
    return w, p, A, U0, ys, h


def _sparse_mx(rows: list[int], cols: list[int], values: ca.MX, shape: tuple[int, int]) -> ca.MX:
    """An MX sparse matrix with nonzeros ``values[k]`` at ``(rows[k], cols[k])`` (no duplicates)."""
    sp = ca.Sparsity.triplet(shape[0], shape[1], rows, cols)
    # the pattern stores its nonzeros column by column: find which triplet lands in each slot
    order = np.array(ca.DM.triplet(rows, cols, ca.DM(np.arange(len(rows)) + 1.0), *shape).nonzeros())
    return ca.MX(sp, values[(order.astype(int) - 1).tolist()])


def _lifted_jacobian(m: _Model, ocp: _OCP) -> ca.Function:
    r"""Constraints of the lifted NNARX problem and their Jacobian, written with matrix operations.

    :math:`\partial (y_{i+1} - \eta(z_i)) / \partial z_i = -y_s (U_0 \odot (1 - \tanh^2 a_i)) A` (eqs. 9-10)
    for all stages in one product; the other entries (1 for :math:`y_{i+1}`, the terminal rows) are constant.
    """
    V, G, Np, n, nx = ocp.V, ocp.G, ocp.Np, ocp.V.n, m.nx
    w, p, A, U0, ys, h = _first_layer(m, ocp)
    _W1, _U1, _b1, _U0, b0, *_rest, yb, _ys = m.weights()
    Y = w[V.slices["Y"]]
    y_hat = yb + ys * (ca.mtimes(ca.DM(U0.reshape(1, -1)), h).T + b0)  # eta, one per stage
    x_N = ca.vertcat(w, p)[_lifted_x_index(m.N, Np, V, n)]
    x_eq = p[nx + 1:2 * nx + 1]
    g = ca.vertcat(Y - y_hat, x_N[ocp.soft] - x_eq[ocp.soft] - w[V.slices["sp"]] + w[V.slices["sm"]])
    # d eta_i / d z_i, all stages: (nz x Np)
    dz = ca.mtimes(ca.DM(A.T), (1.0 - h * h) * ca.repmat(ca.DM(U0.reshape(-1, 1)), 1, Np)) * ys
    rows, cols, src = [], [], []  # src >= 0: entry of vec(-dz); -1: constant +1; -2: constant -1
    Yi = V.slices["Y"].start
    for i, idx in enumerate(ocp.z_index):
        rows.append(i), cols.append(Yi + i), src.append(-1)
        for q, k in enumerate(idx):
            if k < n:
                rows.append(i), cols.append(k), src.append(i * A.shape[1] + q)
    x_N_index = _lifted_x_index(m.N, Np, V, n)
    for j, e in enumerate(ocp.soft):
        row = G.slices["term"].start + j
        rows += [row, row, row]
        cols += [x_N_index[e], V.slices["sp"].start + j, V.slices["sm"].start + j]
        src += [-1, -2, -1]
    vals = ca.vertcat(-ca.vec(dz), ca.DM([1.0, -1.0]))
    nd = A.shape[1] * Np
    pick = [s if s >= 0 else (nd if s == -1 else nd + 1) for s in src]
    J = _sparse_mx(rows, cols, vals[pick], (G.n, n))
    return ca.Function("jac_g", [w, p], [g, J], ["x", "p"], ["g", "jac_g_x"])


def _lifted_hessian(m: _Model, ocp: _OCP) -> ca.Function:
    r"""Exact Hessian of the Lagrangian of the lifted NNARX problem, written with matrix operations.

    With :math:`a_i = A z_i + c` and :math:`\eta(z) = y_b + y_s (U_0 \tanh(a) + b_0)` (eqs. 9-10),

    .. math::  \nabla^2_z \eta(z_i) = y_s A^\top \mathrm{diag}\big(U_0^\top \odot \tanh''(a_i)\big) A,
               \qquad \tanh'' = -2 \tanh (1 - \tanh^2)

    so the Hessian of :math:`\sigma f + \sum_i \lambda_i (y_{i+1} - \eta(z_i)) + \dots` is
    :math:`2 \sigma w` on :math:`y_1..y_{N_p-1}` minus :math:`\lambda_i \nabla^2 \eta(z_i)` added at the
    variables in :math:`z_i`. Entry (p, q) of a stage block is :math:`\sum_j A_{jp} A_{jq} c_{ij}`: one dense
    product K C (K: 351 x 10 constant, C: 10 x N_p) for all stages, then a constant sparse map that adds the
    overlapping blocks. CasADi's own (SX, entry by entry) Hessian of the same problem takes about 5x longer
    per evaluation; the tests check that both agree.
    """
    V, G, Np, n = ocp.V, ocp.G, ocp.Np, ocp.V.n
    w, p, A, U0, ys, h = _first_layer(m, ocp)
    nz, nh = A.shape[1], A.shape[0]
    pairs = [(a, b) for b in range(nz) for a in range(b + 1)]
    K = np.array([[A[j, a] * A[j, b] for j in range(nh)] for a, b in pairs])
    Y0 = V.slices["Y"].start
    slot: dict[tuple[int, int], int] = {}
    rows, cols = [], []
    for i, idx in enumerate(ocp.z_index):
        for k, (a, b) in enumerate(pairs):
            if idx[a] < n and idx[b] < n:  # both decision variables (else a parameter: no Hessian entry)
                key = (min(idx[a], idx[b]), max(idx[a], idx[b]))
                rows.append(slot.setdefault(key, len(slot)))
                cols.append(i * len(pairs) + k)
    ydiag_keys = [(Y0 + i - 1, Y0 + i - 1) for i in range(1, Np)]  # (y_i - r)^2, i = 1..Np-1
    for key in ydiag_keys:
        slot.setdefault(key, len(slot))
    scatter = ca.DM(ca.Sparsity.triplet(len(slot), Np * len(pairs), rows, cols), 1.0)
    ydiag = np.zeros(len(slot))
    ydiag[[slot[k] for k in ydiag_keys]] = 1.0
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", G.n)
    lam_dyn = lam_g[G.slices["dyn"]]
    # c_ij = -lambda_i y_s U0_j tanh''(a_ij)
    C = (-2.0 * h * (1.0 - h * h)) * ca.repmat(ca.DM(U0.reshape(-1, 1)), 1, Np) * ca.repmat(
        (-ys * lam_dyn).T, nh, 1)
    vals = ca.mtimes(scatter, ca.vec(ca.mtimes(ca.DM(K), C))) + ca.DM(ydiag) * (2.0 * lam_f * p[ocp.np_ - 1])
    keys = list(slot)
    H = _sparse_mx([k[0] for k in keys], [k[1] for k in keys], vals, (n, n))
    return ca.Function("hess_lag", [w, p, lam_f, lam_g], [H], ["x", "p", "lam:f", "lam:g"],
                       ["hess:gamma:x:x"])


def snap_inputs(u) -> np.ndarray:
    """Clip to [0, 1] and set inputs within :data:`INPUT_SNAP` of a bound to the bound.

    IPOPT's interior point leaves "off" inputs at about 1e-9 rather than 0; the delta modulator (eq. 1) would
    turn the first such value into a full 1 s actuator pulse. :meth:`MPC.step` applies this to every input it
    returns (solution or fallback); the solutions themselves are left as IPOPT returned them.
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return np.where(u < INPUT_SNAP, 0.0, np.where(u > 1.0 - INPUT_SNAP, 1.0, u))


@dataclass
class MPCSolution:
    r"""Result of one solve of eq. (16) (:meth:`MPC.solve`).

    Attributes
    ----------
    u0 : ndarray (2,)
        First input :math:`\bar u_0` (eq. 17), in [0, 1]^2; NaN when the solve failed.
    u_plan : ndarray (Np, 2)
        :math:`\bar u_0 .. \bar u_{N_p-1}`.
    y_plan : ndarray (Np + 1,)
        Predicted outputs :math:`\bar y_0 = g(x), \bar y_1, .., \bar y_{N_p} = g(\bar x_{N_p})` [degC]:
        ``y_plan[0]`` is the output of the current state, ``y_plan[-1]`` the terminal one.
    x_terminal : ndarray (nx,)
        :math:`\bar x_{N_p}`.
    objective : float
        The cost of eq. (16), :math:`\sum_{i<N_p} l(\bar y_i, \bar u_i, r)` [K^2], without the penalty.
    penalty : float
        :math:`\rho \sum (s^+ + s^-)` (0 for a hard solve; 0 up to round-off when the terminal equality
        holds).
    status : str
        IPOPT's return status, or one of this module's checks (keys of :data:`STATUS_CODES`).
    success : bool
        IPOPT succeeded and every returned number is finite.
    iterations : int
        IPOPT iterations, summed over the solves of this call.
    solve_time : float
        Wall time of the :meth:`MPC.solve` call [s] (initial guess, IPOPT, checks).
    terminal_violation : float
        :math:`\max |\bar x_{N_p} - x^{eq}|` of the returned plan.
    terminal_relaxed : bool
        The terminal equality does not hold (violation > :data:`TERMINAL_TOL`): the soft constraint acted.
    terminal : str
        "soft" or "hard".
    r : float
        The reference of this solve [degC].
    x0 : ndarray (nx,)
        The state it started from.
    equilibrium : Equilibrium or None
        The target (``x``, ``u``, ``y``, ``reachable``); also as ``x_eq``, ``u_eq``, ``y_eq``.
    lam_terminal : float
        Largest magnitude of the multipliers of the softened terminal equalities (compare with rho).
    start : str
        Initial guess of the kept solution: "cold", "shifted", "shifted+dual" or "given".
    n_solves : int
        IPOPT calls made (2 when a second guess was tried, 0 when the checks stopped the solve).
    cost_weight : float
        Factor of the stage cost in this solve (1, except in feasibility checks).
    """

    u0: np.ndarray
    u_plan: np.ndarray
    y_plan: np.ndarray
    x_terminal: np.ndarray
    objective: float
    penalty: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    terminal_violation: float
    terminal_relaxed: bool
    terminal: str
    r: float
    x0: np.ndarray
    equilibrium: Equilibrium | None
    lam_terminal: float = math.nan
    start: str = "cold"
    n_solves: int = 1
    cost_weight: float = 1.0
    w: np.ndarray | None = field(default=None, repr=False)  # primal solution (for the warm start)
    lam_x: np.ndarray | None = field(default=None, repr=False)
    lam_g: np.ndarray | None = field(default=None, repr=False)

    @property
    def x_eq(self) -> np.ndarray | None:
        return None if self.equilibrium is None else self.equilibrium.x

    @property
    def u_eq(self) -> np.ndarray | None:
        return None if self.equilibrium is None else self.equilibrium.u

    @property
    def y_eq(self) -> float:
        return math.nan if self.equilibrium is None else self.equilibrium.y

    @property
    def nlp_objective(self) -> float:
        """What IPOPT minimised: cost_weight * objective + penalty."""
        return self.cost_weight * self.objective + self.penalty

    @property
    def status_code(self) -> int:
        """:data:`STATUS_CODES` of :attr:`status`."""
        return STATUS_CODES.get(self.status, STATUS_CODES["unknown"])


# ----------------------------------------------------------------------------------------------------------
# The controller
# ----------------------------------------------------------------------------------------------------------
class MPC:
    r"""Economic MPC of eqs. (14)-(18) with a :class:`~tcu_lib.linear.LinearModel` or an
    :class:`~tcu_lib.nnarx.NNARX` (the module notes describe the formulations, the soft terminal constraint
    and the fallbacks).

    Parameters
    ----------
    model : LinearModel or NNARX
        The prediction model (``to_casadi()``, ``nx``, ``dt`` = 6 s).
    horizon : int
        :math:`N_p` (paper: 30); at least N for the NNARX.
    lam : float
        :math:`\lambda` of eq. (14) (paper: 50).
    formulation : {"lifted", "multiple_shooting", "single_shooting"}
        How eq. (16) is handed to IPOPT (the same problem; different speed).
    terminal : {"soft", "hard"}
        Terminal constraint of :meth:`step` and default of :meth:`solve`: exact l1 penalty, or equality.
    rho : float
        Weight of the l1 penalty [K^2 per K].
    dual_warm_start : bool
        Also pass the shifted multipliers to IPOPT (``warm_start_init_point``) while the target is unchanged.
        False: the paper's primal warm start only.
    second_guess : bool
        After a change of the target also solve from the equilibrium guess and keep the lower cost.
    max_iter : int
        IPOPT ``max_iter`` per solve.
    max_wall_time : float
        IPOPT ``max_wall_time`` per solve [s] (a soft cap; the simulator enforces the 3 s budget). The second
        guess is skipped when the first solve used more than half of it.
    tol : float
        IPOPT ``tol``.
    r_range : (float, float), optional
        References outside are clipped (event ``reference_out_of_range``). Default: the NNARX's training
        output range (its scaling), unbounded for the linear model.
    u_init : (float, float)
        Input assumed before the first tick (the simulator's ``u_init``; fills the NNARX input history).
    ipopt_options : dict, optional
        Extra IPOPT options (names without the ``ipopt.`` prefix) for every solve.

    Attributes
    ----------
    period_s : int
        6 [s]: the simulator calls :meth:`step` every 6 s.
    event : str
        "" or the fallbacks of the last :meth:`step` (module notes).
    info : dict of float
        Logged by the simulator per tick: ``solve_time`` [s] (the whole step), ``ipopt_time`` [s] (the
        solve), ``iterations``, ``objective``, ``penalty``, ``success`` (0/1), ``status_code``
        (:data:`STATUS_CODES`), ``terminal_violation``, ``terminal_relaxed`` (0/1), ``lam_terminal``,
        ``n_solves``, ``fallback`` (0/1), ``r_used``, ``y_eq``, ``u_eq_heat``, ``u_eq_cool``, ``reachable``
        (0/1), ``y_pred`` (predicted next output) and, for the linear model, the Kalman estimate ``x1_hat``,
        ``x2_hat``. Entries that do not apply to a tick are NaN.
    last : MPCSolution or None
        The solution of the last :meth:`step` or :meth:`solve`.

    Examples
    --------
    >>> import numpy as np
    >>> from tcu_lib.linear import LinearModel
    >>> mpc = MPC(LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01))
    >>> sol = mpc.solve([40.0, 40.0], 45.0)       # from 40 degC at rest to r = 45 degC
    >>> sol.success, sol.terminal_relaxed, sol.u0.round(3).tolist()
    (True, False, [1.0, 0.0])
    """

    period_s = PERIOD_S
    _INFO_KEYS = ("solve_time", "ipopt_time", "iterations", "objective", "penalty", "success", "status_code",
                  "terminal_violation", "terminal_relaxed", "lam_terminal", "n_solves", "fallback", "r_used",
                  "y_eq", "u_eq_heat", "u_eq_cool", "reachable", "y_pred")

    def __init__(self, model, horizon: int = HORIZON, lam: float = LAMBDA, *, formulation: str = "lifted",
                 terminal: str = "soft", rho: float = RHO, dual_warm_start: bool = True,
                 second_guess: bool = True, max_iter: int = 1000, max_wall_time: float = 2.5,
                 tol: float = 1e-8, r_range: tuple[float, float] | None = None,
                 u_init: tuple[float, float] = SAFE_INPUT, ipopt_options: dict | None = None):
        self.m = _Model(model)
        self.model = model
        if not isinstance(horizon, int | np.integer) or isinstance(horizon, bool) or horizon < 1:
            raise ValueError(f"MPC: horizon must be an integer >= 1, got {horizon!r}")
        if self.m.kind == "nnarx" and horizon < self.m.N:
            raise ValueError(f"MPC: horizon must be >= N = {self.m.N} for the NNARX (its terminal state, eq. "
                             f"7, holds the last N planned inputs and outputs), got {horizon!r}")
        if formulation not in FORMULATIONS:
            raise ValueError(f"MPC: formulation must be one of {FORMULATIONS}, got {formulation!r}")
        if terminal not in ("soft", "hard"):
            raise ValueError(f"MPC: terminal must be 'soft' or 'hard', got {terminal!r}")
        if not isinstance(max_iter, int | np.integer) or isinstance(max_iter, bool) or max_iter < 1:
            raise ValueError(f"MPC: max_iter must be an integer >= 1, got {max_iter!r}")
        self.horizon, self.lam = int(horizon), _positive(lam, "MPC: lam", allow_zero=True)
        self.formulation, self.terminal = formulation, terminal
        self.rho = _positive(rho, "MPC: rho")
        self.dual_warm_start, self.second_guess = bool(dual_warm_start), bool(second_guess)
        self.max_iter = int(max_iter)
        self.max_wall_time = _positive(max_wall_time, "MPC: max_wall_time")
        self.tol = _positive(tol, "MPC: tol")
        r_range = self.m.default_r_range if r_range is None else r_range
        try:
            lo, hi = (float(v) for v in r_range)
        except (TypeError, ValueError):
            raise ValueError(f"MPC: r_range must be (low, high), got {r_range!r}") from None
        if not lo < hi:
            raise ValueError(f"MPC: r_range must be (low, high) with low < high, got {r_range!r}")
        self.r_range = (lo, hi)
        self.u_init = _input(u_init, "MPC: u_init")

        self.ocp = _OCP(self.m, self.horizon, self.lam, formulation)
        # bound_relax_factor 0: by default IPOPT relaxes every bound by 1e-8; with ~60 inputs at a bound that
        # moves the terminal state by ~5e-7 K (measured against an exact QP solver). Unrelaxed, u stays inside
        # [0, 1]^2, the slacks stay >= 0 and the terminal equality holds to ~1e-12.
        cold = {**_IPOPT_QUIET, "ipopt.linear_solver": "mumps", "ipopt.max_iter": self.max_iter,
                "ipopt.max_wall_time": self.max_wall_time, "ipopt.tol": self.tol,
                "ipopt.bound_relax_factor": 0.0}
        if self.m.kind == "linear":
            # eq. (16) with eq. (4) is a QP: constant Hessian and Jacobians, evaluated once per solve
            cold.update({"ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes",
                         "ipopt.jac_d_constant": "yes"})
        cold.update({f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()})
        cold.update(self.ocp.options)  # hand-written derivatives (lifted NNARX)
        # warm: start from the shifted primal-dual point, near the end of the previous central path
        # (mu_init and pushes 1e-9: measured in the closed loop of benchmarks/bench_mpc.py, 1e-4/1e-6 took
        # about 2 more iterations per solve)
        warm = {**cold, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-9,
                **{f"ipopt.warm_start_{k}": 1e-9 for k in ("bound_push", "bound_frac", "slack_bound_push",
                                                            "slack_bound_frac", "mult_bound_push")}}
        warm.update({f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()})
        tag = f"mpc_{self.m.kind}_{formulation}"
        self._solver_cold = ca.nlpsol(f"{tag}_cold", "ipopt", self.ocp.nlp, cold)
        self._solver_warm = ca.nlpsol(f"{tag}_warm", "ipopt", self.ocp.nlp, warm) if dual_warm_start else None
        self._eq_solver = EquilibriumSolver(self.m, self.lam)
        self._eq_cache: OrderedDict[float, Equilibrium] = OrderedDict()
        self.reset()

    # -- state of the controller --------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the estimator, the warm start and the last plan (a fresh controller; the builds stay)."""
        self._warm: MPCSolution | None = None  # last successful solution: source of the shifted warm start
        self._plan: MPCSolution | None = None  # last successful plan of step(): source of the fallback
        self._plan_age = 0
        self._kf = None
        self._y_hist: deque | None = None
        self._u_hist: deque | None = None
        self._u_prev = self.u_init.copy()
        self.last: MPCSolution | None = None
        self.event = ""
        self.info: dict[str, float] = {}

    def equilibrium(self, r: float) -> Equilibrium:
        """Eq. (15) for ``r`` (cached per reference value; the last 64 are kept)."""
        key = float(r)
        if key in self._eq_cache:
            self._eq_cache.move_to_end(key)
            return self._eq_cache[key]
        eq = self._eq_solver.solve(key)
        self._eq_cache[key] = eq
        if len(self._eq_cache) > 64:
            self._eq_cache.popitem(last=False)
        return eq

    # -- one solve of eq. (16) -----------------------------------------------------------------------------
    def solve(self, x, r: float, *, x_eq: Equilibrium | None = None, terminal: str | None = None,
              initial: Any = None, rho: float | None = None, cost_weight: float = 1.0) -> MPCSolution:
        """Solve eq. (16) from state ``x`` for reference ``r``.

        Parameters
        ----------
        x : array_like (nx,)
            Current state: the Kalman estimate :math:`[\\hat x^1, \\hat x^2]` (linear), or the NNARX state of
            eq. (7) (:func:`tcu_lib.nnarx.state_from_history`).
        r : float
            Reference [degC].
        x_eq : Equilibrium, optional
            Target; default :meth:`equilibrium` (r). An unreachable r gives its nearest steady state.
        terminal : {"soft", "hard"}, optional
            Default: the controller's.
        initial : None, "cold", or array (Np, 2)
            Initial guess. None: the previous solution of this controller shifted by one step when there is
            one (and its multipliers if ``dual_warm_start`` and the target is unchanged), else "cold". "cold":
            u = u_eq over the horizon, the model's rollout from x for the states/outputs. An array: that input
            plan with the rollout (a *common* guess for comparing formulations).
        rho : float, optional
            Penalty weight (default the controller's).
        cost_weight : float
            Factor on the stage cost; 0 with rho = 1 turns eq. (16) into the feasibility problem
            :math:`\\min \\|\\bar x_{N_p} - x^{eq}\\|_1` (used by :func:`largest_feasible_step`).

        Returns
        -------
        MPCSolution
            Never raises for solver or model trouble: check ``success`` (and ``terminal_relaxed``).

        Raises
        ------
        ValueError
            ``x`` of the wrong shape, or an invalid ``terminal``, ``initial``, ``rho`` or ``cost_weight``.
        """
        t0 = time.perf_counter()
        Np = self.horizon
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.m.nx,):
            raise ValueError(f"MPC.solve: x must be the model state of shape ({self.m.nx},), got {x.shape}")
        terminal = self.terminal if terminal is None else terminal
        if terminal not in ("soft", "hard"):
            raise ValueError(f"MPC.solve: terminal must be 'soft' or 'hard', got {terminal!r}")
        rho = self.rho if rho is None else _positive(rho, "rho")
        cost_weight = _positive(cost_weight, "cost_weight", allow_zero=True)
        if isinstance(initial, str):
            if initial != "cold":
                raise ValueError(f"MPC.solve: initial must be None, 'cold' or an ({Np}, 2) array, got "
                                 f"{initial!r}")
        elif initial is not None:
            initial = np.asarray(initial, dtype=float)
            if initial.shape != (Np, 2) or not np.all(np.isfinite(initial)):
                raise ValueError(f"MPC.solve: initial must be a finite ({Np}, 2) input plan, got shape "
                                 f"{initial.shape}")
        hard = terminal == "hard"
        r = float(r)

        if not (np.all(np.isfinite(x)) and math.isfinite(r)):
            return self._failed("nonfinite_state", t0, x, r, terminal, None)
        eq = self.equilibrium(r) if x_eq is None else x_eq
        # the model and the first stage cost at the current state with the target input: a NaN or an
        # overflow here (a corrupt model, an absurd state) would only make IPOPT fail after some work
        with np.errstate(all="ignore"):
            finite = bool(np.all(np.isfinite(np.array(self.m.f(x, eq.u))))
                          and np.isfinite(stage_cost(self.m.y_of(x), eq.u, r, self.lam)))
        if not finite:
            return self._failed("nonfinite_model_output", t0, x, r, terminal, eq)

        ocp = self.ocp
        p = ocp.param(x, r, eq.x, rho, cost_weight)
        lbx, ubx = ocp.bounds(hard, eq)
        cold = lambda: ("cold", self._solver_cold, ocp.guess(x, np.tile(eq.u, (Np, 1)), eq, hard), None, None)
        prev = self._warm
        usable = (initial is None and prev is not None and prev.terminal == terminal
                  and prev.cost_weight == cost_weight)
        same_target = usable and np.array_equal(prev.equilibrium.x, eq.x) and prev.r == r
        if usable:
            w_s, lx_s, lg_s = ocp.shift(prev, x, eq)
            if same_target and self._solver_warm is not None:
                attempts = [("shifted+dual", self._solver_warm, w_s, lx_s, lg_s)]
            else:
                attempts = [("shifted", self._solver_cold, w_s, None, None)]
            if not same_target and self.second_guess:
                attempts.append(cold())  # after a target change the shifted plan aims at the old target
        elif isinstance(initial, np.ndarray):
            attempts = [("given", self._solver_cold, ocp.guess(x, initial, eq, hard), None, None)]
        else:
            attempts = [cold()]

        best, total_iter, n_solves = None, 0, 0
        while attempts:
            if n_solves and time.perf_counter() - t0 > 0.5 * self.max_wall_time:
                break  # no time left for a second guess
            label, solver, w0, lx0, lg0 = attempts.pop(0)
            args = {"x0": w0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": 0.0, "ubg": 0.0}
            if lx0 is not None:
                args.update(lam_x0=lx0, lam_g0=lg0)
            try:
                sol = solver(**args)
                stats = solver.stats()
                status, iters = str(stats["return_status"]), int(stats["iter_count"])
            except RuntimeError:  # CasADi raises when a function evaluation fails inside IPOPT
                sol, status, iters = None, "exception", 0
            n_solves += 1
            total_iter += iters
            cand = self._unpack(sol, status, iters, p, eq, terminal, x, r, label, cost_weight)
            if best is None or (cand.success and (not best.success or cand.nlp_objective < best.nlp_objective
                                                  - 1e-9 * (1.0 + abs(best.nlp_objective)))):
                best = cand
            if label == "shifted+dual" and not cand.success and self.second_guess:
                attempts.append(cold())  # the dual warm start failed: try once more from the cold guess
        best.iterations, best.n_solves = total_iter, n_solves
        best.solve_time = time.perf_counter() - t0
        self._warm = best if best.success else None  # a failure leaves no stale warm start behind
        self.last = best
        return best

    def _failed(self, status: str, t0: float, x, r, terminal, eq) -> MPCSolution:
        """A failed solution (no solve made); the warm start is discarded."""
        Np = self.horizon
        sol = MPCSolution(u0=np.full(2, np.nan), u_plan=np.full((Np, 2), np.nan),
                          y_plan=np.full(Np + 1, np.nan), x_terminal=np.full(self.m.nx, np.nan),
                          objective=math.nan, penalty=math.nan, status=status, success=False, iterations=0,
                          solve_time=time.perf_counter() - t0, terminal_violation=math.nan,
                          terminal_relaxed=False, terminal=terminal, r=float(r),
                          x0=np.asarray(x, dtype=float),
                          equilibrium=eq, n_solves=0)
        self._warm = None
        self.last = sol
        return sol

    def _unpack(self, sol, status, iters, p, eq, terminal, x, r, label, cost_weight) -> MPCSolution:
        """MPCSolution from an nlpsol result, with the finiteness and terminal checks."""
        Np, V, G = self.horizon, self.ocp.V, self.ocp.G
        ok = sol is not None and status in SUCCESS_STATUSES
        U, y, xN = np.full((Np, 2), np.nan), np.full(Np + 1, np.nan), np.full(self.m.nx, np.nan)
        stage = pen = viol = lam_term = math.nan
        w = lam_x = lam_g = None
        if sol is not None:
            w = np.array(sol["x"]).ravel()
            lam_x, lam_g = np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel()
            if np.all(np.isfinite(w)):
                U = V.get(w, "U").T.copy()
                y_, x_N, stage_, pen_ = self.ocp.evaluate(w, p)
                y, xN, stage, pen = np.array(y_).ravel(), np.array(x_N).ravel(), float(stage_), float(pen_)
                viol = float(np.max(np.abs(xN - eq.x)))
            if np.all(np.isfinite(lam_g)):
                lam = lam_g[G.slices["term"]]
                lam = lam if len(lam) == len(self.ocp.soft) else lam[self.ocp.soft]  # the softened rows
                lam_term = float(np.max(np.abs(lam), initial=0.0))
            finite = (all(np.all(np.isfinite(v)) for v in (w, lam_x, lam_g, U, y, xN))
                      and math.isfinite(stage + viol))
            if ok and not finite:
                status, ok = "nonfinite_solution", False
        u0 = np.clip(U[0], 0.0, 1.0)
        return MPCSolution(u0=u0, u_plan=U, y_plan=y, x_terminal=xN, objective=stage, penalty=pen,
                           status=status, success=ok,
                           iterations=iters, solve_time=math.nan, terminal_violation=viol,
                           terminal_relaxed=bool(ok and viol > TERMINAL_TOL), terminal=terminal, r=float(r),
                           x0=x, equilibrium=eq, lam_terminal=lam_term, start=label, cost_weight=cost_weight,
                           w=w, lam_x=lam_x, lam_g=lam_g)

    # -- closed loop (tcu_lib.simulate protocol) -----------------------------------------------------------
    def step(self, r: float, y: float) -> tuple[float, float]:
        """One controller tick: estimate the state from ``y``, solve eq. (16) for ``r``, return eq. (17).

        Parameters
        ----------
        r : float
            Reference at this tick [degC].
        y : float
            Measured feed temperature :math:`y_k` [degC].

        Returns
        -------
        (u_heat, u_cool) : tuple of float
            In [0, 1]^2. Never raises for solver, model or measurement trouble: :attr:`event` names the
            fallback (module notes) and :attr:`info` holds the numbers of the tick.
        """
        t0 = time.perf_counter()
        events: list[str] = []
        info: dict[str, float] = dict.fromkeys(self._INFO_KEYS, math.nan)
        u, sol = None, None
        try:
            r, y = float(r), float(y)
            x = self._estimate(y, events, info)
            if not math.isfinite(r):
                events.append(f"nonfinite_reference: r = {r}; no solve")
            elif x is not None:
                lo, hi = self.r_range
                if not lo <= r <= hi:
                    rc = min(max(r, lo), hi)
                    events.append(f"reference_out_of_range: r = {r:g} outside [{lo:g}, {hi:g}], clipped to "
                                  f"{rc:g}")
                    r = rc
                eq = self.equilibrium(r)
                if not eq.reachable:
                    events.append(f"unreachable_reference: r = {r:g}; targeting the least-cost steady state "
                                  f"y_eq = {eq.y:.2f} (closest steady output {eq.gap:.2f} K away)")
                info.update(r_used=r, y_eq=eq.y, u_eq_heat=float(eq.u[0]), u_eq_cool=float(eq.u[1]),
                            reachable=float(eq.reachable))
                sol = self.solve(x, r, x_eq=eq)
                if sol.success:
                    u = sol.u0
                    self._plan, self._plan_age = sol, 0
                    if sol.terminal_relaxed:
                        events.append(f"terminal_relaxed: max |x_Np - x_eq| = {sol.terminal_violation:.3g} "
                                      f"(the step is too large for the horizon)")
                else:
                    events.append(f"solver_failed: {sol.status}")
        except Exception as exc:  # noqa: BLE001 - the closed loop must never see an exception from here
            self._warm = None
            events.append(f"mpc_error: {type(exc).__name__}: {exc}")
        fallback = u is None
        if fallback:
            u = self._fallback(events)
        u = snap_inputs(u)
        self._u_prev = u.copy()  # the input of this tick, unless the loop says otherwise via applied()
        if sol is not None:
            info.update(ipopt_time=sol.solve_time, iterations=float(sol.iterations), objective=sol.objective,
                        penalty=sol.penalty, success=float(sol.success), status_code=float(sol.status_code),
                        terminal_violation=sol.terminal_violation,
                        terminal_relaxed=float(sol.terminal_relaxed), lam_terminal=sol.lam_terminal,
                        n_solves=float(sol.n_solves), y_pred=float(sol.y_plan[1]))
        else:
            info.update(success=0.0, status_code=float(STATUS_CODES["not_solved"]), iterations=0.0,
                        n_solves=0.0)
        info["fallback"] = float(fallback)
        info["solve_time"] = time.perf_counter() - t0
        self.info = info
        self.event = "; ".join(events)
        return float(u[0]), float(u[1])

    def applied(self, u) -> None:
        """Record the input the loop keeps for this tick (after a discarded solve: the previous input).

        The Kalman prediction and the NNARX input history of the next :meth:`step` use it.
        """
        arr = np.asarray(u, dtype=float).reshape(-1)
        if arr.shape == (2,) and np.all(np.isfinite(arr)):
            self._u_prev = np.clip(arr, 0.0, 1.0)

    def _fallback(self, events: list[str]) -> np.ndarray:
        """Next input of the last successful plan while it is younger than the horizon, else SAFE_INPUT."""
        self._plan_age += 1
        plan = self._plan
        if plan is not None and self._plan_age < self.horizon:
            events.append(f"fallback: input {self._plan_age} of the last successful plan")
            return plan.u_plan[self._plan_age]
        events.append(f"fallback: safe input {SAFE_INPUT}")
        return np.array(SAFE_INPUT)

    def _estimate(self, y: float, events: list[str], info: dict) -> np.ndarray | None:
        """State for this tick: Kalman filter (linear) or the record of outputs and inputs (NNARX).

        Returns None when no usable state exists (no finite measurement yet); the reason is in ``events``.
        """
        finite_y = math.isfinite(y)
        if not finite_y:
            events.append(f"nonfinite_measurement: y = {y}")
        if self.m.kind == "linear":
            kf = self._kf
            if kf is None:
                if not finite_y:
                    return None
                self._kf = kf = self.model.kalman_filter(y)  # x_{0|-1} = [y_0, y_0]
            else:
                # x_{k|k-1} = A x_{k-1|k-1} + B u_{k-1}, P = A P A' + Q, with the input the loop kept
                kf.predict(u=self._u_prev)
            if finite_y:
                # x_{k|k} = x_{k|k-1} + K (y_k - C x_{k|k-1})   (filterpy update, Joseph form)
                kf.update(y)
            else:
                events[-1] += "; Kalman update skipped, x_{k|k} = x_{k|k-1}"
            x = np.asarray(kf.x, dtype=float).ravel()
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(kf.P))):
                self._kf = None
                if not finite_y:
                    events.append("state_reset: Kalman estimate not finite; restarts at the next measurement")
                    return None
                events.append("state_reset: Kalman estimate not finite; filter restarted from y")
                self._kf = kf = self.model.kalman_filter(y)
                kf.update(y)
                x = np.asarray(kf.x, dtype=float).ravel()
            info.update(x1_hat=float(x[0]), x2_hat=float(x[1]))
            return x
        # NNARX: x_k = [y_{k-N+1}; u_{k-N}; ...; y_k; u_{k-1}] from the record (eq. 7)
        N = self.m.N
        if self._y_hist is None:
            if not finite_y:
                return None
            events.append(f"history_initialised: the {N} past outputs set to y = {y:.2f}, inputs to u_init")
            self._y_hist = deque([y] * N, maxlen=N)
            self._u_hist = deque([self._u_prev.copy()] * N, maxlen=N)
        else:
            x_prev = state_from_history(np.array(self._y_hist), np.array(self._u_hist))
            self._u_hist.append(self._u_prev.copy())
            if not finite_y:
                # y_k = eta(x_{k-1}, u_{k-1}): the model's one-step prediction replaces the lost sample
                y = float(self.m.eta(x_prev, self._u_prev))
                events[-1] += f"; replaced by the one-step prediction {y:.3f}"
            if not math.isfinite(y):
                self._y_hist = None
                events.append("state_reset: record not finite; restarts at the next finite measurement")
                return None
            self._y_hist.append(y)
        return state_from_history(np.array(self._y_hist), np.array(self._u_hist))


# ----------------------------------------------------------------------------------------------------------
# The largest step the terminal equality allows
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FeasibleStep:
    """Result of :func:`largest_feasible_step`.

    Attributes
    ----------
    T_from : float
        Start: the steady state of eq. (15) at this reference [degC].
    direction : int
        +1 (step up, heating) or -1 (step down, cooling).
    step : float
        Largest step found feasible [K] (the lower end of ``bracket``); ``max_step`` if that was feasible.
    bracket : (float, float)
        Largest feasible and smallest infeasible step seen [K] (``inf`` if none was infeasible).
    evaluations : int
        Feasibility problems solved.
    """

    T_from: float
    direction: int
    step: float
    bracket: tuple[float, float]
    evaluations: int


def step_feasibility(mpc: MPC, T_from: float, r: float) -> float:
    r"""How far eq. (16) with the hard terminal equality is from feasible, for a step from rest at ``T_from``.

    Solves :math:`\min \|\bar x_{N_p} - x^{eq}(r)\|_1` over plans in :math:`\mathcal U^{N_p}` (the soft
    problem with no stage cost and :math:`\rho` = 1) from the steady state :math:`x^{eq}(T_{from})`, from
    three guesses (u_eq, full heating, full cooling; it is nonconvex for the NNARX), and returns the smallest
    :math:`\max |\bar x_{N_p} - x^{eq}|` reached: 0 (up to :data:`TERMINAL_TOL`) iff the step is feasible;
    ``inf`` when r is not reachable. The controller's warm start is left untouched.
    """
    eq0, eq = mpc.equilibrium(T_from), mpc.equilibrium(r)
    if not eq.reachable:
        return math.inf
    saved, last = mpc._warm, mpc.last
    Np, best = mpc.horizon, math.inf
    try:
        for U in (np.tile(eq.u, (Np, 1)), np.tile([1.0, 0.0], (Np, 1)), np.tile([0.0, 1.0], (Np, 1))):
            sol = mpc.solve(eq0.x, r, x_eq=eq, terminal="soft", initial=U, rho=1.0, cost_weight=0.0)
            if sol.success:
                best = min(best, sol.terminal_violation)
            if best <= TERMINAL_TOL:
                break
    finally:
        mpc._warm, mpc.last = saved, last
    return best


def largest_feasible_step(mpc: MPC, T_from: float, direction: int = 1, *, max_step: float = 60.0,
                          tol: float = 0.01) -> FeasibleStep:
    r"""Largest reference step from rest at ``T_from`` for which eq. (16) with the hard terminal equality is
    feasible: bisection on :func:`step_feasibility`.

    Parameters
    ----------
    mpc : MPC
        Its model, horizon and :math:`\lambda` define the problem.
    T_from : float
        Start: the economic equilibrium of this reference [degC].
    direction : {+1, -1}
        Step up (heating) or down (cooling).
    max_step : float
        Upper end of the search [K].
    tol : float
        Width of the final bracket [K].

    Returns
    -------
    FeasibleStep
        Steps up to ``step`` reach the new equilibrium within the horizon; beyond it the soft terminal
        constraint acts (``terminal_relaxed``) and the MPC drives the actuator that closes the gap.
    """
    if direction not in (1, -1):
        raise ValueError(f"largest_feasible_step: direction must be +1 or -1, got {direction!r}")
    T_from = _finite(T_from, "largest_feasible_step: T_from")
    max_step = _positive(max_step, "largest_feasible_step: max_step")
    tol = _positive(tol, "largest_feasible_step: tol")
    feasible = lambda d: step_feasibility(mpc, T_from, T_from + direction * d) <= TERMINAL_TOL
    n = 1
    if feasible(max_step):
        return FeasibleStep(T_from, direction, max_step, (max_step, math.inf), n)
    lo, hi = 0.0, max_step
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        n += 1
        if feasible(mid):
            lo = mid
        else:
            hi = mid
    return FeasibleStep(T_from, direction, lo, (lo, hi), n)


# ----------------------------------------------------------------------------------------------------------
# Validation helpers
# ----------------------------------------------------------------------------------------------------------
def _finite(v, name: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a finite number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{name}: expected a finite number, got {v!r}")
    return f


def _positive(v, name: str, allow_zero: bool = False) -> float:
    f = _finite(v, name)
    if f < 0 or (f == 0 and not allow_zero):
        raise ValueError(f"{name}: expected a number {'>=' if allow_zero else '>'} 0, got {v!r}")
    return f


def _input(u, name: str) -> np.ndarray:
    try:
        arr = np.asarray(u, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = np.full(3, np.nan)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr > 1):
        raise ValueError(f"{name}: expected (u_heat, u_cool) in [0, 1]^2, got {u!r}")
    return arr


__all__ = ["FORMULATIONS", "HORIZON", "LAMBDA", "MPC", "PERIOD_S", "REACH_TOL", "RHO", "SAFE_INPUT",
           "STATUS_CODES", "TERMINAL_TOL", "Equilibrium", "EquilibriumSolver", "FeasibleStep", "MPCSolution",
           "Unreachable", "equilibrium", "largest_feasible_step", "stage_cost", "step_feasibility"]
