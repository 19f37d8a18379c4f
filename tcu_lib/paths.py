"""Folders of the study, anchored to the repository (never to the working directory).

The committed outputs of the last full run live in ``data/``, ``models/``, ``figures/`` and ``results/``;
executed notebooks go to ``build/``. Notebooks take their input and output folders as parameters, so quick
runs and tests can point them at a temporary folder instead.
"""

from __future__ import annotations

from pathlib import Path

#: Repository root (the folder that holds ``pyproject.toml``).
ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
MODELS = ROOT / "models"
FIGURES = ROOT / "figures"
RESULTS = ROOT / "results"
NOTEBOOKS = ROOT / "notebooks"
BUILD = ROOT / "build"


def resolve(path: str | Path) -> Path:
    """Return ``path`` as an absolute path; a relative path is taken relative to the repository root."""
    p = Path(path)
    return p if p.is_absolute() else ROOT / p
