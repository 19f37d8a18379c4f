"""TCU logs: the column schema, validated loading and saving, and resampling to identification data.

A *1 s log* is a CSV file with one header row and one data row per Delta t = 1 s (paper Section II). This is
the form in which a control engineer brings a real TCU log, and the form the closed-loop simulator writes.
A row at time ``t`` holds the measurement taken at ``t`` (before the input of ``[t, t+1)`` acts), the analog
input applied over ``[t, t+1)``, its digital form, and the reference.

======== ======== ======== ========================================================================
column   unit     required meaning
======== ======== ======== ========================================================================
t        s        yes      time stamp; uniform steps of the log period (1 s), strictly increasing
T_feed   degC     yes      measured feed temperature y = T^feed, taken at t
u_heat   \\-       yes      analog heating input in [0, 1] applied over [t, t + 1 s) (fraction of full power)
u_cool   \\-       yes      analog cooling input in [0, 1] applied over [t, t + 1 s) (fraction of valve time)
r        degC     no       reference temperature at t
T_return degC     no       measured return temperature, taken at t
ud_heat  \\-       no       digital heater command in {0, 1} over [t, t + 1 s) (delta modulation, eq. 1)
ud_cool  \\-       no       digital cooling-valve command in {0, 1} over [t, t + 1 s) (eq. 1)
event    text     no       free text, e.g. ``pi:saturated``; may be empty
======== ======== ======== ========================================================================

Any other column is kept as it is (for example the simulator's hidden truths ``T_cw``, ``q_cw``,
``T_feed_true``): numeric if every non-empty cell is a number, otherwise text. :data:`SCHEMA` holds the
same table for programs (``schema_table()`` renders it as Markdown for a README).

Validation (:func:`load_log`, :func:`validate_log`, and :func:`save_log` before writing) raises a
``ValueError`` that names the file, the column, the row (1-based data row, and the time stamp when it is
known) of the first problem, and what was expected. It checks:

* the file exists and parses as comma-separated UTF-8 text with unique column names;
* the required columns are present;
* every numeric schema column holds finite numbers only (no empty cell, NaN or inf). Extra numeric columns
  may hold NaN (an empty cell: "not recorded at this step", e.g. MPC diagnostics the closed-loop simulator
  logs only at controller ticks) but not inf;
* ``t`` is strictly increasing in uniform steps of ``period_s`` (tolerance ``1e-6 * period_s``, far
  below any missing or duplicated sample and above the decimal rounding of a time stamp in a CSV);
* units, by plausible ranges: temperature columns (``T_feed``, ``T_return``, ``r``) within
  ``temperature_range`` = (-30, 200) degC by default. The upper bound 200 degC covers water units
  (pressurised up to about 180 degC, background.md Section 1.2); it is chosen so that **every** Kelvin log of
  a liquid (>= 243 K) is caught. With a wider range (pass ``temperature_range=(-30, 400)`` for a hot-oil
  unit) a Kelvin log of water at 20-100 degC (293-373 K) would pass unnoticed. A Fahrenheit log is caught
  only if some value exceeds the upper bound (above 200 degF = 93 degC with the default): a range check
  cannot tell 50-180 degF from 50-180 degC, so check the unit yourself;
* analog inputs ``u_heat``, ``u_cool`` within [0, 1] (so percent logs are caught), digital inputs
  ``ud_heat``, ``ud_cool`` exactly 0 or 1.

Extra numeric columns have no known unit and get no range check. A run's identity is the
SHA-256 of its log file: use :func:`tcu_lib.io.sha256_file`.
"""

from __future__ import annotations

import csv
import difflib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from tcu_lib.io import write_csv
from tcu_lib.paths import resolve

__all__ = [
    "Column",
    "SCHEMA",
    "REQUIRED",
    "schema_table",
    "load_log",
    "validate_log",
    "save_log",
    "resample",
]


@dataclass(frozen=True)
class Column:
    """One column of the 1 s log schema.

    Attributes
    ----------
    name : str
        Column header.
    unit : str
        ``"s"``, ``"degC"``, ``"-"`` (dimensionless) or ``"text"``.
    kind : str
        ``"time"``, ``"temperature"``, ``"analog"``, ``"digital"`` or ``"text"``; selects the checks of
        :func:`validate_log` and the rule of :func:`resample`.
    required : bool
        Whether a log must have the column.
    meaning : str
        One-line description.
    """

    name: str
    unit: str
    kind: str
    required: bool
    meaning: str


