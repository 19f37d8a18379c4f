"""House style and byte-reproducible figure output.

:func:`savefig` writes PNG and PDF (and PGF when a TeX installation is found) with fixed metadata: no
creation dates and no software version strings, so re-running a notebook rewrites identical bytes and
``git diff`` shows only real changes.
"""

from __future__ import annotations

import io as _io
import shutil
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt

from . import io

#: Colours of the controllers (and the reference), used by every figure of the study.
COLORS = {"PI": "#1b9e77", "Linear MPC": "#d95f02", "NN-MPC": "#7570b3", "reference": "#444444",
          # the two linear MPCs of Table 1: the paper's in its colour, the deployed one in a lighter orange
          "Linear MPC, MLE noise model": "#d95f02", "Linear MPC, deployed": "#e6ab02",
          # the offset-free MPCs: darker shades of their models' colours
          "Linear MPC, deployed, offset-free": "#a6761d", "NN-MPC, offset-free": "#3f3a80"}

#: Line styles of the controllers, so that traces that overlap stay apart (also in print and for readers who
#: do not tell the colours apart).
LINESTYLES = {"PI": "-", "Linear MPC, MLE noise model": "--", "Linear MPC, deployed": "-.",
              "NN-MPC": (0, (1, 1)), "Linear MPC": "--", "Linear MPC, deployed, offset-free": "-",
              "NN-MPC, offset-free": "-"}
#: The paper's words for the code's names, for legends.
TERMS = {"lifted": "lifted (this study)", "multiple_shooting": "multiple shooting (as in the paper)",
         "free_run": "free run", "one_step": "one-step"}

STYLE = {
    "figure.figsize": (7.0, 3.6),
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "font.size": 9,
    "legend.fontsize": 8,
    "svg.hashsalt": "tcu-study",
    "pdf.compression": 6,
}


def use_style() -> None:
    """Apply the study's matplotlib style."""
    plt.rcParams.update(STYLE)  # type: ignore[arg-type]  # matplotlib types the keys as literals


def legend_outside(ax: plt.Axes, **kwargs) -> Any:
    """The legend of ``ax`` to the right of the axes, off the data (``savefig`` keeps it in the frame)."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)


def has_tex() -> bool:
    """True when a TeX engine for PGF output is on the PATH."""
    return any(shutil.which(x) for x in ("xelatex", "lualatex", "pdflatex"))


def savefig(fig: plt.Figure, folder: str | Path, name: str) -> list[Path]:
    """Save ``fig`` as ``folder/name.png`` and ``folder/name.pdf`` with fixed metadata.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    folder : str or Path
        Output folder, created if missing.
    name : str
        File stem, by convention ``NN_slug`` with NN the notebook number.

    Returns
    -------
    list of Path
        The files written (PGF too when TeX is available).
    """
    folder = Path(folder)
    written = []
    formats: dict[str, dict[str, None] | None] = {
        "png": {"Software": None},
        "pdf": {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None},
    }
    if has_tex():
        formats["pgf"] = None
    for ext, metadata in formats.items():
        buf = _io.BytesIO()
        if metadata is None:
            fig.savefig(buf, format=ext, bbox_inches="tight")
        else:
            fig.savefig(buf, format=ext, bbox_inches="tight", metadata=metadata)
        path = folder / f"{name}.{ext}"
        with io.atomic_write(path, "wb") as f:
            f.write(buf.getvalue())
        written.append(path)
    return written
