"""Paired comparisons over plant seeds: mean differences to a baseline and their bootstrap intervals.

The closed-loop costs of the study (:func:`tcu_lib.study.experiments.seed_study`) come as a long table with
one row per (seed, controller). Every controller meets the same noise, drift and calibration bias on a
given seed, so the comparison to the baseline (the PI) is *paired*: :func:`paired_differences` subtracts
the baseline's cost on the same seed, :func:`bootstrap_ci` gives a percentile bootstrap interval of the
mean of those differences, and :func:`summarize_paired` puts both in one row per controller.

Reproducibility: randomness comes only from the :class:`numpy.random.Generator` passed in, and every
result is independent of the row order of the input table (cells, controllers and units are visited in
a sorted order, see :func:`paired_differences`).
"""

from __future__ import annotations

import numbers
from collections.abc import Iterator, Sequence

import numpy as np
import pandas as pd

#: Column of the frame :func:`paired_differences` returns besides ``by``, ``group`` and ``unit``.
DIFFERENCE = "difference"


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


def summarize_paired(table: pd.DataFrame, value: str, *, rng: np.random.Generator, baseline: str = "PI",
                     by: Sequence[str] = (), unit: str = "seed", group: str = "controller",
                     confidence: float = 0.95, n_resamples: int = 9999) -> pd.DataFrame:
    """One row per (cell, group): mean of ``value``, mean paired difference to the baseline and its interval.

    Parameters
    ----------
    table, value, baseline, by, unit, group
        As for :func:`paired_differences`.
    rng : numpy.random.Generator
        Source of the bootstrap's randomness. ``rng.spawn(len(result))`` is called once and row ``i`` of
        the result uses child ``i`` (the baseline rows' children are spawned but unused). Spawning advances
        ``rng``'s spawn counter, so pass a fresh ``np.random.default_rng(seed)`` to reproduce a summary.
    confidence, n_resamples
        As for :func:`bootstrap_ci`.

    Returns
    -------
    pandas.DataFrame
        In the row order of :func:`paired_differences`, with each cell's baseline row first; columns

        * ``*by``, ``group``;
        * ``n``: number of units (for a group: the units paired with the baseline);
        * ``f"{value} mean"``: mean of ``value`` over those units;
        * ``f"{value} - {baseline}"``: mean paired difference (0 for the baseline);
        * ``ci_low``, ``ci_high``: :func:`bootstrap_ci` of the differences (NaN for the baseline);
        * ``wins``: share of units with a difference < 0, i.e. a lower cost than the baseline (NaN for the
          baseline);
        * ``significant``: the interval excludes 0 (False for the baseline).

    Raises
    ------
    ValueError
        As :func:`paired_differences`; also if a group has fewer than 2 paired units in a cell (no
        bootstrap interval), or ``confidence`` or ``n_resamples`` is invalid.
    """
    caller = "summarize_paired"
    diff_col = f"{value} - {baseline}"
    reserved = ("n", f"{value} mean", diff_col, "ci_low", "ci_high", "wins", "significant")
    _check_parameters(confidence, n_resamples, caller)
    by_t = _check(table, value, by, unit, group, reserved, caller)
    pairs = list(_pairs(table, value, baseline, by_t, unit, group, caller))
    children = rng.spawn(len(pairs))
    rows = []
    for (key, name, units, values, diff), child in zip(pairs, children, strict=True):
        row = {**dict(zip(by_t, key, strict=True)), group: name, "n": len(units),
               f"{value} mean": float(values.mean())}
        if diff is None:
            row |= {diff_col: 0.0, "ci_low": np.nan, "ci_high": np.nan, "wins": np.nan, "significant": False}
        else:
            if len(diff) < 2:
                raise ValueError(f"{caller}: {group}={name!r} has {len(diff)} {unit} paired with the "
                                 f"baseline in {_describe(by_t, key)}; a bootstrap interval needs 2 or more")
            low, high = bootstrap_ci(diff, rng=child, confidence=confidence, n_resamples=n_resamples)
            row |= {diff_col: float(diff.mean()), "ci_low": low, "ci_high": high,
                    "wins": float(np.mean(diff < 0)), "significant": bool(low > 0 or high < 0)}
        rows.append(row)
    return pd.DataFrame(rows, columns=[*by_t, group, *reserved])
