r"""The study's NN-MPC problem written in do-mpc, the MPC toolbox many users of such a study know, for timing.

Not part of ``tcu_lib``: do-mpc is not in the study's environment. ``make bench`` installs it (the ``bench``
extra of ``pyproject.toml``, version pinned there) into ``build/bench-site`` beside ``.venv``, without its
dependencies, which the lock already holds (casadi, numpy, scipy, matplotlib, pandas); ``bench_mpc.py`` then
adds a do-mpc row to its table. Without it the row is skipped with a note.

The same OCP as :class:`tcu_lib.control.MPC` (eq. 16 with the soft terminal constraint of
:mod:`tcu_lib.control.mpc`), in do-mpc's own terms:

* a discrete-time model with the NNARX state of eq. (7) as ``_x`` (24 entries) and
  :math:`x^+ = f(x, u)` of eq. (8) as its right-hand side, the same CasADi function the study's MPC uses;
* ``lterm`` = eq. (14), :math:`(g(x) - r)^2 + \lambda (u^{heat} + u^{cool})`, summed over the horizon of 30
  steps of 6 s, no ``mterm`` and no input-change penalty (``rterm`` 0);
* input bounds :math:`[0, 1]^2` (0 for an absent input); the last N inputs fixed to :math:`u^{eq}` through
  their bounds (the input entries of :math:`x_{N_p} = x^{eq}`, hard, as in the study's MPC);
* the output entries of :math:`x_{N_p} = x^{eq}` as an exact l1 penalty with weight :math:`\rho`: do-mpc
  checks its nonlinear constraints at :math:`x_0 .. x_{N_p-1}`, so the terminal state is written as
  :math:`f(x_{N_p-1}, u_{N_p-1})`, switched on at the last stage by a time-varying parameter, in two soft
  constraints :math:`\pm(f(\cdot) - x^{eq}) \le \epsilon^\pm` with penalty :math:`\rho \epsilon^\pm`
  (do-mpc's soft constraints), which sum to :math:`\rho \lVert x_{N_p} - x^{eq} \rVert_1`;
* the target :math:`x^{eq}, u^{eq}` of eq. (15) from the study's own equilibrium solver (do-mpc has none);
* IPOPT with MUMPS as do-mpc configures it (its defaults, output suppressed), and do-mpc's warm start: the
  previous solution, unshifted, as the next initial guess.

It follows :class:`tcu_lib.protocols.Controller`, so :func:`tcu_lib.loop.simulate.run_closed_loop` runs it
beside the study's MPC with the same plant, estimator (:class:`tcu_lib.control.HistoryEstimator`), delay and
budget.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from tcu_lib.control import MPC, RHO, snap_inputs, stage_cost
from tcu_lib.events import Fallback
from tcu_lib.models.nnarx import NNARX

#: Where ``make bench`` installs the ``bench`` extra (do-mpc), outside the study's environment.
BENCH_SITE = Path(__file__).resolve().parents[1] / "build" / "bench-site"


def import_do_mpc() -> Any | None:
    """do-mpc from :data:`BENCH_SITE` (or the environment), or None when it is not installed."""
    if BENCH_SITE.is_dir() and str(BENCH_SITE) not in sys.path:
        sys.path.append(str(BENCH_SITE))
    try:
        with warnings.catch_warnings():  # its notes that the optional ONNX and OPC UA parts are absent
            warnings.simplefilter("ignore", UserWarning)
            return importlib.import_module("do_mpc")
    except ModuleNotFoundError:
        return None


class DoMPCController:
    """do-mpc's MPC of the study's OCP (module notes), stepped like :class:`tcu_lib.control.MPC`."""

    def __init__(self, model: NNARX, horizon: int = 30, lam: float = 50.0, rho: float = RHO):
        do_mpc = import_do_mpc()
        if do_mpc is None:
            raise ModuleNotFoundError(f"do-mpc is not installed: `make bench` puts it into {BENCH_SITE}")
        self.ref = MPC(model, horizon, lam, rho=rho)  # the equilibrium of eq. (15) and the estimator
        pm = self.ref.m
        self.period_s = float(model.dt)
        self.horizon, self.N = horizon, pm.N
        soft = pm.soft_entries
        dm = do_mpc.model.Model("discrete", "SX")
        x = dm.set_variable("_x", "x", shape=(pm.nx, 1))
        u = dm.set_variable("_u", "u", shape=(2, 1))
        dm.set_variable("_tvp", "r")
        dm.set_variable("_tvp", "x_eq", shape=(pm.nx, 1))
        dm.set_variable("_tvp", "last")  # 1 at the last stage of the horizon, else 0
        dm.set_rhs("x", pm.f(x, u))
        dm.setup()
        # the model's symbols after setup (do-mpc rebuilds them there)
        x, u, r, x_eq, last = dm.x["x"], dm.u["u"], dm.tvp["r"], dm.tvp["x_eq"], dm.tvp["last"]
        x_next = pm.f(x, u)
        mpc = do_mpc.controller.MPC(dm)
        mpc.settings.n_horizon = horizon
        mpc.settings.t_step = self.period_s
        mpc.settings.store_full_solution = False
        mpc.settings.supress_ipopt_output()
        mpc.set_objective(lterm=stage_cost(pm.g(x), u, r, lam), mterm=ca.SX(0.0))
        mpc.set_rterm(u=0.0)
        mpc.bounds["lower", "_u", "u"] = np.zeros(2)
        mpc.bounds["upper", "_u", "u"] = np.asarray(pm.u_max, dtype=float)
        # x_Np = f(x_{Np-1}, u_{Np-1}): its output entries against x_eq, an l1 penalty rho |.| (module notes)
        d = last * (x_next[soft] - x_eq[soft])
        mpc.set_nl_cons("terminal_above", d, ub=0.0, soft_constraint=True, penalty_term_cons=rho)
        mpc.set_nl_cons("terminal_below", -d, ub=0.0, soft_constraint=True, penalty_term_cons=rho)
        self._tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t: self._tvp)
        mpc.setup()
        self.mpc = mpc
        self.reset()

    def reset(self) -> None:
        self._started = False
        self._target: float | None = None
        self.event, self.fallback, self.info = "", Fallback.NONE, {}

    def make_estimator(self):
        return self.ref.make_estimator()

    def applied(self, u: Any) -> None:
        """Nothing to keep: do-mpc stores its own previous input."""

    def _set_target(self, r: float) -> None:
        eq = self.ref.equilibrium(r)
        for k in range(self.horizon + 1):
            self._tvp["_tvp", k, "r"] = r
            self._tvp["_tvp", k, "x_eq"] = eq.x
            self._tvp["_tvp", k, "last"] = 1.0 if k == self.horizon - 1 else 0.0
        lo, hi = np.zeros(2), np.asarray(self.ref.m.u_max, dtype=float)
        for k in range(self.horizon):
            fixed = k >= self.horizon - self.N  # the input entries of the terminal state
            self.mpc.lb_opt_x["_u", k, 0] = eq.u if fixed else lo
            self.mpc.ub_opt_x["_u", k, 0] = eq.u if fixed else hi
        self._target = r

    def step(self, x: Any, r: float) -> tuple[float, float]:
        t0 = time.perf_counter()
        self.event, self.fallback = "", Fallback.NONE
        if x is None:
            self.event, self.fallback = "no state", Fallback.SAFE_INPUT
            self.info = {"solve_time": time.perf_counter() - t0, "ipopt_time": math.nan, "success": 0.0,
                         "iterations": 0.0}
            return 0.0, 0.0
        if r != self._target:
            self._set_target(float(r))
        x0 = np.asarray(x, dtype=float).reshape(-1, 1)
        if not self._started:
            self.mpc.x0 = x0
            self.mpc.set_initial_guess()
            self._started = True
        t_solve = time.perf_counter()
        u = np.asarray(self.mpc.make_step(x0), dtype=float).ravel()
        t_solve = time.perf_counter() - t_solve
        stats = self.mpc.solver_stats
        ok = bool(stats.get("success", False))
        if not ok:
            self.event = f"do-mpc: {stats.get('return_status')}"
        u = snap_inputs(np.where(np.isfinite(u), u, 0.0))
        self.info = {"solve_time": time.perf_counter() - t0, "ipopt_time": t_solve, "success": float(ok),
                     "iterations": float(stats.get("iter_count", math.nan)), "terminal_relaxed": math.nan,
                     "lam_terminal": math.nan}
        return float(u[0]), float(u[1])
