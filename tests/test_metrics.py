"""Closed-loop costs against a hand-computed case; solver statistics; error paths."""

import warnings

import numpy as np
import pandas as pd
import pytest

from tcu_lib.events import Fallback
from tcu_lib.study.metrics import PAPER_TABLE, costs, solver_statistics


def small_log():
    # 4 rows at t = 0, 60, 120, 180 s; window [1 min, 3 min) keeps t = 60 and 120
    return pd.DataFrame({"t": [0.0, 60.0, 120.0, 180.0], "r": [50.0, 50.0, 52.0, 52.0],
                         "T_feed": [40.0, 49.0, 55.0, 52.0], "u_heat": [1.0, 0.2, 0.0, 0.1],
                         "u_cool": [0.0, 0.0, 0.3, 0.0]})


def test_costs_hand_computed():
    c = costs(small_log(), lam=50.0, t0_min=1.0, t_end_min=3.0)
    # tracking: ((49-50)^2 + (55-52)^2) / 2 = (1 + 9) / 2 = 5 ; energy: 50 * ((0.2) + (0.3)) / 2 = 12.5
    assert c == {"tracking": 5.0, "energy": 12.5, "total": 17.5, "n": 2}


def test_costs_window_edges():
    """t0 is inclusive and t_end exclusive: [1, 2) min keeps only t = 60 s, [2, 3) min only t = 120 s, and
    the two halves, weighted by their row counts, give the [1, 3) result (each row counted exactly once).
    Compared exactly, as in the hand-computed test: each product and mean rounds to its decimal value."""
    a = costs(small_log(), lam=50.0, t0_min=1.0, t_end_min=2.0)
    b = costs(small_log(), lam=50.0, t0_min=2.0, t_end_min=3.0)
    # t = 60: (49-50)^2 = 1, 50*0.2 = 10 ; t = 120: (55-52)^2 = 9, 50*(0.0+0.3) = 15
    assert a == {"tracking": 1.0, "energy": 10.0, "total": 11.0, "n": 1}
    assert b == {"tracking": 9.0, "energy": 15.0, "total": 24.0, "n": 1}
    whole = costs(small_log(), lam=50.0, t0_min=1.0, t_end_min=3.0)
    for key in ("tracking", "energy"):
        assert whole[key] == (a["n"] * a[key] + b["n"] * b[key]) / (a["n"] + b["n"])


def test_costs_default_window_and_weight():
    """Defaults are the paper's: lambda = 50 and the window 10 min <= t < 56 min of a 1 s log (2760 rows).
    Constant y - r = 2 K and u_heat + u_cool = 0.5 inside; outside, huge values that must not count."""
    t = np.arange(0.0, 60 * 60.0)  # one hour at 1 s
    inside = (t >= 600.0) & (t < 3360.0)
    log = pd.DataFrame({"t": t, "r": 50.0, "T_feed": np.where(inside, 52.0, 1e3),
                        "u_heat": np.where(inside, 0.5, 1.0), "u_cool": np.where(inside, 0.0, 1.0)})
    assert costs(log) == {"tracking": 4.0, "energy": 25.0, "total": 29.0, "n": 2760}


def test_paper_totals_are_sums():
    # the paper prints two decimals, so tracking + energy may differ from the total by one rounding unit
    for row in PAPER_TABLE.values():
        assert row["tracking"] + row["energy"] == pytest.approx(row["total"], abs=0.011)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"t0_min": 5.0, "t_end_min": 6.0}, "no rows with 5.0 min <= t < 6.0 min"),
    ({"t0_min": 3.0, "t_end_min": 1.0}, "need t_end_min > t0_min"),
    # an empty window [t0, t0) is a parameter error, reported as such (not as a log without rows)
    ({"t0_min": 2.0, "t_end_min": 2.0}, r"need t_end_min > t0_min, got 2.0 and 2.0$"),
    ({"lam": -1.0}, "lam must be finite"),
])
def test_costs_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        costs(small_log(), **kwargs)


def test_costs_empty_window_says_what_the_log_covers():
    """A log whose clock does not start at 0 (here 60-70 min) misses the paper's window: the message gives
    the time range the log does cover, in minutes."""
    log = pd.DataFrame({"t": np.arange(3600.0, 4201.0), "r": 50.0, "T_feed": 50.0, "u_heat": 0.0,
                        "u_cool": 0.0})
    with pytest.raises(ValueError, match=r"no rows with 10\.0 min <= t < 56\.0 min \(log covers 60\.0-70\.0 "
                                         r"min\)$"):
        costs(log)


def test_costs_missing_column_and_nan():
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['r'\]"):
        costs(small_log().drop(columns="r"))
    log = small_log()
    log.loc[2, "T_feed"] = np.nan
    with pytest.raises(ValueError, match="non-finite T_feed, r or input at t = 120 s"):
        costs(log, t0_min=1.0, t_end_min=3.0)


