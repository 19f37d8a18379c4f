"""Resampled experiments as the models read them: one validator for the linear model and the NNARX.

An *experiment* is a DataFrame from :func:`tcu_lib.data.resample`: one row per model period (6 s) with the
columns ``t`` [s], the outputs (``T_feed`` [degC]) and the analog inputs (``u_heat``, ``u_cool`` in [0, 1]).
Row ``k`` holds the pair :math:`(y_k, u_k)`: :math:`y_k` measured at :math:`t_k` before :math:`u_k` acts.
:func:`experiment_arrays` checks one experiment and returns its arrays; every model fit, likelihood and
prediction goes through it, so the same rules (and messages) hold everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from ..checks import uniform_steps
from ..settings import MODEL_PERIOD_S

#: Output and input columns of a resampled experiment, in the models' order.
OUTPUT_COLUMNS = ("T_feed",)
INPUT_COLUMNS = ("u_heat", "u_cool")
#: Analog inputs this far outside [0, 1] are refused (written round-off of a bound is tolerated).
INPUT_TOL = 1e-9


def as_experiment_list(obj: Any, name: str) -> list:
    """``obj`` as a non-empty list of experiments (one DataFrame is a list of one)."""
    if isinstance(obj, pd.DataFrame):
        return [obj]
    if isinstance(obj, Sequence) and not isinstance(obj, str) and len(obj) > 0:
        return list(obj)
    raise ValueError(f"{name}: expected a DataFrame or a non-empty list of DataFrames (resampled "
                     f"experiments), got {type(obj).__name__}"
                     + (" of length 0" if isinstance(obj, Sequence) and not isinstance(obj, str) else ""))


def experiment_arrays(df: Any, name: str, output_names: Sequence[str] = OUTPUT_COLUMNS,
                      input_names: Sequence[str] = INPUT_COLUMNS, period_s: float = MODEL_PERIOD_S,
                      min_rows: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Validate one resampled experiment; return ``y`` (T, n_y) and ``u`` (T, n_u) as float64 arrays.

    Checks, each with a ``ValueError`` that names ``name``, the column and the row: a DataFrame with the
    columns ``t``, outputs and inputs; numeric and finite values; at least ``min_rows`` rows; ``t`` in
    uniform steps of ``period_s``; analog inputs in [0, 1].

    Examples
    --------
    >>> df = pd.DataFrame({"t": [0.0, 6.0], "T_feed": [40.0, 40.5], "u_heat": [1.0, 0.2],
    ...                    "u_cool": [0.0, 0.0]})
    >>> y, u = experiment_arrays(df, "experiment 0")
    >>> y.shape, u.shape
    ((2, 1), (2, 2))
    >>> experiment_arrays(df.assign(u_heat=[100.0, 20.0]), "experiment 0")
    Traceback (most recent call last):
    ...
    ValueError: experiment 0, column 'u_heat': inputs must lie in [0, 1], found 100 at row 0 (percent?)
    """
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"{name}: expected a pandas DataFrame (a resampled experiment), got "
                         f"{type(df).__name__}")
    needed = ["t", *output_names, *input_names]
    missing = [c for c in needed if c not in df.columns]
    if missing:
        raise ValueError(f"{name}: missing column(s) {missing}; an experiment needs {needed} at "
                         f"{period_s:g} s (tcu_lib.data.resample)")
    cols = {}
    for c in needed:
        try:
            v = df[c].to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{name}, column {c!r}: not numeric") from None
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(f"{name}, column {c!r}: {bad.size} NaN/inf value(s), first at row {bad[0]}; "
                             "drop or fill them before identification")
        cols[c] = v
    if len(df) < min_rows:
        raise ValueError(f"{name}: too few samples ({len(df)} rows); need at least {min_rows}")
    uniform_steps(cols["t"], period_s, name, hint=" (resample the log with tcu_lib.data.resample)")
    for c in input_names:
        outside = np.flatnonzero((cols[c] < -INPUT_TOL) | (cols[c] > 1 + INPUT_TOL))
        if outside.size:
            j = outside[0]
            pct = " (percent?)" if cols[c].max() > 1.5 and cols[c].min() >= 0 else ""
            raise ValueError(f"{name}, column {c!r}: inputs must lie in [0, 1], found {cols[c][j]:g} at row "
                             f"{j}{pct}")
    y = np.stack([cols[c] for c in output_names], axis=1)
    u = np.stack([cols[c] for c in input_names], axis=1)
    return y, u
