"""Logs of real units onto a uniform grid: jittered time stamps, logger stalls, inputs in percent.

A real TCU's logger does not write the uniform 1 s log of :mod:`tcu_lib.data.schema`: its time stamps jitter
(steps of 0.9-1.1 s), it stalls for seconds or minutes, it writes the inputs in percent, its nominal period
may be 0.5 s, 2 s or 5 s, and a heater-only unit has no cooling valve. The chain that makes identification
data of such a log is ::

    out = load_real_log(path, period_s=1.0, input_scale=100, absent_inputs=("u_cool",))
    data = [resample(piece, period_s=6.0, log_period_s=1.0) for piece in out.pieces]

or, step by step, :func:`to_fractions`, ``validate_log(df, period_s=None)``, :func:`regrid`, ``resample``.

Rules of :func:`regrid` (every choice goes into :attr:`Regridded.record`, for a data-set manifest):

* **grid**: the instants that are integer multiples of ``period_s`` in the original time stamps and lie
  within a piece's first and last stamp (no extrapolation; a stamp within ``1e-6 * period_s`` of a grid
  instant, the decimal rounding of a written stamp, counts as on it). All pieces of a log share one grid,
  and a log already uniform on multiples of the period comes back unchanged.
* **time origin**: each piece starts at ``t = 0`` s, like every log of the study (and so the windows of
  :func:`tcu_lib.data.resample` start at the piece's start); the original stamp of its first grid instant
  is ``t_offset_s`` in the record: absolute time = ``t + t_offset_s``.
* **measurements** (``T_feed``, ``T_return`` and extra numeric columns): linear interpolation between the
  two stamps around the grid instant. For a signal with :math:`|\\ddot x| \\le M` and steps of at most
  :math:`h` the error is at most :math:`M h^2 / 8`.
* **commands** (``u_heat``, ``u_cool``, ``ud_heat``, ``ud_cool``, the reference ``r``, text columns and the
  columns in ``hold``): zero-order hold, the value of the last row stamped at or before the grid instant
  (the value in force then: a row's input applies from its stamp to the next).
* **events** (``event``): each row's events go to the grid row whose period contains its stamp, joined by
  ``";"`` as :func:`tcu_lib.data.resample` does; none is lost or repeated (holding them would repeat an
  event, or drop it when two rows fall into one period).
* **gaps**: a step longer than ``max_gap_s`` (a logger stall) splits the log into separate pieces; shorter
  steps (a lost sample) are bridged. A piece shorter than ``min_duration_s`` is dropped (and recorded).

Time-stamp checks raise a ``ValueError`` naming the source, the column ``t``, the 1-based data row and what
was expected: NaN or infinite stamps, stamps that do not increase, fewer than two rows, a median step far
from ``period_s`` (the log has another period), no piece long enough.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..checks import STEP_RTOL
from ..io import file_records
from ..settings import MODEL_PERIOD_S
from .logs import _ANALOG, _parse_log, validate_log
from .resampling import _join_events
from .schema import _BY_NAME

#: Default largest step bridged, in periods: one lost sample (a step of two periods, with jitter) is
#: bridged, two lost samples split the log.
MAX_GAP_PERIODS = 2.5
#: Allowed deviation of the median time step from ``period_s`` (relative): jitter of +-10 % passes, a log
#: at another nominal period does not.
PERIOD_RTOL = 0.25
#: Steps longer than this many periods count as bridged missing samples in the record.
BRIDGED_PERIODS = 1.5
#: The time convention of the pieces, as the record states it.
TIME_ORIGIN = "t = 0 s at the first grid instant of each piece; absolute time = t + t_offset_s"


@dataclass(frozen=True)
class Regridded:
    """Result of :func:`regrid`: the uniform pieces of a log and the record of what was done.

    Attributes
    ----------
    pieces : list of pandas.DataFrame
        The kept pieces in time order, each uniformly sampled with ``period_s`` from ``t = 0`` s, with the
        columns of the input log (the time column named ``t``), index ``0..n-1``.
    record : dict
        JSON-serialisable description (module docstring; keys listed in :func:`regrid`), e.g. for a
        data-set manifest: ``record["pieces"][j]["t_offset_s"]`` is the original time of piece ``j``'s
        ``t = 0``.
    """

    pieces: list[pd.DataFrame]
    record: dict[str, Any]


def regrid(df: pd.DataFrame, period_s: float = 1.0, *, max_gap_s: float | None = None,
           min_duration_s: float = MODEL_PERIOD_S, time_column: str = "t", hold: Sequence[str] = (),
           source: str = "<DataFrame>") -> Regridded:
    """Put a log with jittered time stamps onto a uniform grid of ``period_s``, split at logger stalls.

    Parameters
    ----------
    df : pandas.DataFrame
        The log: a numeric time column [s] (any origin, e.g. Unix time) and the columns of
        :mod:`tcu_lib.data.schema` and any others. Schema numeric columns must be finite; extra numeric
        columns may hold NaN (a grid value next to one is NaN). Not modified.
    period_s : float, default 1.0
        Grid period [s]: the log's own nominal period (the median step must be within 25 % of it; change
        the period afterwards with :func:`tcu_lib.data.resample`).
    max_gap_s : float, optional
        Longest step bridged [s]; a longer one splits the log. Default ``2.5 * period_s``. Must exceed
        ``period_s``.
    min_duration_s : float, default 6.0
        Shortest piece kept [s] (its number of grid rows times ``period_s``); default one window of the
        model period, the least :func:`tcu_lib.data.resample` can use.
    time_column : str, default "t"
        Name of the time column; it becomes ``t`` in the pieces (a column ``t`` beside it is an error).
    hold : sequence of str
        Further columns to hold instead of interpolating (e.g. an extra numeric mode or setpoint column).
    source : str
        Name for messages and the record (a file name).

    Returns
    -------
    Regridded
        ``pieces`` and ``record`` with the keys ``source``, ``period_s``, ``max_gap_s``,
        ``min_duration_s``, ``time_column``, ``time_origin``, ``rows`` (input rows), ``samples`` (grid
        rows kept), ``steps`` (statistics of the steps within pieces: ``count``, ``min_s``, ``max_s``,
        ``mean_s``, ``median_s``; ``jitter_max_s`` and ``jitter_std_s`` of ``step - period_s`` over the
        regular steps, at most 1.5 periods; ``bridged`` and ``bridged_max_s`` of the longer ones),
        ``gaps`` (``row``: first data row after the gap, ``t_before_s``, ``t_after_s``, ``length_s``),
        ``pieces`` and ``dropped`` (``rows``: first and last data row, ``t_first_s``, ``t_last_s``,
        ``t_offset_s``, ``samples``, ``duration_s``; ``reason`` for a dropped one) and ``methods``
        (column -> ``"linear"``, ``"hold"`` or ``"events"``). Rows are 1-based data rows, as in a file.

    Raises
    ------
    ValueError
        Bad parameters, or (naming ``source``, the column and the row) NaN/inf or non-increasing stamps,
        fewer than 2 rows, a median step far from ``period_s``, a non-finite schema value, no piece of at
        least ``min_duration_s``.

    Examples
    --------
    >>> log = pd.DataFrame({"t": [0.0, 0.9, 2.1, 3.0], "T_feed": [40.0, 40.9, 42.1, 43.0],
    ...                     "u_heat": [0.1, 0.2, 0.3, 0.4], "u_cool": 0.0})
    >>> out = regrid(log, 1.0, min_duration_s=0)
    >>> out.pieces[0][["t", "T_feed", "u_heat"]].to_numpy().tolist()
    [[0.0, 40.0, 0.1], [1.0, 41.0, 0.2], [2.0, 42.0, 0.2], [3.0, 43.0, 0.4]]
    """
    P = _positive(period_s, "regrid: period_s")
    gap = P * MAX_GAP_PERIODS if max_gap_s is None else _positive(max_gap_s, "regrid: max_gap_s")
    if not gap > P:
        raise ValueError(f"regrid: max_gap_s = {gap:g} s must exceed period_s = {P:g} s (a regular step "
                         "would split the log)")
    min_dur = _positive(min_duration_s, "regrid: min_duration_s", allow_zero=True)
    src = source
    s = _stamps(df, time_column, src)
    if time_column != "t" and "t" in df.columns:
        raise ValueError(f"{src}: column 't' exists besides time_column {time_column!r}; expected one time "
                         "column (drop or rename 't')")
    methods = _methods(df, time_column, hold, src)
    values = {name: _column(df, name, src, s) for name in methods}

    d = np.diff(s)
    median = float(np.median(d))
    if abs(median - P) > PERIOD_RTOL * P:
        raise ValueError(f"{src}: column {time_column!r}: median step {median:.4g} s between time stamps; "
                         f"expected about period_s = {P:g} s (within {PERIOD_RTOL:.0%}): regrid a log at "
                         f"its own period (period_s={median:.3g}?) and change it later with resample")
    cut = np.flatnonzero(d > gap)  # a gap lies between rows cut[j] and cut[j] + 1
    gaps = [{"row": int(i) + 2, "t_before_s": float(s[i]), "t_after_s": float(s[i + 1]),
             "length_s": float(d[i])} for i in cut]
    bounds = list(zip(np.r_[0, cut + 1], np.r_[cut, len(s) - 1], strict=True))

    pieces, kept, dropped = [], [], []
    for a, b in bounds:
        k0 = math.ceil(s[a] / P - STEP_RTOL)  # first and last grid instant k*P within [s_a, s_b]
        n = max(math.floor(s[b] / P + STEP_RTOL) - k0 + 1, 0)
        entry = {"rows": [int(a) + 1, int(b) + 1], "t_first_s": float(s[a]), "t_last_s": float(s[b]),
                 "t_offset_s": k0 * P, "samples": n, "duration_s": n * P}
        if n == 0 or n * P + STEP_RTOL * P < min_dur:  # STEP_RTOL: rounding of n * P
            dropped.append({**entry, "reason": f"{n} samples = {n * P:g} s < min_duration_s = {min_dur:g} s"})
            continue
        g = (k0 + np.arange(n)) * P
        seg = s[a:b + 1]
        out: dict[str, Any] = {}
        for name, how in methods.items():
            x = values[name][a:b + 1]
            if how == "linear":
                out[name] = _interp(seg, x, g)
            elif how == "hold":
                out[name] = x[np.maximum(np.searchsorted(seg, g + STEP_RTOL * P, side="right") - 1, 0)]
            else:
                out[name] = _collect_events(seg, x, k0 * P, P, n)
        piece = pd.DataFrame(out, columns=list(methods))
        piece.insert(list(df.columns).index(time_column), "t", np.arange(n) * P)
        pieces.append(piece)
        kept.append(entry)
    if not pieces:
        longest = max(e["duration_s"] for e in dropped)
        raise ValueError(f"{src}: no piece of at least min_duration_s = {min_dur:g} s: {len(bounds)} "
                         f"piece(s) between {len(gaps)} gap(s) longer than max_gap_s = {gap:g} s, the "
                         f"longest {longest:g} s; expected a longer log (or a smaller min_duration_s, a "
                         "larger max_gap_s)")
    inner = np.delete(d, cut)
    record = {"source": src, "period_s": P, "max_gap_s": gap, "min_duration_s": min_dur,
              "time_column": time_column, "time_origin": TIME_ORIGIN,
              "rows": len(s), "samples": sum(e["samples"] for e in kept), "steps": _step_stats(inner, P),
              "gaps": gaps, "pieces": kept, "dropped": dropped, "methods": dict(methods)}
    return Regridded(pieces=pieces, record=record)


def to_fractions(df: pd.DataFrame, columns: Sequence[str] = _ANALOG, scale: float = 100.0, *,
                 source: str = "<DataFrame>") -> pd.DataFrame:
    """Inputs logged in percent (or another full scale) as the fractions in [0, 1] of the schema.

    Parameters
    ----------
    df : pandas.DataFrame
        The log. Not modified.
    columns : sequence of str, default ("u_heat", "u_cool")
        Columns to convert; each must be present (a heater-only log: ``columns=("u_heat",)``).
    scale : float, default 100
        Full-scale value of the logged inputs (100 for percent); must exceed 1.
    source : str
        Name for messages (a file name).

    Returns
    -------
    pandas.DataFrame
        A copy with ``columns`` divided by ``scale``. NaN and inf stay as they are, for the validation
        (:func:`tcu_lib.data.validate_log`) to report with the cell as written.

    Raises
    ------
    ValueError
        ``scale`` not > 1, no or a missing column, a value outside ``[0, scale]`` (naming the column and
        row), or columns that look like fractions already (their largest value is in (0, 1]).

    Examples
    --------
    >>> to_fractions(pd.DataFrame({"t": [0.0, 1.0], "u_heat": [50.0, 100.0]}), ("u_heat",))["u_heat"].tolist()
    [0.5, 1.0]
    """
    scale = _positive(scale, "to_fractions: scale", unit="")
    if not scale > 1.0:
        raise ValueError(f"to_fractions: scale = {scale:g} must exceed 1 (the full-scale value of the "
                         "inputs, 100 for percent)")
    columns = [columns] if isinstance(columns, str) else list(columns)
    if not columns:
        raise ValueError("to_fractions: no columns given; expected input columns such as ('u_heat',)")
    t = pd.to_numeric(df["t"], errors="coerce").to_numpy(dtype=float) if "t" in df.columns else None
    out = df.copy()
    top = 0.0
    for name in columns:
        if name not in df.columns:
            raise ValueError(f"{source}: column {name!r} to convert is not in the log (columns: "
                             f"{', '.join(map(str, df.columns))}); expected the logged input columns")
        x = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)
        fin = np.isfinite(x)
        bad = np.flatnonzero(fin & ((x < 0.0) | (x > scale * (1.0 + 1e-9))))
        if bad.size:
            i = int(bad[0])
            stamp = f" (t = {t[i]:.15g} s)" if t is not None else ""
            raise ValueError(f"{source}: column {name!r}, data row {i + 1}{stamp}: value {x[i]:g}; expected "
                             f"an input in [0, {scale:g}] (percent of full scale {scale:g})")
        if fin.any():
            top = max(top, float(x[fin].max()))
        out[name] = x / scale
    if 0.0 < top <= 1.0:
        raise ValueError(f"{source}: column(s) {', '.join(columns)}: largest value {top:g} <= 1: the inputs "
                         f"look like fractions already; expected values in [0, {scale:g}] (do not convert)")
    return out


def load_real_log(path: str | Path, period_s: float = 1.0, *, max_gap_s: float | None = None,
                  min_duration_s: float = MODEL_PERIOD_S, input_scale: float | None = None,
                  absent_inputs: Sequence[str] = (), hold: Sequence[str] = (),
                  temperature_range: tuple[float, float] = (-30.0, 200.0)) -> Regridded:
    """Read a real unit's log (CSV, column ``t`` in seconds), convert, validate and regrid it.

    Order: parse as :func:`tcu_lib.data.load_log` does; divide the inputs by ``input_scale``
    (:func:`to_fractions`); add the ``absent_inputs`` as zeros; validate every value with
    ``validate_log(period_s=None)`` (errors name the file's rows); :func:`regrid`; validate each piece at
    ``period_s``.

    Parameters
    ----------
    path : str or Path
        The CSV file; relative to the repository root when relative.
    period_s, max_gap_s, min_duration_s, hold
        As in :func:`regrid`.
    input_scale : float, optional
        Full scale of the logged analog inputs: 100 for percent. ``None``: they are fractions already (a
        percent log is then refused with a hint to pass ``input_scale=100``).
    absent_inputs : sequence of str
        Analog inputs the unit does not have, added as zero (a heater-only unit: ``("u_cool",)``). A
        listed column present in the log is an error.
    temperature_range : (float, float)
        As in :func:`tcu_lib.data.validate_log`.

    Returns
    -------
    Regridded
        As :func:`regrid`, the record extended by ``file`` (``path``, ``sha256``), ``input_scale``,
        ``absent_inputs`` and ``temperature_range``.
    """
    df, raw, src = _parse_log(path)
    absent = [absent_inputs] if isinstance(absent_inputs, str) else list(absent_inputs)
    for name in absent:
        if name not in _ANALOG:
            raise ValueError(f"load_real_log: absent_inputs entry {name!r}; expected analog inputs of the "
                             f"schema ({', '.join(_ANALOG)})")
        if name in df.columns:
            raise ValueError(f"{src}: column {name!r} is in the log but listed in absent_inputs; expected "
                             "absent_inputs to name only inputs the log lacks")
    if input_scale is not None:
        df = to_fractions(df, [c for c in _ANALOG if c in df.columns], input_scale, source=src)
    for name in absent:
        df[name] = 0.0
        raw[name] = "0"
    typed = validate_log(df, source=src, period_s=None, temperature_range=temperature_range, raw=raw)
    out = regrid(typed, period_s, max_gap_s=max_gap_s, min_duration_s=min_duration_s, hold=hold,
                 source=src)
    for j, (piece, e) in enumerate(zip(out.pieces, out.record["pieces"], strict=True)):
        validate_log(piece, source=f"{src} piece {j} (t_offset_s = {e['t_offset_s']:.15g})",
                     period_s=out.record["period_s"], temperature_range=temperature_range)
    record = {**out.record, "file": file_records([path], "load_real_log")[0],
              "input_scale": None if input_scale is None else float(input_scale), "absent_inputs": absent,
              "temperature_range": [float(v) for v in temperature_range]}
    return Regridded(pieces=out.pieces, record=record)


# -------------------------------------------------------------------------------------------- helpers


def _positive(v: Any, name: str, allow_zero: bool = False, unit: str = " [s]") -> float:
    """``v`` as a finite float > 0 (>= 0 with ``allow_zero``), else ValueError naming ``name``."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        f = math.nan
    if isinstance(v, bool) or not math.isfinite(f) or f < 0 or (f == 0 and not allow_zero):
        raise ValueError(f"{name} = {v!r}; expected a finite number {'>=' if allow_zero else '>'} 0{unit}")
    return f


def _stamps(df: pd.DataFrame, name: str, src: str) -> np.ndarray:
    """The time column as float64: present, numeric, finite, strictly increasing, at least 2 rows."""
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"regrid: expected a pandas DataFrame (a log), got {type(df).__name__}")
    if name not in df.columns:
        raise ValueError(f"{src}: time column {name!r} is missing (columns: "
                         f"{', '.join(map(str, df.columns))}); expected time stamps in seconds (pass "
                         "time_column)")
    col = df[name]
    if pd.api.types.is_bool_dtype(col):
        raise ValueError(f"{src}: column {name!r} holds booleans; expected time stamps in seconds")
    s = pd.to_numeric(col, errors="coerce").to_numpy(dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(s))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{src}: column {name!r}, data row {i + 1}: time stamp {_cell(col.iloc[i])} is not "
                         "a finite number; expected finite time stamps in seconds")
    if len(s) < 2:
        raise ValueError(f"{src}: column {name!r}: {len(s)} data row(s); expected at least 2 time stamps "
                         "to regrid")
    bad = np.flatnonzero(np.diff(s) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(f"{src}: column {name!r}, data row {i + 1}: time stamp {s[i]:.15g} s is not after "
                         f"the previous one ({s[i - 1]:.15g} s at data row {i}); expected strictly "
                         "increasing time stamps (sort the log or drop repeated rows)")
    return s


def _methods(df: pd.DataFrame, time_column: str, hold: Sequence[str], src: str) -> dict[str, str]:
    """Column -> "linear", "hold" or "events", in column order (module docstring: the rules)."""
    hold = [hold] if isinstance(hold, str) else list(hold)
    for name in hold:
        if name not in df.columns or name == time_column:
            others = ", ".join(str(c) for c in df.columns if c != time_column)
            raise ValueError(f"{src}: hold names column {name!r}, which is not a (non-time) column of the "
                             f"log; expected some of {others}")
    methods = {}
    for name in df.columns:
        if name == time_column:
            continue
        col = _BY_NAME.get(name)
        s = df[name]
        if name == "event":
            methods[name] = "events"
        elif name in hold or (col is not None and (col.kind in ("analog", "digital", "text") or name == "r")):
            methods[name] = "hold"
        elif col is not None or (pd.api.types.is_numeric_dtype(s) and not pd.api.types.is_bool_dtype(s)):
            methods[name] = "linear"
        else:
            methods[name] = "hold"  # text and boolean extra columns
    return methods


def _column(df: pd.DataFrame, name: str, src: str, s: np.ndarray) -> np.ndarray:
    """Values of a column; schema numeric columns must be finite, extra ones may be NaN but not inf."""
    col = _BY_NAME.get(name)
    if col is None or col.kind == "text":
        x = df[name].to_numpy()
        if pd.api.types.is_numeric_dtype(df[name]) and not pd.api.types.is_bool_dtype(df[name]):
            i = np.flatnonzero(np.isinf(x.astype(np.float64)))
            if i.size:
                raise ValueError(f"{src}: column {name!r}, data row {i[0] + 1} (t = {s[i[0]]:.15g} s): value "
                                 f"{x[i[0]]}; expected a finite number or NaN (not recorded)")
        return x
    x = pd.to_numeric(df[name], errors="coerce").to_numpy()
    i = np.flatnonzero(~np.isfinite(x.astype(np.float64)))
    if i.size:
        raise ValueError(f"{src}: column {name!r}, data row {i[0] + 1} (t = {s[i[0]]:.15g} s): value "
                         f"{_cell(df[name].iloc[i[0]])}; expected a finite number (repair or drop the row)")
    return x


def _cell(v: Any) -> str:
    """A cell for a message: text quoted, numbers (also numpy scalars) as written, e.g. ``nan``."""
    return repr(v) if isinstance(v, str) else str(v)


def _interp(s: np.ndarray, x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Linear interpolation of samples (s, x) at g (within [s_0, s_-1] up to rounding; no extrapolation).

    Exactly ``x_i`` at a grid instant on a stamp (also next to a NaN); NaN between a NaN and its neighbour.
    """
    x = x.astype(np.float64)
    if len(s) == 1:
        return np.full(len(g), x[0])
    i = np.clip(np.searchsorted(s, g, side="right") - 1, 0, len(s) - 2)
    w = np.clip((g - s[i]) / (s[i + 1] - s[i]), 0.0, 1.0)
    xi, xj = x[i], x[i + 1]
    with np.errstate(invalid="ignore"):
        v = xi + w * (xj - xi)
    return np.where(w == 0.0, xi, np.where(w == 1.0, xj, v))


def _collect_events(s: np.ndarray, events: np.ndarray, t0: float, P: float, n: int) -> list[str]:
    """Each row's events into the grid row whose period [t0 + kP, t0 + (k+1)P) holds its stamp.

    Stamps before the first grid instant go to row 0, after the last to row n-1 (none is lost).
    """
    text = pd.Series(events, dtype=object).fillna("").astype(str).to_numpy()
    filled = np.flatnonzero(text != "")  # blank ones are dropped by _join_events
    k = np.clip(np.floor((s[filled] - t0) / P + STEP_RTOL).astype(np.int64), 0, n - 1)
    rows: dict[int, list[str]] = {}
    for kk, e in zip(k.tolist(), text[filled].tolist(), strict=True):
        rows.setdefault(kk, []).append(e)
    out = [""] * n
    for kk, r in rows.items():
        out[kk] = _join_events(r)
    return out


def _step_stats(d: np.ndarray, P: float) -> dict[str, Any]:
    """Statistics of the steps within pieces [s] (None where there are none)."""
    regular = d[d <= BRIDGED_PERIODS * P] - P
    long = d[d > BRIDGED_PERIODS * P]
    out: dict[str, Any] = {"count": int(d.size), "min_s": None, "max_s": None, "mean_s": None,
                           "median_s": None, "jitter_max_s": None, "jitter_std_s": None,
                           "bridged": int(long.size), "bridged_max_s": None}
    if d.size:
        out.update(min_s=float(d.min()), max_s=float(d.max()), mean_s=float(d.mean()),
                   median_s=float(np.median(d)))
    if regular.size:
        out.update(jitter_max_s=float(np.abs(regular).max()), jitter_std_s=float(regular.std()))
    if long.size:
        out["bridged_max_s"] = float(long.max())
    return out
