"""The identification data set: PI closed-loop experiments on the simulated TCU, saved with a manifest.

Notebook 01 collects the data (paper Section III-A): several training experiments (11760 s at 1 s in all, as
in the paper) and one separate validation experiment with its own reference. Each experiment is one CSV in
the data folder (schema: :mod:`tcu_lib.data.schema`); ``manifest.json`` lists the files with their role,
SHA-256, seeds, plant variant and PI gains. Later notebooks load the data through :func:`load_dataset`,
which checks the manifest and the hashes and says which notebook to run when something is missing or stale.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import io
from ..loop.pi import PIController
from ..loop.references import Steps, random_steps
from ..loop.simulate import run_closed_loop
from ..plant import VARIANTS, TCUParams, TCUPlant
from .logs import load_log, save_log

MANIFEST = "manifest.json"
PRODUCER = "01_data_collection_pi"
#: Roles of an experiment in the manifest.
ROLES = ("train", "validation")


@dataclass
class Dataset:
    """Experiments of the identification data set (1 s logs) and their manifest."""

    train: dict[str, pd.DataFrame]
    validation: dict[str, pd.DataFrame]
    manifest: dict = field(default_factory=dict)
    folder: Path | None = None

    def files(self, role: str | None = None) -> list[Path]:
        """Paths of the experiment files (of one role, ``train`` or ``validation``, or all)."""
        return [self.folder / e["file"] for e in self.manifest["experiments"]
                if role is None or e["role"] == role]


def experiment_seeds(seed: int, n: int) -> list[int]:
    """``n`` independent seeds derived from ``seed`` (numpy SeedSequence), one per experiment."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


def identification_references(seed: int, n_train: int, train_duration_s: int, val_duration_s: int,
                              low: float, high: float, hold_min_s: float, hold_max_s: float
                              ) -> tuple[list[Steps], Steps]:
    """Persistently exciting random step references for the training experiments and the validation one.

    Each draws its levels and hold times from its own seeded stream (see :func:`tcu_lib.references.
    random_steps` for why such references excite the plant enough).
    """
    seeds = experiment_seeds(seed, n_train + 1)
    refs = [random_steps(np.random.default_rng(s), d, low, high, hold_min_s, hold_max_s)
            for s, d in zip(seeds, [train_duration_s] * n_train + [val_duration_s], strict=True)]
    return refs[:n_train], refs[n_train]


