"""Paired statistics (tcu_lib.study.stats): the percentile bootstrap against scipy, Hall's skewness-corrected
t interval against an independent root-finding route and against scipy's t test, the coverage of the
study's interval at the numbers of seeds the study uses (by simulation), Holm's adjustment against closed
testing and its family-wise error, the summary of a hand-made seed table with known differences, and every
error path."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib.study.stats import (
    POPULATIONS,
    adjust_family,
    bootstrap_ci,
    calibration,
    hall_g,
    hall_g_inverse,
    holm,
    intervals,
    mean_interval,
    mean_pvalue,
    paired_differences,
    summarize_paired,
    t_statistics,
)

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
    s = summarize_paired(seed_table(), "total", method="percentile", rng=np.random.default_rng(0),
                         by=("variant",))
    assert list(s.columns) == ["variant", "controller", "n", "total mean", "total - PI", "ci_low", "ci_high",
                               "p_value", "wins", "significant"]
    assert s.p_value.isna().all()  # the percentile bootstrap reports no p-value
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
    s = summarize_paired(t, "total", method="percentile", rng=np.random.default_rng(42), by=("variant",),
                         n_resamples=500)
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
    first = summarize_paired(t, "total", method="percentile", rng=np.random.default_rng(1), by=("variant",))
    again = summarize_paired(t, "total", method="percentile", rng=np.random.default_rng(1), by=("variant",))
    shuffled = t.sample(frac=1.0, random_state=5).reset_index(drop=True)
    assert not shuffled.equals(t)
    permuted = summarize_paired(shuffled, "total", method="percentile", rng=np.random.default_rng(1),
                                by=("variant",))
    pd.testing.assert_frame_equal(first, again)
    pd.testing.assert_frame_equal(first, permuted)
    pd.testing.assert_frame_equal(paired_differences(t, "total", by=("variant",)),
                                  paired_differences(shuffled, "total", by=("variant",)))
    other = summarize_paired(t, "total", method="percentile", rng=np.random.default_rng(2), by=("variant",))
    assert not other.ci_low.equals(first.ci_low)
    for method in ("t-hall", "hall", "t"):  # no randomness: the same frame from any row order
        pd.testing.assert_frame_equal(summarize_paired(t, "total", method=method, by=("variant",)),
                                      summarize_paired(shuffled, "total", method=method, by=("variant",)))


def test_a_controller_missing_a_baseline_seed_is_compared_on_the_rest():
    t = seed_table()
    t = t[~((t.controller == "NN-MPC") & (t.variant == "water") & (t.seed == 3))]
    s = summarize_paired(t, "total", by=("variant",))
    row = s[(s.variant == "water") & (s.controller == "NN-MPC")].iloc[0]
    assert row.n == 2 and row["total - PI"] == -1.0 and row.wins == 1.0 and row["total mean"] == 10.0


def test_a_tie_is_no_win():
    t = pd.DataFrame({"seed": [1, 2, 3] * 2, "controller": ["PI"] * 3 + ["NN-MPC"] * 3,
                      "total": [5.0, 6.0, 7.0, 5.0, 5.0, 8.0]})  # differences 0, -1, +1
    s = summarize_paired(t, "total")
    assert list(s.controller) == ["PI", "NN-MPC"]
    assert s.wins.iloc[1] == 1 / 3 and s["total - PI"].iloc[1] == 0.0


def test_summary_other_names():
    t = seed_table().rename(columns={"controller": "ctrl", "seed": "plant", "total": "cost"})
    s = summarize_paired(t, "cost", baseline="NN-MPC", by=("variant",),
                         unit="plant", group="ctrl")
    assert list(s.columns)[:5] == ["variant", "ctrl", "n", "cost mean", "cost - NN-MPC"]
    assert list(s.ctrl) == ["NN-MPC", "Linear MPC", "PI"] * 2
    assert s["cost - NN-MPC"].iloc[2] == 3.0  # oil: PI minus NN-MPC


@pytest.fixture(params=["paired_differences", "summarize_paired"])
def call(request):
    if request.param == "paired_differences":
        return lambda t, **kw: paired_differences(t, "total", by=("variant",), **kw)
    return lambda t, **kw: summarize_paired(t, "total", by=("variant",), **kw)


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
        summarize_paired(t, "total", by=("n",))


def test_summary_error_too_few_paired_units():
    t = seed_table()
    t = t[~((t.controller == "NN-MPC") & (t.variant == "oil") & (t.seed > 1))]
    with pytest.raises(ValueError, match=r"controller='NN-MPC' has 1 seed paired with the baseline in cell "
                                         r"variant='oil'; an interval needs 2 or more"):
        summarize_paired(t, "total", by=("variant",))


@pytest.mark.parametrize("kwargs, match", [
    ({"confidence": 1.5}, r"summarize_paired: confidence must be a number in \(0, 1\), got 1.5"),
    ({"method": "percentile", "rng": np.random.default_rng(0), "n_resamples": 10},
     "summarize_paired: n_resamples must be an integer >= 100, got 10"),
    ({"method": "percentile"}, "summarize_paired: method 'percentile' needs rng"),
    ({"method": "bca"},
     r"summarize_paired: method must be one of \('t-hall', 'hall', 't', 'percentile'\), got 'bca'"),
])
def test_summary_error_bad_parameters_even_for_a_baseline_only_table(kwargs, match):
    t = seed_table()
    with pytest.raises(ValueError, match=match):
        summarize_paired(t[t.controller == "PI"], "total", **kwargs)


# ---- Student's t and Hall's skewness-corrected t ----------------------------------------------------------

SKEWED = np.random.default_rng(11).exponential(1.0, 10) - 0.4


def hall_by_root_finding(x, confidence=0.95):
    """An independent route to Hall's interval: solve g(T(mu)) = +-q for mu numerically (brentq), with g
    written out term by term from the paper's formula, not the closed-form inverse."""
    from scipy.optimize import brentq

    x = np.asarray(x, dtype=float)
    n = x.size
    m, s = x.mean(), x.std(ddof=1)
    d = x - m
    gamma = (d ** 3).mean() / (d ** 2).mean() ** 1.5
    q = scipy.stats.t.ppf((1 + confidence) / 2, n - 1)

    def g(mu):
        T = np.sqrt(n) * (m - mu) / s
        return (T + gamma * T ** 2 / (3 * np.sqrt(n)) + gamma ** 2 * T ** 3 / (27 * n)
                + gamma / (6 * np.sqrt(n)))

    span = 50 * s
    return brentq(lambda mu: g(mu) - q, m - span, m + span, xtol=1e-14), \
        brentq(lambda mu: g(mu) + q, m - span, m + span, xtol=1e-14)


