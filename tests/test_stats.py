"""Paired bootstrap statistics (tcu_lib.study.stats): the interval against scipy, its properties, the summary
of a hand-made seed table with known differences, and every error path."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib.study.stats import bootstrap_ci, paired_differences, summarize_paired

SAMPLES = {"normal n=20": np.random.default_rng(1).normal(3.0, 2.0, 20),
           "exponential n=25": np.random.default_rng(2).exponential(1.5, 25)}
B = 20000


def scipy_ci(x, seed, n_resamples=B):
    res = scipy.stats.bootstrap((x,), np.mean, method="percentile", confidence_level=0.95,
                                n_resamples=n_resamples, rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


@pytest.mark.parametrize("name", SAMPLES)
def test_same_draws_as_scipy(name):
    """scipy draws rng.integers(0, n, (n_resamples, n)) too and takes the linear quantile: with an
    equally seeded generator the two intervals agree to rounding (this pins the algorithm, not only its
    statistics)."""
    x = SAMPLES[name]
    np.testing.assert_allclose(bootstrap_ci(x, rng=np.random.default_rng(7), n_resamples=B),
                               scipy_ci(x, 7), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", SAMPLES)
def test_agrees_with_scipy_within_monte_carlo_error(name):
    """Independent generators: the endpoints differ by Monte-Carlo error only.

    Measured (200 seeds, B = 20000, on these two samples): the standard deviation of each endpoint is
    0.016 to 0.022 x sd/sqrt(n), as theory says (sqrt(p (1 - p) / B) / density at the 2.5 % quantile
    = 0.0011 / 0.058 = 0.019 standard errors for a normal bootstrap distribution). The difference of two
    independent estimates has sd <= sqrt(2) x 0.022 = 0.031 standard errors; the tolerance 0.13 is about 4
    of those. A wrong quantile level (e.g. 5 % / 95 %) moves the endpoints by about 0.3 standard errors.
    """
    x = SAMPLES[name]
    se = x.std(ddof=1) / np.sqrt(x.size)
    ours = bootstrap_ci(x, rng=np.random.default_rng(8), n_resamples=B)
    np.testing.assert_allclose(ours, scipy_ci(x, 9), rtol=0, atol=0.13 * se)


def test_same_seed_same_bytes_other_seed_differs():
    x = SAMPLES["exponential n=25"]
    a = np.array(bootstrap_ci(x, rng=np.random.default_rng(3)))
    b = np.array(bootstrap_ci(x, rng=np.random.default_rng(3)))
    c = np.array(bootstrap_ci(x, rng=np.random.default_rng(4)))
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    np.testing.assert_allclose(a, c, atol=0.13 * x.std(ddof=1) / np.sqrt(x.size))  # ... but only slightly


def test_constant_sample_gives_a_point_without_drawing():
    rng = np.random.default_rng(0)
    assert bootstrap_ci([2.5, 2.5, 2.5, 2.5], rng=rng) == (2.5, 2.5)
    assert rng.bit_generator.state == np.random.default_rng(0).bit_generator.state
    # 0.1 + 0.1 + 0.1 = 0.30000000000000004: resampled means would round away from v
    assert bootstrap_ci([0.1] * 3, rng=np.random.default_rng(0)) == (0.1, 0.1)


def test_endpoints_never_leave_the_range_by_rounding():
    """Two thirds of [0, 0.1, 0.1] is 0.1: the resample (0.1, 0.1, 0.1) has probability 8/27, so it is the
    upper endpoint; its mean rounds to 0.10000000000000002, the interval must still end at max(x)."""
    assert np.mean([0.1, 0.1, 0.1]) > 0.1
    assert bootstrap_ci([0.0, 0.1, 0.1], rng=np.random.default_rng(0)) == (0.0, 0.1)


@pytest.mark.parametrize("name", SAMPLES)
def test_interval_contains_the_sample_mean(name):
    x = SAMPLES[name]
    low, high = bootstrap_ci(x, rng=np.random.default_rng(5))
    assert low < x.mean() < high


def test_width_close_to_normal_theory():
    """For a normal sample the percentile interval is about mean +- 1.96 sd/sqrt(n) (the bootstrap's sd is
    the plug-in one, ddof=0: a factor sqrt(49/50) = 0.99 here); within 15 %."""
    x = np.random.default_rng(11).normal(0.0, 1.0, 50)
    low, high = bootstrap_ci(x, rng=np.random.default_rng(12))
    theory = 2 * 1.96 * x.std(ddof=1) / np.sqrt(x.size)
    assert (high - low) == pytest.approx(theory, rel=0.15)


def test_confidence_level_is_used():
    x = SAMPLES["normal n=20"]
    l90, h90 = bootstrap_ci(x, rng=np.random.default_rng(0), confidence=0.90)
    l99, h99 = bootstrap_ci(x, rng=np.random.default_rng(0), confidence=0.99)
    assert l99 < l90 < h90 < h99
    np.testing.assert_allclose((l90, h90), tuple(scipy.stats.bootstrap(
        (x,), np.mean, method="percentile", confidence_level=0.90, n_resamples=9999,
        rng=np.random.default_rng(0)).confidence_interval), rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False),
                min_size=2, max_size=30),
       st.integers(0, 2**32 - 1))
def test_interval_is_ordered_and_within_the_range(x, seed):
    low, high = bootstrap_ci(x, rng=np.random.default_rng(seed), n_resamples=200)
    assert min(x) <= low <= high <= max(x)


@pytest.mark.parametrize("x, match", [
    (np.ones((3, 2)), r"x must be 1-D, got an array of shape \(3, 2\)"),
    (3.0, r"x must be 1-D, got an array of shape \(\)"),
    ([1.0], "x must have at least 2 values, got 1"),
    ([], "x must have at least 2 values, got 0"),
    ([1.0, np.nan, 2.0], r"x must be finite, got \[nan\] at positions \[1\]"),
    ([1.0, 2.0, -np.inf], r"x must be finite, got \[-inf\] at positions \[2\]"),
    (["a", "b"], "x must be a 1-D numeric sample, got list"),
    ([1e308, 1e308, -1e308], "means of resamples of x overflow"),
])
def test_bootstrap_rejects_bad_samples(x, match):
    with pytest.raises(ValueError, match=match):
        bootstrap_ci(x, rng=np.random.default_rng(0))


@pytest.mark.parametrize("kwargs, match", [
    ({"confidence": 0.0}, r"confidence must be a number in \(0, 1\), got 0.0"),
    ({"confidence": 1.0}, r"confidence must be a number in \(0, 1\), got 1.0"),
    ({"confidence": 95}, r"confidence must be a number in \(0, 1\), got 95"),
    ({"confidence": np.nan}, r"confidence must be a number in \(0, 1\), got nan"),
    ({"confidence": "0.9"}, r"confidence must be a number in \(0, 1\), got '0.9'"),
    ({"confidence": True}, r"confidence must be a number in \(0, 1\), got True"),
    ({"n_resamples": 99}, "n_resamples must be an integer >= 100, got 99"),
    ({"n_resamples": 1000.0}, "n_resamples must be an integer >= 100, got 1000.0"),
    ({"n_resamples": True}, "n_resamples must be an integer >= 100, got True"),
])
def test_bootstrap_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        bootstrap_ci([1.0, 2.0, 3.0], rng=np.random.default_rng(0), **kwargs)


def test_bootstrap_accepts_numpy_integers_and_series():
    x = pd.Series([1.0, 2.0, 4.0])
    assert bootstrap_ci(x, rng=np.random.default_rng(0), n_resamples=np.int64(500)) == \
        bootstrap_ci(x.to_numpy(), rng=np.random.default_rng(0), n_resamples=500)


# ---- the seed table --------------------------------------------------------------------------------
# Differences to the PI per seed 1, 2, 3:
#   water: NN-MPC -1, -1, +1 (mean -1/3, wins 2/3); Linear MPC +0.5 on each seed
#   oil:   NN-MPC -2, -3, -4 (mean -3, wins 1);     Linear MPC +0.5 on each seed
PI = {"water": [10.0, 12.0, 14.0], "oil": [20.0, 22.0, 24.0]}
NN = {"water": [9.0, 11.0, 15.0], "oil": [18.0, 19.0, 20.0]}


def seed_table() -> pd.DataFrame:
    rows = []
    for variant in ("water", "oil"):
        for i, seed in enumerate((1, 2, 3)):
            rows += [{"variant": variant, "seed": seed, "controller": "PI", "total": PI[variant][i]},
                     {"variant": variant, "seed": seed, "controller": "NN-MPC", "total": NN[variant][i]},
                     {"variant": variant, "seed": seed, "controller": "Linear MPC",
                      "total": PI[variant][i] + 0.5}]
    return pd.DataFrame(rows)


def test_paired_differences_known_values():
    d = paired_differences(seed_table(), "total", by=("variant",))
    assert list(d.columns) == ["variant", "controller", "seed", "difference"]
    assert list(d.variant) == ["oil"] * 6 + ["water"] * 6  # cells sorted
    assert list(d.controller) == (["Linear MPC"] * 3 + ["NN-MPC"] * 3) * 2  # groups sorted, no baseline
    assert list(d.seed) == [1, 2, 3] * 4
    assert list(d.difference) == [0.5] * 3 + [-2.0, -3.0, -4.0] + [0.5] * 3 + [-1.0, -1.0, 1.0]


def test_paired_differences_by_as_string_and_without_cells():
    t = seed_table()
    pd.testing.assert_frame_equal(paired_differences(t, "total", by="variant"),
                                  paired_differences(t, "total", by=["variant"]))
    water = t[t.variant == "water"].drop(columns="variant")
    d = paired_differences(water, "total")
    assert list(d.columns) == ["controller", "seed", "difference"]
    assert list(d.difference) == [0.5] * 3 + [-1.0, -1.0, 1.0]


def test_summary_known_values():
    s = summarize_paired(seed_table(), "total", rng=np.random.default_rng(0), by=("variant",))
    assert list(s.columns) == ["variant", "controller", "n", "total mean", "total - PI", "ci_low", "ci_high",
                               "wins", "significant"]
    assert list(s.variant) == ["oil"] * 3 + ["water"] * 3
    assert list(s.controller) == ["PI", "Linear MPC", "NN-MPC"] * 2
    assert list(s.n) == [3] * 6
    assert list(s["total mean"]) == [22.0, 22.5, 19.0, 12.0, 12.5, 35.0 / 3]
    assert list(s["total - PI"]) == [0.0, 0.5, -3.0, 0.0, 0.5, -1.0 / 3]
    base = s[s.controller == "PI"]
    assert base[["ci_low", "ci_high", "wins"]].isna().all().all() and not base.significant.any()
    others = s[s.controller != "PI"]
    assert list(others.wins) == [0.0, 1.0, 0.0, 2.0 / 3]
    # constant differences: a point interval; oil NN-MPC within [-4, -2]; water NN-MPC: all three seeds +1
    # has probability 1/27 > 2.5 %, all -1 8/27, so the interval is [-1, 1] and includes 0
    assert list(others.ci_low) == [0.5, pytest.approx(others.ci_low.iloc[1]), 0.5, -1.0]
    assert list(others.ci_high) == [0.5, pytest.approx(others.ci_high.iloc[1]), 0.5, 1.0]
    assert -4.0 <= others.ci_low.iloc[1] < -3.0 < others.ci_high.iloc[1] <= -2.0
    assert list(others.significant) == [True, True, True, False]
    assert s.n.dtype == np.int64 and s.significant.dtype == bool


def test_summary_uses_one_spawned_child_per_row():
    t = seed_table()
    s = summarize_paired(t, "total", rng=np.random.default_rng(42), by=("variant",), n_resamples=500)
    children = np.random.default_rng(42).spawn(len(s))
    nn_oil = s.index[(s.variant == "oil") & (s.controller == "NN-MPC")][0]
    expected = bootstrap_ci([-2.0, -3.0, -4.0], rng=children[nn_oil], n_resamples=500)
    assert (s.ci_low[nn_oil], s.ci_high[nn_oil]) == expected


def test_summary_is_reproducible_and_independent_of_row_order():
    """8 seeds with random costs (with 3 seeds the percentile interval sits on the extreme resample means
    whatever the draw, so it could not show a change of order or seed)."""
    g = np.random.default_rng(3)
    t = pd.DataFrame([{"variant": v, "seed": s, "controller": c, "total": g.normal(10.0, 1.0)}
                      for v in ("water", "oil") for s in range(8) for c in ("PI", "NN-MPC", "Linear MPC")])
    first = summarize_paired(t, "total", rng=np.random.default_rng(1), by=("variant",))
    again = summarize_paired(t, "total", rng=np.random.default_rng(1), by=("variant",))
    shuffled = t.sample(frac=1.0, random_state=5).reset_index(drop=True)
    assert not shuffled.equals(t)
    permuted = summarize_paired(shuffled, "total", rng=np.random.default_rng(1), by=("variant",))
    pd.testing.assert_frame_equal(first, again)
    pd.testing.assert_frame_equal(first, permuted)
    pd.testing.assert_frame_equal(paired_differences(t, "total", by=("variant",)),
                                  paired_differences(shuffled, "total", by=("variant",)))
    other = summarize_paired(t, "total", rng=np.random.default_rng(2), by=("variant",))
    assert not other.ci_low.equals(first.ci_low)


def test_a_controller_missing_a_baseline_seed_is_compared_on_the_rest():
    t = seed_table()
    t = t[~((t.controller == "NN-MPC") & (t.variant == "water") & (t.seed == 3))]
    s = summarize_paired(t, "total", rng=np.random.default_rng(0), by=("variant",))
    row = s[(s.variant == "water") & (s.controller == "NN-MPC")].iloc[0]
    assert row.n == 2 and row["total - PI"] == -1.0 and row.wins == 1.0 and row["total mean"] == 10.0


def test_a_tie_is_no_win():
    t = pd.DataFrame({"seed": [1, 2, 3] * 2, "controller": ["PI"] * 3 + ["NN-MPC"] * 3,
                      "total": [5.0, 6.0, 7.0, 5.0, 5.0, 8.0]})  # differences 0, -1, +1
    s = summarize_paired(t, "total", rng=np.random.default_rng(0), n_resamples=200)
    assert list(s.controller) == ["PI", "NN-MPC"]
    assert s.wins.iloc[1] == 1 / 3 and s["total - PI"].iloc[1] == 0.0


def test_summary_other_names():
    t = seed_table().rename(columns={"controller": "ctrl", "seed": "plant", "total": "cost"})
    s = summarize_paired(t, "cost", rng=np.random.default_rng(0), baseline="NN-MPC", by=("variant",),
                         unit="plant", group="ctrl", n_resamples=200)
    assert list(s.columns)[:5] == ["variant", "ctrl", "n", "cost mean", "cost - NN-MPC"]
    assert list(s.ctrl) == ["NN-MPC", "Linear MPC", "PI"] * 2
    assert s["cost - NN-MPC"].iloc[2] == 3.0  # oil: PI minus NN-MPC


@pytest.fixture(params=["paired_differences", "summarize_paired"])
def call(request):
    if request.param == "paired_differences":
        return lambda t, **kw: paired_differences(t, "total", by=("variant",), **kw)
    return lambda t, **kw: summarize_paired(t, "total", rng=np.random.default_rng(0), by=("variant",),
                                            n_resamples=200, **kw)


def test_error_missing_columns(call):
    with pytest.raises(ValueError, match=r"table has no column\(s\) \['variant'\]"):
        call(seed_table().drop(columns="variant"))
    with pytest.raises(ValueError, match=r"table has no column\(s\) \['plant'\]"):
        call(seed_table(), unit="plant")


def test_error_columns_not_distinct(call):
    with pytest.raises(ValueError, match="must be distinct columns"):
        call(seed_table(), unit="controller")


def test_error_baseline_absent_in_a_cell(call):
    t = seed_table()
    t = t[~((t.controller == "PI") & (t.variant == "oil"))]
    with pytest.raises(ValueError, match=r"baseline controller='PI' is absent in cell variant='oil'"):
        call(t)
    with pytest.raises(ValueError, match=r"baseline controller='LQR' is absent in cell variant='oil'"):
        call(seed_table(), baseline="LQR")


def test_error_unit_without_baseline(call):
    t = seed_table()
    extra = pd.DataFrame([{"variant": "water", "seed": 4, "controller": "NN-MPC", "total": 1.0},
                          {"variant": "water", "seed": 7, "controller": "NN-MPC", "total": 1.0}])
    with pytest.raises(ValueError, match=r"controller='NN-MPC' has seed \[4, 7\] in cell variant='water' "
                                         r"but the baseline 'PI' has not"):
        call(pd.concat([t, extra], ignore_index=True))


def test_error_duplicate_rows(call):
    t = seed_table()
    with pytest.raises(ValueError, match=r"duplicate rows for \(variant, controller, seed\): "
                                         r"\[\('oil', 'NN-MPC', 1\)\]"):
        call(pd.concat([t, t.iloc[[10]]], ignore_index=True))


def test_error_missing_keys_and_bad_values(call):
    t = seed_table()
    t.loc[4, "seed"] = np.nan
    with pytest.raises(ValueError, match=r"key column\(s\) \['seed'\] have missing values"):
        call(t)
    t = seed_table()
    t.loc[4, "total"] = np.inf
    with pytest.raises(ValueError, match=r"value column 'total' has non-finite values at "
                                         r"\(variant, controller, seed\) = \[\('water', 'NN-MPC', 2\)\]"):
        call(t)
    t = seed_table().astype({"total": str})
    with pytest.raises(ValueError, match="value column 'total' must be numeric, got dtype"):
        call(t)


def test_error_column_clashes_with_output():
    t = seed_table().rename(columns={"variant": "difference"})
    with pytest.raises(ValueError, match=r"column\(s\) \['difference'\] clash with the output columns"):
        paired_differences(t, "total", by=("difference",))
    t = seed_table().rename(columns={"variant": "n"})
    with pytest.raises(ValueError, match=r"column\(s\) \['n'\] clash with the output columns"):
        summarize_paired(t, "total", rng=np.random.default_rng(0), by=("n",))


def test_summary_error_too_few_paired_units():
    t = seed_table()
    t = t[~((t.controller == "NN-MPC") & (t.variant == "oil") & (t.seed > 1))]
    with pytest.raises(ValueError, match=r"controller='NN-MPC' has 1 seed paired with the baseline in cell "
                                         r"variant='oil'; a bootstrap interval needs 2 or more"):
        summarize_paired(t, "total", rng=np.random.default_rng(0), by=("variant",))


@pytest.mark.parametrize("kwargs, match", [
    ({"confidence": 1.5}, r"summarize_paired: confidence must be a number in \(0, 1\), got 1.5"),
    ({"n_resamples": 10}, "summarize_paired: n_resamples must be an integer >= 100, got 10"),
])
def test_summary_error_bad_parameters_even_for_a_baseline_only_table(kwargs, match):
    t = seed_table()
    with pytest.raises(ValueError, match=match):
        summarize_paired(t[t.controller == "PI"], "total", rng=np.random.default_rng(0), **kwargs)
