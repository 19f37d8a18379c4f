"""The column schema of a 1 s TCU log.

A *1 s log* is a CSV file with one header row and one data row per Delta t = 1 s (paper Section II). This is
the form in which a control engineer brings a real TCU log, and the form the closed-loop simulator writes.
A row at time ``t`` holds the measurement taken at ``t`` (before the input of ``[t, t+1)`` acts), the analog
input applied over ``[t, t+1)``, its digital form, and the reference. :data:`SCHEMA` lists the columns
(:func:`schema_table` renders it as Markdown for the README); :mod:`tcu_lib.data.logs` validates files
against it and :mod:`tcu_lib.data.resampling` turns them into 6 s identification data.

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
"""

from __future__ import annotations

from dataclasses import dataclass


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