def unit_params(variant: str, overrides: dict | None = None) -> TCUParams:
    """The simulated unit of a study: the parameters of ``variant`` (:data:`tcu_lib.plant.VARIANTS`) with
    ``overrides`` (field name -> value) applied and validated like any :class:`TCUParams`.

    Raises
    ------
    ValueError
        An unknown variant or field, or a value :class:`TCUParams` refuses.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown plant variant {variant!r}; expected one of {sorted(VARIANTS)}")
    overrides = dict(overrides or {})
    fields = {f.name for f in dataclasses.fields(TCUParams)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise ValueError(f"plant parameter override(s) {bad} of variant {variant!r}: not fields of TCUParams "
                         f"(see tcu_lib.plant.describe)")
    return dataclasses.replace(VARIANTS[variant], **overrides) if overrides else VARIANTS[variant]


def plant_params(manifest: dict) -> TCUParams:
    """The simulated unit a data set was collected on, from its manifest (``variant`` and ``overrides``; a
    manifest without them is of the water unit, as the study's first data sets).

    Raises
    ------
    ValueError
        The data set holds logs of a real unit (:mod:`tcu_lib.byo`): there is no simulated unit to run.
    """
    if not simulated(manifest):
        raise ValueError("the data set holds logs of a real unit (imported by tcu_lib.byo): the closed-loop "
                         "experiments and fault studies of notebooks 05 and 06 need the simulated unit; run "
                         "notebooks 02-04 on real logs")
    return unit_params(manifest.get("variant", "water"), manifest.get("overrides") or None)


def collect(variant: str, references: list[Steps], seeds: list[int], Kp: float, Ki: float,
            progress: bool = False, overrides: dict | None = None) -> list[pd.DataFrame]:
    """Run the PI of eqs. (2)-(3) on a fresh plant per experiment (``variant`` with ``overrides``,
    :func:`unit_params`); return the 1 s logs.

    Each experiment starts from the unit at its first reference level (all fluid at that temperature), as a
    TCU that has been holding it; plant noise and drift come from that experiment's seed. The loop's
    ``fallback`` column is checked to be zero throughout and dropped.
    """
    if variant not in VARIANTS:
        raise ValueError(f"collect: unknown plant variant {variant!r}; expected one of {sorted(VARIANTS)}")
    unit = unit_params(variant, overrides)
    logs = []
    for i, (ref, s) in enumerate(zip(references, seeds, strict=True)):
        plant = TCUPlant(unit, seed=s, T0=ref.levels[0])
        pi = PIController(Kp=Kp, Ki=Ki, cooler=unit.cooler)  # a unit without a cooler is never asked to cool
        log = run_closed_loop(plant, pi, ref, int(ref.duration), budget_s=None, progress=progress)
        # identification data come from an undisturbed PI run: no fallback may have happened, and the
        # all-zero code column is not stored (the event column keeps the PI's own notes)
        bad = np.flatnonzero(log["fallback"].to_numpy())
        if bad.size:
            raise RuntimeError(f"collect: experiment {i}: the PI fell back at t = {log.t.iloc[bad[0]]:g} s "
                               f"({log.event.iloc[bad[0]]}); identification data must be undisturbed")
        logs.append(log.drop(columns="fallback"))
    return logs


def save_dataset(folder: str | Path, train: list[pd.DataFrame], validation: pd.DataFrame,
                 metadata: dict, producer: str = PRODUCER, log_period_s: float = 1.0) -> Path:
    """Write the experiments as ``train_NN.csv`` and ``validation.csv`` plus ``manifest.json`` (atomically).

    The manifest is written last, so a folder whose manifest matches its files is complete. It records who
    wrote the data set (``producer``: notebook 01 for simulated data, :mod:`tcu_lib.byo` for imported logs;
    :func:`load_dataset`'s messages name it) and the logs' period.
    """
    folder = Path(folder)
    entries = []
    for i, df in enumerate(train, start=1):
        entries.append(("train", f"train_{i:02d}.csv", df))
    entries.append(("validation", "validation.csv", validation))
    experiments = []
    for role, name, df in entries:
        path = save_log(df, folder / name)
        experiments.append({"role": role, "file": name, "sha256": io.sha256_file(path),
                            "duration_s": int(len(df))})
    manifest = {"producer": producer, "log_period_s": float(log_period_s), "experiments": experiments,
                **metadata}
    return io.write_json(folder / MANIFEST, manifest)


def simulated(manifest: dict) -> bool:
    """True for a data set of the simulator (notebook 01), False for imported logs of a real unit."""
    return manifest.get("source", "simulator") == "simulator"


def load_dataset(folder: str | Path) -> Dataset:
    """Load and verify the data set written by notebook 01 (or imported by :mod:`tcu_lib.byo`).

    The logs are validated at the period the manifest records (``log_period_s``, 1 s for the study's).

    Raises
    ------
    FileNotFoundError
        No manifest (or a listed file is missing): the message says to run notebook 01 first.
    ValueError
        A file's hash differs from the manifest (changed or truncated since notebook 01 wrote it), an entry's
        role is neither ``train`` nor ``validation`` (a typo must not move a log silently), or a file fails
        :func:`tcu_lib.data.load_log`'s validation.
    """
    import json

    folder = Path(folder)
    mpath = folder / MANIFEST
    if not mpath.exists():
        raise FileNotFoundError(f"{mpath} not found: run notebook {PRODUCER} first to collect the data set")
    try:
        manifest = json.loads(mpath.read_text())
        entries = manifest["experiments"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{mpath}: corrupt manifest ({exc}); re-run notebook {PRODUCER}") from None
    producer = manifest.get("producer", PRODUCER)
    period = float(manifest.get("log_period_s", 1.0))
    train: dict[str, pd.DataFrame] = {}
    val: dict[str, pd.DataFrame] = {}
    for i, e in enumerate(entries):
        if not (isinstance(e, dict) and {"file", "sha256", "role"} <= e.keys()):
            raise ValueError(f"{mpath}: experiment entry {i} lacks 'file', 'sha256' or 'role'; re-run "
                             f"{_who(producer)}")
        if e["role"] not in ROLES:
            raise ValueError(f"{mpath}: experiment entry {i} ({e['file']!r}) has role {e['role']!r}; "
                             f"expected one of {ROLES}")
        path = folder / e["file"]
        if not path.exists():
            raise FileNotFoundError(f"{path} listed in {mpath} is missing: re-run {_who(producer)}")
        if io.sha256_file(path) != e["sha256"]:
            raise ValueError(f"{path}: SHA-256 differs from {mpath} (the file changed after {_who(producer)} "
                             f"wrote it); re-run {_who(producer)}")
        (train if e["role"] == "train" else val)[path.stem] = load_log(path, period_s=period)  # role checked
    if not train or not val:
        raise ValueError(f"{mpath}: need at least one training and one validation experiment")
    return Dataset(train=train, validation=val, manifest=manifest, folder=folder)


def _who(producer: str) -> str:
    """How a message names the writer of a data set."""
    return f"notebook {producer}" if producer[:2].isdigit() else producer


def summarize(data: Dataset) -> pd.DataFrame:
    """One row per experiment: duration, temperature range, mean inputs, RMS tracking error."""
    rows = []
    for role, logs in (("train", data.train), ("validation", data.validation)):
        for name, df in logs.items():
            row = {"experiment": name, "role": role, "duration [s]": len(df),
                   "T_feed min [degC]": df.T_feed.min(), "T_feed max [degC]": df.T_feed.max(),
                   "mean u_heat": df.u_heat.mean(), "mean u_cool": df.u_cool.mean()}
            if "r" in df:
                row["RMS tracking error [K]"] = float(np.sqrt(((df.T_feed - df.r) ** 2).mean()))
            rows.append(row)
    return pd.DataFrame(rows)
