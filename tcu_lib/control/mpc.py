r"""Economic MPC of the TCU (paper Section IV, eqs. 14-18) with the linear model or the NNARX.

Length: about 850 lines, a third of them the documentation of the fallback policy below. The controller is
one state machine (warm start, last plan, fallback) and is kept in one class so that it reads in one place;
its settings (:class:`~tcu_lib.control.mpc_settings.MPCSettings`), the attempt policy of a solve
(:mod:`tcu_lib.control.attempts`), the problem, its derivatives, the equilibrium and the estimators live in
their own modules.

Equation numbers are the paper's: (14) stage cost, (15) economic equilibrium, (16) optimal control
problem, (17)-(18) control law. The models: eq. (4)/(5) for :class:`~tcu_lib.models.linear.LinearModel`,
eqs. (6)-(10)/(12) for :class:`~tcu_lib.models.nnarx.NNARX`.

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
  :math:`\tau_s` = 6 s (:meth:`MPC.step`). The state :math:`x_k` comes from an estimator apart from the
  controller (:mod:`tcu_lib.control.estimators`): the Kalman filter for the linear model (Section IV-C),
  the measured past inputs and outputs for the NNARX (eq. 7).

Both controllers share one code path (:class:`MPC`); only f and g differ, as in the paper
(:class:`~tcu_lib.control.prediction.PredictionModel`). IPOPT with MUMPS solves every problem through
CasADi; each OCP (:class:`~tcu_lib.control.ocp.OCP`, with its formulations) is built once per model,
horizon and formulation and re-solved with new parameters :math:`p = (x, r, x^{eq}, \rho, w)`.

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

Offset-free MPC
---------------
With ``disturbance=DisturbanceModel()`` the MPC holds the unit's output at the reference without a steady
offset where its model's steady gain is off (beyond the paper; Pannocchia and Rawlings 2003, Maeder,
Borrelli and Morari 2009). Its estimator (:meth:`MPC.make_estimator`, :mod:`tcu_lib.control.estimators`)
also estimates an integrating disturbance and returns :math:`[\hat x; \hat d]`:

* **linear model**: a heat-balance error in the first row of eq. (4), handed over as the equivalent output
  offset of the nominal model, :math:`y = g(x) + \hat d`. Since it enters the output additively, eq. (14)
  for the unit's output is eq. (14) for the model's at a shifted reference, :math:`(g(x) + \hat d - r)^2 =
  (g(x) - (r - \hat d))^2`, and so are eq. (15) and the terminal constraint of eq. (16): the target
  calculation and the OCP are the paper's, for the model output :math:`r - \hat d`. It needs the heat-loss
  term (the paper's eq. (4) integrates; :func:`~tcu_lib.control.estimators.detectable`).
* **NNARX**: a heater-gain error, the heater delivering :math:`(1 + \hat\kappa)` times the duty the network
  learnt. The window of eq. (7) holds the effective heater duties, so the OCP plans the effective duty (up
  to :math:`\min(1, 1 + \hat\kappa)`, with eq. (15) on the same bounds) and the unit gets the plan's first
  duty divided by :math:`1 + \hat\kappa`; the model output's target is r. The network's steady errors differ
  from one temperature to the next, so an estimate belongs to its operating point: a change of the
  reference restarts it at 0 (through the estimator this MPC made), so that it never scales the heater's
  full power on the way to a new temperature, and it learns again at the new steady state.

One more step makes the hold offset-free with the paper's *economic* cost: eq. (15) trades tracking for
energy at the steady state and holds the output :math:`\lambda / (2\, \partial y / \partial u)` below its
reference, an economic offset computed from the model's steady gain (0.27 K for a linear model with the
study's deployed values, :data:`~tcu_lib.settings.LAMBDA` :math:`\ell / (2 b_h)`), and with the terminal
equality the closed loop settles at that economic optimum of its model (it sags toward it over the horizon
and returns only at the end, a turnpike), whatever target eq. (16) ends at. So the offset-free MPC solves the
paper's problem for the reference :math:`r'` whose economic equilibrium has exactly the wanted model output
:math:`t` (:math:`r - \hat d` or r), :math:`y^{eq}(r') = t` (fixed-point steps :math:`r' \leftarrow r' + (t
- y^{eq}(r'))` from last tick's economic offset, to :data:`TARGET_TOL`): that steady state is then the
optimum of the stage cost itself (the shift is the Lagrange multiplier of the output constraint of the
tracking target problem: a rotated stage cost :math:`l + \mu (y - r)`), and :math:`\lambda` still prices the
energy of every transient (:attr:`MPC.info` ``r_used`` is :math:`r'`). At a steady state the estimator's
prediction error is zero, so the unit's output is r whatever the model's steady error. A target no
:math:`r'` reaches (beyond what the actuators hold) falls back to :math:`r' = t`. The warm start treats the
target as unchanged while r is (``setpoint`` of :meth:`MPC.solve`), so the small tick-to-tick moves of the
estimate do not trigger the starts of a target change.

Closed loop and fallbacks
-------------------------
:meth:`MPC.step` follows :class:`tcu_lib.protocols.Controller` (``period_s`` = 6, ``step(x, r)``, ``info``,
``event``, ``fallback``). It never raises into the loop (except a programming error in strict mode,
:mod:`tcu_lib.events`); trouble is handled as below, named in :attr:`MPC.event` (several events are joined
by ``"; "``) and flagged in :attr:`MPC.fallback`. A lost measurement or a broken state estimate is the
estimator's business (:mod:`tcu_lib.control.estimators`); the MPC sees ``x = None`` when no state exists.

============================== ========================================================================
situation                      what the MPC does (event prefix)
============================== ========================================================================
r NaN or infinite              fallback input, no solve (``nonfinite_reference``, BAD_REFERENCE)
r outside ``r_range``          r clipped into the range, solved as usual (``reference_out_of_range``)
r not reachable (eq. 15)       targets the least-cost steady state, the nearest one
                               (``unreachable_reference``)
no state (x is None)           fallback input, no solve
terminal equality infeasible   soft constraint: the relaxed plan's first input (``terminal_relaxed``)
IPOPT failure, non-finite      fallback input; warm start and multipliers discarded, so the next solve
model output or solution       starts cold (``solver_failed``, SOLVER_FAILED)
any other exception            fallback input, warm start discarded (``mpc_error``, CONTROLLER_ERROR);
                               a programming error is re-raised in strict mode, else flagged
                               PROGRAMMING_ERROR (``programming_error``)
============================== ========================================================================

The *fallback input* is the next input of the last successful plan while that plan is younger than the
horizon (what the last optimisation planned for this instant; flag PLAN), otherwise :data:`SAFE_INPUT` =
(0, 0) (flag SAFE_INPUT): heater
and cooling valve off, no energy spent, the unit drifts slowly toward the ambient and cooling-water
temperatures and never toward the interlock.

Real time: IPOPT stops itself at ``max_wall_time`` (default 2.5 s, under the paper's 3 s budget) or
``max_iter``. IPOPT checks the clock only between iterations, so the 3 s budget itself is enforced by the
simulator (:func:`tcu_lib.loop.simulate.run_closed_loop`) from the wall time of the whole tick (estimation,
equilibrium and solve).

Warm start (Section IV-D: the other components of the optimal solution are the next initial guess): the
previous solution shifted by one step with the equilibrium appended. With ``dual_warm_start=True`` (default)
the shifted multipliers go to IPOPT as well (``warm_start_init_point``, ``mu_init`` = 1e-9, bound pushes
1e-9: the previous solution is already near the end of the central path). After a change of the target the
multipliers are stale, so the shifted primal is solved cold and, with ``second_guess=True``, also the
equilibrium-based guess (u = u_eq over the horizon); the lower cost wins (the NNARX problem is nonconvex).
:mod:`tcu_lib.control.attempts` states the whole policy (starts, retries, time, multi-start), one function
per rule.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from typing import Any

import casadi as ca
import numpy as np

from .. import settings
from ..checks import positive, settings_or_keywords
from ..events import Fallback, is_programming_error
from ..models.linear import LinearModel
from ..settings import MODEL_PERIOD_S
from . import attempts
from .attempts import COLD, IPOPT, WARM, Attempt, Tally
from .compiled import CompiledSolver
from .cost import stage_cost
from .equilibrium import Equilibrium, EquilibriumSolver
from .estimators import DisturbanceModel, HistoryEstimator, KalmanEstimator
from .fastcall import BufferedFunction
from .ipopt import IPOPT_QUIET, STATUS_CODES, SUCCESS_STATUSES
from .linear_qp import CompiledQP
from .mpc_settings import RHO, SOLVERS, MPCSettings  # noqa: F401 - RHO, SOLVERS: this module's names too
from .ocp import OCP
from .prediction import PredictionModel
from .qp import qp_solver as build_qp_solver
from .qp import qp_status
from .solution import TERMINAL_TOL, MPCSolution
from .starts import ParallelStarts, toward_target

#: Offset-free MPC's target calculation (module notes): the reference r' of eq. (14) whose equilibrium (15)
#: has the output r - d_hat, to this tolerance [K], by at most TARGET_ITERATIONS fixed-point steps.
TARGET_TOL = 1e-4
TARGET_ITERATIONS = 20
#: Analog inputs closer than this to 0 or 1 are snapped to the bound before they reach the modulator.
INPUT_SNAP = 1e-7
#: Input applied when no better fallback exists: heater and cooling valve off (:data:`tcu_lib.settings.
#: SAFE_INPUT`).
SAFE_INPUT = settings.SAFE_INPUT


def snap_inputs(u) -> np.ndarray:
    """Clip to [0, 1] and set inputs within :data:`INPUT_SNAP` of a bound to the bound.

    IPOPT's interior point leaves "off" inputs at about 1e-9 rather than 0; the delta modulator (eq. 1) would
    turn the first such value into a full 1 s actuator pulse. :meth:`MPC.step` applies this rule (its scalar
    form :func:`_snap`) to every input it returns (solution or fallback); the solutions themselves are left
    as the solver returned them.
    """
    u = np.asarray(u, dtype=float)
    return np.array([_snap(float(v)) for v in u.ravel()]).reshape(u.shape)


def _snap(v: float) -> float:
    """One input of :func:`snap_inputs` (below the snap distance of 0, or below 0: 0; likewise 1; NaN
    stays NaN)."""
    return 0.0 if v < INPUT_SNAP else 1.0 if v > 1.0 - INPUT_SNAP else v


class _Default:
    """Marks ``horizon`` or ``lam`` of :class:`MPC` as not given (the settings' default applies)."""

    def __repr__(self) -> str:
        return "<default>"


_DEFAULT: Any = _Default()


class MPC:
    r"""Economic MPC of eqs. (14)-(18) with a :class:`~tcu_lib.models.linear.LinearModel` or an
    :class:`~tcu_lib.models.nnarx.NNARX` (the module notes describe the soft terminal constraint and the
    fallbacks; :mod:`tcu_lib.control.ocp` the formulations).

    Parameters
    ----------
    model : LinearModel or NNARX
        The prediction model (``to_casadi()``, ``nx``, ``dt`` = 6 s).
    horizon, lam : optional
        :math:`N_p` (paper: 30) and :math:`\lambda` of eq. (14) (paper: 50), also positional: fields of
        :class:`~tcu_lib.control.mpc_settings.MPCSettings`.
    settings : MPCSettings, optional
        Every setting of the controller (horizon, weights, formulation, terminal constraint, solvers, starts,
        limits, offset-free disturbance model; :class:`~tcu_lib.control.mpc_settings.MPCSettings` documents
        each). Default: ``MPCSettings(horizon=horizon, lam=lam, **options)``.
    **options
        The other fields of :class:`~tcu_lib.control.mpc_settings.MPCSettings` as keywords (``terminal=``,
        ``solver=``, ``qp_solver=``, ``disturbance=``, ...), instead of ``settings``.

    Raises
    ------
    ValueError
        An invalid setting (the message names the field), one that does not fit the model
        (:meth:`MPCSettings.resolved`), or ``settings`` together with keywords.

    Attributes
    ----------
    settings : MPCSettings
        The settings in effect: those given, with the defaults that depend on the model filled in
        (:meth:`MPCSettings.resolved`). ``MPC(model, settings=mpc.settings)`` builds the same controller.
        Each field is also a read-only attribute of the MPC (``mpc.horizon``, ``mpc.lam``, ...).
    period_s : int
        6 [s]: the simulator calls :meth:`step` every 6 s.
    event : str
        "" or the fallbacks of the last :meth:`step` (module notes).
    fallback : Fallback
        The same as flags (:class:`tcu_lib.events.Fallback`).
    info : dict of float
        Logged by the simulator per tick: ``solve_time`` [s] (the whole step), ``ipopt_time`` [s] (the solve),
        ``iterations``, ``objective``, ``penalty``, ``success`` (0/1), ``status_code`` (:data:`STATUS_CODES`),
        ``terminal_violation`` [K], ``terminal_relaxed`` (0/1), ``defect`` (0/1: a relaxed plan kept although
        another start reached the target), ``lam_terminal``, ``n_solves``, ``r_used``, ``y_eq``,
        ``u_eq_heat``, ``u_eq_cool``, ``reachable`` (0/1), ``y_pred`` (predicted next output). Entries that do
        not apply to a tick are NaN. The loop replaces ``solve_time`` by the wall time of the whole tick
        (estimation included).
    last : MPCSolution or None
        The solution of the last :meth:`step` or :meth:`solve`.

    Examples
    --------
    >>> import numpy as np
    >>> from tcu_lib.models.linear import LinearModel
    >>> mpc = MPC(LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01))
    >>> sol = mpc.solve([40.0, 40.0], 45.0)       # from 40 degC at rest to r = 45 degC
    >>> sol.success, sol.terminal_relaxed, sol.u0.round(3).tolist()
    (True, False, [1.0, 0.0])
    """

    period_s = MODEL_PERIOD_S
    _INFO_KEYS = ("solve_time", "ipopt_time", "iterations", "objective", "penalty", "success", "status_code",
                  "terminal_violation", "terminal_relaxed", "defect", "lam_terminal", "n_solves", "r_used",
                  "y_eq", "u_eq_heat", "u_eq_cool", "reachable", "y_pred")

    def __init__(self, model, horizon: int = _DEFAULT, lam: float = _DEFAULT, *,
                 settings: MPCSettings | None = None, **options: Any) -> None:
        self.m = PredictionModel(model)
        self.model = model
        given = {k: v for k, v in (("horizon", horizon), ("lam", lam)) if v is not _DEFAULT} | options
        settings = settings_or_keywords(MPCSettings, settings, given, "MPC")
        self.settings = s = settings.resolved(self.m)
        self.period_s = float(model.dt)  # the model's period (the paper's 6 s)
        formulation, solver, qp_solver = s.formulation, s.solver, s.qp_solver
        self.ocp = OCP(self.m, self.horizon, self.lam, formulation, s.derivatives)
        self._evaluate = BufferedFunction(self.ocp.evaluate)  # a plan's outputs and costs, numpy in and out
        # bound_relax_factor 0: by default IPOPT relaxes every bound by 1e-8; with ~60 inputs at a bound that
        # moves the terminal state by ~5e-7 K (measured against an exact QP solver). Unrelaxed, u stays inside
        # [0, 1]^2, the slacks stay >= 0 and the terminal equality holds to ~1e-12.
        cold = {**IPOPT_QUIET, "ipopt.linear_solver": "mumps", "ipopt.max_iter": self.max_iter,
                "ipopt.max_wall_time": self.max_wall_time, "ipopt.tol": self.tol,
                "ipopt.bound_relax_factor": 0.0}
        if self.m.kind == "linear":
            # eq. (16) with eq. (4) is a QP: constant Hessian and Jacobians, evaluated once per solve
            cold.update({"ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes",
                         "ipopt.jac_d_constant": "yes"})
        cold.update({f"ipopt.{k}": v for k, v in (s.ipopt_options or {}).items()})
        cold.update(self.ocp.options)  # hand-written derivatives (lifted NNARX)
        # warm: start from the shifted primal-dual point, near the end of the previous central path
        # (mu_init and pushes 1e-9: measured in the closed loop of benchmarks/bench_mpc.py, 1e-4/1e-6 took
        # about 2 more iterations per solve)
        warm = {**cold, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-9,
                **{f"ipopt.warm_start_{k}": 1e-9 for k in ("bound_push", "bound_frac", "slack_bound_push",
                                                            "slack_bound_frac", "mult_bound_push")}}
        warm.update({f"ipopt.{k}": v for k, v in (s.ipopt_options or {}).items()})
        tag = f"mpc_{self.m.kind}_{formulation}"
        self._solver_warm: Any
        self._solver_cold: Any
        self._ipopt_cold: Any = None  # IPOPT cold: the compiled solvers' fallback (attempts.IPOPT)
        if qp_solver is not None:
            # a convex QP: one optimum, so no warm start of multipliers and no second start
            if qp_solver == "compiled":
                self._ipopt_cold = ca.nlpsol(f"{tag}_cold", "ipopt", self.ocp.nlp, cold)  # its fallback
                self._solver_cold = CompiledQP(self.ocp, tol=self.tol)
            else:
                self._solver_cold = build_qp_solver(f"{tag}_{qp_solver}", qp_solver, self.ocp.nlp)
            self._solver_warm = None  # (and no second guess or multi-start: MPCSettings.resolved)
        else:
            self._ipopt_cold = ca.nlpsol(f"{tag}_cold", "ipopt", self.ocp.nlp, cold)  # also the fallback
            self._solver_cold = self._ipopt_cold
            self._solver_warm = (ca.nlpsol(f"{tag}_warm", "ipopt", self.ocp.nlp, warm)
                                 if s.dual_warm_start and solver == "ipopt" else None)
            if solver == "compiled":
                compiled = CompiledSolver(self.ocp, tol=self.tol, warm=False)
                self._solver_cold = compiled
                self._solver_warm = (CompiledSolver(self.ocp, tol=self.tol, warm=True) if s.dual_warm_start
                                     else None)
                self.ocp.fast_outputs = compiled.outputs  # rollouts of the guesses, compiled
        self._parallel = (ParallelStarts(lambda: CompiledSolver(self.ocp, tol=self.tol, warm=False))
                          if s.parallel_starts else None)
        # the compiled NN-MPC keeps IPOPT out of its ticks: eq. (15) on CasADi's SQP (IPOPT's solutions, a
        # seventh of the time; IPOPT only where it fails)
        self._eq_solver = EquilibriumSolver(self.m, self.lam,
                                            nlp_solver="sqp" if solver == "compiled" else "ipopt")
        #: the estimator this (offset-free NNARX) MPC made (make_estimator), whose heater gain it restarts
        self._estimator: HistoryEstimator | None = None
        self._eq_cache: OrderedDict[tuple[float, tuple[float, ...] | None], Equilibrium] = OrderedDict()
        #: the last bounds of the OCP: (hard, equilibrium, lbx, ubx); read, never written, by the solvers
        self._bounds: tuple[bool, Equilibrium, np.ndarray, np.ndarray] | None = None
        #: upper input bounds of the current solve (None: the model's); lower for an offset-free NNARX whose
        #: heater delivers less than learnt (its plan is of the heater's effective duty)
        self._u_top: np.ndarray | None = None
        self.reset()

    # -- the settings, read-only (MPCSettings documents each) ----------------------------------------------
    @property
    def horizon(self) -> int:
        """:math:`N_p` [steps]."""
        return self.settings.horizon

    @property
    def lam(self) -> float:
        """:math:`\\lambda` of eq. (14)."""
        return self.settings.lam

    @property
    def formulation(self) -> str:
        """How eq. (16) is handed to the solver."""
        return self.settings.formulation

    @property
    def terminal(self) -> str:
        """Terminal constraint of :meth:`step`: "soft" or "hard"."""
        return self.settings.terminal

    @property
    def rho(self) -> float:
        """Weight of the l1 penalty on the terminal slacks [K^2 per K]."""
        return self.settings.rho

    @property
    def dual_warm_start(self) -> bool:
        """The shifted multipliers go to the solver while the target is unchanged."""
        return self.settings.dual_warm_start

    @property
    def second_guess(self) -> bool:
        """After a change of the target also the equilibrium guess."""
        return self.settings.second_guess

    @property
    def multi_start(self) -> bool:
        """Also the plan heading for the target (resolved: never None)."""
        return bool(self.settings.multi_start)

    @property
    def max_iter(self) -> int:
        """IPOPT ``max_iter`` per solve."""
        return self.settings.max_iter

    @property
    def max_wall_time(self) -> float:
        """IPOPT ``max_wall_time`` per solve [s]."""
        return self.settings.max_wall_time

    @property
    def tol(self) -> float:
        """The solvers' ``tol``."""
        return self.settings.tol

    @property
    def r_range(self) -> tuple[float, float]:
        """References outside are clipped [degC] (resolved: never None)."""
        assert self.settings.r_range is not None  # MPCSettings.resolved
        return self.settings.r_range

    @property
    def derivatives(self) -> str:
        """Derivatives of the lifted NNARX problem: "hand" or "casadi"."""
        return self.settings.derivatives

    @property
    def qp_solver(self) -> str | None:
        """The linear MPC's QP solver, or None (IPOPT)."""
        return self.settings.qp_solver

    @property
    def solver(self) -> str:
        """NLP solver of the lifted NNARX problem: "ipopt" or "compiled"."""
        return self.settings.solver

    @property
    def strict(self) -> bool:
        """Programming errors in :meth:`step` propagate (resolved: never None)."""
        return bool(self.settings.strict)

    @property
    def disturbance(self) -> DisturbanceModel | None:
        """The disturbance model of the offset-free MPC, or None."""
        return self.settings.disturbance

    # -- state of the controller --------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the estimator, the warm start and the last plan (a fresh controller; the builds stay)."""
        self._warm: MPCSolution | None = None  # last successful solution: source of the shifted warm start
        self._plan: MPCSolution | None = None  # last successful plan of step(): source of the fallback
        self._plan_age = 0
        self._plan_gain = 1.0  # offset-free NNARX: the heater gain (1 + kappa) of the last plan
        self._offset = 0.0  # offset-free MPC: r' - (r - d_hat) of the last tick (the economic offset)
        self._setpoint: float | None = None  # offset-free MPC: the reference of the last tick
        self.last: MPCSolution | None = None
        #: Set by the simulator during an injected ``solver_failure`` (:mod:`tcu_lib.loop.faults`): the solve
        #: raises as a crashing solver would, and :meth:`step`'s own failure handling runs.
        self.solver_fault = False
        self.event = ""
        self.fallback = Fallback.NONE
        self.info: dict[str, float] = {}

    def make_estimator(self) -> KalmanEstimator | HistoryEstimator:
        """The estimator of this MPC's model: :class:`KalmanEstimator` (linear), :class:`HistoryEstimator`
        (NNARX); with the disturbance model of an offset-free MPC."""
        model, d = self.model, self.disturbance
        if isinstance(model, LinearModel):
            return KalmanEstimator(model, disturbance=d)
        est = HistoryEstimator(model, disturbance=d)
        if d is not None:  # the offset-free NN-MPC restarts its estimator's heater gain at a new reference
            self._estimator = est
        return est

    def equilibrium(self, r: float, u_max: Any = None) -> Equilibrium:
        """Eq. (15) for ``r`` (cached per reference value and input bounds; the last 64 are kept); ``u_max``:
        lower upper bounds of the inputs (:meth:`EquilibriumSolver.solve`), default the model's."""
        key = (float(r), None if u_max is None else tuple(float(v) for v in u_max))
        if key in self._eq_cache:
            self._eq_cache.move_to_end(key)
            return self._eq_cache[key]
        eq = self._eq_solver.solve(key[0], u_max)
        self._eq_cache[key] = eq
        if len(self._eq_cache) > 64:
            self._eq_cache.popitem(last=False)
        return eq

    def _economic_reference(self, target: float) -> float:
        """The reference r' whose economic equilibrium (eq. 15) has the output ``target`` (offset-free MPC;
        module notes): fixed-point steps r' <- r' + (target - y_eq(r')) from the last tick's economic offset,
        within ``r_range``; ``target`` itself when no r' reaches it."""
        lo, hi = self.r_range
        r = min(max(target + self._offset, lo), hi)
        for _ in range(TARGET_ITERATIONS):
            gap = target - self.equilibrium(r, self._u_top).y
            if abs(gap) <= TARGET_TOL:
                self._offset = r - target
                return r
            r = min(max(r + gap, lo), hi)
        return target

    # -- one solve of eq. (16) -----------------------------------------------------------------------------
    def solve(self, x, r: float, *, x_eq: Equilibrium | None = None, terminal: str | None = None,
              initial: Any = None, rho: float | None = None, cost_weight: float = 1.0,
              setpoint: float | None = None) -> MPCSolution:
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
        setpoint : float, optional
            The reference the caller tracks when ``r`` is a shifted one (the offset-free MPC's
            :math:`r'`): the warm start treats the target as unchanged while the setpoint is. None: the target
            is unchanged while ``r`` and the equilibrium are.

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
        rho = self.rho if rho is None else positive(rho, "rho")
        cost_weight = positive(cost_weight, "cost_weight", allow_zero=True)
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

        if not (np.isfinite(x).all() and math.isfinite(r)):
            return self._failed("nonfinite_state", t0, x, r, terminal, None)
        eq = self.equilibrium(r) if x_eq is None else x_eq
        # the model and the first stage cost (eq. 14) at the current state with the target input: a NaN or
        # an overflow here (a corrupt model, an absurd state) would only make IPOPT fail after some work
        f, y = self.m.f_and_y(x, eq.u)
        if not (np.isfinite(f).all() and math.isfinite(stage_cost(y, eq.u, r, self.lam))):
            return self._failed("nonfinite_model_output", t0, x, r, terminal, eq)

        ocp = self.ocp
        p = ocp.param(x, r, eq.x, rho, cost_weight)
        top = self._u_top
        if self._bounds is None or self._bounds[0] != hard or self._bounds[1] is not eq:
            self._bounds = (hard, eq, *ocp.bounds(hard, eq, top))  # the same on every tick of one target
        lbx, ubx = self._bounds[2], self._bounds[3]

        # the attempt policy (tcu_lib.control.attempts): the first starts, then retries, a second chance
        # after a failed dual warm start and the start heading for the target, while time is left
        own_starts = initial is None  # the controller chooses its starts (an explicit one is used alone)
        prev = attempts.usable_warm_start(self._warm, terminal, cost_weight) if own_starts else None
        target_changed = prev is None or not attempts.same_target(prev, eq, r, setpoint)
        shifted = ocp.shift(prev, x, eq) if prev is not None else None

        def start(label: str) -> Attempt:
            """The attempt of one start (:data:`attempts.START_ROLES`), its guess built now."""
            role = attempts.START_ROLES[label]
            if label in ("shifted+dual", "shifted"):
                assert shifted is not None  # first_starts names them only with a previous solution
                w_s, lx_s, lg_s = shifted
                return Attempt(label, role, w_s, lx_s, lg_s) if role == WARM else Attempt(label, role, w_s)
            if label == "cold":
                U = np.tile(eq.u, (Np, 1))  # u = u_eq over the horizon
            elif label == "given":
                U = initial
            else:
                U = toward_target(ocp, self.m, x, eq, top)
            return Attempt(label, role, ocp.guess(x, U, eq, hard, top))

        queue = [start(label) for label in attempts.first_starts(
            prev is not None, not target_changed, given=isinstance(initial, np.ndarray),
            has_warm_solver=self._solver_warm is not None, second_guess=self.second_guess)]
        headed = not (own_starts and self.multi_start)  # the heading start: not wanted, or queued

        def arguments(a: Attempt) -> dict[str, Any]:
            args: dict[str, Any] = {"x0": a.w0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": 0.0, "ubg": 0.0}
            if a.lam_x0 is not None:
                args.update(lam_x0=a.lam_x0, lam_g0=a.lam_g0)
            return args

        # after a target change (and at the first tick) the starts are known in advance and independent:
        # solved at once on the compiled solver's copies, their results taken below in the same order
        head = (start("toward_target") if not headed and target_changed and self._parallel is not None
                else None)
        batch = attempts.parallel_batch(queue, head)
        prefetched = (self._parallel.run([(a.label, arguments(a)) for a in batch])
                      if self._parallel is not None and len(batch) > 1 else {})
        solvers = {WARM: self._solver_warm, COLD: self._solver_cold, IPOPT: self._ipopt_cold}
        tally = Tally()
        while queue:
            if not attempts.time_left(time.perf_counter() - t0, tally.n_solves, self.max_wall_time):
                break  # no time left for a second guess
            a = queue.pop(0)
            solver = solvers[a.role]
            future = prefetched.pop(a.label, None) if a.role == COLD else None
            cand = self._attempt(solver, future, arguments, a, p, eq, terminal, x, r, cost_weight)
            tally.add(cand)
            again = attempts.retry(a, cand.success, isinstance(solver, CompiledSolver | CompiledQP))
            if again is not None:
                queue.insert(0, again)  # a compiled solver did not converge: before anything else
            elif attempts.second_chance(a.label, cand.success, self.second_guess):
                queue.append(start("cold"))  # the dual warm start failed: once more from the cold guess
            assert tally.best is not None  # the first attempt always runs
            if not queue and not headed and attempts.wants_heading(target_changed, tally.best):
                # nonconvex NNARX problem: also start from a plan heading for the target at full power
                headed = True
                queue.append(head if head is not None else start("toward_target"))
        # a start left unused (no time left) finishes in the background: its copy is reused only once it
        # has returned (ParallelStarts.run waits), and the tick does not wait for it
        best = tally.result()
        best.setpoint = math.nan if setpoint is None else float(setpoint)
        best.solve_time = time.perf_counter() - t0
        self._warm = best if best.success else None  # a failure leaves no stale warm start behind
        self.last = best
        return best

    def _attempt(self, solver, future, arguments, a: Attempt, p, eq, terminal, x, r,
                 cost_weight) -> MPCSolution:
        """One attempt: ``solver`` from its initial point (or the result of its parallel solve,
        ``future``), unpacked; a CasADi error inside the solver is a failed solve (status "exception")."""
        try:
            if future is not None:
                sol, stats = future.result()
            else:
                sol = solver(**arguments(a))
                stats = solver.stats()
            if self.qp_solver is not None and self.qp_solver != "compiled":
                status, iters = qp_status(stats)
            else:
                status, iters = str(stats["return_status"]), int(stats["iter_count"])
        except RuntimeError:  # CasADi raises when a function evaluation fails inside IPOPT
            sol, status, iters = None, "exception", 0
        return self._unpack(sol, status, iters, p, eq, terminal, x, r, a.label, cost_weight)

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
        U = y = xN = None  # NaN unless the solver returned finite numbers
        stage = pen = viol = lam_term = math.nan
        w = lam_x = lam_g = None
        if sol is not None:
            compiled = "stage" in sol  # the compiled solver: fresh arrays, the plan, its outputs and costs
            if compiled:
                w, lam_x, lam_g = sol["x"], sol["lam_x"], sol["lam_g"]
            else:  # copies: a solver behind buffers (fastcall) returns views that its next call overwrites
                w = np.array(sol["x"]).ravel()
                lam_x, lam_g = np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel()
            if np.isfinite(w).all():
                if compiled:
                    U, y, xN, stage, pen = (sol["U"], sol["y"], sol["x_N"], float(sol["stage"]),
                                            float(sol["penalty"]))
                else:
                    U = V.get(w, "U").T.copy()
                    y, xN, stage_, pen_ = self._evaluate(w, p)
                    stage, pen = float(stage_[0]), float(pen_[0])
                viol = float(np.abs(xN - eq.x).max())
            if np.isfinite(lam_g).all():
                lam = lam_g[G.slices["term"]]
                lam = lam if len(lam) == len(self.ocp.soft) else lam[self.ocp.soft]  # the softened rows
                lam_term = float(np.abs(lam).max(initial=0.0))
            # one test of every entry (a tick's solve is ~1 ms; six separate tests cost 20 us of it)
            finite = (U is not None
                      and bool(np.isfinite(np.concatenate([w, lam_x, lam_g, U.ravel(), y, xN])).all())
                      and math.isfinite(stage + viol))
            if ok and not finite:
                status, ok = "nonfinite_solution", False
        if U is None:
            U = np.full((Np, 2), np.nan)
        y = np.full(Np + 1, np.nan) if y is None else y
        xN = np.full(self.m.nx, np.nan) if xN is None else xN
        u0 = U[0].clip(0.0, 1.0)
        return MPCSolution(u0=u0, u_plan=U, y_plan=y, x_terminal=xN, objective=stage, penalty=pen,
                           status=status, success=ok,
                           iterations=iters, solve_time=math.nan, terminal_violation=viol,
                           terminal_relaxed=bool(ok and viol > TERMINAL_TOL), terminal=terminal, r=float(r),
                           x0=x, equilibrium=eq, lam_terminal=lam_term, start=label, cost_weight=cost_weight,
                           w=w, lam_x=lam_x, lam_g=lam_g)

    # -- closed loop (tcu_lib.simulate protocol) -----------------------------------------------------------
    def step(self, x: Any, r: float) -> tuple[float, float]:
        """One controller tick: solve eq. (16) from state ``x`` for reference ``r``; return eq. (17).

        Parameters
        ----------
        x : array_like (nx,) or None
            The state estimate of this tick (from :meth:`make_estimator`'s estimator); None while the
            estimator has no state (no finite measurement yet): then the fallback input, no solve.
        r : float
            Reference at this tick [degC].

        Returns
        -------
        (u_heat, u_cool) : tuple of float
            In [0, 1]^2. Never raises for solver, model or reference trouble: :attr:`event` names the
            fallback (module notes), :attr:`fallback` flags it and :attr:`info` holds the numbers of the tick.
            In strict mode a programming error propagates.
        """
        t0 = time.perf_counter()
        events: list[str] = []
        flags = Fallback.NONE
        info: dict[str, float] = dict.fromkeys(self._INFO_KEYS, math.nan)
        u, sol = None, None
        try:
            r = float(r)
            if not math.isfinite(r):
                events.append(f"nonfinite_reference: r = {r}; no solve")
                flags |= Fallback.BAD_REFERENCE
            elif x is not None:
                lo, hi = self.r_range
                if not lo <= r <= hi:
                    rc = min(max(r, lo), hi)
                    events.append(f"reference_out_of_range: r = {r:g} outside [{lo:g}, {hi:g}], clipped to "
                                  f"{rc:g}")
                    r = rc
                setpoint, heat_gain = None, 1.0
                if self.disturbance is not None:
                    # offset-free: x = [x_hat; d_hat] (module notes): the linear model's d_hat is an output
                    # offset (g(x) tracks r - d_hat), the NNARX's a shift of the heater's duty
                    x = np.asarray(x, dtype=float).reshape(-1)
                    if x.shape != (self.m.nx + 1,):
                        raise ValueError(f"MPC.step: an offset-free MPC takes [x; d] of shape "
                                         f"({self.m.nx + 1},) from its estimator, got {x.shape}")
                    setpoint, d = r, float(x[-1])
                    x = x[:-1]
                    if self.m.kind == "linear":
                        target = r - d
                    else:
                        if self._setpoint is not None and r != self._setpoint and self._estimator is not None:
                            # a new operating point: the heater gain of the last one does not hold here
                            restarted = self._estimator.restart_disturbance()
                            if restarted is not None:
                                x, d = restarted[:-1], 0.0
                        # the plan is of the heater's effective duty (1 + kappa) u_heat <= 1 + kappa (and
                        # <= 1, the network's training range)
                        target, heat_gain = r, 1.0 + d
                        self._u_top = np.array([min(1.0, heat_gain), 1.0])
                    self._setpoint = setpoint
                    r = self._economic_reference(min(max(target, lo), hi))
                eq = self.equilibrium(r, self._u_top)
                if not eq.reachable:
                    events.append(f"unreachable_reference: r = {r:g}; targeting the least-cost steady state "
                                  f"y_eq = {eq.y:.2f} (closest steady output {eq.gap:.2f} K away)")
                info.update(r_used=r, y_eq=eq.y, u_eq_heat=float(eq.u[0]), u_eq_cool=float(eq.u[1]),
                            reachable=float(eq.reachable))
                if self.solver_fault:
                    raise RuntimeError("injected solver failure (fault)")
                sol = self.solve(x, r, x_eq=eq, setpoint=setpoint)
                if sol.success:
                    # an offset-free NNARX plans the heater's effective duty: the unit gets u / (1 + kappa)
                    u = sol.u0 / np.array([heat_gain, 1.0]) if heat_gain != 1.0 else sol.u0
                    self._plan, self._plan_age, self._plan_gain = sol, 0, heat_gain
                    if sol.defect:
                        events.append(f"terminal_defect: kept a plan {sol.terminal_violation:.3g} K short of "
                                      f"the target although start(s) {', '.join(sol.reached_by)} reached it")
                    elif sol.terminal_relaxed:
                        events.append(f"terminal_relaxed: max |x_Np - x_eq| = {sol.terminal_violation:.3g} "
                                      f"(the step is too large for the horizon)")
                else:
                    events.append(f"solver_failed: {sol.status}")
                    flags |= Fallback.SOLVER_FAILED
        except Exception as exc:  # noqa: BLE001 - the closed loop must never see an exception from here
            if self.strict and is_programming_error(exc):
                raise
            self._warm = None
            sol = None
            if is_programming_error(exc):
                events.append(f"programming_error: {type(exc).__name__}: {exc}")
                flags |= Fallback.PROGRAMMING_ERROR
            else:
                events.append(f"mpc_error: {type(exc).__name__}: {exc}")
                flags |= Fallback.CONTROLLER_ERROR
        if u is None:
            u, kind = self._fallback(events)
            flags |= kind
        u_heat, u_cool = _snap(float(u[0])), _snap(float(u[1]))
        if sol is not None:
            info.update(ipopt_time=sol.solve_time, iterations=float(sol.iterations), objective=sol.objective,
                        penalty=sol.penalty, success=float(sol.success), status_code=float(sol.status_code),
                        terminal_violation=sol.terminal_violation,
                        terminal_relaxed=float(sol.terminal_relaxed), lam_terminal=sol.lam_terminal,
                        n_solves=float(sol.n_solves), y_pred=float(sol.y_plan[1]), defect=float(sol.defect))
        else:
            info.update(success=0.0, status_code=float(STATUS_CODES["not_solved"]), iterations=0.0,
                        n_solves=0.0)
        info["solve_time"] = time.perf_counter() - t0
        self.info = info
        self.event = "; ".join(events)
        self.fallback = flags
        return u_heat, u_cool

    def applied(self, u: Any) -> None:
        """The loop reports the input it kept (:class:`tcu_lib.protocols.Controller`).

        Nothing to do: the MPC keeps no record of past inputs (its estimator receives them from the loop),
        and its warm start and fallback plan stay valid whichever input acted.
        """

    def _fallback(self, events: list[str]) -> tuple[np.ndarray, Fallback]:
        """Next input of the last successful plan while it is younger than the horizon, else SAFE_INPUT."""
        self._plan_age += 1
        plan = self._plan
        if plan is not None and self._plan_age < self.horizon:
            events.append(f"fallback: input {self._plan_age} of the last successful plan")
            return plan.u_plan[self._plan_age] / np.array([self._plan_gain, 1.0]), Fallback.PLAN
        events.append(f"fallback: safe input {SAFE_INPUT}")
        return np.array(SAFE_INPUT), Fallback.SAFE_INPUT