def test_solver_statistics():
    log = pd.DataFrame({"solve_time": [0.01, np.nan, 0.03, 2.0, 0.02],
                        "fallback": [0, 0, Fallback.PLAN, Fallback.BUDGET_OVERRUN,
                                     Fallback.PROGRAMMING_ERROR | Fallback.SAFE_INPUT],
                        "event": ["", "", "fallback: input 1 of the last successful plan",
                                  "budget_overrun: 2.0 s", "programming_error: TypeError: ..."]})
    s = solver_statistics(log, budget_s=3.0)
    assert s["solves"] == 4 and s["median_solve_ms"] == pytest.approx(25.0) and s["max_solve_ms"] == 2000.0
    # a budget overrun keeps the previous input, so it counts as a fallback too; so does a caught bug
    assert s["fallbacks"] == 3 and s["budget_overruns"] == 1 and s["programming_errors"] == 1
    assert s["near_budget"] is True
    pi = solver_statistics(pd.DataFrame({"fallback": [0, 0], "event": ["", "pi:saturated"]}))
    assert pi["solves"] == 0 and np.isnan(pi["median_solve_ms"]) and pi["near_budget"] is False
    assert pi["fallbacks"] == 0


def test_solver_statistics_times_in_ms():
    """Ten solves of 1, 2, ..., 10 ms: median 5.5 ms; p90 by linear interpolation between order statistics
    (numpy's default): rank 0.9*(10-1) = 8.1, so 9 + 0.1*(10-9) = 9.1 ms; max 10 ms. rel=1e-12: the inputs
    k*1e-3 are not binary-exact, which costs a few ulps."""
    log = pd.DataFrame({"solve_time": np.arange(1, 11) * 1e-3, "fallback": 0})
    s = solver_statistics(log)
    assert s["solves"] == 10
    assert s["median_solve_ms"] == pytest.approx(5.5, rel=1e-12)
    assert s["p90_solve_ms"] == pytest.approx(9.1, rel=1e-12)
    assert s["max_solve_ms"] == pytest.approx(10.0, rel=1e-12)
    assert s["near_budget"] is False


@pytest.mark.parametrize(("max_s", "kwargs", "near"), [
    (1.5, {}, False),  # default budget 3 s, fraction 0.5: exactly half the budget is not "near"
    (1.6, {}, True),
    (1.5, {"budget_s": 3.0, "near_fraction": 0.5}, False),
    (1.5, {"budget_s": 2.0}, True),  # 1.5 > 0.5 * 2
    (1.5, {"near_fraction": 0.75}, False),  # 1.5 > 0.75 * 3 = 2.25 is false
    (2.5, {"near_fraction": 0.75}, True),
])
def test_near_budget_is_strictly_above_the_fraction(max_s, kwargs, near):
    log = pd.DataFrame({"solve_time": [0.01, max_s, np.nan], "fallback": 0})
    assert solver_statistics(log, **kwargs)["near_budget"] is near


def test_solver_statistics_without_solve_times_is_nan_and_quiet():
    """A PI log (no solve_time column) or an MPC log whose solve times are all missing: the times are NaN,
    not "near" the budget, and numpy is not asked for statistics of an empty array (no RuntimeWarning)."""
    for log in (pd.DataFrame({"fallback": [0, 0]}),
                pd.DataFrame({"solve_time": [np.nan, np.nan], "fallback": [0, Fallback.PLAN]})):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            s = solver_statistics(log)
        assert s["solves"] == 0 and s["near_budget"] is False
        assert all(np.isnan(s[k]) for k in ("median_solve_ms", "p90_solve_ms", "max_solve_ms"))


def test_solver_statistics_codes_stored_as_floats():
    """A log whose codes became floats (e.g. rebuilt from a float array, or read by a tool that makes every
    number a float) is decoded as the integer flags it holds."""
    codes = [0, Fallback.PLAN, Fallback.BUDGET_OVERRUN, Fallback.PROGRAMMING_ERROR | Fallback.SAFE_INPUT]
    as_int = solver_statistics(pd.DataFrame({"fallback": codes}))
    as_float = solver_statistics(pd.DataFrame({"fallback": np.array(codes, dtype=float)}))
    counts = ("solves", "fallbacks", "budget_overruns", "programming_errors", "near_budget")
    assert [as_float[k] for k in counts] == [as_int[k] for k in counts] == [0, 3, 1, 1, False]


def test_solver_statistics_reads_the_code_not_the_text():
    """A saturated PI or a relaxed terminal constraint is normal operation whatever the text says; the code
    decides (here a text that mentions 'fallback' on a row coded 0)."""
    log = pd.DataFrame({"fallback": [0, 0], "event": ["terminal_relaxed: ... fallback ...", "pi:saturated"]})
    assert solver_statistics(log)["fallbacks"] == 0


def test_solver_statistics_needs_the_code_column():
    with pytest.raises(ValueError, match=r"^solver_statistics: the log lacks the 'fallback' code column of "
                                         r"tcu_lib\.loop\.simulate\.run_closed_loop$"):
        solver_statistics(pd.DataFrame({"event": ["fallback: safe input"]}))
