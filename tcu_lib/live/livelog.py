"""The live log: one row per tick in the study's log schema, so that a live run is an identification data set.

A row holds what :func:`tcu_lib.loop.simulate.run_closed_loop` logs for the same second (``t, r, T_feed,
T_return, u_heat, u_cool, ud_heat, ud_cool``, the estimator's and controller's ``info`` at controller ticks,
``fallback``, ``alarm``, ``event``; :mod:`tcu_lib.data.schema`) and what only a live run knows: ``age_s``
(the feed value's age on the unit's clock [s]), ``live_safe`` (1 while the runtime holds the safe state),
``unit_interlock`` and ``unit_mode`` (the unit's own state), and with the unit's own modulation
``out_heat``, ``out_cool`` (what its actuators did over the second before) instead of ``ud_heat``,
``ud_cool``. A unit publishes no hidden truths, so the plant's truth columns of an offline log are absent.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from ..data.logs import save_log
from .unit import Reading

#: The unit's read-back roles and their columns.
READ_BACK = (("heater_output", "out_heat"), ("valve_output", "out_cool"), ("interlock", "unit_interlock"),
             ("operating_mode", "unit_mode"))


def fill_row(row: dict[str, Any], t: int, reading: Reading, u: tuple[float, float], ud: tuple[int,
                                                                                              ...] | None,
             safe: bool, flags: int, events: list[str], alarm: bool) -> dict[str, Any]:
    """Complete ``row`` (which already holds ``r``, the tick's ``info`` and, with a monitor, ``alarm``) for
    run time ``t``: the reading, the acting input ``u``, the binary commands ``ud`` (None: the unit
    modulates), the runtime's safe state, the flags and the events; ``alarm``: keep an ``alarm`` column."""
    feed, ret = reading.values["feed"], reading.get("return")
    row.update({"t": float(t), "T_feed": feed.value, "u_heat": u[0], "u_cool": u[1]})
    if ret is not None:
        row["T_return"] = ret.value
    if ud is not None:
        row["ud_heat"], row["ud_cool"] = ud
    for role, col in READ_BACK:
        v = reading.get(role)
        if v is not None:
            row[col] = v.value
    row["age_s"] = feed.age_s
    row["live_safe"] = int(safe)
    row["fallback"] = int(flags)
    row["event"] = "; ".join(events)
    if alarm:
        row["alarm"] = row.pop("alarm", "")
    return row


def frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """The rows as a DataFrame, columns ordered as :func:`~tcu_lib.loop.simulate.run_closed_loop` orders
    them (schema front, the rest, then ``fallback``, ``alarm``, ``event``); without a column ``r`` when the
    run had no reference (NaN throughout: an open-loop experiment such as a PRBS)."""
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    if "r" in df.columns and bool(df["r"].isna().all()):  # an open-loop experiment (a PRBS): no reference
        df = df.drop(columns="r")
    front = [c for c in ("t", "r", "T_feed", "T_return", "u_heat", "u_cool", "ud_heat", "ud_cool")
             if c in df.columns]
    tail = [c for c in ("fallback", "alarm", "event") if c in df.columns]
    rest = [c for c in df.columns if c not in front and c not in tail]
    return df[front + rest + tail]


def save(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """Write the rows atomically in the study's schema (:func:`tcu_lib.data.logs.save_log`; uniform 1 s
    steps are checked when the run had no gap). A relative path is relative to the working folder."""
    df = frame(rows)
    if df.empty:
        raise ValueError(f"live log {path}: no row to write (no good reading was taken)")
    uniform = bool((df["t"].diff().dropna() == 1.0).all())
    # save_log passes period_s to validate_log, which takes None for "any increasing time stamps"
    return save_log(df, Path(path).resolve(), period_s=1.0 if uniform else None)  # type: ignore[arg-type]
