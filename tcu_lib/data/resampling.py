"""Resampling of a 1 s log to identification data, one row per window of the model period (6 s)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..checks import uniform_steps
from ..settings import MODEL_PERIOD_S, PLANT_DT_S
from .schema import _BY_NAME, _MEAN_KINDS, REQUIRED

# ------------------------------------------------------------------------------------------- resampling


def resample(df: pd.DataFrame, period_s: float = MODEL_PERIOD_S,
             log_period_s: float = PLANT_DT_S) -> pd.DataFrame:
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
    uniform_steps(t, log_period_s, "resample", row=lambda i: f"data row {i + 1} (t = {t[i]:g} s)")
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