#: The schema of a 1 s log, in the column order :func:`save_log` writes (extra columns follow, sorted).
SCHEMA: tuple[Column, ...] = (
    Column("t", "s", "time", True, "time stamp; uniform steps of the log period (1 s), strictly increasing"),
    Column("r", "degC", "temperature", False, "reference temperature at t"),
    Column("T_feed", "degC", "temperature", True, "measured feed temperature y = T^feed, taken at t"),
    Column("T_return", "degC", "temperature", False, "measured return temperature, taken at t"),
    Column("u_heat", "-", "analog", True, "analog heating input in [0, 1] applied over [t, t + 1 s)"),
    Column("u_cool", "-", "analog", True, "analog cooling input in [0, 1] applied over [t, t + 1 s)"),
    Column("ud_heat", "-", "digital", False, "digital heater command in {0, 1} over [t, t + 1 s) (eq. 1)"),
    Column("ud_cool", "-", "digital", False, "digital cooling-valve command in {0, 1} over [t, t + 1 s)"),
    Column("event", "text", "text", False, "free text, e.g. 'pi:saturated'; may be empty"),
)

#: Names of the required columns.
REQUIRED: tuple[str, ...] = tuple(c.name for c in SCHEMA if c.required)

_BY_NAME = {c.name: c for c in SCHEMA}
_MEAN_KINDS = ("analog", "digital")  # resampled by the window mean; every other numeric column by decimation
_ABS_ZERO_DEGC = -273.15  # 0 K in degC


