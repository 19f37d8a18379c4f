"""Validated loading and saving of 1 s TCU logs (the schema is :mod:`tcu_lib.data.schema`).

A *1 s log* is a CSV file with one header row and one data row per Delta t = 1 s (paper Section II): the
form in which a control engineer brings a real TCU log, and the form the closed-loop simulator writes. Its
columns are those of :mod:`tcu_lib.data.schema`. A log at another uniform period (0.5 s, 2 s, ...) is read
with ``period_s``; ``period_s=None`` accepts any strictly increasing time stamps (a jittered log of a real
unit, to be put on a uniform grid by :mod:`tcu_lib.data.regrid`).

Validation (:func:`load_log`, :func:`validate_log`, and :func:`save_log` before writing) raises a
``ValueError`` that names the file, the column, the row (1-based data row, and the time stamp when it is
known) of the first problem, and what was expected. It checks:

* the file exists and parses as comma-separated UTF-8 text with unique column names;
* the required columns are present;
* every numeric schema column holds finite numbers only (no empty cell, NaN or inf). Extra numeric columns
  may hold NaN (an empty cell: "not recorded at this step", e.g. MPC diagnostics the closed-loop simulator
  logs only at controller ticks) but not inf;
* ``t`` is strictly increasing in uniform steps of ``period_s`` (tolerance ``1e-6 * period_s``, far
  below any missing or duplicated sample and above the decimal rounding of a time stamp in a CSV); with
  ``period_s=None`` only strictly increasing;
* units, by plausible ranges: temperature columns (``T_feed``, ``T_return``, ``r``) within
  ``temperature_range`` = (-30, 200) degC by default. The upper bound 200 degC covers water units (pressurised
  up to about 180 degC, ``docs/plant.md`` section 4); it is chosen so that **every** Kelvin log of a liquid
  (>= 243 K) is caught. With a wider range (pass ``temperature_range=(-30, 400)`` for a hot-oil unit) a Kelvin
  log of water at 20-100 degC (293-373 K) would pass unnoticed. A Fahrenheit log is caught only if some value
  exceeds the upper bound (above 200 degF = 93 degC with the default): a range check cannot tell 50-180 degF
  from 50-180 degC, so check the unit yourself;
* analog inputs ``u_heat``, ``u_cool`` within [0, 1] (so percent logs are caught, with a hint to convert
  them by :func:`tcu_lib.data.regrid.to_fractions` or ``input_scale`` of
  :func:`tcu_lib.data.regrid.load_real_log`), digital inputs ``ud_heat``, ``ud_cool`` exactly 0 or 1.

Extra numeric columns have no known unit and get no range check. A run's identity is the
SHA-256 of its log file: use :func:`tcu_lib.io.sha256_file`.
"""

from __future__ import annotations

import csv
import difflib
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..checks import uniform_steps
from ..io import write_csv
from ..paths import resolve
from .schema import _ABS_ZERO_DEGC, _BY_NAME, REQUIRED, SCHEMA

#: The analog inputs of the schema (fractions in [0, 1]).
_ANALOG = tuple(c.name for c in SCHEMA if c.kind == "analog")

# ---------------------------------------------------------------------------------------------- loading


def load_log(
    path: str | Path,
    period_s: float | None = 1.0,
    temperature_range: tuple[float, float] = (-30.0, 200.0),
) -> pd.DataFrame:
    """Read and validate a 1 s TCU log (CSV), or a log at another period.

    Parameters
    ----------
    path : str or Path
        The CSV file (comma-separated, UTF-8, one header row). A relative path is relative to the
        repository root (:func:`tcu_lib.paths.resolve`), not to the working directory.
    period_s : float or None, default 1.0
        Expected time step between rows [s]; ``None``: any strictly increasing time stamps.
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
    df, raw, src = _parse_log(path)
    return validate_log(df, source=src, period_s=period_s, temperature_range=temperature_range, raw=raw)


def _parse_log(path: str | Path) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """Read a log CSV without checking its values: (typed columns, cells as text, file name).

    Schema numeric columns are numbers (NaN where a cell is empty or not a number), extra columns numeric
    when every non-empty cell is a number, else text. :func:`validate_log` checks the rest.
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
    return df, raw, src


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
    period_s: float | None = 1.0,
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
    period_s : float or None, default 1.0
        Expected time step [s]; ``None``: any strictly increasing time stamps (a log before regridding).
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
    if period_s is not None:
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
            absent = "" if name not in _ANALOG else (
                f"; a unit without this actuator (a heater-only unit has no cooling valve): load the log "
                f"with tcu_lib.data.load_real_log(..., absent_inputs=({name!r},))")
            raise ValueError(
                f"{src}: column {name!r} is missing from the header row; {_header_hint(name, columns)}"
                + absent
            )
    if len(df) == 0:
        raise ValueError(f"{src}: column 't': no data rows after the header row; expected at least one row")

    out = pd.DataFrame(index=pd.RangeIndex(len(df)))

    # --- time stamps first: the other messages quote them
    t = _finite_column(df, "t", src, raw, t=None)
    if period_s is None:
        i = _first(np.diff(t) <= 0)
        if i is not None:
            raise ValueError(f"{src}: column 't', data row {i + 2}: time stamp {t[i + 1]:.15g} s is not "
                             f"after the previous one ({t[i]:.15g} s at data row {i + 1}); expected "
                             "strictly increasing time stamps (a repeated or out-of-order row?)")
    else:
        uniform_steps(t, period_s, src, row=lambda i: f"data row {i + 1}",
                      hint=" (a missing or repeated sample?)")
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
        pct = (f"; the column looks like percent (max {x.max():g}): divide by 100 (input_scale=100 of "
               "tcu_lib.data.load_real_log, or tcu_lib.data.to_fractions)")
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
    # .15g: the full stamp of a log with absolute (e.g. Unix) time, and still "t = 4 s" for a stamp of 4
    return f"data row {i + 1}" + (f" (t = {t[i]:.15g} s)" if t is not None else "")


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
