r"""Intervals of the mean of a small sample and their tests: Student's t, Hall's skewness-corrected t,
their union (the study's), and the percentile bootstrap.

:func:`mean_interval` and :func:`mean_pvalue` take one sample (e.g. the seed-paired cost differences of one
comparison), :func:`intervals` many at once (rows of an array); :mod:`tcu_lib.study.stats` applies them to
the study's tables and checks them by simulation (:func:`tcu_lib.study.stats.calibration`).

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
(:math:`\hat\gamma = 0`) all three are Student's t. :func:`tcu_lib.study.stats.calibration` measures the
coverage of any of them and the family-wise error of Holm's adjustment by simulation, for symmetric, light-
and heavy-tailed and skewed differences; notebook 07 shows that table for its own numbers of seeds, and
``tests/test_stats.py`` holds the study's interval to it (coverage >= 93 % everywhere, family error <= 5 %
for symmetric differences). Under strong skew no interval of these keeps Holm's family error at 10 seeds:
the table says by how much, and notebook 07 prints the skewness of the study's own differences.

Reference: P. Hall, "On the removal of skewness by transformation", J. R. Statist. Soc. B 54 (1992)
221-228; the use of t quantiles in it follows Zhou and Dinh, "Nonparametric confidence intervals for the
one- and two-sample problems", Biostatistics 6 (2005) 187-200.

Reproducibility: the t-based intervals draw no random numbers; the percentile bootstrap
(``method="percentile"``, kept to show what the study used to do) draws only from the
:class:`numpy.random.Generator` passed in.
"""

from __future__ import annotations

import numbers

import numpy as np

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
    a = _sample(x, "bootstrap_ci")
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