def schema_table() -> str:
    """Return :data:`SCHEMA` as a Markdown table (column, unit, required, meaning) for a README."""
    lines = ["| column | unit | required | meaning |", "|---|---|---|---|"]
    for c in SCHEMA:
        lines.append(f"| `{c.name}` | {c.unit} | {'yes' if c.required else 'no'} | {c.meaning} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------- loading


def load_log(
    path: str | Path,
    period_s: float = 1.0,
    temperature_range: tuple[float, float] = (-30.0, 200.0),
) -> pd.DataFrame:
    """Read and validate a 1 s TCU log (CSV).

    Parameters
    ----------
    path : str or Path
        The CSV file (comma-separated, UTF-8, one header row). A relative path is relative to the
        repository root (:func:`tcu_lib.paths.resolve`), not to the working directory.
    period_s : float, default 1.0
        Expected time step between rows [s].
    temperature_range : (float, float), default (-30, 200)
        Plausible range of the temperature columns [degC] (module docstring: why 200).

    Returns
    -------
    pandas.DataFrame
        Columns in schema order, then extra columns sorted by name. ``t``, temperatures and analog inputs
        are float64, digital inputs int64, ``event`` str ("" where empty), extra columns numeric or str.

    Raises
    ------
    ValueError
        On the first problem found, naming the file, column and row and what was expected (module
        docstring lists the checks). A missing file is also a ``ValueError`` so that one ``except`` covers
        every way a log can be unusable.
    """
    path = resolve(path)
    src = str(path)
    if not path.is_file():
        what = "is a folder, not a file" if path.exists() else "does not exist"
        raise ValueError(f"{src}: log file {what}; expected a CSV file with columns {', '.join(REQUIRED)}")

    raw = _read_cells(path, src)

    df = pd.DataFrame(index=raw.index)
    for name in raw.columns:
        s = raw[name]
        col = _BY_NAME.get(name)
        if col is not None and col.kind != "text":
            # schema numeric column: unparsable and empty cells become NaN and are reported by validate_log
            df[name] = pd.to_numeric(s.str.strip(), errors="coerce")
        elif col is None and _is_numeric_text(s):
            df[name] = pd.to_numeric(s.str.strip(), errors="coerce")
        else:
            df[name] = s
    return validate_log(df, source=src, period_s=period_s, temperature_range=temperature_range, raw=raw)


def _is_numeric_text(s: pd.Series) -> bool:
    """True if every non-empty cell of a text column parses as a number (and at least one is non-empty)."""
    filled = s[s.str.strip() != ""]
    return len(filled) > 0 and bool(pd.to_numeric(filled.str.strip(), errors="coerce").notna().all())


def _read_cells(path: Path, src: str) -> pd.DataFrame:
    """Every cell of the CSV as text ("" when empty), checking UTF-8, field counts and unique names.

    The standard-library ``csv`` reader is used instead of ``pandas.read_csv`` because pandas silently
    re-labels the columns when every data row has one field more than the header (it takes the first
    column as the index); here any row whose field count differs from the header's is an error.
    """
    try:
        # utf-8-sig: also reads the byte-order mark that spreadsheet programs put before the header
        with open(path, encoding="utf-8-sig", newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or not any(h.strip() for h in header):
                raise ValueError(
                    f"{src}: the file is empty or starts with a blank line; expected a header row with "
                    f"{', '.join(REQUIRED)}"
                )
            rows: list[list[str]] = []
            blank_line = None  # file line of a blank line; an error only if data follows it
            for fields in reader:
                if not fields or (len(fields) == 1 and fields[0].strip() == ""):
                    blank_line = blank_line or reader.line_num
                    continue
                if blank_line is not None:
                    raise ValueError(
                        f"{src}: blank file line {blank_line} before data row {len(rows) + 1}, all columns; "
                        "expected one data row per line"
                    )
                if len(fields) != len(header):
                    raise ValueError(
                        f"{src}: data row {len(rows) + 1} (file line {reader.line_num}), all columns: "
                        f"{len(fields)} fields; expected {len(header)} fields as in the header row"
                    )
                rows.append(fields)
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{src}: not UTF-8 text ({exc.reason}), cannot parse any column or row; "
            "expected a comma-separated text file"
        ) from None
    except csv.Error as exc:
        raise ValueError(f"{src}: cannot parse as CSV: {exc}; expected comma-separated values") from None
    names = [h.strip() for h in header]
    _check_unique(names, src)
    return pd.DataFrame(rows, columns=names, dtype=str) if rows else pd.DataFrame(columns=names, dtype=str)


# ------------------------------------------------------------------------------------------- validation


def validate_log(
    df: pd.DataFrame,
    source: str = "<DataFrame>",
    period_s: float = 1.0,
    temperature_range: tuple[float, float] = (-30.0, 200.0),
    raw: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """Check a 1 s log held in memory and return it typed and in schema column order.

    Parameters
    ----------
    df : pandas.DataFrame
        The log (columns as in the module docstring). Not modified.
    source : str
        Name used in error messages (the file name when called by :func:`load_log`).
    period_s : float, default 1.0
        Expected time step [s].
    temperature_range : (float, float), default (-30, 200)
        Plausible range of the temperature columns [degC].
    raw : pandas.DataFrame, optional
        The cells as read from the file, to quote a bad cell as it was written.

    Returns
    -------
    pandas.DataFrame
        As :func:`load_log` returns it.

    Raises
    ------
    ValueError
        On the first problem, naming ``source``, the column and the row.
    """
    period_s = float(period_s)
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"validate_log: period_s must be a finite period > 0 s, got {period_s!r}")
    lo, hi = (float(v) for v in temperature_range)
    if not (math.isfinite(lo) and math.isfinite(hi) and _ABS_ZERO_DEGC < lo < hi):
        raise ValueError(
            f"validate_log: temperature_range must be finite (lo, hi) degC with -273.15 < lo < hi, "
            f"got {temperature_range!r}"
        )
    src = source
    columns = [str(c) for c in df.columns]
    _check_unique(columns, src)

    for name in REQUIRED:
        if name not in columns:
            raise ValueError(
                f"{src}: column {name!r} is missing from the header row; {_header_hint(name, columns)}"
            )
    if len(df) == 0:
        raise ValueError(f"{src}: column 't': no data rows after the header row; expected at least one row")

    out = pd.DataFrame(index=pd.RangeIndex(len(df)))

    # --- time stamps first: the other messages quote them
    t = _finite_column(df, "t", src, raw, t=None)
    d = np.diff(t)
    bad = np.flatnonzero(~(np.abs(d - period_s) <= 1e-6 * period_s))
    if bad.size:
        i = int(bad[0]) + 1  # 0-based index of the offending row
        if d[i - 1] <= 0:
            raise ValueError(
                f"{src}: column 't', data row {i + 1}: time stamp {t[i]:g} s is not after the previous one "
                f"({t[i - 1]:g} s at data row {i}); expected strictly increasing time stamps"
            )
        raise ValueError(
            f"{src}: column 't', data row {i + 1}: step of {d[i - 1]:g} s from the previous time stamp "
            f"({t[i - 1]:g} s -> {t[i]:g} s); expected uniform steps of period_s = {period_s:g} s "
            "(a missing or repeated sample?)"
        )
    out["t"] = t

    # --- schema columns, in schema order
    for col in SCHEMA[1:]:
        if col.name not in columns:
            continue
        if col.kind == "text":
            out[col.name] = df[col.name].fillna("").astype(str)
            continue
        x = _finite_column(df, col.name, src, raw, t=t)
        if col.kind == "temperature":
            _check_temperature(x, col.name, src, t, lo, hi)
        elif col.kind == "analog":
            _check_analog(x, col.name, src, t)
        elif col.kind == "digital":
            i = _first(~((x == 0.0) | (x == 1.0)))
            if i is not None:
                raise ValueError(
                    f"{src}: column {col.name!r}, {_row(i, t)}: value {x[i]:g}; expected a digital input, "
                    "exactly 0 or 1"
                )
            x = x.astype(np.int64)
        out[col.name] = x

    # --- extra columns, sorted by name: numeric ones must be finite, text is kept
    for name in sorted(c for c in columns if c not in _BY_NAME):
        s = df[name]
        if pd.api.types.is_numeric_dtype(s) and not pd.api.types.is_bool_dtype(s):
            _finite_column(df, name, src, raw, t=t, allow_nan=True)
            out[name] = s.to_numpy()
        elif pd.api.types.is_bool_dtype(s):
            out[name] = s.to_numpy()
        else:
            out[name] = s.fillna("").astype(str).to_numpy()
    return out


def _finite_column(df, name, src, raw, t, allow_nan: bool = False) -> np.ndarray:
    """Column ``name`` as float64; raise naming the first cell that is empty, not a number, or not finite.

    With ``allow_nan`` (extra columns) only infinite values are errors.
    """
    x = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64)
    i = _first(np.isinf(x) if allow_nan else ~np.isfinite(x))
    if i is not None:
        cell = str(raw[name].iloc[i]).strip() if raw is not None else repr(df[name].iloc[i])
        if cell == "":
            what = "empty cell"
        elif np.isnan(x[i]) and cell.lower() not in ("nan", "na", "null", "none", "<na>"):
            what = f"{cell!r} is not a number"
        else:
            what = f"non-finite value {cell!r}"
        raise ValueError(f"{src}: column {name!r}, {_row(i, t)}: {what}; expected a finite number")
    return x


