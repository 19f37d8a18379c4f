"""Models per condition: data collection, maximum likelihood and NNARX training for another unit or sensor.

A plant variant or a sensor-noise level changes what the models must learn, so the sensitivity study
identifies them again for each :class:`Condition`, with the steps and the default settings of notebooks 01
(PI data collection), 02 (eq. (4) by maximum likelihood; the deployed model, its structure chosen by the
likelihood-ratio test and its noise model by ALS) and 03 (the NNARX of eqs. (6)-(13)); :data:`SETTINGS`
holds those defaults once more, and a test checks them against the notebooks' parameter cells. The NNARX
training seed is part of the condition: it is a factor of the study of its own.

:func:`identify_all` runs the conditions on the sweep's Dask client, and caches each condition's three model
files (by the condition's key and :func:`~tcu_lib.study.sweep.code_hash`) under ``<cache>/models/``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import io
from ..data import dataset, resample
from ..models.linear import FitError, deploy, fit_mle
from ..models.nnarx import train
from ..plant import VARIANTS
from . import sweep

#: The defaults of notebooks 01-03 the identification uses (quick: the notebooks' quick mode).
SETTINGS: dict[str, Any] = {
    # notebook 01
    "n_train": 4, "train_duration_s": 2940, "val_duration_s": 4200, "T_low": 30.0, "T_high": 80.0,
    "hold_min_s": 120.0, "hold_max_s": 600.0, "Kp": 0.4, "Ki": 0.002,
    # notebook 02
    "burn_in": 10, "settle_s": 180.0, "deployed_structure": "test",
    # notebook 03
    "N": 8, "hidden": 10, "loss_mode": "free_run", "max_epochs": 1500, "tol": 1e-4, "lr": 0.003,
    "n_train_seq": 84, "n_val": 32, "seq_len": 133, "model_period_s": 6.0,
}
#: What quick mode changes: notebook 01's quick data set is two 900 s experiments; with the 0.15 K sensor
#: its maximum-likelihood fit is not identifiable (indefinite Hessian; 1800 s neither), so quick conditions
#: collect two experiments of the full length.
QUICK = {"n_train": 2, "val_duration_s": 900, "max_epochs": 30}
#: The model files of a condition, as in ``models/``.
FILES = ("linear", "deployed", "nnarx")


@dataclass(frozen=True)
class Condition:
    """A unit to identify: plant ``variant`` with ``overrides`` (``TCUParams`` field, value), data collected
    with master seed ``data_seed`` (notebook 01's ``seed``), the NNARX trained with ``nnarx_seed``."""

    variant: str = "water"
    overrides: tuple[tuple[str, float], ...] = ()
    data_seed: int = 2024
    nnarx_seed: int = 0
    quick: bool = False

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"Condition: unknown variant {self.variant!r}; expected one of "
                             f"{sorted(VARIANTS)}")
        object.__setattr__(self, "overrides", tuple(sorted((str(k), float(v)) for k, v in self.overrides)))
        dataset.unit_params(self.variant, dict(self.overrides))  # unknown fields and bad values fail here

    def key(self) -> str:
        """SHA-256 (16 hex digits) of the canonical JSON of the condition and the settings it uses."""
        d = {**dataclasses.asdict(self), "settings": settings(self.quick)}
        return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def settings(quick: bool) -> dict[str, Any]:
    """:data:`SETTINGS`, with :data:`QUICK` applied in quick mode."""
    return {**SETTINGS, **(QUICK if quick else {})}


def collect_data(condition: Condition, folder: str | Path) -> dataset.Dataset:
    """Notebook 01's data collection for ``condition`` into ``folder`` (its defaults, :data:`SETTINGS`):
    for the study's unit (``Condition()``) the same bytes as the committed ``data/``."""
    s = settings(condition.quick)
    overrides = dict(condition.overrides)
    train_refs, val_ref = dataset.identification_references(
        condition.data_seed, s["n_train"], s["train_duration_s"], s["val_duration_s"], s["T_low"],
        s["T_high"], s["hold_min_s"], s["hold_max_s"])
    seeds = dataset.experiment_seeds(condition.data_seed + 1, s["n_train"] + 1)
    logs = dataset.collect(condition.variant, train_refs + [val_ref], seeds, Kp=s["Kp"], Ki=s["Ki"],
                           overrides=overrides)
    dataset.save_dataset(folder, logs[:-1], logs[-1], metadata={
        "seed": condition.data_seed, "variant": condition.variant, "overrides": overrides, "Kp": s["Kp"],
        "Ki": s["Ki"], "quick": condition.quick,
        "references": {"low": s["T_low"], "high": s["T_high"], "hold_min_s": s["hold_min_s"],
                       "hold_max_s": s["hold_max_s"]}})
    return dataset.load_dataset(folder)


