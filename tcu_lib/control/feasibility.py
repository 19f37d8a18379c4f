r"""The largest reference step the terminal equality of eq. (16) allows, by bisection on its feasibility.

With :math:`\bar x_{N_p} = x^{eq}` the MPC must reach the new equilibrium within the horizon; a step larger
than the heater (or the cooler) can cover in that time has no feasible plan. Notebook 04 shows the limit of
each model; beyond it the soft terminal constraint of :class:`tcu_lib.control.MPC` keeps the MPC acting.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..checks import finite, positive
from .mpc import MPC
from .solution import TERMINAL_TOL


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
    T_from = finite(T_from, "largest_feasible_step: T_from")
    max_step = positive(max_step, "largest_feasible_step: max_step")
    tol = positive(tol, "largest_feasible_step: tol")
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


def trap_scan(mpc: MPC, starts: Sequence[float] = (35.0, 45.0, 55.0, 65.0, 75.0),
              steps: Sequence[float] = (-20.0, -15.0, -10.0, -5.0, 5.0, 10.0, 15.0, 20.0),
              r_range: tuple[float, float] | None = None) -> pd.DataFrame:
    """Reference steps from rest, solved as the controller meets them: does the MPC head for the target?

    For each start temperature and step the MPC is reset, solves once at rest at the start's equilibrium
    (its warm start, as after a hold), then solves for the new reference from the same state. A step is
    *trapped* when the kept plan relaxes the terminal constraint although the hard problem is feasible
    (:func:`step_feasibility`): IPOPT sat in a local minimum. References outside ``r_range`` (default the
    MPC's) are skipped. The MPC is reset afterwards.

    Returns
    -------
    DataFrame
        One row per step: ``T_from``, ``r`` [degC], ``u0_heat``, ``u0_cool``, ``violation`` [K] of the kept
        plan, ``relaxed``, ``feasible``, ``trapped``, ``starts`` (the initial guesses tried).
    """
    lo, hi = mpc.r_range if r_range is None else r_range
    rows = []
    for T in starts:
        for d in steps:
            r = float(T + d)
            if not lo <= r <= hi:
                continue
            mpc.reset()
            x0 = mpc.equilibrium(T).x
            mpc.solve(x0, T)  # the warm start of a controller that has held T
            sol = mpc.solve(x0, r)
            feasible = step_feasibility(mpc, T, r) <= TERMINAL_TOL
            rows.append({"T_from": float(T), "r": r, "u0_heat": float(sol.u0[0]), "u0_cool": float(sol.u0[1]),
                         "violation": sol.terminal_violation, "relaxed": sol.terminal_relaxed,
                         "feasible": feasible, "trapped": bool(sol.terminal_relaxed and feasible),
                         "starts": ",".join(sol.starts)})
    mpc.reset()
    return pd.DataFrame(rows)