@pytest.mark.parametrize("x", [SKEWED, -SKEWED, np.random.default_rng(4).normal(2.0, 1.0, 20),
                               np.random.default_rng(5).lognormal(0.0, 1.0, 10)],
                         ids=["right", "left", "normal", "lognormal"])
def test_hall_interval_equals_root_finding(x):
    np.testing.assert_allclose(mean_interval(x, method="hall"), hall_by_root_finding(x), rtol=0, atol=1e-10)


def test_the_union_is_the_union_and_its_p_value_the_larger():
    for x in (SKEWED, -SKEWED, np.random.default_rng(8).normal(0.1, 1.0, 10)):
        (lt, ht), (lh, hh) = mean_interval(x, method="t"), mean_interval(x, method="hall")
        assert mean_interval(x) == (min(lt, lh), max(ht, hh))
        assert mean_pvalue(x) == max(mean_pvalue(x, method="t"), mean_pvalue(x, method="hall"))


def test_t_method_equals_scipy_t_test():
    for x in (SKEWED, np.random.default_rng(6).normal(0.3, 1.0, 12)):
        res = scipy.stats.ttest_1samp(x, 0.0)
        ci = res.confidence_interval(0.9)
        np.testing.assert_allclose(mean_interval(x, method="t", confidence=0.9), (ci.low, ci.high),
                                   rtol=0, atol=1e-12)
        assert mean_pvalue(x, method="t") == pytest.approx(res.pvalue, rel=1e-10)


