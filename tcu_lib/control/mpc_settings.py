r"""The settings of the economic MPC (:class:`~tcu_lib.control.mpc.MPC`) in one frozen, validated object.

:class:`MPCSettings` holds everything that decides how :class:`~tcu_lib.control.mpc.MPC` poses and solves
eq. (16) (horizon, weights, formulation, solvers, starts, limits) and checks it once, in ``__post_init__``;
:meth:`MPCSettings.resolved` adds the checks that need the prediction model and fills in the defaults that
depend on it. ``MPC(model, settings=MPCSettings(...))`` and the keyword form ``MPC(model, horizon=...)`` build
the same controller; :attr:`MPC.settings` holds the settings in effect. The defaults are the paper's
(:data:`~tcu_lib.settings.HORIZON`, :data:`~tcu_lib.settings.LAMBDA`) and the study's.

Examples
--------
>>> s = MPCSettings(horizon=20, terminal="hard")
>>> s.horizon, s.lam, s.terminal, s.solver
(20, 50.0, 'hard', 'ipopt')
>>> MPCSettings(horizon=0)
Traceback (most recent call last):
...
ValueError: MPC: horizon must be an integer >= 1, got 0
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..checks import positive
from ..events import resolve_strict
from ..models.linear import LinearModel
from ..settings import HORIZON, LAMBDA
from .estimators import DisturbanceModel, KalmanEstimator
from .ocp import DERIVATIVES, FORMULATIONS
from .prediction import PredictionModel
from .qp import QP_SOLVERS
from .starts import parallel_by_default

#: NLP solvers of the lifted NNARX problem (:mod:`tcu_lib.control.compiled`).
SOLVERS = ("ipopt", "compiled")
#: Weight rho of the exact l1 penalty on the terminal slacks [K^2 per K]; see :mod:`tcu_lib.control.mpc`.
RHO = 1.0e4
#: Terminal constraints of eq. (16): the exact l1 penalty, or the paper's equality.
TERMINALS = ("soft", "hard")


def _is_bool(v: Any) -> bool:
    return isinstance(v, bool | np.bool_)


@dataclass(frozen=True)
class MPCSettings:
    r"""How :class:`~tcu_lib.control.mpc.MPC` poses and solves eq. (16); validated on construction.

    Attributes
    ----------
    horizon : int
        :math:`N_p` [steps of the model period] (paper: 30, :data:`~tcu_lib.settings.HORIZON`); at least N
        for the NNARX (checked by :meth:`resolved`).
    lam : float
        :math:`\lambda` of eq. (14) [K^2 per unit input] (paper: 50, :data:`~tcu_lib.settings.LAMBDA`);
        >= 0.
    formulation : {"lifted", "multiple_shooting", "single_shooting"}
        How eq. (16) is handed to IPOPT (the same problem; different speed; :mod:`tcu_lib.control.ocp`).
    terminal : {"soft", "hard"}
        Terminal constraint of :meth:`MPC.step` and default of :meth:`MPC.solve`: exact l1 penalty, or
        equality.
    rho : float
        Weight of the l1 penalty [K^2 per K] (default :data:`RHO`); > 0.
    dual_warm_start : bool
        Also pass the shifted multipliers to IPOPT (``warm_start_init_point``) while the target is unchanged.
        False: the paper's primal warm start only.
    second_guess : bool
        After a change of the target also solve from the equilibrium guess and keep the lower cost.
    multi_start : bool or None
        After a change of the target, and whenever the kept solution misses the target (relaxed terminal
        constraint) or failed, also solve from a plan heading for the target at full power
        (:func:`tcu_lib.control.starts.toward_target`); the lowest cost wins. None (default): on for the
        NNARX (a nonconvex problem), off for the linear model (a convex QP: one optimum).
    max_iter : int
        IPOPT ``max_iter`` per solve; >= 1.
    max_wall_time : float
        IPOPT ``max_wall_time`` per solve [s] (a soft cap under the paper's 3 s budget,
        :data:`~tcu_lib.settings.BUDGET_S`; the simulator enforces the budget); > 0. The second guess is
        skipped when the first solve used more than half of it.
    tol : float
        IPOPT ``tol``; > 0.
    r_range : (float, float) or None
        References outside are clipped (event ``reference_out_of_range``) [degC]. None (default): the
        NNARX's training output range (its scaling), unbounded for the linear model.
    derivatives : {"hand", "casadi"}
        Derivatives of the lifted NNARX problem: hand-written in matrix form (:mod:`tcu_lib.control.lifted`,
        default) or CasADi's automatic ones (the same values; ``benchmarks/bench_mpc.py`` times both).
    qp_solver : {None, "hpipm", "qpoases", "compiled"}
        Linear model only: solve eq. (16), a convex QP, with this QP solver instead of IPOPT (one solve per
        tick, no second guess): CasADi's hpipm or qpOASES (:mod:`tcu_lib.control.qp`), or the compiled
        interior-point QP solver of :mod:`tcu_lib.control.linear_qp` (a condensed formulation only; needs
        a C compiler; its own iteration limit :data:`~tcu_lib.control.linear_qp.MAX_ITER` and the MPC's
        ``tol``; a solve that fails is repeated with IPOPT from the same guess, before any fallback).
        None (default): IPOPT.
    ipopt_options : dict or None
        Extra IPOPT options (names without the ``ipopt.`` prefix) for every solve (a copy is kept).
    solver : {"ipopt", "compiled"}
        NLP solver of the lifted NNARX problem: IPOPT (default), or the compiled interior-point solver of
        :mod:`tcu_lib.control.compiled` (the same KKT point, several times faster; needs a C compiler).
        A warm compiled solve that fails (a stalled warm start) is repeated from the same plan with cold
        multipliers, a cold one that fails with IPOPT from the same guess, before any fallback
        (:mod:`tcu_lib.control.attempts`). ``max_iter``, ``max_wall_time`` and ``ipopt_options`` apply to
        IPOPT; the compiled solver stops after :data:`tcu_lib.control.compiled.MAX_ITER` iterations, with the
        same ``tol``. With it the equilibrium of eq. (15) is solved by CasADi's SQP method
        (``EquilibriumSolver(nlp_solver="sqp")``: IPOPT's solutions, a seventh of the time), so that no tick
        waits for IPOPT unless a solve fails.
    parallel_starts : bool or None
        With ``solver="compiled"``: solve the starts known in advance (after a target change and at the first
        tick: the shifted plan, the equilibrium guess, the plan toward the target) at once on threads
        (:class:`~tcu_lib.control.starts.ParallelStarts`). The chosen plan is the same as one after the
        other, unless a time limit acts (the second start is skipped after half of ``max_wall_time``, and
        an IPOPT retry stops at ``max_wall_time``, both measured while the other starts share the CPUs);
        only the tick is shorter. None (default): on when a tick can have several starts (``multi_start`` or
        ``second_guess``) and the process may use two CPUs or more, unless the environment sets
        ``TCU_PARALLEL_STARTS=0`` (as the sweep's workers do: they occupy every CPU already).
    strict : bool or None
        Re-raise programming errors from :meth:`MPC.step` instead of falling back (:mod:`tcu_lib.events`);
        None (default): the environment's ``TCU_STRICT``.
    disturbance : DisturbanceModel or None
        Offset-free MPC (:mod:`tcu_lib.control.mpc`, module notes): the estimator of
        :meth:`MPC.make_estimator` also estimates a disturbance :math:`\hat d`, :meth:`MPC.step` takes
        :math:`[\hat x; \hat d]` and solves for the unit's output. None (default): the paper's MPC.

    Notes
    -----
    Every error names the field (``"MPC: horizon must be ..."``, the messages :class:`MPC` has always
    given). The fields that depend on the model (``horizon`` against the NNARX's N, ``qp_solver``,
    ``solver``, ``disturbance``) and the defaults left at None are checked and filled in by
    :meth:`resolved`.
    """

    horizon: int = HORIZON
    lam: float = LAMBDA
    formulation: str = "lifted"
    terminal: str = "soft"
    rho: float = RHO
    dual_warm_start: bool = True
    second_guess: bool = True
    multi_start: bool | None = None
    max_iter: int = 1000
    max_wall_time: float = 2.5
    tol: float = 1e-8
    r_range: tuple[float, float] | None = None
    derivatives: str = "hand"
    qp_solver: str | None = None
    ipopt_options: dict | None = None
    solver: str = "ipopt"
    parallel_starts: bool | None = None
    strict: bool | None = None
    disturbance: DisturbanceModel | None = None

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:  # a frozen dataclass stores its normalised fields this way
            object.__setattr__(self, name, value)

        if self.disturbance is not None and not isinstance(self.disturbance, DisturbanceModel):
            raise ValueError(f"MPC: disturbance must be a DisturbanceModel or None, got {self.disturbance!r}")
        h = self.horizon
        if not isinstance(h, int | np.integer) or isinstance(h, bool) or h < 1:
            raise ValueError(f"MPC: horizon must be an integer >= 1, got {h!r}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"MPC: formulation must be one of {FORMULATIONS}, got {self.formulation!r}")
        if self.terminal not in TERMINALS:
            raise ValueError(f"MPC: terminal must be 'soft' or 'hard', got {self.terminal!r}")
        m = self.max_iter
        if not isinstance(m, int | np.integer) or isinstance(m, bool) or m < 1:
            raise ValueError(f"MPC: max_iter must be an integer >= 1, got {m!r}")
        put("horizon", int(h))
        put("max_iter", int(m))
        put("lam", positive(self.lam, "MPC: lam", allow_zero=True))
        put("rho", positive(self.rho, "MPC: rho"))
        put("max_wall_time", positive(self.max_wall_time, "MPC: max_wall_time"))
        put("tol", positive(self.tol, "MPC: tol"))
        for name in ("dual_warm_start", "second_guess"):
            if not _is_bool(getattr(self, name)):
                raise ValueError(f"MPC: {name} must be True or False, got {getattr(self, name)!r}")
            put(name, bool(getattr(self, name)))
        for name in ("multi_start", "strict"):
            v = getattr(self, name)
            if v is not None and not _is_bool(v):
                raise ValueError(f"MPC: {name} must be True, False or None, got {v!r}")
            put(name, None if v is None else bool(v))
        if self.r_range is not None:
            try:
                lo, hi = (float(v) for v in self.r_range)
            except (TypeError, ValueError):
                raise ValueError(f"MPC: r_range must be (low, high), got {self.r_range!r}") from None
            if not lo < hi:
                raise ValueError(f"MPC: r_range must be (low, high) with low < high, got {self.r_range!r}")
            put("r_range", (lo, hi))
        if self.derivatives not in DERIVATIVES:
            raise ValueError(f"MPC: derivatives must be one of {DERIVATIVES}, got {self.derivatives!r}")
        if self.qp_solver is not None and self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"MPC: qp_solver must be one of {QP_SOLVERS} or None, got {self.qp_solver!r}")
        if self.qp_solver == "compiled" and self.formulation == "multiple_shooting":
            raise ValueError("MPC: qp_solver='compiled' solves the condensed QP (formulation 'lifted' or "
                             "'single_shooting'), got formulation 'multiple_shooting'")
        if self.ipopt_options is not None:
            if not isinstance(self.ipopt_options, Mapping) or not all(isinstance(k, str)
                                                                      for k in self.ipopt_options):
                raise ValueError(f"MPC: ipopt_options must be a dict of IPOPT option names (without the "
                                 f"'ipopt.' prefix) or None, got {self.ipopt_options!r}")
            put("ipopt_options", dict(self.ipopt_options))
        if self.solver not in SOLVERS:
            raise ValueError(f"MPC: solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.parallel_starts is not None and not _is_bool(self.parallel_starts):
            raise ValueError(f"MPC: parallel_starts must be True, False or None, got "
                             f"{self.parallel_starts!r}")
        if self.parallel_starts and self.solver != "compiled":
            raise ValueError("MPC: parallel_starts needs solver='compiled' (the starts run on copies of "
                             "the compiled solver)")
        if self.parallel_starts is not None:
            put("parallel_starts", bool(self.parallel_starts))

    def resolved(self, m: PredictionModel) -> MPCSettings:
        """These settings for the prediction model ``m``: checked against it, the defaults filled in.

        Parameters
        ----------
        m : PredictionModel
            The MPC's model (:class:`~tcu_lib.control.prediction.PredictionModel`).

        Returns
        -------
        MPCSettings
            ``multi_start``, ``r_range``, ``parallel_starts`` and ``strict`` never None; with a QP solver
            ``second_guess`` and ``multi_start`` False (a convex QP: one optimum).

        Raises
        ------
        ValueError
            A horizon shorter than the NNARX's N, a QP solver for the NNARX, the compiled solver for other
            than the lifted NNARX problem, or a disturbance model the linear model cannot estimate
            (:func:`~tcu_lib.control.estimators.detectable`).
        """
        if self.disturbance is not None and isinstance(m.model, LinearModel):
            KalmanEstimator(m.model, disturbance=self.disturbance)  # an undetectable disturbance fails here
        if m.kind == "nnarx" and self.horizon < m.N:
            raise ValueError(f"MPC: horizon must be >= N = {m.N} for the NNARX (its terminal state, eq. 7, "
                             f"holds the last N planned inputs and outputs), got {self.horizon!r}")
        if self.qp_solver is not None and m.kind != "linear":
            raise ValueError(f"MPC: qp_solver applies to the linear model (eq. 16 with eq. 4 is a QP); the "
                             f"NNARX problem is a nonconvex NLP, got qp_solver={self.qp_solver!r}")
        if self.solver == "compiled" and not (m.kind == "nnarx" and self.formulation == "lifted"):
            raise ValueError(f"MPC: solver='compiled' solves the lifted NNARX problem only (model NNARX, "
                             f"formulation 'lifted'), got a {m.kind} model with formulation "
                             f"{self.formulation!r}")
        # the linear model's problem is a convex QP: another start cannot find a better optimum
        multi_start = (m.kind == "nnarx") if self.multi_start is None else self.multi_start
        second_guess = self.second_guess
        if self.qp_solver is not None:  # a convex QP on a QP solver: one solve per tick
            second_guess, multi_start = False, False
        parallel = self.parallel_starts
        if parallel is None:  # on where a tick can have more than one start to solve
            parallel = (self.solver == "compiled" and (multi_start or second_guess) and parallel_by_default())
        return dataclasses.replace(self, multi_start=multi_start, second_guess=second_guess,
                                   r_range=m.default_r_range if self.r_range is None else self.r_range,
                                   parallel_starts=bool(parallel), strict=resolve_strict(self.strict))
