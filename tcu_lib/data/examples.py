"""Example logs of a "real" unit, made from the simulator: what a real TCU's logger writes.

A real unit's log differs from the simulator's 1 s log: the time stamps jitter, the logger stalls now and
then, inputs are logged in percent, and there are no hidden quantities (the true temperatures, the digital
commands). :func:`as_real_log` turns a simulated log into such a one; :func:`example_log_set` simulates PI
experiments of a unit (by default the heater-only one, the common lab unit without a cooling valve) and
writes them as CSV files. They are what ``python -m tcu_lib.byo --example DIR`` writes for a first try of
the bring-your-own-unit path, and what its tests import.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import write_csv
from ..plant import VARIANTS
from .dataset import collect

#: The columns of a real heater-only unit's log (``u_cool`` too for a unit with a cooler).
REAL_LOG_COLUMNS = ("t", "r", "T_feed", "T_return", "u_heat")


def as_real_log(log: pd.DataFrame, rng: np.random.Generator, *, period_s: float = 1.0,
                jitter_s: float = 0.05, stalls: Sequence[tuple[float, float]] = (), t_start_s: float = 0.0,
                cooler: bool = False) -> pd.DataFrame:
    """A simulated 1 s log as the logger of a real unit writes it.

    The unit's controller logs its tick :math:`i` (nominal instant :math:`iP`, ``P = period_s``) at
    :math:`s_i = iP + e_i`, :math:`e_i` uniform in ``[-jitter_s, jitter_s]`` from ``rng`` (clipped to the
    simulated time span), so the steps lie within ``P +- 2 jitter_s`` (0.9-1.1 s by default). A row holds
    the temperatures read at :math:`s_i` (``T_feed``, ``T_return``: linear interpolation of the simulator's
    1 s samples) and the commands of the tick (``r``, ``u_heat``: the simulator's row at
    :math:`\\lfloor iP \\rfloor`), which apply from the row's stamp to the next, the convention of
    :func:`tcu_lib.data.regrid.regrid`. Nothing is logged while the logger stalls: ticks with
    ``start < iP < start + length`` for each ``(start, length)`` of ``stalls`` [s, simulated time].
    Written as a logger would: time stamps ``t_start_s + s_i`` rounded to 1 ms, temperatures to 0.01 K,
    inputs in percent to 0.01 %.

    Parameters
    ----------
    log : pandas.DataFrame
        A 1 s log of :func:`tcu_lib.data.dataset.collect` (``t`` = 0, 1, ...), or of an open-loop experiment
        without the reference ``r``.
    rng : numpy.random.Generator
        Source of the jitter (the only randomness: the same seed gives the same frame).
    period_s : float
        The logger's nominal period [s] (0.5, 1, 2, ...).
    jitter_s : float
        Largest deviation of a reading instant from its nominal instant [s]; below ``0.45 * period_s``.
    stalls : sequence of (float, float)
        Logger stalls (start, length) [s].
    t_start_s : float
        Time stamp of simulated time 0 [s] (e.g. a Unix time).
    cooler : bool
        Also write ``u_cool`` (a unit with a cooling valve); by default the log is heater-only.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`REAL_LOG_COLUMNS` (then ``u_cool`` with ``cooler``); without ``r`` when ``log`` has no
        reference (an open-loop experiment).
    """
    if not 0.0 <= jitter_s < 0.45 * period_s:
        raise ValueError(f"as_real_log: jitter_s = {jitter_s!r} s; expected 0 <= jitter_s < 0.45 period_s")
    t = log["t"].to_numpy(dtype=float)
    n = int(np.floor(t[-1] / period_s)) + 1
    nominal = np.arange(n) * period_s
    s = np.clip(nominal + rng.uniform(-jitter_s, jitter_s, n), t[0], t[-1])
    keep = np.ones(n, dtype=bool)
    for start, length in stalls:
        keep &= ~((nominal > start) & (nominal < start + length))
    s = s[keep]
    row = np.floor(nominal[keep] - t[0]).astype(int)  # the simulated second of the tick's command
    out = {"t": np.round(t_start_s + s, 3)}
    if "r" in log:  # an open-loop experiment (a PRBS, a step test) has no reference
        out["r"] = np.round(log["r"].to_numpy(dtype=float)[row], 2)
    out |= {"T_feed": np.round(np.interp(s, t, log["T_feed"].to_numpy(dtype=float)), 2),
            "T_return": np.round(np.interp(s, t, log["T_return"].to_numpy(dtype=float)), 2),
            "u_heat": np.round(100.0 * log["u_heat"].to_numpy(dtype=float)[row], 2)}
    if cooler:
        out["u_cool"] = np.round(100.0 * log["u_cool"].to_numpy(dtype=float)[row], 2)
    return pd.DataFrame(out)


def example_log_set(folder: str | Path, rng: np.random.Generator, references: list, seeds: list[int], *,
                    variant: str | None = None, Kp: float = 0.4, Ki: float = 0.002,
                    **kwargs) -> tuple[list[Path], list[pd.DataFrame]]:
    """Simulate PI experiments and write them as a real heater-only unit's logs (``unit_NN.csv``).

    Parameters
    ----------
    folder : str or Path
        Where the CSV files go (created if needed; written atomically by :func:`tcu_lib.io.write_csv`).
    rng : numpy.random.Generator
        Jitter of every log, drawn in file order (same seed and arguments: the same bytes).
    references, seeds, Kp, Ki
        As in :func:`tcu_lib.data.dataset.collect` (the seeds drive the plant's noise and drift).
    variant : str, optional
        Plant variant (:data:`tcu_lib.plant.VARIANTS`); default ``"heater_only"`` when that variant exists,
        else ``"water"``, whose cooling input is then simply not written (the temperatures still show the
        cooling the PI applied: a stand-in for the tests of regridding, not a heater-only plant).
    **kwargs
        Passed to :func:`as_real_log` (``period_s``, ``jitter_s``, ``stalls``, ``t_start_s``, ``cooler``).

    Returns
    -------
    (list of Path, list of pandas.DataFrame)
        The written files and the simulated 1 s logs they were made of (the truth).
    """
    if variant is None:
        variant = "heater_only" if "heater_only" in VARIANTS else "water"
    logs = collect(variant, references, seeds, Kp, Ki)
    files = [write_csv(Path(folder) / f"unit_{i:02d}.csv", as_real_log(log, rng, **kwargs), float_format=None)
             for i, log in enumerate(logs, start=1)]
    return files, logs