def test_hall_corrects_toward_the_long_tail():
    """Right skew: Hall's interval reaches further right and less far left than t's around the mean."""
    lo_t, hi_t = mean_interval(SKEWED, method="t")
    lo_h, hi_h = mean_interval(SKEWED, method="hall")
    m = SKEWED.mean()
    assert hi_h - m > hi_t - m and m - lo_h < (m - lo_t) * 1.2 and (hi_h - m) > (m - lo_h)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=2, max_size=30),
       st.floats(0.5, 0.995), st.floats(-100, 100), st.floats(0.01, 100))
def test_interval_and_p_value_agree_and_transform_with_the_data(values, confidence, shift, scale):
    """Significant at level 1 - c exactly when the interval excludes 0; shifting the data shifts the interval,
    scaling scales it, mirroring mirrors it; g^-1(g(T)) = T."""
    x = np.array(values)
    if x.std() < 1e-6 * (1 + np.abs(x).max()):
        return  # (near-)constant samples: a point interval, covered by its own test
    for method in ("t-hall", "hall", "t"):
        lo, hi = mean_interval(x, confidence=confidence, method=method)
        assert lo <= x.mean() <= hi
        p = mean_pvalue(x, method=method)
        if abs(p - (1 - confidence)) > 1e-9:
            assert (lo > 0 or hi < 0) == (p < 1 - confidence)
        lo2, hi2 = mean_interval(scale * x + shift, confidence=confidence, method=method)
        tol = 1e-7 * (1 + abs(shift) + scale * np.abs(x).max())
        assert lo2 == pytest.approx(scale * lo + shift, abs=tol) and hi2 == pytest.approx(scale * hi + shift,
                                                                                          abs=tol)
        lo3, hi3 = mean_interval(-x, confidence=confidence, method=method)
        assert lo3 == pytest.approx(-hi, abs=1e-7 * (1 + np.abs(x).max()))
    _, _, a, b = t_statistics(x)
    T = np.linspace(-20, 20, 41)
    np.testing.assert_allclose(hall_g_inverse(hall_g(T, a, b), a, b), T, rtol=0, atol=1e-8)


def test_constant_sample_is_a_point_and_its_p_value():
    assert mean_interval([0.3, 0.3, 0.3]) == (0.3, 0.3)
    assert mean_pvalue([0.3, 0.3, 0.3]) == 0.0 and mean_pvalue([0.0, 0.0]) == 1.0


def test_vectorized_rows_equal_single_samples():
    X = np.random.default_rng(9).gamma(2.0, 1.0, (5, 10))
    low, high, p = intervals(X)
    for i in range(5):
        assert (low[i], high[i]) == mean_interval(X[i]) and p[i] == mean_pvalue(X[i])


@pytest.mark.parametrize("call, match", [
    (lambda: mean_interval([1.0]), "mean_interval: x must have at least 2 values, got 1"),
    (lambda: mean_interval([1.0, np.nan]),
     r"mean_interval: x must be finite, got \[nan\] at positions \[1\]"),
    (lambda: mean_interval([[1.0, 2.0]]), r"mean_interval: x must be 1-D, got an array of shape \(1, 2\)"),
    (lambda: mean_interval([1.0, 2.0], confidence=1.0), r"confidence must be a number in \(0, 1\), got 1.0"),
    (lambda: mean_interval([1.0, 2.0], method="bca"),
     r"method must be one of \('t-hall', 'hall', 't', 'percentile'\)"),
    (lambda: mean_interval([1.0, 2.0], method="percentile"), "method 'percentile' needs rng"),
    (lambda: mean_pvalue([1.0, 2.0], method="percentile"), "the percentile bootstrap has no p-value here"),
    (lambda: mean_pvalue(["a", "b"]), "mean_pvalue: x must be a 1-D numeric sample, got list"),
])
def test_interval_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# ---- coverage of the study's interval, at the numbers of seeds the study uses -----------------------------

