"""Closed-loop costs against a hand-computed case; solver statistics; error paths."""

import numpy as np
import pandas as pd
import pytest

from tcu_lib.metrics import PAPER_TABLE, costs, solver_statistics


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
    log = pd.DataFrame({"solve_time": [0.01, np.nan, 0.03, 2.0],
                        "event": ["", "", "mpc fallback: kept previous input", "budget_overrun: 2.0 s"]})
    s = solver_statistics(log, budget_s=3.0)
    assert s["solves"] == 3 and s["median_solve_ms"] == pytest.approx(30.0) and s["max_solve_ms"] == 2000.0
    # a budget overrun keeps the previous input, so it counts as a fallback too
    assert s["fallbacks"] == 2 and s["budget_overruns"] == 1 and s["near_budget"] is True
    pi = solver_statistics(pd.DataFrame({"event": ["", "pi:saturated"]}))
    assert pi["solves"] == 0 and np.isnan(pi["median_solve_ms"]) and pi["near_budget"] is False


@pytest.mark.parametrize(("event", "is_fallback"), [
    ("fallback: safe input (0.0, 0.0)", True),
    ("controller_error: RuntimeError: injected solver failure (fault); previous input kept", True),
    ("budget_overrun: 3.500 s > 3.0 s, previous input kept", True),
    ("solver_failed: Infeasible_Problem_Detected", True),
    ("nonfinite_measurement: y = nan; Kalman update skipped", True),
    ("pi:nonfinite_measurement", True),
    ("terminal_relaxed: max |x_Np - x_eq| = 0.5 (the step is too large for the horizon)", False),
    ("history_initialised: the 8 past outputs set to y = 50.00, inputs to u_init", False),
    ("pi:saturated", False),
    ("unreachable_reference: r = 150; targeting the least-cost steady state", False),
    ("fault:sensor_dropout begins", False),
])
def test_fallback_pattern_on_the_event_texts_of_the_study(event, is_fallback):
    # event texts as tcu_lib.simulate, tcu_lib.mpc and tcu_lib.pi write them: a relaxed terminal constraint
    # or a saturated PI is normal operation, not a fallback
    s = solver_statistics(pd.DataFrame({"event": [event]}))
    assert s["fallbacks"] == int(is_fallback)