def _check_temperature(x, name, src, t, lo, hi) -> None:
    """Raise if a temperature leaves [lo, hi] degC; say whether the column looks like Kelvin or Fahrenheit."""
    i = _first((x < lo) | (x > hi))
    if i is None:
        return
    hints = []
    med = float(np.median(x))
    # A unit hint only when the bulk of the column is out of range (median outside) and the converted column
    # fits the range; a single out-of-range value in a Celsius log is an outlier, not a unit problem.
    if not lo <= med <= hi:
        as_c = x + _ABS_ZERO_DEGC  # if the column were Kelvin: T[degC] = T[K] - 273.15
        if lo <= as_c.min() and as_c.max() <= hi:
            hints.append(f"in Kelvin? T - 273.15 gives {as_c.min():.4g}..{as_c.max():.4g} degC")
        as_c = (x - 32.0) / 1.8  # if the column were Fahrenheit: T[degC] = (T[degF] - 32) / 1.8
        if lo <= as_c.min() and as_c.max() <= hi:
            hints.append(f"in Fahrenheit? (T - 32)/1.8 gives {as_c.min():.4g}..{as_c.max():.4g} degC")
    if hints:
        hint = "; the column looks like it is " + " or ".join(hints)
    elif lo <= med <= hi:
        hint = (
            "; most of the column is in range: a sensor fault? "
            "If the value is real, pass a wider temperature_range"
        )
    else:
        hint = "; if the values are real, pass a wider temperature_range"
    raise ValueError(
        f"{src}: column {name!r}, {_row(i, t)}: temperature {x[i]:g} is outside the plausible range "
        f"[{lo:g}, {hi:g}] degC; expected degrees Celsius{hint}"
    )


