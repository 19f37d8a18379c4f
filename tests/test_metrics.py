"""Closed-loop costs against a hand-computed case; solver statistics; error paths."""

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


def test_paper_totals_are_sums():
    # the paper prints two decimals, so tracking + energy may differ from the total by one rounding unit
    for row in PAPER_TABLE.values():
        assert row["tracking"] + row["energy"] == pytest.approx(row["total"], abs=0.011)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"t0_min": 5.0, "t_end_min": 6.0}, "no rows with 5.0 min <= t < 6.0 min"),
    ({"t0_min": 3.0, "t_end_min": 1.0}, "need t_end_min > t0_min"),
    ({"lam": -1.0}, "lam must be finite"),
])
def test_costs_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        costs(small_log(), **kwargs)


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


def test_solver_statistics_reads_the_code_not_the_text():
    """A saturated PI or a relaxed terminal constraint is normal operation whatever the text says; the code
    decides (here a text that mentions 'fallback' on a row coded 0)."""
    log = pd.DataFrame({"fallback": [0, 0], "event": ["terminal_relaxed: ... fallback ...", "pi:saturated"]})
    assert solver_statistics(log)["fallbacks"] == 0


def test_solver_statistics_needs_the_code_column():
    with pytest.raises(ValueError, match="lacks the 'fallback' code column"):
        solver_statistics(pd.DataFrame({"event": ["fallback: safe input"]}))
