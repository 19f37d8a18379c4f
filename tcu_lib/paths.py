"""Folders of the study: where a notebook reads and writes.

The committed outputs of the last full run live in ``data/``, ``models/``, ``figures/`` and ``results/``;
executed notebooks go to ``build/``. Only ``make paper`` (the pipeline, :mod:`tcu_lib.pipeline`) writes the
committed folders. Every other run, JupyterLab's "Run All", ``jupyter nbconvert --execute`` or papermill
with a changed parameter, writes to a scratch study folder, ``build/work/`` (git-ignored), so a class can
run and change the notebooks without touching the committed study.

The *study folder* of a run is ``$TCU_STUDY_ROOT`` when set (the pipeline sets it: the repository for
``make paper``, ``--root DIR`` otherwise), else :data:`SCRATCH`. A notebook's folder parameters
(``data_dir``, ``models_dir``, ...) default to ``""``, meaning:

* outputs go to ``<study folder>/data``, ``/models``, ...;
* inputs come from the study folder; in the scratch folder an input that an earlier notebook has not
  written there yet is read from the committed study instead (so notebook 05 runs on its own, on the
  committed models, and writes its figures to ``build/work/figures``).

A folder a user passes is taken as given: a relative path resolves against the working directory.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Repository root (the folder that holds ``pyproject.toml``).
ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
MODELS = ROOT / "models"
FIGURES = ROOT / "figures"
RESULTS = ROOT / "results"
NOTEBOOKS = ROOT / "notebooks"
BUILD = ROOT / "build"
#: The study folder of interactive and ad-hoc runs.
SCRATCH = BUILD / "work"
#: Environment variable that names the study folder of a pipeline run.
ENV_ROOT = "TCU_STUDY_ROOT"


def resolve(path: str | Path) -> Path:
    """``path`` as an absolute path; a relative path is taken relative to the working directory."""
    return Path(path).expanduser().resolve()


def repo_path(path: str | Path) -> Path:
    """A path stored in one of the study's files (a model's data-file record): relative to the repository
    root when relative (records are written that way so they are the same on every machine)."""
    p = Path(path)
    return p if p.is_absolute() else ROOT / p


def study_root() -> Path:
    """The study folder of this run: ``$TCU_STUDY_ROOT`` if set, else :data:`SCRATCH`."""
    env = os.environ.get(ENV_ROOT, "").strip()
    return resolve(env) if env else SCRATCH


def writes_committed() -> bool:
    """True when this run's study folder is the repository itself (``make paper``)."""
    return study_root() == ROOT


def output_dir(given: str | Path, name: str) -> Path:
    """Output folder ``name`` (``"figures"``, ...): ``given`` if not empty, else under :func:`study_root`."""
    return resolve(given) if str(given).strip() else study_root() / name


def input_dir(given: str | Path, name: str, needs: str | None = None) -> Path:
    """Input folder ``name``: ``given`` if not empty; else the study folder's, or, in the scratch folder,
    the committed one when the scratch folder lacks the file ``needs`` (or the folder itself)."""
    if str(given).strip():
        return resolve(given)
    own = study_root() / name
    if study_root() != SCRATCH:
        return own
    has = (own / needs).exists() if needs else own.exists()
    return own if has else ROOT / name