def _noting(notes: list[str], fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` with its UserWarnings appended to ``notes`` (as text) instead of shown; other
    warnings pass through."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        out = fn(*args, **kwargs)
    notes += [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    for w in caught:
        if not issubclass(w.category, UserWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return out


def identify(condition: Condition) -> dict[str, Any]:
    """Collect the data set of ``condition`` and fit its three models; return the model files' texts.

    Runs in a temporary folder (on whichever worker runs it), so the model files record the hashes of the
    data files they were fitted on exactly as notebooks 02 and 03 do.
    """
    s = settings(condition.quick)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        data = collect_data(condition, folder / "data")
        dt = s["model_period_s"]
        train6 = [resample(df, period_s=dt) for df in data.train.values()]
        val6 = resample(next(iter(data.validation.values())), period_s=dt)
        # noise variances on the edge of their admissible set are expected (notebook 02): kept as notes
        notes: list[str] = []
        linear = _noting(notes, fit_mle, train6, burn_in=s["burn_in"], dt=dt)
        deployed = _noting(notes, deploy.deployed_linear_model, linear, list(data.train.values()),
                           structure=s["deployed_structure"], settle_s=s["settle_s"]).model
        seq_len = min(s["seq_len"], min(len(d) for d in train6 + [val6]) - 1)
        result = train({"N": s["N"], "hidden": s["hidden"], "dt": dt}, train6, val6,
                       loss_mode=s["loss_mode"], n_train=s["n_train_seq"], n_val=s["n_val"], seq_len=seq_len,
                       max_epochs=s["max_epochs"], tol=s["tol"], lr=s["lr"], seed=condition.nnarx_seed,
                       input_bounds=(0.0, 1.0), progress=False)
        texts = {"linear": linear.save(folder / "linear.json", data_files=data.files("train")).read_text(),
                 "deployed": deployed.save(folder / "linear_deployed.json",
                                           data_files=data.files("train")).read_text(),
                 "nnarx": result.save(folder / "nnarx.json",
                                      data_files=data.files("train") + data.files("validation")).read_text()}
        # the records name the data files by a path of this temporary folder: name them by the condition
        # instead, so a model's bytes (and hash, the key of its runs) are the same in every process
        texts = {k: v.replace(f'"{folder.resolve().as_posix()}/', f'"identify/{condition.key()}/')
                 for k, v in texts.items()}
    return {"condition": dataclasses.asdict(condition), "Kp": s["Kp"], "Ki": s["Ki"], "notes": notes, **texts}


def _task(condition: dict[str, Any]) -> dict[str, Any]:
    """What a worker runs. A maximum-likelihood fit that the data cannot support (:class:`FitError`) is an
    outcome of the condition, returned as ``{"condition", "error"}`` (and cached like a model); any other
    exception is a failure of the run."""
    sweep._pin_threads()
    d = dict(condition)
    d["overrides"] = tuple(tuple(o) for o in d["overrides"])
    try:
        return identify(Condition(**d))
    except FitError as exc:
        return {"condition": condition, "error": f"FitError: {exc}"}


def identify_all(conditions, cache_dir: str | Path, client, progress: bool = True
                 ) -> dict[Condition, dict[str, Any]]:
    """:func:`identify` every condition not in the cache (on ``client``); return each one's model texts, or
    ``{"error": ...}`` for a condition whose data do not identify eq. (4) (the caller leaves it out and says
    so).

    Raises
    ------
    RuntimeError
        A condition failed to identify: the error of each is listed (the sweep cannot go on without it).
    """
    folder = Path(cache_dir) / "models"

    def path(c: Condition) -> Path:
        return folder / f"{hashlib.sha256(f'{c.key()}:{sweep.code_hash()}'.encode()).hexdigest()[:16]}.json"

    out: dict[Condition, dict[str, Any]] = {}
    todo = []
    for c in dict.fromkeys(conditions):
        if path(c).exists():
            out[c] = json.loads(path(c).read_text())
        else:
            todo.append(c)
    by_key = {c.key(): c for c in todo}

    def store(key: str, result: dict[str, Any]) -> None:
        io.write_json(path(by_key[key]), result)
        out[by_key[key]] = result

    jobs = [(c.key(), _task, (dataclasses.asdict(c),)) for c in todo]
    errors = sweep.execute(client, jobs, store, progress=progress, desc="models") if jobs else {}
    if errors:
        raise RuntimeError("identification failed for:\n" + "\n".join(
            f"  {by_key[k]}: {e}" for k, e in errors.items()))
    return out
