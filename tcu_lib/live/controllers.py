"""What a live run runs: the study's controllers and monitor from its model files, and a reference profile.

Nothing here is a second implementation: the controllers come from
:func:`tcu_lib.study.experiments.controller_factories`, the models from :mod:`tcu_lib.study.upstream` (the
files of notebooks 02 and 03), the monitor from :func:`tcu_lib.study.experiments.make_monitor` with the
deployed linear model, as notebook 05 builds them.

=============  =====================================================================================
name           controller (a row of Table 1)
=============  =====================================================================================
``pi``         the PI of data collection, eqs. (2)-(3), with the gains of the data set (``--data``)
``linear-mpc`` the linear MPC as deployed (``linear_deployed.json``: the LR-test structure, ALS noise)
``linear-mle`` the paper's linear MPC (``linear.json``, maximum-likelihood noise model)
``nn-mpc``     the NN-MPC (``nnarx.json``)
``prbs``       no controller: an identification experiment, a pseudo-random binary heater duty
               (:class:`PRBS`), so that a live log is a data set for :mod:`tcu_lib.byo`
=============  =====================================================================================

The monitor's model check uses the deployed linear model of the model folder. Without a model folder
(``models_dir=None``: a unit the models were not identified on, such as a TCLab kit before its first
identification) the PI and the PRBS run with the monitor's other checks only, and the MPCs refuse.

A reference profile is a CSV file with the columns ``t`` [s] and ``r`` [degC]: each row's level holds from
its ``t`` to the next row's; the last row closes the profile at its ``t`` and repeats the last level::

    t,r
    0,50
    240,58
    600,58
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..checks import finite, integer
from ..events import Fallback
from ..loop.monitor import MonitorLimits, PlausibilityMonitor
from ..loop.pi import MeasuredOutput, PIController
from ..loop.references import Steps
from ..protocols import Controller
from ..settings import HORIZON, LAMBDA
from ..study import experiments as ex
from ..study import upstream

#: Live controller names -> the study's names (:data:`tcu_lib.study.experiments.CONTROLLERS`).
CONTROLLERS = {"pi": "PI", "linear-mpc": ex.LINEAR_ALS, "linear-mle": ex.LINEAR_MLE, "nn-mpc": "NN-MPC",
               "prbs": "PRBS"}


class PRBS:
    """An identification input: the heater duty switches between ``low`` and ``high`` at random multiples
    of ``hold_s`` seconds (a seeded random binary sequence, each hold's level drawn with probability 1/2 to
    change), the valve closed. A :class:`~tcu_lib.protocols.Controller` that ignores its state, so that the
    live runtime (and :func:`tcu_lib.loop.simulate.run_closed_loop`) run it like any controller; its
    estimator is the PI's (:class:`~tcu_lib.loop.pi.MeasuredOutput`), its ``info`` the level.

    Parameters
    ----------
    low, high : float
        The two heater duties, ``0 <= low < high <= 1``.
    hold_s : int
        Seconds between possible switches (the sequence's clock period), >= 1.
    seed : int
        Seed of the sequence; :meth:`reset` starts the same sequence again.

    Examples
    --------
    >>> p = PRBS(0.0, 1.0, hold_s=2, seed=1)
    >>> [p.step(None, 0.0)[0] for _ in range(8)]
    [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]
    """

    period_s: float = 1.0

    def __init__(self, low: float = 0.0, high: float = 1.0, hold_s: int = 30, seed: int = 0) -> None:
        self.low, self.high = finite(low, "PRBS: low"), finite(high, "PRBS: high")
        if not 0.0 <= self.low < self.high <= 1.0:
            raise ValueError(f"PRBS: expected 0 <= low < high <= 1, got low {low!r}, high {high!r}")
        self.hold_s = integer(hold_s, "PRBS: hold_s", minimum=1)
        self.seed = integer(seed, "PRBS: seed")
        self.reset()

    def reset(self) -> None:
        """The sequence from its start."""
        self._rng = np.random.default_rng(self.seed)
        self._k = 0
        self._level = self.low
        self.event = ""
        self.fallback = Fallback.NONE
        self.info: dict[str, float] = {}

    def make_estimator(self) -> MeasuredOutput:
        return MeasuredOutput()

    def step(self, x: Any, r: float) -> tuple[float, float]:
        """The duty of this second (``x`` and ``r`` are not used)."""
        if self._k % self.hold_s == 0 and self._rng.random() < 0.5:
            self._level = self.high if self._level == self.low else self.low
        self._k += 1
        self.info = {"prbs_level": self._level}
        return (self._level, 0.0)

    def applied(self, u: Any) -> None:
        """Nothing to undo: the sequence runs on."""


def pi_gains(data_dir: str | Path) -> tuple[float, float]:
    """``(Kp, Ki)`` of the PI from a data set's manifest (notebook 01's or :mod:`tcu_lib.byo`'s)."""
    path = Path(data_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
        return float(manifest["Kp"]), float(manifest["Ki"])
    except FileNotFoundError:
        raise ValueError(f"{path}: not found; the PI's gains come from the data set's manifest (give --data "
                         f"DIR, or --kp and --ki)") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: no readable PI gains Kp, Ki ({type(exc).__name__}: {exc}); expected the "
                         f"manifest of a data set") from None


def build(name: str, models_dir: str | Path | None, Kp: float, Ki: float, *, cooler: bool = True,
          horizon: int = HORIZON, lam: float = LAMBDA, limits: MonitorLimits | None = None,
          prbs: PRBS | None = None) -> tuple[Controller, PlausibilityMonitor]:
    """The controller ``name`` (:data:`CONTROLLERS`) and the study's plausibility monitor, from the model
    files in ``models_dir`` (``linear.json``, ``linear_deployed.json``, ``nnarx.json``; module notes for
    None). ``cooler=False``: a heater-only unit (the PI heats only); ``limits``: the monitor's limits (the
    study's by default); ``prbs``: the sequence of ``"prbs"`` (default :class:`PRBS` ()).

    Raises
    ------
    ValueError
        An unknown name, an MPC without a model folder; FileNotFoundError names a missing model file and
        the notebook that makes it.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"controller: expected one of {', '.join(CONTROLLERS)}, got {name!r}")
    if models_dir is None:
        if name not in ("pi", "prbs"):
            raise ValueError(f"controller {name!r}: needs a model folder (--models DIR with linear.json, "
                             f"linear_deployed.json, nnarx.json identified on this unit)")
        controller: Controller = PIController(Kp=Kp, Ki=Ki, cooler=cooler) if name == "pi" else (
            prbs if prbs is not None else PRBS())
        return controller, PlausibilityMonitor(limits)
    models = Path(models_dir)
    deployed = upstream.load_linear(models, deployed=True)
    if name == "prbs":
        return (prbs if prbs is not None else PRBS()), ex.make_monitor(deployed, limits)
    linear = upstream.load_linear(models) if name == "linear-mle" else deployed
    nnarx = upstream.load_nnarx(models) if name == "nn-mpc" else None
    factories = ex.controller_factories(linear, nnarx, Kp, Ki, horizon=horizon,  # type: ignore[arg-type]
                                        lam=lam, deployed=deployed, cooler=cooler)
    return factories[CONTROLLERS[name]](), ex.make_monitor(deployed, limits)


def load_profile(path: str | Path) -> Steps:
    """The reference profile of a CSV file (module notes); ``ValueError`` naming the file, row and column."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: reference profile does not exist; expected a CSV file with columns t, r")
    try:
        df = pd.read_csv(p)
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{p}: cannot read as CSV ({exc}); expected columns t, r") from None
    missing = [c for c in ("t", "r") if c not in df.columns]
    if missing:
        raise ValueError(f"{p}: column(s) {missing} missing; expected columns t [s] and r [degC], got "
                         f"{list(df.columns)}")
    t = pd.to_numeric(df["t"], errors="coerce").to_numpy(float)
    r = pd.to_numeric(df["r"], errors="coerce").to_numpy(float)
    for col, v in (("t", t), ("r", r)):
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(f"{p}: data row {bad[0] + 1}, column {col}: expected a finite number, got "
                             f"{df[col].iloc[bad[0]]!r}")
    if len(t) < 2:
        raise ValueError(f"{p}: expected at least two rows (a level and the row that closes the profile)")
    if r[-1] != r[-2]:
        raise ValueError(f"{p}: data row {len(r)}, column r: the last row closes the profile and repeats the "
                         f"last level {r[-2]:g}, got {r[-1]:g}")
    try:
        return Steps(tuple(t[:-1]), tuple(r[:-1]), float(t[-1]))
    except ValueError as exc:
        raise ValueError(f"{p}: column t: {exc}") from None
