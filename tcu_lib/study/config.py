"""One closed-loop experiment, named completely: :class:`ExperimentConfig` and its stable key.

A configuration holds everything a closed-loop run of :mod:`tcu_lib.study.experiments` depends on: the
controller and its settings, the plant variant with its parameter overrides, the reference profile by name
and parameters, the MPC's computation delay and budget, the plant seed, the cost window, and the model by the
SHA-256 of its file (so a configuration never points at "whatever ``models/nnarx.json`` holds today").
Two configurations with equal fields are the same experiment and have the same :meth:`ExperimentConfig.key`:
the hash of their canonical JSON (sorted keys, no whitespace, floats in Python's shortest round-trip form),
which is the same in every process and on every machine (Python's ``hash()`` is not: it is salted).

:func:`run_config` runs one configuration with its model given as the file's text; it is what the sweep
runner (:mod:`tcu_lib.study.sweep`) sends to a Dask worker.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tempfile
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..control import MPC, DisturbanceModel
from ..control.mpc import SOLVERS
from ..control.qp import QP_SOLVERS
from ..data.dataset import unit_params
from ..loop.pi import PIController
from ..loop.references import Steps, random_step_sizes
from ..models.linear import KIND as LINEAR_KIND
from ..models.linear import LinearModel
from ..models.nnarx import NNARX
from ..models.nnarx.serialization import KIND as NNARX_KIND
from ..plant import VARIANTS
from ..protocols import Controller
from ..settings import BUDGET_S, COST_WINDOW_MIN, HORIZON, LAMBDA, MPC_DELAY_S
from . import experiments as ex
from . import metrics

#: Version of the configuration's JSON form; part of every key, raised when a field changes meaning
#: (2: the ``solver`` field).
SCHEMA = 2
#: Controllers a configuration can name (the rows of Table 1 and the offset-free MPCs). The linear MPC rows
#: differ only in the noise model of their Kalman filter, which is part of the model file (``linear.json`` /
#: ``linear_deployed.json``); an offset-free row adds the disturbance model of :mod:`tcu_lib.control.mpc`.
CONTROLLERS = ex.ALL_CONTROLLERS
#: Reference profiles by name: the study's 56-minute profile of :func:`~tcu_lib.study.experiments.
#: experiment_profile` and random steps of a given size range (:func:`~tcu_lib.loop.references.
#: random_step_sizes`).
PROFILES = ("study", "random_steps")
#: Solvers a configuration can name per kind of controller: the NLP solver of the NN-MPC
#: (:data:`tcu_lib.control.mpc.SOLVERS`), IPOPT or a QP solver for the linear MPC
#: (:data:`tcu_lib.control.qp.QP_SOLVERS`); the PI has none ("").
CONTROLLER_SOLVERS = {"PI": ("",), "NN-MPC": SOLVERS, "linear": ("ipopt", *QP_SOLVERS)}


def solver_kind(controller: str) -> str:
    """The key of :data:`CONTROLLER_SOLVERS` for a controller of :data:`CONTROLLERS`."""
    if controller in ("PI", "NN-MPC", ex.NNARX_OF):
        return "NN-MPC" if controller == ex.NNARX_OF else controller
    return "linear"


@dataclass(frozen=True)
class Profile:
    """A reference profile by name and parameters.

    Parameters
    ----------
    name : {"study", "random_steps"}
        ``"study"``: the study's 56-minute profile (steps of 8 to 20 K; ``quick``: its 14-minute version).
        ``"random_steps"``: steps of ``step_min`` .. ``step_max`` K between ``low`` and ``high`` degC, drawn
        from ``seed``, starting at ``start`` held ``first_hold_s``, later holds ``hold_min_s`` ..
        ``hold_max_s``, ``duration_s`` long.
    """

    name: str = "study"
    quick: bool = False
    step_min: float = 4.0  # K
    step_max: float = 5.0  # K
    low: float = 40.0  # degC
    high: float = 65.0  # degC
    start: float = 50.0  # degC
    first_hold_s: float = 300.0  # s
    hold_min_s: float = 360.0  # s: long enough to settle after a 20 K ramp (about 3 min) and hold
    hold_max_s: float = 540.0  # s
    duration_s: float = 1800.0  # s
    seed: int = 0

    def __post_init__(self):
        if self.name not in PROFILES:
            raise ValueError(f"Profile: name must be one of {PROFILES}, got {self.name!r}")

    def build(self) -> Steps:
        """The reference :class:`~tcu_lib.loop.references.Steps`."""
        if self.name == "study":
            return ex.experiment_profile(quick=self.quick)
        return random_step_sizes(np.random.default_rng(self.seed), self.duration_s, self.step_min,
                                 self.step_max, self.low, self.high, self.start, self.first_hold_s,
                                 self.hold_min_s, self.hold_max_s)


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything one closed-loop experiment depends on (see the module docstring).

    Parameters
    ----------
    controller : str
        A row of Table 1 (:data:`CONTROLLERS`): ``"PI"`` or an MPC with the model of ``model``.
    model : str
        SHA-256 of the model file of an MPC (``""`` for the PI). The linear MPC's estimator is the Kalman
        filter with the noise model stored in that file; the NN-MPC's the history of eq. (7).
    lam, horizon : float, int
        Energy weight lambda of eq. (14) (also the cost's weight) and the MPC's prediction horizon.
    Kp, Ki : float
        PI gains of eq. (2) (ignored by an MPC and then stored as 0, so they do not split the key).
    variant : str
        Plant variant (:data:`tcu_lib.plant.VARIANTS`).
    overrides : tuple of (str, float)
        Plant parameter overrides (``TCUParams`` field, value), e.g. ``(("sigma_y", 0.15),)``; stored sorted.
    profile : Profile
        The reference.
    delay_s : int, optional
        Computation delay of the input [s]; None: the study's default (0 for the PI, 1 s for an MPC).
    budget_s : float
        Real-time budget of one MPC step [s].
    seed : int
        Plant seed (noise, drift, calibration bias).
    window_min : (float, float)
        Averaging window of the costs [min]; None: the study's (10, 56), or (4, 14) for a quick study profile,
        or (10, end of the profile) for random steps.
    solver : str, optional
        The MPC's solver (:data:`CONTROLLER_SOLVERS`): ``"ipopt"`` or ``"compiled"`` for the NN-MPC,
        ``"ipopt"``, ``"qpoases"``, ``"hpipm"`` or ``"compiled"`` for a linear MPC; None: ``"ipopt"`` (the
        study's default), ``""`` for the PI. Part of the key: solvers that stop at different points of a
        nonconvex problem give different closed loops.
    """

    controller: str
    model: str = ""
    lam: float = LAMBDA
    horizon: int = HORIZON
    Kp: float = 0.0
    Ki: float = 0.0
    variant: str = "water"
    overrides: tuple[tuple[str, float], ...] = ()
    profile: Profile = field(default_factory=Profile)
    delay_s: int | None = None
    budget_s: float = BUDGET_S
    seed: int = 7
    window_min: tuple[float, float] | None = None
    solver: str | None = None

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"ExperimentConfig: controller must be one of {CONTROLLERS}, got "
                             f"{self.controller!r}")
        pi = self.controller == "PI"
        if pi == bool(self.model):
            raise ValueError(f"ExperimentConfig: controller {self.controller!r} "
                             + ("takes no model" if pi else "needs model = the SHA-256 of its model file"))
        if self.variant not in VARIANTS:
            raise ValueError(f"ExperimentConfig: unknown variant {self.variant!r}; expected one of "
                             f"{sorted(VARIANTS)}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"ExperimentConfig: seed must be an int >= 0, got {self.seed!r}")
        for name in ("lam", "Kp", "Ki", "budget_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ExperimentConfig: {name} must be a finite number >= 0, got {v!r}")
        if not pi:  # settings the run does not use do not enter the key
            object.__setattr__(self, "Kp", 0.0)
            object.__setattr__(self, "Ki", 0.0)
        delay = self.delay_s if self.delay_s is not None else (0 if pi else MPC_DELAY_S)
        if not (isinstance(delay, int) and delay >= 0):
            raise ValueError(f"ExperimentConfig: delay_s must be an int >= 0 [s] or None, got "
                             f"{self.delay_s!r}")
        object.__setattr__(self, "delay_s", delay)
        kind = solver_kind(self.controller)
        solver = self.solver if self.solver is not None else CONTROLLER_SOLVERS[kind][0]
        if solver not in CONTROLLER_SOLVERS[kind]:
            raise ValueError(f"ExperimentConfig: solver of controller {self.controller!r} must be one of "
                             f"{CONTROLLER_SOLVERS[kind]}, got {self.solver!r}")
        object.__setattr__(self, "solver", solver)
        object.__setattr__(self, "overrides", tuple(sorted((str(k), float(v)) for k, v in self.overrides)))
        unit_params(self.variant, dict(self.overrides))  # unknown fields and bad values fail here, not later
        if self.window_min is None:
            if self.profile.name == "study":
                window = (4.0, 14.0) if self.profile.quick else COST_WINDOW_MIN
            else:
                window = (10.0, self.profile.duration_s / 60.0)
            object.__setattr__(self, "window_min", tuple(float(w) for w in window))
        for name in ("lam", "Kp", "Ki", "budget_s"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def to_dict(self) -> dict[str, Any]:
        """The configuration as plain JSON types (the profile as a nested object)."""
        d = dataclasses.asdict(self)
        d["overrides"] = [list(o) for o in self.overrides]
        d["window_min"] = list(self.window_min or ())
        return {"schema": SCHEMA, **d}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ExperimentConfig:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        if d.pop("schema", None) != SCHEMA:
            raise ValueError(f"ExperimentConfig: schema must be {SCHEMA}")
        d["profile"] = Profile(**d["profile"])
        d["overrides"] = tuple(tuple(o) for o in d["overrides"])
        d["window_min"] = tuple(d["window_min"])
        return cls(**d)

    def canonical_json(self) -> str:
        """Sorted keys, no whitespace: equal configurations give equal strings in every process."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)

    def key(self) -> str:
        """SHA-256 of :meth:`canonical_json` (hex, 16 characters: 64 bits, no collision in any sweep)."""
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()[:16]

    def replace(self, **changes) -> ExperimentConfig:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)


def model_hash(text: str) -> str:
    """SHA-256 of a model file's text (the ``model`` of a configuration)."""
    return hashlib.sha256(text.encode()).hexdigest()


@cache
def _model_from_text(sha: str, text: str) -> LinearModel | NNARX:
    """Load a model from its file's text once per process (the text is checked against ``sha``)."""
    if model_hash(text) != sha:
        raise ValueError(f"run_config: the model text does not have the SHA-256 {sha} the configuration "
                         "names")
    kind = json.loads(text).get("kind")
    with tempfile.TemporaryDirectory() as tmp:  # the loaders verify a file; write the text to one
        path = Path(tmp) / "model.json"
        path.write_text(text)
        if kind == LINEAR_KIND:
            return LinearModel.load(path)
        if kind == NNARX_KIND:
            return NNARX.load(path)
    raise ValueError(f"run_config: model {sha[:12]} has kind {kind!r}: not a linear model nor an NNARX file")


def make_controller(config: ExperimentConfig, model_text: str = "") -> Controller:
    """A fresh controller of ``config`` (the model given as its file's text)."""
    if config.controller == "PI":  # a unit without a cooler is never asked to cool
        cooler = unit_params(config.variant, dict(config.overrides)).cooler
        return PIController(Kp=config.Kp, Ki=config.Ki, cooler=cooler)
    model = _model_from_text(config.model, model_text)
    linear = config.controller in (ex.LINEAR_MLE, ex.LINEAR_ALS, ex.LINEAR_ALS_OF)
    if linear != isinstance(model, LinearModel):
        raise ValueError(f"run_config: controller {config.controller!r} needs "
                         f"{'a linear model' if linear else 'an NNARX'}, model {config.model[:12]} is a "
                         f"{type(model).__name__}")
    assert config.solver is not None  # __post_init__ resolves None to the controller's default
    disturbance = DisturbanceModel() if config.controller in ex.OFFSET_FREE else None
    if linear:
        qp = None if config.solver == "ipopt" else config.solver
        return MPC(model, horizon=config.horizon, lam=config.lam, qp_solver=qp, disturbance=disturbance)
    return MPC(model, horizon=config.horizon, lam=config.lam, solver=config.solver, disturbance=disturbance)


def run_config(config: ExperimentConfig, model_text: str = "") -> tuple[dict[str, Any], pd.DataFrame]:
    """Run one configuration; return its row (key, costs, solver counts) and the per-second log.

    The costs of eq. (14) are scored with the paper's lambda = 50 whatever the controller's own ``lam`` (a
    design setting of the MPC), so runs with other lambdas compare on one scale. Only quantities that do not
    depend on wall time enter the row (so a sweep's table is identical whatever machine or number of workers
    ran it); ``near_budget`` flags a run whose solves came near the budget.
    """
    controller = make_controller(config, model_text)
    profile = config.profile.build()
    params = unit_params(config.variant, dict(config.overrides))
    log = ex.run(controller, profile, config.seed, variant=params, delay=config.delay_s,
                 budget_s=config.budget_s)
    t0, t_end = config.window_min or COST_WINDOW_MIN
    c = metrics.costs(log, lam=LAMBDA, t0_min=t0, t_end_min=t_end)
    s = metrics.solver_statistics(log, budget_s=config.budget_s)
    row = {"key": config.key(), "tracking": c["tracking"], "energy": c["energy"], "total": c["total"],
           "fallbacks": int(s["fallbacks"]), "budget_overruns": int(s["budget_overruns"]),
           "programming_errors": int(s["programming_errors"]), "relaxed": int(s.get("relaxed", 0)),
           "near_budget": bool(s["near_budget"])}
    return row, log