def study_defaults() -> dict:
    """Notebook 07's parameter defaults: the interval method and the seeds of the map and of Table 1."""
    import papermill as pm

    from tcu_lib import paths

    declared = pm.inspect_notebook(str(paths.NOTEBOOKS / "07_sensitivity.ipynb"))
    return {"method": declared["interval"]["default"].strip("\"'"),
            "map": int(declared["map_seeds"]["default"]), "table1": int(declared["n_seeds"]["default"]),
            "confidence": float(declared["confidence"]["default"])}


def coverage(method: str, n: int, population: str, confidence: float, cells: int = 4000, seed: int = 0
             ) -> float:
    """The share of ``cells`` simulated samples whose interval covers the population's mean (the percentile
    bootstrap by its own loop; the t-based methods through the study's vectorized path, checked against
    :func:`mean_interval` on the first samples)."""
    draw, mu, _ = POPULATIONS[population]
    X = draw(np.random.default_rng(seed), (cells, n))
    if method == "percentile":
        g = np.random.default_rng(seed + 1)
        ci = np.array([bootstrap_ci(x, rng=g, confidence=confidence, n_resamples=999) for x in X])
        low, high = ci[:, 0], ci[:, 1]
    else:
        low, high, _ = intervals(X, confidence=confidence, method=method)
        for i in range(3):
            assert mean_interval(X[i], confidence=confidence, method=method) == (low[i], high[i])
    return float(np.mean((low <= mu) & (mu <= high)))


@pytest.fixture(scope="module")
def study_calibration():
    """:func:`calibration` of the interval notebook 07 uses, at the numbers of seeds it uses per map cell and
    per Table 1 row (4000 cells: the standard error of a coverage of 95 % is 0.34 points; 2000 families)."""
    d = study_defaults()
    assert d["confidence"] == 0.95
    return calibration(sorted({d["map"], d["table1"]}), method=d["method"], confidence=d["confidence"],
                       family=33)


@pytest.mark.parametrize("population", POPULATIONS)
def test_the_studys_interval_covers_at_the_studys_sample_sizes(study_calibration, population):
    """The interval notebook 07 uses, at the number of seeds it uses per map cell and per Table 1 row, covers
    the true mean in at least 93 % of 4000 simulated cells at 95 % nominal, for symmetric, light- and
    heavy-tailed and skewed (up to an exponential's skewness of 2) differences."""
    rows = study_calibration[study_calibration.population == population]
    assert len(rows) == len({study_defaults()["map"], study_defaults()["table1"]})
    assert (rows.coverage >= 0.93).all(), rows


@pytest.mark.parametrize("population", ["normal", "uniform (light tails)", "Student t, 5 dof (heavy tails)"])
def test_holm_keeps_the_maps_family_wise_error_for_symmetric_differences(study_calibration, population):
    """2000 maps of 33 null cells (every true difference 0) at the map's seeds: Holm's adjustment calls any
    cell significant in at most 5 % of the maps, plus three Monte-Carlo standard errors (0.5 points each),
    for symmetric differences (the study's own are close to symmetric: notebook 07 prints their skewness).
    Under strong skew the parametric tails at Holm's small levels are not this accurate at 10 seeds (the
    calibration table of notebook 07 shows by how much)."""
    row = study_calibration[(study_calibration.population == population)
                            & (study_calibration.n == study_defaults()["map"])].iloc[0]
    assert row.family_error <= 0.065


