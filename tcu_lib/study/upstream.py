"""Inputs of a notebook, checked against the upstream notebook that produced them.

Each model file records the data files it was fitted on with their SHA-256 (:meth:`LinearModel.save`,
:meth:`NNARX.save`). Before a notebook uses a model it checks that the file exists and that it was fitted on
the data set that is in the data folder now (its manifest's hashes); otherwise the error says which notebook
to run first. Together with the atomic writes of :mod:`tcu_lib.io`, a killed or partial ``make paper`` can
never leave a later notebook silently reading stale or truncated inputs.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..data.dataset import Dataset
from ..models.linear import LinearModel
from ..models.nnarx import NNARX

LINEAR_FILE, LINEAR_PRODUCER = "linear.json", "02_linear_model_mle"
#: The deployed linear model (structure by the likelihood-ratio test, ALS noise model), also by notebook 02.
DEPLOYED_FILE = "linear_deployed.json"
NNARX_FILE, NNARX_PRODUCER = "nnarx.json", "03_nnarx_training"


def _check_fitted_on(path: Path, data: Dataset, roles: tuple[str, ...], producer: str) -> None:
    try:
        recorded = {e["sha256"] for e in json.loads(path.read_text())["data_files"]}
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: no readable record of the data it was fitted on ({exc}); re-run notebook "
                         f"{producer}") from None
    current = {e["sha256"] for e in data.manifest["experiments"] if e["role"] in roles}
    if recorded != current:
        raise ValueError(f"{path} was fitted on other data than {data.folder} holds now (the data set was "
                         f"collected again since): re-run notebook {producer}")


def _require(path: Path, producer: str) -> None:
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run notebook {producer} first")


def load_linear(models_dir: str | Path, data: Dataset | None = None, deployed: bool = False) -> LinearModel:
    """The linear model of notebook 02, checked against ``data`` (its training experiments) if given;
    with ``deployed`` the deployed linear model (:mod:`tcu_lib.models.linear.deploy`)."""
    path = Path(models_dir) / (DEPLOYED_FILE if deployed else LINEAR_FILE)
    _require(path, LINEAR_PRODUCER)
    model = LinearModel.load(path)
    if data is not None:
        _check_fitted_on(path, data, ("train",), LINEAR_PRODUCER)
    return model


def load_nnarx(models_dir: str | Path, data: Dataset | None = None) -> NNARX:
    """The NNARX of notebook 03, checked against ``data`` (training and validation experiments) if given."""
    path = Path(models_dir) / NNARX_FILE
    _require(path, NNARX_PRODUCER)
    model = NNARX.load(path)
    if data is not None:
        _check_fitted_on(path, data, ("train", "validation"), NNARX_PRODUCER)
    return model
