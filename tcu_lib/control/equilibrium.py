r"""The economic equilibrium of eq. (15): the steady state that minimises the stage cost for a reference.

.. math::  (x^{eq}, u^{eq}, y^{eq}) = \arg\min_{x, u, y} \ l(y, u, r) \quad
           \text{s.t.} \quad x = f(x, u), \ y = g(x), \ u \in \mathcal U = [0, 1]^2

Its state is the target of the terminal constraint of eq. (16). :class:`EquilibriumSolver` builds the
problems once per model and solves them for any reference; :func:`equilibrium` is the one-off form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..checks import finite, positive
from ..settings import LAMBDA
from .cost import stage_cost
from .fastcall import BufferedFunction
from .ipopt import IPOPT_QUIET
from .prediction import as_prediction_model

#: A reference is reachable when some u in [0, 1]^2 has it as steady output to within this [K].
REACH_TOL = 1e-6
#: CasADi ``sqpmethod`` for the 3-variable problems (``nlp_solver="sqp"``): exact Hessian, the active-set QP
#: solver qrqp, silent; primal and dual tolerance 1e-12 as IPOPT's ``tol`` here (the result is a target the
#: MPC must hit to TERMINAL_TOL); a failed solve returns (its start is then dropped), never raises.
SQP_OPTIONS: dict[str, Any] = {"qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False,
                                                                  "error_on_fail": False},
               "print_header": False, "print_iteration": False, "print_status": False, "print_time": False,
               "tol_pr": 1e-12, "tol_du": 1e-12, "max_iter": 100, "error_on_fail": False}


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
        Some u in [0, 1]^2 holds the output exactly at r (gap <= :data:`REACH_TOL`); u_cool = 0 for a linear
        model without cooler.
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
      closed form (``method="analytic"``); every r is reachable. An absent cooler (``b_c = 0``) changes
      nothing here.
    * Linear model with the heat loss (:math:`\ell > 0`): a steady state at temperature T needs the net
      drive :math:`b_h u^{heat} + b_c u^{cool} = \ell (T - T_{loss})`, cheapest with one actuator:
      :math:`u^{heat} = \ell (T - T_{loss}) / b_h` above :math:`T_{loss}`, :math:`u^{cool} = \ell (T -
      T_{loss}) / b_c` below. Eq. (15) becomes the convex one-dimensional problem

      .. math::  \min_{T \in [T_{min}, T_{max}]} (T - r)^2 + \lambda \ell \, |T - T_{loss}| /
                 |b_{h \text{ or } c}|,

      :math:`T_{max} = T_{loss} + b_h / \ell` (full heat), :math:`T_{min} = T_{loss} + b_c / \ell` (full
      cooling; :math:`T_{loss}` without cooler). Its minimiser is :math:`T = r - \lambda \ell / (2 b_h)`
      above :math:`T_{loss}` (the economic offset: energy against tracking), :math:`r + \lambda \ell /
      (2 |b_c|)` below, else :math:`T_{loss}`, clipped into :math:`[T_{min}, T_{max}]`; r is reachable iff
      it lies in that interval (``method="analytic"``).
    * NNARX (eq. 7): a steady state repeats one block, :math:`x^{eq} = [y; u; \dots; y; u]`, so eq. (15) is
      the 3-variable NLP

      .. math::  \min_{y,\ u \in \mathcal U} (y - r)^2 + \lambda (u^{heat} + u^{cool}) \quad
                 \text{s.t.} \quad y = \eta([y; u; \dots; y; u], u)

      (``method="structured"``), solved from several starts since it is nonconvex (y = r with u = (0, 0),
      (0.3, 0), (0, 0.3), and the input of the steady state closest to r); the lowest cost wins.
      Reachability is a second small problem, :math:`\min_{u \in \mathcal U,\ t} t` s.t.
      :math:`|\eta([r; u; \dots], u) - r| \le t`, from five starts: r is reachable iff the smallest residual
      found is at most :data:`REACH_TOL`. Both problems go to IPOPT, or with ``nlp_solver="sqp"`` to CasADi's
      ``sqpmethod`` (exact Hessian, the active-set QP solver ``qrqp``): the same local solutions (inputs
      equal to ~1e-15 from the bench's references) in a seventh of the time (IPOPT spends about 3 ms per
      start of these 3-variable problems, most of it its own set-up), which is what a reference change costs
      the compiled NN-MPC. Where no SQP start converges, or none finds r reachable, IPOPT solves again.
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
    nlp_solver : {"ipopt", "sqp"}
        Solver of the structured NNARX problems (the full-state NLP is always solved by IPOPT, as the
        independent check); see above.
    """

    #: starts of the economic NLP (u_heat, u_cool), with y = r
    STARTS = ((0.0, 0.0), (0.3, 0.0), (0.0, 0.3))
    #: starts of the reachability problem
    REACH_STARTS = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.3, 0.0), (0.0, 0.3))

    def __init__(self, model, lam: float = LAMBDA, method: str = "auto", nlp_solver: str = "ipopt"):
        self.m = m = as_prediction_model(model)
        self.lam = positive(lam, "lam", allow_zero=True)
        if method not in ("auto", "nlp"):
            raise ValueError(f"EquilibriumSolver: method must be 'auto' or 'nlp', got {method!r}")
        if nlp_solver not in ("ipopt", "sqp"):
            raise ValueError(f"EquilibriumSolver: nlp_solver must be 'ipopt' or 'sqp', got {nlp_solver!r}")
        self.method = "nlp" if method == "nlp" else ("analytic" if m.kind == "linear" else "structured")
        # tight tolerance on the unscaled problem (K and inputs in [0, 1] are well scaled): the result is a
        # target the MPC must hit to TERMINAL_TOL. bound_relax_factor 0: u stays inside [0, 1]^2, so no
        # clipping afterwards moves the fixed point (which _polish then refines to round-off)
        opts = {**IPOPT_QUIET, "ipopt.tol": 1e-12, "ipopt.max_iter": 300, "ipopt.nlp_scaling_method": "none",
                "ipopt.bound_relax_factor": 0.0}
        r = ca.SX.sym("r")
        self.nlp_solver = nlp_solver if self.method == "structured" else "ipopt"
        #: the SQP solvers (economic problem, reachability) tried before IPOPT's, or None; called on numpy
        #: arrays (tcu_lib.control.fastcall: a third of their time was CasADi's conversions)
        self._sqp: tuple[BufferedFunction, BufferedFunction] | None = None
        if self.method == "structured":
            v = ca.SX.sym("v", 3)  # (y, u_heat, u_cool)
            # min l(y, u, r) s.t. y = eta([y; u; ...; y; u], u)   (eq. 15 at the steady state of eq. 7)
            econ_nlp = {"x": v, "p": r, "f": stage_cost(v[0], v[1:3], r, self.lam),
                        "g": v[0] - m.eta(ca.repmat(v, m.N, 1), v[1:3])}
            self._econ = ca.nlpsol("eq15_structured", "ipopt", econ_nlp, opts)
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
            self._h = BufferedFunction(ca.Function("steady_residual", [ys, us], [h, ca.jacobian(h, ys)]))
            q = ca.SX.sym("q", 3)  # (u_heat, u_cool, t)
            e = m.eta(ca.repmat(ca.vertcat(r, q[0:2]), m.N, 1), q[0:2]) - r
            # min t s.t. -t <= eta([r; u; ...], u) - r <= t
            reach_nlp = {"x": q, "p": r, "f": q[2], "g": ca.vertcat(q[2] + e, q[2] - e)}
            self._reach = ca.nlpsol("eq15_reach", "ipopt", reach_nlp, opts)
            if self.nlp_solver == "sqp":
                econ_sqp = ca.nlpsol("eq15_structured_sqp", "sqpmethod", econ_nlp, SQP_OPTIONS)
                reach_sqp = ca.nlpsol("eq15_reach_sqp", "sqpmethod", reach_nlp, SQP_OPTIONS)
                self._sqp = (BufferedFunction(econ_sqp), BufferedFunction(reach_sqp))

    def _loss_terms(self) -> tuple[float, float, float, float, float, float] | None:
        """(ell, T_loss, b_h, b_c, T_min, T_max) of a linear model with a heat loss ell > 0, else None."""
        mdl = self.m.model
        if self.m.kind != "linear" or not mdl.has_loss or mdl.ell == 0.0:
            return None
        ell, T_loss, b_h, b_c = mdl.ell, mdl.T_loss, mdl.b_h, mdl.b_c
        # steady temperatures at full heat and at full cooling (no cooler: the loss alone, T_loss)
        return ell, T_loss, b_h, b_c, T_loss + b_c / ell, T_loss + b_h / ell

    def _holding_input(self, T: float, loss: tuple[float, ...]) -> np.ndarray:
        """Cheapest input that holds the linear model with heat loss (``loss``: :meth:`_loss_terms`) at T."""
        ell, T_loss, b_h, b_c = loss[:4]
        # b_h u_heat + b_c u_cool = ell (T - T_loss): heat above T_loss, cool below
        u = np.array([ell * (T - T_loss) / b_h, 0.0] if T >= T_loss else [0.0, ell * (T - T_loss) / b_c])
        return np.clip(u, 0.0, self.m.u_max)  # at T_max: 1 up to round-off

    def _top(self, u_max: Any) -> np.ndarray | None:
        """Lower upper input bounds of a solve (``u_max``, an NNARX only), or None for the usual ones."""
        if u_max is None:
            return None
        if self.m.kind == "linear":
            raise ValueError("EquilibriumSolver: u_max applies to the NNARX (an offset-free NN-MPC's heater "
                             "gain); the linear model's equilibrium has its own input bounds")
        top = np.minimum(self.m.u_max, np.asarray(u_max, dtype=float))
        if top.shape != (2,) or not np.all(np.isfinite(top)) or np.any(top < 0.0):
            raise ValueError(f"EquilibriumSolver: u_max must be two finite bounds >= 0, got {u_max!r}")
        return top

    def reach_gap(self, r: float, u_max: Any = None) -> tuple[float, np.ndarray]:
        """:math:`\\min_{u \\in \\mathcal U}` |steady output at u - r| [K] and the minimising u (inputs up to
        ``u_max``, default the model's bounds)."""
        r = finite(r, "r")
        top = self._top(u_max)
        if self.m.kind == "linear":
            loss = self._loss_terms()
            if loss is None:
                return 0.0, np.zeros(2)  # u = 0 holds any temperature (eq. 4)
            T_min, T_max = loss[4], loss[5]
            return max(T_min - r, r - T_max, 0.0), self._holding_input(min(max(r, T_min), T_max), loss)
        best_t, best_u = math.inf, np.zeros(2)
        # the SQP solver first where chosen; IPOPT (again) unless that found r reachable
        for reach in ([self._sqp[1]] if self._sqp else []) + [self._reach]:
            for u0 in self.REACH_STARTS:
                u0 = u0 if top is None else tuple(np.minimum(u0, top))
                t0 = abs(self.m.steady_residual(r, u0))
                hi = (1.0, 1.0) if top is None else tuple(top)
                sol = reach(x0=[*u0, t0 + 1.0], p=r, lbx=[0.0, 0.0, 0.0], ubx=[*hi, math.inf],
                            lbg=0.0, ubg=math.inf)
                u = np.clip(np.array(sol["x"]).ravel()[:2], 0.0, 1.0 if top is None else top)
                # the true residual at the returned u (not the solver's t, loose if the solver failed)
                t = abs(self.m.steady_residual(r, u)) if np.all(np.isfinite(u)) else math.inf
                if t < best_t:
                    best_t, best_u = t, u
                if best_t <= REACH_TOL:
                    return best_t, best_u
        return best_t, best_u

    def _polish(self, y: float, u: np.ndarray) -> float:
        """Newton on h(y) = eta([y; u; ...], u) - y for fixed u: the steady output to round-off (~1e-13 K)."""
        for _ in range(8):
            h, dh = (float(v[0]) for v in self._h(y, u))
            if abs(h) <= 1e-13 * max(1.0, abs(y)) or dh == 0.0:
                break
            y -= h / dh
        return y

    def solve(self, r: float, u_max: Any = None) -> Equilibrium:
        """Solve eq. (15) for reference ``r`` [degC], with inputs up to ``u_max`` (default the model's
        bounds; lower ones for an NNARX only); an unreachable r is reported, not raised."""
        r = finite(r, "r")
        m = self.m
        top = self._top(u_max)
        gap, u_near = self.reach_gap(r, u_max)
        loss = self._loss_terms()
        if self.method == "analytic" and loss is not None:
            ell, T_loss, b_h, b_c, T_min, T_max = loss
            # min (T - r)^2 + lam ell |T - T_loss| / |b| on [T_min, T_max]: convex, slopes 1/b_h and 1/|b_c|
            T = r - self.lam * ell / (2.0 * b_h)
            if T < T_loss:
                T = r + self.lam * ell / (2.0 * -b_c) if b_c < 0.0 else T_loss
                T = min(T, T_loss)
            T = min(max(T, T_min), T_max)
            x, u = np.array([T, T]), self._holding_input(T, loss)
        elif self.method == "analytic":
            # eq. (4): x = f(x, u) <=> b_h u_h + b_c u_c = 0 and x1 = x2; l >= 0 vanishes at x = [r, r], u = 0
            x, u = np.array([r, r]), np.zeros(2)
        else:
            best_f, best_w = math.inf, None
            # the SQP solver first where chosen; IPOPT only if none of its starts converged
            for econ in ([self._sqp[0]] if self._sqp else []) + [self._econ]:
                if best_w is not None:
                    break
                for u0 in (*self.STARTS, tuple(u_near)):
                    u0 = u0 if top is None else tuple(np.minimum(u0, top))
                    if self.method == "structured":
                        hi = (1.0, 1.0) if top is None else tuple(top)
                        w0, lbx, ubx = [r, *u0], [-math.inf, 0.0, 0.0], [math.inf, *hi]
                    else:
                        w0 = [*m.x_of(r, u0), *u0]
                        hi = tuple(m.u_max) if top is None else tuple(top)
                        lbx, ubx = [-math.inf] * m.nx + [0.0, 0.0], [math.inf] * m.nx + [*hi]
                    sol = econ(x0=w0, p=r, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
                    w, f = np.array(sol["x"]).ravel(), float(np.asarray(sol["f"]).ravel()[0])
                    if econ.stats()["success"] and np.all(np.isfinite(w)) and f < best_f - 1e-12:
                        best_f, best_w = f, w
            if best_w is None:
                # no start converged (not seen in practice): the steady state closest to r, not a wrong point
                u = u_near
                x = m.x_of(r if m.kind == "linear" else self._polish(r, u), u)
            elif self.method == "structured":
                u = np.clip(best_w[1:3], 0.0, 1.0 if top is None else top)
                x = m.x_of(self._polish(best_w[0], u), u)
            else:
                u = np.clip(best_w[m.nx:], 0.0, 1.0 if top is None else top)
                x = best_w[:m.nx]
        y = m.y_of(x)
        # max |x - f(x, u)|: the fixed-point check of the result
        residual = float(np.max(np.abs(x - m.f_of(x, u))))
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
    >>> from tcu_lib.models.linear import LinearModel
    >>> lin = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    >>> equilibrium(lin, 55.0)
    (array([55., 55.]), array([0., 0.]), 55.0)
    """
    eq = EquilibriumSolver(model, lam).solve(r)
    if not eq.reachable:
        raise Unreachable(eq.r, eq)
    return eq.x, eq.u, eq.y