def test_cell_by_cell_reading_calls_almost_every_null_map_significant():
    """What Holm's adjustment is for: read cell by cell at 5 %, most maps of 33 null cells have a dot."""
    d = study_defaults()
    draw, mu, _ = POPULATIONS["normal"]
    X = draw(np.random.default_rng(21), (500, 33, d["map"])) - mu
    _, _, p = intervals(X, method=d["method"])
    assert np.mean(np.any(p < 0.05, axis=1)) > 0.6


def test_calibration_is_reproducible_and_checks_its_method():
    a = calibration([10], cells=200, maps=50, populations=["normal"])
    b = calibration([10], cells=200, maps=50, populations=["normal"])
    pd.testing.assert_frame_equal(a, b)
    with pytest.raises(ValueError, match=r"calibration: method must be one of \('t-hall', 'hall', 't'\)"):
        calibration([10], method="percentile")


@pytest.mark.parametrize("n, population", [(4, "normal"), (10, "normal"), (10, "exponential, skewness 2")])
def test_the_percentile_bootstrap_undercovers_at_small_n(n, population):
    """What the coverage test guards against: the percentile bootstrap of the study's earlier map (4 seeds)
    covers far below 95 %, and still below 93 % at 10 seeds (1000 cells here)."""
    cov = coverage("percentile", n, population, 0.95, cells=1000)
    assert cov < (0.85 if n == 4 else 0.93)


def test_students_t_and_hall_alone_undercover_where_the_union_does_not():
    """Why the study's interval is the union: Student's t alone undercovers skewed differences (exponential,
    10 seeds) and Hall's alone lets Holm's family error grow for normal ones; the union does neither."""
    assert coverage("t", 10, "exponential, skewness 2", 0.95) < 0.92
    assert coverage("t", 10, "normal", 0.95) >= 0.94  # exact for normal differences
    hall = calibration([10], method="hall", family=33, populations=["normal"]).iloc[0]
    union = calibration([10], method="t-hall", family=33, populations=["normal"]).iloc[0]
    assert hall.family_error > 0.06 > union.family_error


# ---- Holm's adjustment -------------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=6))
def test_holm_equals_closed_testing_with_bonferroni(p):
    """Holm's procedure is the closed testing procedure with Bonferroni tests of every intersection: the
    adjusted p-value of test i is the largest, over the subsets S that contain i, of min(1, |S| min_S p)."""
    from itertools import combinations

    p = np.array(p)
    m = len(p)
    expected = [max(min(1.0, len(S) * p[list(S)].min()) for k in range(1, m + 1)
                    for S in combinations(range(m), k) if i in S) for i in range(m)]
    np.testing.assert_allclose(holm(p), expected, rtol=0, atol=1e-15)


def test_holm_errors():
    with pytest.raises(ValueError, match=r"holm: p-values must lie in \[0, 1\], got \[1.5\] at positions"):
        holm([0.1, 1.5])
    with pytest.raises(ValueError, match=r"holm: p must be 1-D, got shape \(1, 2\)"):
        holm([[0.1, 0.2]])
    with pytest.raises(ValueError, match=r"holm: p-values must lie in \[0, 1\], got \[nan\]"):
        holm([np.nan])


def test_adjust_family_adds_holm_columns_and_checks_its_input():
    t = seed_table()
    s = summarize_paired(t, "total", by=("variant",))
    a = adjust_family(s)
    fam = s.p_value.notna()
    np.testing.assert_array_equal(a.loc[fam, "p_holm"], holm(s.loc[fam, "p_value"]))
    assert a.loc[~fam, "p_holm"].isna().all() and not a.loc[~fam, "significant_holm"].any()
    assert (a.significant_holm == (a.p_holm < 0.05)).all()
    with pytest.raises(ValueError, match="adjust_family: summary has no column 'p'"):
        adjust_family(s, p="p")
    with pytest.raises(ValueError, match="adjust_family: the family has rows without a p-value"):
        adjust_family(s, mask=pd.Series(True, index=s.index))
    with pytest.raises(ValueError, match=r"adjust_family: alpha must be a number in \(0, 1\), got 2.0"):
        adjust_family(s, alpha=2.0)
