"""Argument checks shared by the whole library: each raises a ``ValueError`` that names what it checked.

One rule, one function: a finite number, a non-negative or positive number, an integer with a lower bound,
an analog input pair in :math:`[0, 1]^2`, and time stamps in uniform steps. Messages start with the name
the caller passes (``"MPC: lam"``, ``"experiment 0"``), so the user sees which parameter, file, column or
row was wrong and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

#: Relative tolerance of a time step against its period: far below any missing or repeated sample and
#: above the decimal rounding of a time stamp written to a CSV file.
STEP_RTOL = 1e-6


S = TypeVar("S")


def is_real(v: Any) -> bool:
    """True for a real number: Python or numpy int or float, not a bool."""
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)


def finite(v: Any, name: str) -> float:
    """``v`` as a float; ``ValueError`` naming ``name`` unless it is a finite real number (not a bool)."""
    if isinstance(v, bool | np.bool_):
        raise ValueError(f"{name}: expected a finite number, got {v!r}")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a finite number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{name}: expected a finite number, got {v!r}")
    return f


def positive(v: Any, name: str, allow_zero: bool = False) -> float:
    """``v`` as a float > 0 (``>= 0`` with ``allow_zero``); ``ValueError`` naming ``name`` otherwise."""
    f = finite(v, name)
    if f < 0 or (f == 0 and not allow_zero):
        raise ValueError(f"{name}: expected a number {'>=' if allow_zero else '>'} 0, got {v!r}")
    return f


def integer(v: Any, name: str, minimum: int = 0) -> int:
    """``v`` as an int >= ``minimum``; bools and floats are refused (``ValueError`` naming ``name``)."""
    if isinstance(v, bool | np.bool_) or not isinstance(v, int | np.integer) or v < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {v!r}")
    return int(v)


def input_pair(u: Any, name: str) -> np.ndarray:
    """``(u_heat, u_cool)`` as a float array of shape (2,) in :math:`[0, 1]^2`, else ``ValueError``."""
    try:
        arr = np.asarray(u, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = np.full(3, np.nan)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr > 1):
        raise ValueError(f"{name}: expected (u_heat, u_cool) in [0, 1]^2, got {u!r}")
    return arr


def _row(i: int) -> str:
    return f"row {i}"


def uniform_steps(t: np.ndarray, period_s: float, where: str, row: Callable[[int], str] = _row,
                  hint: str = "") -> None:
    """Raise ``ValueError`` unless the time stamps ``t`` increase in steps of ``period_s``.

    Tolerance :data:`STEP_RTOL` times the period. The message names ``where``, the column ``t``, the row
    (``row(i)`` for the 0-based index ``i``; e.g. ``"data row 3"`` for a file) and the step found;
    ``hint`` is appended (what to do about it).

    Examples
    --------
    >>> uniform_steps(np.array([0.0, 6.0, 12.0]), 6.0, "experiment 0")
    >>> uniform_steps(np.array([0.0, 6.0, 18.0]), 6.0, "experiment 0")
    Traceback (most recent call last):
    ...
    ValueError: experiment 0: column 't', row 2: step of 12 s from the previous time stamp (6 s -> 18 s); \
expected uniform steps of 6 s
    """
    d = np.diff(np.asarray(t, dtype=float))
    bad = np.flatnonzero(~(np.abs(d - period_s) <= STEP_RTOL * period_s))
    if not bad.size:
        return
    i = int(bad[0]) + 1  # the row whose step from the previous one is wrong
    if d[i - 1] <= 0:
        raise ValueError(f"{where}: column 't', {row(i)}: time stamp {t[i]:g} s is not after the previous "
                         f"one ({t[i - 1]:g} s at {row(i - 1)}); expected strictly increasing time "
                         f"stamps{hint}")
    raise ValueError(f"{where}: column 't', {row(i)}: step of {d[i - 1]:g} s from the previous time stamp "
                     f"({t[i - 1]:g} s -> {t[i]:g} s); expected uniform steps of {period_s:g} s{hint}")


def settings_or_keywords(cls: type[S], settings: S | None, options: dict[str, Any], caller: str) -> S:
    """The settings object of ``caller``: ``settings`` (an instance of the dataclass ``cls``) or one built
    from the keyword ``options``, never both.

    Raises
    ------
    ValueError
        Both given, or ``settings`` not a ``cls`` (the dataclass validates the keywords itself).
    """
    if settings is None:
        return cls(**options)
    if options:
        raise ValueError(f"{caller}: give the settings either as settings= or as keywords, not both (got "
                         f"settings and {sorted(options)})")
    if not isinstance(settings, cls):
        article = "an" if cls.__name__[0] in "AEIOUM" else "a"  # an MPCSettings, a TrainSettings
        raise ValueError(f"{caller}: settings must be {article} {cls.__name__}, got "
                         f"{type(settings).__name__}")
    return settings