def _check_analog(x, name, src, t) -> None:
    """Raise if an analog input leaves [0, 1], saying so when the column looks like percent."""
    # 1e-9: tolerates the last-digit rounding of a value such as 1 - 1e-17 written by another tool,
    # while any real out-of-range input (a percent value, a negative duty) is far larger.
    i = _first((x < -1e-9) | (x > 1.0 + 1e-9))
    if i is None:
        return
    pct = ""
    if x.min() >= 0.0 and x.max() <= 100.0:
        pct = f"; the column looks like percent (max {x.max():g}): divide by 100"
    raise ValueError(
        f"{src}: column {name!r}, {_row(i, t)}: value {x[i]:g}; expected an analog input in [0, 1]{pct}"
    )


def _check_unique(names: list[str], src: str) -> None:
    """Raise naming the first column name that appears twice."""
    dup = next((n for i, n in enumerate(names) if n in names[:i]), None)
    if dup is not None:
        raise ValueError(f"{src}: column {dup!r} appears twice in the header row; expected unique names")


def _first(mask: np.ndarray) -> int | None:
    """Index of the first True of ``mask``, or None."""
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _row(i: int, t: np.ndarray | None) -> str:
    """'data row N (t = T s)' for 0-based index ``i`` (N is 1-based: the first row after the header)."""
    return f"data row {i + 1}" + (f" (t = {t[i]:g} s)" if t is not None else "")


def _header_hint(name: str, columns: list[str]) -> str:
    """What was expected in the header, with a guess at the cause."""
    hint = f"expected the required columns {', '.join(REQUIRED)} (found: {', '.join(columns) or 'none'})"
    close = difflib.get_close_matches(name, columns, n=1, cutoff=0.75)
    if close:
        hint += f"; did you mean {close[0]!r}? (names are case-sensitive)"
    if len(columns) == 1 and (";" in columns[0] or "\t" in columns[0]):
        hint += "; the header looks ';'- or tab-separated, expected commas"
    return hint


# ---------------------------------------------------------------------------------------------- saving


def save_log(
    df: pd.DataFrame,
    path: str | Path,
    period_s: float = 1.0,
    temperature_range: tuple[float, float] = (-30.0, 200.0),
) -> Path:
    """Validate a 1 s log and write it as CSV, atomically and byte-reproducibly.

    The columns are written in schema order, then extra columns sorted by name. Floats are written in the
    shortest decimal form that reads back to the same float64 (numpy's round-trip repr), so
    ``load_log(save_log(df, p))`` returns exactly the values of ``df`` and the same DataFrame always gives
    the same bytes. Writing goes through :func:`tcu_lib.io.write_csv` (temporary file, then rename).

    Parameters
    ----------
    df : pandas.DataFrame
        The log. It must pass :func:`validate_log` (so nothing is written that :func:`load_log` rejects).
    path : str or Path
        Destination; its folder is created if needed. A relative path is relative to the repository root.
    period_s, temperature_range
        As in :func:`validate_log`.

    Returns
    -------
    Path
        ``path``.
    """
    path = resolve(path)
    typed = validate_log(df, source=f"save_log({path})", period_s=period_s,
                         temperature_range=temperature_range)
    # float_format=None: pandas writes numpy's shortest round-trip repr (deterministic, exact on reading)
    return write_csv(path, typed, float_format=None)


# ------------------------------------------------------------------------------------------- resampling


