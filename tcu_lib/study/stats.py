r"""Paired comparisons over plant seeds: mean differences to a baseline, their intervals and their tests.

The closed-loop costs of the study (:func:`tcu_lib.study.experiments.seed_study`, the sweep of notebook 07)
come as a long table with one row per (seed, controller). Every controller meets the same noise, drift and
calibration bias on a given seed, so the comparison to the baseline (the PI) is *paired*:
:func:`paired_differences` subtracts the baseline's cost on the same seed, :func:`mean_interval` gives a
confidence interval of the mean of those differences and :func:`mean_pvalue` the matching test of a zero
mean, :func:`summarize_paired` puts them in one row per controller, and :func:`holm` adjusts the p-values of
a family of comparisons (the cells of the verdict map).

The interval
------------
The study has 10 to 20 seeds per comparison. At that size the percentile bootstrap is too narrow (it
ignores the :math:`t` quantile and the factor :math:`\sqrt{n/(n-1)}`), and so is BCa. Student's t is exact for
normal differences and keeps Holm's family-wise error at small levels, but undercovers skewed ones.
Hall's (1992) correction for skewness: with :math:`T = \sqrt n (\bar x - \mu) / s` and the sample skewness
:math:`\hat\gamma`, the statistic

.. math::

    g(T) = T + \frac{\hat\gamma}{3\sqrt n} T^2 + \frac{\hat\gamma^2}{27 n} T^3
         + \frac{\hat\gamma}{6 \sqrt n}

has the skewness term of the distribution of :math:`T` removed; :math:`g` is increasing and has the
closed-form inverse :math:`g^{-1}(v) = [(1 + 3a(v - b))^{1/3} - 1] / a`, :math:`a = \hat\gamma /
(3\sqrt n)`, :math:`b = \hat\gamma / (6\sqrt n)`. Its interval is :math:`\{\mu: |g(T(\mu))| \le
t_{n-1, (1+c)/2}\}` and its p-value of a zero mean :math:`2 (1 - F_{t, n-1}(|g(T(0))|))`. It covers skewed
differences, but at 10 seeds the noise of :math:`\hat\gamma` fattens its far tails, which Holm's small
levels reach. The study's interval, ``method="t-hall"``, is the union of the two, with the larger of the two
p-values: it covers wherever either does, and a comparison is significant only when both tests say so (the
interval excludes 0 exactly when the p-value is below :math:`1 - c`). For symmetric data
(:math:`\hat\gamma = 0`) all three are Student's t. :func:`calibration` measures the coverage of any of
them and the family-wise error of Holm's adjustment by simulation, for symmetric, light- and heavy-tailed and
skewed differences; notebook 07 shows that table for its own numbers of seeds, and ``tests/test_stats.py``
holds the study's interval to it (coverage >= 93 % everywhere, family error <= 5 % for symmetric
differences). Under strong skew no interval of these keeps Holm's family error at 10 seeds: the table says by
how much, and notebook 07 prints the skewness of the study's own differences.

Reference: P. Hall, "On the removal of skewness by transformation", J. R. Statist. Soc. B 54 (1992)
221-228; the use of t quantiles in it follows Zhou and Dinh, "Nonparametric confidence intervals for the
one- and two-sample problems", Biostatistics 6 (2005) 187-200.

Families of comparisons
-----------------------
The verdict map makes one comparison per cell; read cell by cell at 5 %, most maps of 30 null cells would
have a cell called significant by chance. :func:`holm` gives Holm's (1979) step-down adjusted p-values, which
keep the probability of *any* false verdict in the family at or below the level, whatever the dependence
between the cells (the cells share plant seeds, profiles and PI runs, so they are dependent in ways no model
of ours describes; Benjamini-Hochberg's false-discovery rate would need positive dependence). Each cell of the
map is read as a claim of its own ("the NN-MPC loses on the long circuit"), so the error that matters is
the chance of one wrong claim, not the expected share of wrong ones.

Reproducibility: the t-based intervals draw no random numbers; the percentile bootstrap
(``method="percentile"``, kept to show what the study used to do) draws only from the
:class:`numpy.random.Generator` passed in. Every result is independent of the row order of the input
table (cells, controllers and units are visited in a sorted order, see :func:`paired_differences`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pandas as pd

#: Column of the frame :func:`paired_differences` returns besides ``by``, ``group`` and ``unit``.
DIFFERENCE = "difference"
#: Interval methods of :func:`mean_interval`: the union of Student's t and Hall's skewness-corrected t
#: intervals (the study's), Hall's alone, Student's t alone, and the percentile bootstrap.
METHODS = ("t-hall", "hall", "t", "percentile")
#: The method the study uses (notebooks 07 and the tables of :mod:`tcu_lib.study.sensitivity`).
METHOD = "t-hall"
#: The vectorized methods (:func:`intervals`).
T_METHODS = ("t-hall", "hall", "t")


def _sample(x, caller: str) -> np.ndarray:
    """``x`` as a 1-D finite float array of at least 2 values, or a ValueError naming ``caller``."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{caller}: x must be a 1-D numeric sample, got {type(x).__name__}: {e}") from e
    if a.ndim != 1:
        raise ValueError(f"{caller}: x must be 1-D, got an array of shape {a.shape}")
    if a.size < 2:
        raise ValueError(f"{caller}: x must have at least 2 values, got {a.size}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a))
        raise ValueError(f"{caller}: x must be finite, got {a[bad[:5]].tolist()} at positions "
                         f"{bad[:5].tolist()}")
    return a


def _check_confidence(confidence: float, caller: str) -> float:
    if isinstance(confidence, bool) or not isinstance(confidence, numbers.Real) or not 0 < confidence < 1:
        raise ValueError(f"{caller}: confidence must be a number in (0, 1), got {confidence!r}")
    return float(confidence)


def _check_method(method: str, caller: str) -> str:
    if method not in METHODS:
        raise ValueError(f"{caller}: method must be one of {METHODS}, got {method!r}")
    return method


def t_statistics(samples, *, skew: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""Mean, standard error, and the constants ``a``, ``b`` of Hall's transformation, for each row.

    Parameters
    ----------
    samples : array_like (..., n)
        Samples along the last axis (n >= 2, finite; not checked here: :func:`mean_interval` checks).
    skew : bool
        False: ``a = b = 0`` (Student's t).

    Returns
    -------
    mean, se, a, b : ndarray (...)
        :math:`\bar x`, :math:`s / \sqrt n` (s with n - 1 degrees of freedom), :math:`a = \hat\gamma /
        (3 \sqrt n)` and :math:`b = \hat\gamma / (6 \sqrt n)`, with the sample skewness
        :math:`\hat\gamma = m_3 / m_2^{3/2}` of the central moments :math:`m_k = \frac1n \sum (x_i -
        \bar x)^k` (0 for a sample without spread).
    """
    x = np.asarray(samples, dtype=float)
    n = x.shape[-1]
    mean = x.mean(axis=-1)
    d = x - mean[..., None]
    m2 = (d * d).mean(axis=-1)
    se = np.sqrt(m2 * n / (n - 1) / n)
    if not skew:
        zero = np.zeros_like(mean)
        return mean, se, zero, zero
    m3 = (d * d * d).mean(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        gamma = np.where(m2 > 0, m3 / np.where(m2 > 0, m2, 1.0) ** 1.5, 0.0)
    return mean, se, gamma / (3.0 * np.sqrt(n)), gamma / (6.0 * np.sqrt(n))


def hall_g(T, a, b):
    """Hall's transformation :math:`g(T) = T + a T^2 + a^2 T^3 / 3 + b` (module notes)."""
    return T + a * T * T + a * a * T * T * T / 3.0 + b


def hall_g_inverse(v, a, b):
    r""":math:`g^{-1}(v) = [(1 + 3 a (v - b))^{1/3} - 1] / a` (:math:`v - b` at ``a = 0``).

    :math:`g(T) = [(1 + aT)^3 - 1] / (3a) + b` is increasing in T for any a, so the inverse is unique (the
    real cube root; negative arguments allowed). Computed as :math:`3 (v - b) / (w^2 + w + 1)` with
    :math:`w = (1 + 3a(v - b))^{1/3}` (since :math:`w - 1 = (w^3 - 1) / (w^2 + w + 1)`), which needs no
    division by a: the difference of two numbers near 1 for a small skewness would lose every digit.
    """
    v, a, b = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(a, dtype=float),
                                  np.asarray(b, dtype=float))
    z = v - b
    w = np.cbrt(1.0 + 3.0 * a * z)
    return 3.0 * z / (w * w + w + 1.0)


def t_intervals(samples, *, confidence: float = 0.95, skew: bool = True
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Intervals and p-values of the mean of every row of ``samples`` (vectorized; no input checks).

    Parameters
    ----------
    samples : array_like (..., n)
        Samples along the last axis, n >= 2.
    confidence : float
        Confidence level c.
    skew : bool
        True: Hall's skewness-corrected t (``method="hall"``); False: Student's t.

    Returns
    -------
    low, high, p : ndarray (...)
        The interval :math:`\{\mu: |g(T(\mu))| \le q\}`, :math:`q = t_{n-1, (1+c)/2}`, and the two-sided
        p-value of a zero mean, :math:`2 (1 - F_{t, n-1}(|g(T(0))|))`. A row without spread gives the point
        ``(mean, mean)`` and p = 0 (a nonzero mean) or 1.
    """
    from scipy import stats as st

    x = np.asarray(samples, dtype=float)
    n = x.shape[-1]
    mean, se, a, b = t_statistics(x, skew=skew)
    q = float(st.t.ppf((1.0 + confidence) / 2.0, n - 1))
    spread = se > 0
    safe = np.where(spread, se, 1.0)
    # T(mu) = (mean - mu) / se is decreasing in mu: |g(T)| <= q  <=>  g^-1(-q) <= T <= g^-1(q)
    low = np.where(spread, mean - safe * hall_g_inverse(q, a, b), mean)
    high = np.where(spread, mean - safe * hall_g_inverse(-q, a, b), mean)
    v0 = hall_g(mean / safe, a, b)
    p = np.where(spread, 2.0 * st.t.sf(np.abs(v0), n - 1), np.where(mean != 0, 0.0, 1.0))
    return low, high, p


def intervals(samples, *, confidence: float = 0.95, method: str = METHOD
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intervals and p-values of the mean of every row of ``samples`` by ``method`` (vectorized; no input
    checks): ``"t"`` and ``"hall"`` as :func:`t_intervals`; ``"t-hall"`` their union, with the larger of the
    two p-values (so that it excludes 0 exactly when both do).

    Raises
    ------
    ValueError
        ``method`` is not one of :data:`T_METHODS`.
    """
    if method not in T_METHODS:
        raise ValueError(f"intervals: method must be one of {T_METHODS}, got {method!r}")
    if method != "t-hall":
        return t_intervals(samples, confidence=confidence, skew=method == "hall")
    lo_t, hi_t, p_t = t_intervals(samples, confidence=confidence, skew=False)
    lo_h, hi_h, p_h = t_intervals(samples, confidence=confidence, skew=True)
    return np.minimum(lo_t, lo_h), np.maximum(hi_t, hi_h), np.maximum(p_t, p_h)


#: Populations of seed-paired differences for :func:`calibration`: a generator of samples of a given shape
#: from a numpy Generator, the true mean, the skewness. Symmetric ones with normal, light (uniform, like the
#: study's differences, whose tails are lighter than normal) and heavy (Student's t with 5 degrees of
#: freedom) tails; right-skewed ones of skewness 1, 1.5 and 2 (gamma, exponential) and a left-skewed one.
POPULATIONS: dict[str, tuple[Any, float, float]] = {
    "normal": (lambda g, size: g.normal(0.2, 1.0, size), 0.2, 0.0),
    "uniform (light tails)": (lambda g, size: g.uniform(0.0, 1.0, size), 0.5, 0.0),
    "Student t, 5 dof (heavy tails)": (lambda g, size: g.standard_t(5, size), 0.0, 0.0),
    "gamma, skewness 1": (lambda g, size: g.gamma(4.0, 1.0, size), 4.0, 1.0),
    "gamma, skewness 1.5": (lambda g, size: g.gamma(1.78, 1.0, size), 1.78, 2 / math.sqrt(1.78)),
    "exponential, skewness 2": (lambda g, size: g.exponential(1.0, size), 1.0, 2.0),
    "mirrored exponential, skewness -2": (lambda g, size: -g.exponential(1.0, size), -1.0, -2.0),
}


def calibration(sizes: Sequence[int], *, method: str = METHOD, confidence: float = 0.95, cells: int = 4000,
                maps: int = 2000, family: int = 30, seed: int = 0,
                populations: Sequence[str] | None = None) -> pd.DataFrame:
    """Coverage of the interval and family-wise error of Holm's adjustment, measured by simulation.

    For every population of :data:`POPULATIONS` and every sample size n of ``sizes``: ``cells`` samples of n
    differences with a known mean, and the share whose interval (:func:`intervals`, ``method``) covers it;
    and ``maps`` families of ``family`` cells whose true means are all 0, and the share of families in which
    Holm's adjustment (:func:`holm`) at level ``1 - confidence`` calls any cell significant. Seeded: the same
    arguments give the same numbers, bit for bit.

    Returns
    -------
    pandas.DataFrame
        One row per (population, n): ``population``, ``skewness``, ``n``, ``coverage``, ``family_error`` (the
        measured rates), ``width`` (the mean width of the interval over Student's t's on the same samples).
    """
    if method not in T_METHODS:
        raise ValueError(f"calibration: method must be one of {T_METHODS}, got {method!r}")
    names = list(POPULATIONS) if populations is None else list(populations)
    alpha = 1.0 - confidence
    rows = []
    for k, name in enumerate(names):
        draw, mu, skew = POPULATIONS[name]
        for n in sizes:
            g = np.random.default_rng([seed, k, int(n)])
            X = draw(g, (cells, int(n)))
            low, high, _ = intervals(X, confidence=confidence, method=method)
            lt, ht, _ = intervals(X, confidence=confidence, method="t")
            F = draw(g, (maps, family, int(n))) - mu
            _, _, p = intervals(F, confidence=confidence, method=method)
            rows.append({"population": name, "skewness": skew, "n": int(n),
                         "coverage": float(np.mean((low <= mu) & (mu <= high))),
                         "family_error": float(np.mean([np.any(holm(row) < alpha) for row in p])),
                         "width": float(np.mean(high - low) / np.mean(ht - lt))})
    return pd.DataFrame(rows)


def mean_interval(x, *, confidence: float = 0.95, method: str = METHOD,
                  rng: np.random.Generator | None = None, n_resamples: int = 9999) -> tuple[float, float]:
    """Confidence interval of the mean of a 1-D sample (e.g. seed-paired cost differences).

    Parameters
    ----------
    x : array_like
        The sample, 1-D, finite, at least 2 values.
    confidence : float, optional
        Confidence level, in (0, 1).
    method : {"t-hall", "hall", "t", "percentile"}, optional
        The union of Student's t and Hall's skewness-corrected t intervals (default; module notes), Hall's
        alone, Student's t alone, or the percentile bootstrap (:func:`bootstrap_ci`, which needs ``rng`` and
        ``n_resamples``).
    rng : numpy.random.Generator, optional
        Only for ``method="percentile"``.
    n_resamples : int, optional
        Only for ``method="percentile"``.

    Returns
    -------
    tuple of float
        ``(low, high)``; a sample whose values are all equal gives ``(v, v)``.

    Raises
    ------
    ValueError
        If ``x`` is not a 1-D finite numeric sample of at least 2 values, ``confidence`` is not in (0, 1),
        ``method`` is unknown, or ``method="percentile"`` lacks ``rng``.

    Examples
    --------
    >>> low, high = mean_interval([1.0, 2.0, 3.0, 4.0], method="t")   # 2.5 -+ t(3) 1.29 / 2
    >>> round(low, 3), round(high, 3)
    (0.446, 4.554)
    >>> mean_interval([1.0, 2.0, 3.0, 4.0]) == (low, high)   # no skewness: every t-based interval is t's
    True
    """
    caller = "mean_interval"
    if _check_method(method, caller) == "percentile":
        if rng is None:
            raise ValueError(f"{caller}: method 'percentile' needs rng (a numpy Generator)")
        return bootstrap_ci(x, rng=rng, confidence=confidence, n_resamples=n_resamples)
    a = _sample(x, caller)
    c = _check_confidence(confidence, caller)
    low, high, _ = intervals(a, confidence=c, method=method)
    return float(low), float(high)


def mean_pvalue(x, *, method: str = METHOD) -> float:
    """Two-sided p-value of a zero mean, the test that matches :func:`mean_interval`'s ``method``.

    The interval of level c excludes 0 exactly when the p-value is below 1 - c (methods ``"t-hall"``,
    ``"hall"`` and ``"t"``; ``"percentile"`` has no p-value here and raises).

    Examples
    --------
    >>> round(mean_pvalue([1.0, 2.0, 3.0, 4.0], method="t"), 4)   # t = 3.873 on 3 degrees of freedom
    0.0305
    """
    caller = "mean_pvalue"
    if _check_method(method, caller) == "percentile":
        raise ValueError(f"{caller}: the percentile bootstrap has no p-value here; use method 't-hall', "
                         "'hall' or 't'")
    a = _sample(x, caller)
    _, _, p = intervals(a, confidence=0.95, method=method)
    return float(p)


def holm(p) -> np.ndarray:
    r"""Holm's step-down adjusted p-values of a family of m tests.

    With the p-values sorted, :math:`p_{(1)} \le \dots \le p_{(m)}`, the adjusted value of the i-th is
    :math:`\max_{j \le i} \min(1, (m - j + 1) p_{(j)})`; rejecting every test whose adjusted value is below
    :math:`\alpha` keeps the probability of any false rejection at or below :math:`\alpha` under any
    dependence between the tests (S. Holm, "A simple sequentially rejective multiple test procedure",
    Scand. J. Statist. 6 (1979) 65-70). Ties keep their input order.

    Parameters
    ----------
    p : array_like (m,)
        P-values in [0, 1] (NaN not allowed).

    Returns
    -------
    ndarray (m,)
        The adjusted p-values, in the input order.

    Raises
    ------
    ValueError
        ``p`` is not 1-D, or has a value outside [0, 1] or NaN.

    Examples
    --------
    >>> holm([0.01, 0.04, 0.03]).tolist()   # 3 x 0.01, then max(0.03, 2 x 0.03), then max(0.06, 0.04)
    [0.03, 0.06, 0.06]
    """
    a = np.asarray(p, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"holm: p must be 1-D, got shape {a.shape}")
    if not np.all((a >= 0) & (a <= 1)):
        bad = np.flatnonzero(~((a >= 0) & (a <= 1)))
        raise ValueError(f"holm: p-values must lie in [0, 1], got {a[bad[:5]].tolist()} at positions "
                         f"{bad[:5].tolist()}")
    m = a.size
    order = np.argsort(a, kind="stable")
    steps = np.minimum(1.0, (m - np.arange(m)) * a[order])
    out = np.empty(m)
    out[order] = np.maximum.accumulate(steps)
    return out



def bootstrap_ci(x, *, rng: np.random.Generator, confidence: float = 0.95,
                 n_resamples: int = 9999) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean of a 1-D sample.

    Parameters
    ----------
    x : array_like
        The sample, 1-D, finite, at least 2 values (e.g. seed-paired cost differences NN-MPC minus PI).
    rng : numpy.random.Generator
        The only source of randomness: the same generator state gives the same interval, bit for bit.
    confidence : float, optional
        Confidence level, in the open interval (0, 1).
    n_resamples : int, optional
        Number of bootstrap resamples, at least 100.

    Returns
    -------
    tuple of float
        ``(low, high)``: the ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles (numpy's
        default, linear interpolation) of the means of ``n_resamples`` resamples of ``x`` with replacement.
        Both lie in ``[min(x), max(x)]`` (the resample means are clipped to it, which only removes rounding
        error). A sample whose values are all equal gives ``(v, v)`` without drawing from ``rng``.

    Raises
    ------
    ValueError
        If ``x`` is not a 1-D finite numeric sample of at least 2 values, ``confidence`` is not in (0, 1),
        ``n_resamples`` is not an integer >= 100, or the resample means overflow.

    Notes
    -----
    Vectorized: the indices are drawn at once, ``rng.integers(0, n, size=(n_resamples, n))``, the same
    draw as :func:`scipy.stats.bootstrap` makes with ``method="percentile"`` (so with an equally seeded
    generator the two agree to rounding). Memory: ``8 * n_resamples * n`` bytes for the indices.

    Examples
    --------
    >>> bootstrap_ci([2.0, 2.0, 2.0], rng=np.random.default_rng(0))
    (2.0, 2.0)
    >>> low, high = bootstrap_ci([-1.0, -0.5, -0.8, -1.2, -0.9], rng=np.random.default_rng(0))
    >>> bool(-1.2 <= low < high <= -0.5)
    True
    """
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"bootstrap_ci: x must be a 1-D numeric sample, got {type(x).__name__}: {e}") from e
    if a.ndim != 1:
        raise ValueError(f"bootstrap_ci: x must be 1-D, got an array of shape {a.shape}")
    if a.size < 2:
        raise ValueError(f"bootstrap_ci: x must have at least 2 values, got {a.size}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a))
        raise ValueError(f"bootstrap_ci: x must be finite, got {a[bad[:5]].tolist()} at positions "
                         f"{bad[:5].tolist()}")
    _check_parameters(confidence, n_resamples, "bootstrap_ci")
    lo, hi = float(a.min()), float(a.max())
    if lo == hi:
        return lo, hi
    idx = rng.integers(0, a.size, size=(int(n_resamples), a.size))
    with np.errstate(over="ignore", invalid="ignore"):
        means = a[idx].mean(axis=1)
    if not np.all(np.isfinite(means)):
        raise ValueError(f"bootstrap_ci: the means of resamples of x overflow (x spans [{lo}, {hi}])")
    c = float(confidence)
    q = np.quantile(np.clip(means, lo, hi), [(1 - c) / 2, (1 + c) / 2])
    return float(q[0]), float(q[1])


def _check_parameters(confidence: float, n_resamples: int, caller: str) -> None:
    """Raise a ValueError naming ``caller`` unless 0 < confidence < 1 and n_resamples is an integer >= 100."""
    if isinstance(confidence, bool) or not isinstance(confidence, numbers.Real) or not 0 < confidence < 1:
        raise ValueError(f"{caller}: confidence must be a number in (0, 1), got {confidence!r}")
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, numbers.Integral) or n_resamples < 100:
        raise ValueError(f"{caller}: n_resamples must be an integer >= 100, got {n_resamples!r}")


def _describe(by: tuple[str, ...], key: tuple) -> str:
    """``"cell variant='oil', delay=1"``, or ``"the table"`` without ``by`` columns (for messages)."""
    return "cell " + ", ".join(f"{b}={k!r}" for b, k in zip(by, key, strict=True)) if by else "the table"


def _check(table: pd.DataFrame, value: str, by: Sequence[str], unit: str, group: str,
           reserved: Sequence[str], caller: str) -> tuple[str, ...]:
    """Validate the long table; return ``by`` as a tuple (a single string is one column)."""
    by_t = (by,) if isinstance(by, str) else tuple(by)
    names = [*by_t, group, unit, value]
    if len(set(names)) != len(names):
        raise ValueError(f"{caller}: by={by_t}, group={group!r}, unit={unit!r} and value={value!r} must be "
                         "distinct columns")
    clash = [c for c in [*by_t, group, unit] if c in reserved]
    if clash:
        raise ValueError(f"{caller}: column(s) {clash} clash with the output columns {list(reserved)}")
    missing = [c for c in names if c not in table.columns]
    if missing:
        raise ValueError(f"{caller}: table has no column(s) {missing}; its columns are {list(table.columns)}")
    keys = [*by_t, group, unit]
    na = [c for c in keys if table[c].isna().any()]
    if na:
        raise ValueError(f"{caller}: key column(s) {na} have missing values")
    dup = table.duplicated(keys, keep=False)
    if dup.any():
        rows = sorted({tuple(r) for r in table.loc[dup, keys].itertuples(index=False)}, key=repr)
        raise ValueError(f"{caller}: duplicate rows for ({', '.join(keys)}): {rows[:5]}")
    v = table[value]
    if not pd.api.types.is_numeric_dtype(v) or pd.api.types.is_bool_dtype(v):
        raise ValueError(f"{caller}: value column {value!r} must be numeric, got dtype {v.dtype}")
    bad = ~np.isfinite(v.to_numpy(dtype=float))
    if bad.any():
        rows = [tuple(r) for r in table.loc[bad, keys].itertuples(index=False)]
        raise ValueError(f"{caller}: value column {value!r} has non-finite values at ({', '.join(keys)}) = "
                         f"{rows[:5]}")
    return by_t


def _pairs(table: pd.DataFrame, value: str, baseline: str, by: tuple[str, ...], unit: str, group: str,
           caller: str) -> Iterator[tuple[tuple, str, np.ndarray, np.ndarray, np.ndarray | None]]:
    """``(cell key, group, units, values, differences)`` in the fixed order: cells sorted by ``by``, in each
    the baseline (differences None) then the other groups sorted, each group's units sorted."""
    cells = table.groupby(list(by), sort=True) if by else [((), table)]
    for cell_key, cell in cells:
        key = tuple(cell_key) if by else ()
        base = cell[cell[group] == baseline].sort_values(unit, kind="stable")
        if base.empty:
            raise ValueError(f"{caller}: baseline {group}={baseline!r} is absent in {_describe(by, key)}")
        yield key, baseline, base[unit].to_numpy(), base[value].to_numpy(dtype=float), None
        base_values = base.set_index(unit)[value]
        for name in sorted(set(cell[group]) - {baseline}):
            rows = cell[cell[group] == name].sort_values(unit, kind="stable")
            units = rows[unit].to_numpy()
            unpaired = [u for u in units.tolist() if u not in base_values.index]
            if unpaired:
                raise ValueError(f"{caller}: {group}={name!r} has {unit} {unpaired} in {_describe(by, key)} "
                                 f"but the baseline {baseline!r} has not")
            values = rows[value].to_numpy(dtype=float)
            yield key, name, units, values, values - base_values.loc[units].to_numpy(dtype=float)


def paired_differences(table: pd.DataFrame, value: str, baseline: str = "PI", by: Sequence[str] = (),
                       unit: str = "seed", group: str = "controller") -> pd.DataFrame:
    """Differences of ``value`` to the baseline on the same unit, per cell of ``by`` and group.

    Parameters
    ----------
    table : pandas.DataFrame
        Long table with one row per (``*by``, ``group``, ``unit``) and a finite numeric ``value`` column,
        e.g. the output of :func:`tcu_lib.study.experiments.seed_study`.
    value : str
        The column to compare (e.g. ``"total"``).
    baseline : str, optional
        The group every other group is compared to.
    by : sequence of str, optional
        Columns that split the table into cells (e.g. ``("variant",)``); pairs are formed within a cell.
        A single string is taken as one column.
    unit : str, optional
        The column that pairs rows (the plant seed).
    group : str, optional
        The column naming the compared groups (the controller).

    Returns
    -------
    pandas.DataFrame
        Columns ``[*by, group, unit, "difference"]``, ``difference = value - value of the baseline`` on the
        same unit in the same cell; no rows for the baseline itself. Rows are ordered by cell (sorted by
        ``by``), then group (sorted), then unit (sorted), so the result does not depend on the row order of
        ``table``. A group lacking some of the baseline's units is compared on the units it has.

    Raises
    ------
    ValueError
        If a column is missing (or ``by``, ``group``, ``unit``, ``value`` are not distinct), a key column has
        missing values, ``value`` is not numeric and finite, a (cell, group, unit) occurs twice, the
        baseline is absent in a cell, or a group has a unit in a cell that the baseline has not.

    Examples
    --------
    >>> t = pd.DataFrame({"seed": [1, 2, 1, 2], "controller": ["PI", "PI", "MPC", "MPC"],
    ...                   "total": [10.0, 12.0, 9.0, 12.5]})
    >>> paired_differences(t, "total")
      controller  seed  difference
    0        MPC     1        -1.0
    1        MPC     2         0.5
    """
    caller = "paired_differences"
    by_t = _check(table, value, by, unit, group, (DIFFERENCE,), caller)
    cols: dict[str, list] = {c: [] for c in [*by_t, group, unit, DIFFERENCE]}
    for key, name, units, _, diff in _pairs(table, value, baseline, by_t, unit, group, caller):
        if diff is None:
            continue
        for b, k in zip(by_t, key, strict=True):
            cols[b].extend([k] * len(units))
        cols[group].extend([name] * len(units))
        cols[unit].extend(units.tolist())
        cols[DIFFERENCE].extend(diff.tolist())
    out = pd.DataFrame(cols)
    return out.astype({DIFFERENCE: float})


def summarize_paired(table: pd.DataFrame, value: str, *, method: str = METHOD,
                     rng: np.random.Generator | None = None, baseline: str = "PI", by: Sequence[str] = (),
                     unit: str = "seed", group: str = "controller", confidence: float = 0.95,
                     n_resamples: int = 9999) -> pd.DataFrame:
    """One row per (cell, group): mean of ``value``, mean paired difference to the baseline, its interval
    and the p-value of a zero mean difference.

    Parameters
    ----------
    table, value, baseline, by, unit, group
        As for :func:`paired_differences`.
    method : {"t-hall", "hall", "t", "percentile"}, optional
        The interval of :func:`mean_interval` (default: the study's, :data:`METHOD`).
    rng : numpy.random.Generator, optional
        Only for ``method="percentile"``: ``rng.spawn(len(result))`` is called once and row ``i`` of the
        result uses child ``i`` (the baseline rows' children are spawned but unused); pass a fresh
        ``np.random.default_rng(seed)`` to reproduce a summary.
    confidence, n_resamples
        As for :func:`mean_interval`.

    Returns
    -------
    pandas.DataFrame
        In the row order of :func:`paired_differences`, with each cell's baseline row first; columns

        * ``*by``, ``group``;
        * ``n``: number of units (for a group: the units paired with the baseline);
        * ``f"{value} mean"``: mean of ``value`` over those units;
        * ``f"{value} - {baseline}"``: mean paired difference (0 for the baseline);
        * ``ci_low``, ``ci_high``: :func:`mean_interval` of the differences (NaN for the baseline);
        * ``p_value``: :func:`mean_pvalue` of the differences (NaN for the baseline and for the percentile
          bootstrap);
        * ``wins``: share of units with a difference < 0, i.e. a lower cost than the baseline (NaN for the
          baseline);
        * ``significant``: the interval excludes 0 (False for the baseline).

    Raises
    ------
    ValueError
        As :func:`paired_differences`; also if a group has fewer than 2 paired units in a cell, or
        ``method``, ``confidence`` or ``n_resamples`` is invalid, or the percentile bootstrap lacks ``rng``.
    """
    caller = "summarize_paired"
    diff_col = f"{value} - {baseline}"
    reserved = ("n", f"{value} mean", diff_col, "ci_low", "ci_high", "p_value", "wins", "significant")
    _check_method(method, caller)
    _check_confidence(confidence, caller)
    if method == "percentile":
        _check_parameters(confidence, n_resamples, caller)
        if rng is None:
            raise ValueError(f"{caller}: method 'percentile' needs rng (a numpy Generator)")
    by_t = _check(table, value, by, unit, group, reserved, caller)
    pairs = list(_pairs(table, value, baseline, by_t, unit, group, caller))
    children = rng.spawn(len(pairs)) if method == "percentile" and rng is not None else [None] * len(pairs)
    rows = []
    for (key, name, units, values, diff), child in zip(pairs, children, strict=True):
        row = {**dict(zip(by_t, key, strict=True)), group: name, "n": len(units),
               f"{value} mean": float(values.mean())}
        if diff is None:
            row |= {diff_col: 0.0, "ci_low": np.nan, "ci_high": np.nan, "p_value": np.nan, "wins": np.nan,
                    "significant": False}
        else:
            if len(diff) < 2:
                raise ValueError(f"{caller}: {group}={name!r} has {len(diff)} {unit} paired with the "
                                 f"baseline in {_describe(by_t, key)}; an interval needs 2 or more")
            low, high = mean_interval(diff, confidence=confidence, method=method, rng=child,
                                      n_resamples=n_resamples)
            pv = np.nan if method == "percentile" else mean_pvalue(diff, method=method)
            row |= {diff_col: float(diff.mean()), "ci_low": low, "ci_high": high, "p_value": pv,
                    "wins": float(np.mean(diff < 0)), "significant": bool(low > 0 or high < 0)}
        rows.append(row)
    return pd.DataFrame(rows, columns=[*by_t, group, *reserved])


def adjust_family(summary: pd.DataFrame, *, alpha: float = 0.05, p: str = "p_value",
                  mask: pd.Series | None = None) -> pd.DataFrame:
    """Add Holm's adjusted p-values (:func:`holm`) over the rows of ``summary`` as one family.

    Parameters
    ----------
    summary : pandas.DataFrame
        Rows of :func:`summarize_paired` (e.g. the NN-MPC rows of every cell of the verdict map).
    alpha : float
        Family-wise error level.
    p : str
        The p-value column.
    mask : pandas.Series of bool, optional
        The rows that form the family (default: every row with a p-value; the baseline rows have NaN).

    Returns
    -------
    pandas.DataFrame
        A copy with ``p_holm`` (NaN outside the family) and ``significant_holm`` (``p_holm < alpha``).

    Raises
    ------
    ValueError
        ``alpha`` not in (0, 1), ``p`` not a column, or a p-value of the family missing.
    """
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real) or not 0 < alpha < 1:
        raise ValueError(f"adjust_family: alpha must be a number in (0, 1), got {alpha!r}")
    if p not in summary.columns:
        raise ValueError(f"adjust_family: summary has no column {p!r}; its columns are "
                         f"{list(summary.columns)}")
    family = summary[p].notna() if mask is None else mask.astype(bool)
    if summary.loc[family, p].isna().any():
        raise ValueError(f"adjust_family: the family has rows without a p-value in column {p!r}")
    out = summary.copy()
    out["p_holm"] = np.nan
    out.loc[family, "p_holm"] = holm(out.loc[family, p].to_numpy(dtype=float))
    out["significant_holm"] = (out["p_holm"] < alpha).to_numpy(dtype=bool)
    return out
