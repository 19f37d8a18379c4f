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


def front_figure(front: Any, paper: dict[str, dict[str, float]], mpcs: tuple[str, ...],
                 zoom_lams: tuple[float, float] = (5.0, 200.0), study_lam: float = 50.0) -> plt.Figure:
    """The tracking-energy front of notebook 07 in two panels: all of it, and the range a reader needs.

    Parameters
    ----------
    front : pandas.DataFrame
        :func:`tcu_lib.study.sensitivity.front_table`: one row per controller and setting, with columns
        ``controller``, ``setting``, ``lam``, ``tracking``, ``energy`` and ``seeds`` (the PI's rows have one
        setting per tuning).
    paper : dict
        The paper's Table 1, controller -> {"tracking", "energy"} (its three points, for scale).
    mpcs : tuple of str
        The MPC rows of ``front``, each drawn as a line over lambda.
    zoom_lams : (float, float)
        The lambdas of the right panel (ends included). Lambda = 0 spends several times the energy of any
        other point, which on one axis squeezes the rest into a corner.
    study_lam : float
        The study's lambda, circled.

    Raises
    ------
    ValueError
        An MPC of ``mpcs`` has no rows in ``front``.

    Returns
    -------
    matplotlib.figure.Figure
        Left: every point on a logarithmic energy axis, with the paper's. Right: the MPCs for lambda in
        ``zoom_lams``, each point labelled with its lambda, and the PI tunings whose energy lies within
        0.8 to 1.25 times that range.
    """
    missing = [m for m in mpcs if not (front.controller == m).any()]
    if missing:
        raise ValueError(f"front_figure: the front has no rows of {missing} (controllers: "
                         f"{sorted(set(front.controller))})")
    markers = dict(zip(mpcs, ("s", "o", "^", "v"), strict=False))  # at most four MPCs are told apart
    fig, (ax, az) = plt.subplots(1, 2, figsize=(10.0, 3.8), gridspec_kw={"width_ratios": [1.0, 1.2]})
    pi = front[front.controller == "PI"]
    for name in mpcs:
        f = front[front.controller == name].sort_values("lam")
        zoomed = f[(f.lam >= zoom_lams[0]) & (f.lam <= zoom_lams[1])]
        for a, part in ((ax, f), (az, zoomed)):
            a.plot(part.energy, part.tracking, marker=markers[name], ms=4, lw=1, color=COLORS[name],
                   label=f"{name}, lambda {part.lam.min():g} ... {part.lam.max():g}")
            p = part[part.lam == study_lam]
            a.plot(p.energy, p.tracking, marker=markers[name], ms=10, mfc="none", color=COLORS[name],
                   ls="none", label=f"{name}, lambda {study_lam:g} (the study's)")
        for r in zoomed.itertuples():
            az.annotate(f"{r.lam:g}", (r.energy, r.tracking), textcoords="offset points", xytext=(4, 3),
                        fontsize=7, color=COLORS[name])
    near = front[front.controller.isin(mpcs) & front.lam.between(*zoom_lams)].energy
    e_lo, e_hi = 0.8 * near.min(), 1.25 * near.max()   # PI tunings this close are drawn in the zoom too
    for (setting, g), marker in zip(pi.groupby("setting", sort=False), ("D", "^", "P", "X"),
                                    strict=False):
        kw = dict(marker=marker, ms=7, color=COLORS["PI"], ls="none", label=f"PI, {setting}")
        ax.plot(g.energy, g.tracking, **kw)
        inside = g[(g.energy >= e_lo) & (g.energy <= e_hi)]
        if len(inside):
            az.plot(inside.energy, inside.tracking, **kw)
    for name, p in paper.items():
        ax.plot(p["energy"], p["tracking"], marker="*", ms=10, color=COLORS.get(name, "k"), ls="none",
                mec="k", mew=0.5, label=f"paper: {name}")
    ax.set_xscale("log")
    lo, hi = min(front.energy.min(), *(p["energy"] for p in paper.values())), front.energy.max()
    ticks = [t for t in (2, 3, 5, 10, 20, 50, 100) if lo / 1.5 <= t <= hi * 1.5]
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.set_title("all of it (log energy axis)", fontsize=9)
    az.set_title(f"lambda {zoom_lams[0]:g} to {zoom_lams[1]:g}", fontsize=9)
    for a in (ax, az):
        a.set_xlabel(f"energy of eq. (14) at lambda = {study_lam:g} [-]")
    ax.set_ylabel("tracking of eq. (14) [K$^2$]")
    handles, labels = ax.get_legend_handles_labels()
    az.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7)
    fig.suptitle(f"Tracking against energy (mean over {int(front.seeds.max())} plant seed(s))")
    return fig