def resample(df: pd.DataFrame, period_s: float = 6.0, log_period_s: float = 1.0) -> pd.DataFrame:
    r"""Resample a 1 s log to identification data, one row per window :math:`[t_k, t_k + \tau)`.

    Row :math:`k` of the result is the pair :math:`(y_k, u_k)` of the sampled model

    .. math::

        x_{k+1} = f(x_k, u_k), \qquad y_k = g(x_k),

    with :math:`t_k = t_0 + k\tau` (windows aligned to the first time stamp) and :math:`\tau` = ``period_s``
    (the paper's :math:`\tau_t = 6` s, Section III-A):

    * ``t``, ``T_feed``, ``T_return``, ``r`` and every other numeric or text column: the value **at**
      :math:`t_k` (decimation). :math:`y_k` is the measurement the controller sees when it computes
      :math:`u_k`, before :math:`u_k` acts.
    * ``u_heat``, ``u_cool``, ``ud_heat``, ``ud_cool``: the **mean** over the window,
      :math:`u_k = \frac{1}{n}\sum_{j=0}^{n-1} u(t_k + j\,\Delta t)`. For an MPC that holds its input for
      the window this is the held value. Averaging the analog input matches the plant: the delta modulator
      (eq. 1) makes the digital window mean equal to the analog one up to its bounded accumulated error
      (at most :math:`1/n` with :math:`n = \tau/\Delta t`).
    * ``event``: the distinct non-empty events of the window, in order of first occurrence, joined by
      ``";"`` (events that already hold ``";"`` are split first, so nothing is repeated).

    An incomplete last window is dropped.

    Parameters
    ----------
    df : pandas.DataFrame
        1 s log with at least the columns ``t``, ``T_feed``, ``u_heat``, ``u_cool`` (e.g. from
        :func:`load_log` or the closed-loop simulator), uniformly sampled with ``log_period_s``.
    period_s : float, default 6.0
        Window length [s]; a positive integer multiple of ``log_period_s``.
    log_period_s : float, default 1.0
        Time step of ``df`` [s].

    Returns
    -------
    pandas.DataFrame
        One row per complete window, the columns of ``df`` in the same order, index ``0..K-1``.

    Raises
    ------
    ValueError
        If ``period_s`` is not a positive integer multiple of ``log_period_s``, a required column is
        missing, the time stamps are not uniform, or the log is shorter than one window.
    """
    period_s, log_period_s = float(period_s), float(log_period_s)
    if not (math.isfinite(log_period_s) and log_period_s > 0):
        raise ValueError(f"resample: log_period_s must be a finite period > 0 s, got {log_period_s!r}")
    ratio = period_s / log_period_s
    n = round(ratio) if math.isfinite(ratio) else 0
    # 1e-9: absorbs binary rounding of the division (e.g. 0.6 / 0.1), far from any non-integer ratio
    if not (n >= 1 and abs(ratio - n) <= 1e-9 * max(1.0, ratio)):
        raise ValueError(
            f"resample: period_s = {period_s!r} s must be a positive integer multiple of the log period "
            f"log_period_s = {log_period_s!r} s"
        )
    for name in REQUIRED:
        if name not in df.columns:
            raise ValueError(f"resample: column {name!r} missing; expected at least {', '.join(REQUIRED)}")
    t = df["t"].to_numpy(dtype=np.float64)
    d = np.diff(t)
    bad = np.flatnonzero(~(np.abs(d - log_period_s) <= 1e-6 * log_period_s))
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(
            f"resample: column 't', data row {i + 1} (t = {t[i]:g} s): step of {d[i - 1]:g} s; expected "
            f"uniform steps of log_period_s = {log_period_s:g} s"
        )
    K = len(df) // n
    if K == 0:
        raise ValueError(
            f"resample: the log has {len(df)} rows, shorter than one window of {n} rows "
            f"(period_s = {period_s:g} s)"
        )

    out = {}
    for name in df.columns:
        values = df[name].to_numpy()[: K * n]
        col = _BY_NAME.get(name)
        if col is not None and col.kind in _MEAN_KINDS:
            # u_k = (1/n) sum_j u(t_k + j dt): rows k*n .. k*n+n-1 form window k.
            # Computed as w_0 + mean(w - w_0): the same value up to rounding, but a window that holds one
            # value (an MPC input held for the window) gives back exactly that value, bit for bit.
            w = values.astype(np.float64).reshape(K, n)
            out[name] = w[:, 0] + (w - w[:, :1]).mean(axis=1)
        elif col is not None and col.kind == "text":
            out[name] = [_join_events(values[k * n : (k + 1) * n]) for k in range(K)]
        else:
            # decimation: the value at t_k
            out[name] = values[::n]
    return pd.DataFrame(out, columns=df.columns)


def _join_events(events) -> str:
    """Distinct non-empty events of a window, in order of first occurrence, joined by ';'."""
    seen: list[str] = []
    for e in events:
        if e is None or (isinstance(e, float) and math.isnan(e)):
            continue
        for part in str(e).split(";"):
            part = part.strip()
            if part and part not in seen:
                seen.append(part)
    return ";".join(seen)
