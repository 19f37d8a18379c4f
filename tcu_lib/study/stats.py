r"""Paired comparisons over plant seeds: mean differences to a baseline, their intervals and their tests.

The closed-loop costs of the study (:func:`tcu_lib.study.experiments.seed_study`, the sweep of notebook 07)
come as a long table with one row per (seed, controller). Every controller meets the same noise, drift and
calibration bias on a given seed, so the comparison to the baseline (the PI) is *paired*:
:func:`paired_differences` subtracts the baseline's cost on the same seed,
:func:`~tcu_lib.study.intervals.mean_interval` gives a confidence interval of the mean of those differences
and :func:`~tcu_lib.study.intervals.mean_pvalue` the matching test of a zero mean (the method and why:
:mod:`tcu_lib.study.intervals`), :func:`summarize_paired` puts them in one row per controller, and
:func:`holm` adjusts the p-values of a family of comparisons (the cells of the verdict map).

Families of comparisons
-----------------------
The verdict map makes one comparison per cell; read cell by cell at 5 %, most maps of 30 null cells would
have a cell called significant by chance. :func:`holm` gives Holm's (1979) step-down adjusted p-values, which
keep the probability of *any* false verdict in the family at or below the level, whatever the dependence
between the cells (the cells share plant seeds, profiles and PI runs, so they are dependent in ways no model
of ours describes; Benjamini-Hochberg's false-discovery rate would need positive dependence). Each cell of
the map is read as a claim of its own ("the NN-MPC loses on the long circuit"), so the error that matters is
the chance of one wrong claim, not the expected share of wrong ones.

Checked by simulation: :func:`calibration` measures the coverage of an interval and the family-wise error of
Holm's adjustment for populations of differences of several shapes (:data:`POPULATIONS`).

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

from .intervals import (
    METHOD,
    METHODS,
    T_METHODS,
    _check_confidence,
    _check_method,
    _check_parameters,
    bootstrap_ci,
    hall_g,
    hall_g_inverse,
    intervals,
    mean_interval,
    mean_pvalue,
    t_intervals,
    t_statistics,
)

__all__ = ["DIFFERENCE", "METHOD", "METHODS", "POPULATIONS", "T_METHODS", "adjust_family", "bootstrap_ci",
           "calibration", "hall_g", "hall_g_inverse", "holm", "intervals", "mean_interval", "mean_pvalue",
           "paired_differences", "summarize_paired", "t_intervals", "t_statistics"]

#: Column of the frame :func:`paired_differences` returns besides ``by``, ``group`` and ``unit``.
DIFFERENCE = "difference"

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
