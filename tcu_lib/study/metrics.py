r"""Closed-loop performance as in the paper's Table 1 (Section V).

The stage cost of eq. (14) is split into a tracking part and an energy part,

.. math::

    \ell(y, u, r) = \underbrace{(y - r)^2}_{\text{tracking}}
                  + \underbrace{\lambda\,(u^{heat} + u^{cool})}_{\text{energy}}, \qquad \lambda = 50,

and each part is averaged over the 1 s rows of a closed-loop log with :math:`t_0 \le t < t_{end}`
(paper: :math:`t_0 = 10` min, to discount the initial state, and :math:`t_{end} = 56` min, the end of the
experiment). :math:`y` is the measured feed temperature and :math:`u` the analog input that acted over the
second, as logged by :func:`tcu_lib.loop.simulate.run_closed_loop`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..events import Fallback
from ..settings import BUDGET_S, COST_WINDOW_MIN, LAMBDA

#: Paper values (Table 1): tracking, energy and total cost per controller (the paper's linear MPC is the row
#: with the maximum-likelihood noise model; the deployed one of this study has no paper value).
PAPER_TABLE = {
    "PI": {"tracking": 5.30, "energy": 4.48, "total": 9.78},
    "Linear MPC, MLE noise model": {"tracking": 5.66, "energy": 3.93, "total": 9.59},
    "NN-MPC": {"tracking": 5.97, "energy": 2.80, "total": 8.77},
}


def costs(log: pd.DataFrame, lam: float = LAMBDA, t0_min: float = COST_WINDOW_MIN[0],
          t_end_min: float = COST_WINDOW_MIN[1]) -> dict:
    """Tracking, energy and total cost of eq. (14), averaged over :math:`t_0 \\le t < t_{end}`.

    Parameters
    ----------
    log : DataFrame
        A closed-loop log with columns ``t`` [s], ``r``, ``T_feed`` [degC], ``u_heat``, ``u_cool``.
    lam : float
        Energy weight :math:`\\lambda` of eq. (14).
    t0_min, t_end_min : float
        Averaging window [min].

    Returns
    -------
    dict
        ``tracking`` [K^2], ``energy`` and ``total`` (same units as eq. 14), ``n`` (rows averaged).

    Raises
    ------
    ValueError
        Missing columns, an empty window, or non-finite values inside the window.
    """
    missing = [c for c in ("t", "r", "T_feed", "u_heat", "u_cool") if c not in log]
    if missing:
        raise ValueError(f"costs: the log lacks column(s) {missing}")
    if not (np.isfinite(lam) and lam >= 0):
        raise ValueError(f"costs: lam must be finite and >= 0, got {lam!r}")
    if not t_end_min > t0_min:
        raise ValueError(f"costs: need t_end_min > t0_min, got {t0_min} and {t_end_min}")
    t = log["t"].to_numpy(dtype=float)
    sel = (t >= 60.0 * t0_min) & (t < 60.0 * t_end_min)
    if not sel.any():
        raise ValueError(f"costs: no rows with {t0_min} min <= t < {t_end_min} min (log covers "
                         f"{t.min() / 60:.1f}-{t.max() / 60:.1f} min)")
    w = log.loc[sel]
    y, r = w["T_feed"].to_numpy(dtype=float), w["r"].to_numpy(dtype=float)
    u = w["u_heat"].to_numpy(dtype=float) + w["u_cool"].to_numpy(dtype=float)
    bad = ~(np.isfinite(y) & np.isfinite(r) & np.isfinite(u))
    if bad.any():
        first = float(w["t"].to_numpy()[np.argmax(bad)])
        raise ValueError(f"costs: non-finite T_feed, r or input at t = {first:g} s inside the window")
    # tracking (y - r)^2 and energy lambda (u_heat + u_cool), eq. (14), each averaged over the window
    tracking = float(np.mean((y - r) ** 2))
    energy = float(lam * np.mean(u))
    return {"tracking": tracking, "energy": energy, "total": tracking + energy, "n": int(sel.sum())}


def solver_statistics(log: pd.DataFrame, budget_s: float = BUDGET_S, near_fraction: float = 0.5) -> dict:
    """Per-controller solver statistics of a closed-loop log (MPC logs carry ``solve_time`` per tick).

    Fallbacks are read from the log's ``fallback`` code column (:class:`tcu_lib.events.Fallback`): a row
    counts when the controller did not apply a fresh, successful decision from a finite measurement.

    Returns
    -------
    dict
        ``solves``, ``median_solve_ms``, ``p90_solve_ms``, ``max_solve_ms`` (NaN without solve times),
        ``fallbacks`` (rows with a nonzero code), ``budget_overruns``, ``programming_errors`` (rows flagged
        :attr:`~tcu_lib.events.Fallback.PROGRAMMING_ERROR`: caught bugs, which a study must show),
        ``relaxed`` (MPC ticks whose plan relaxed the terminal constraint) and ``max_violation_K`` (the
        largest terminal violation among them, NaN without one), ``defects`` (relaxed plans kept although
        another start reached the target) and ``max_defect_K``, and ``near_budget`` (True if any solve took
        more than ``near_fraction`` of the budget).

    Raises
    ------
    ValueError
        The log has no ``fallback`` column (it does not come from the closed-loop simulator).
    """
    if "fallback" not in log:
        raise ValueError("solver_statistics: the log lacks the 'fallback' code column of "
                         "tcu_lib.loop.simulate.run_closed_loop")
    code = log["fallback"].to_numpy(dtype=np.int64)
    st = log["solve_time"].dropna().to_numpy(dtype=float) if "solve_time" in log else np.array([])
    out = {"solves": int(st.size),
           "median_solve_ms": float(np.median(st) * 1e3) if st.size else float("nan"),
           "p90_solve_ms": float(np.percentile(st, 90) * 1e3) if st.size else float("nan"),
           "max_solve_ms": float(st.max() * 1e3) if st.size else float("nan"),
           "fallbacks": int(np.count_nonzero(code)),
           "budget_overruns": int(np.count_nonzero(code & Fallback.BUDGET_OVERRUN)),
           "programming_errors": int(np.count_nonzero(code & Fallback.PROGRAMMING_ERROR))}
    for name, flag in (("relaxed", "terminal_relaxed"), ("defect", "defect")):
        hit = (log[flag].to_numpy(dtype=float) == 1.0) if flag in log else np.zeros(len(log), dtype=bool)
        viol = log["terminal_violation"].to_numpy(dtype=float)[hit] if hit.any() else np.array([])
        out["relaxed" if name == "relaxed" else "defects"] = int(hit.sum())
        out["max_violation_K" if name == "relaxed" else "max_defect_K"] = (
            float(viol.max()) if viol.size else float("nan"))
    out["near_budget"] = bool(st.size and st.max() > near_fraction * budget_s)
    return out
