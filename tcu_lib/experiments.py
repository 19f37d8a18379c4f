"""Closed-loop experiments of the paper's Section V: PI vs linear MPC vs NN-MPC on the same simulated TCU.

One 56-minute reference profile (:func:`experiment_profile`, piecewise constant, steps up and down across the
operating range, not one of the identification references) is run with each controller on a plant with the
same seed, so all three meet the same noise, drift and calibration bias. The MPCs run every 6 s on the 1 s
modulated plant with the 3 s real-time budget; the PI runs every second, as in data collection.

Computation delay (a fixed setting, so that the results table reproduces byte for byte and never depends on
measured wall times): an MPC input computed from the measurement at :math:`t_k` acts from the next modulator
tick, :math:`t_k + 1` s (:data:`MPC_DELAY_S`); the PI's input acts at once (its computation takes
microseconds). :func:`delay_study` reruns the NN-MPC with other delays to test the paper's remark that
computation delay hurt NN-MPC tracking.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from . import io, metrics
from .linear import LinearModel
from .mpc import MPC
from .nnarx import NNARX
from .pi import PIController
from .plant import VARIANTS, TCUPlant
from .references import Steps
from .simulate import run_closed_loop

#: Controllers of Table 1, in the paper's order.
CONTROLLERS = ("PI", "Linear MPC", "NN-MPC")
#: Fixed delay between an MPC's measurement and its input taking effect [s] (the next modulator tick).
MPC_DELAY_S = 1
#: Real-time budget of one MPC step [s] (paper Section V).
BUDGET_S = 3.0


def experiment_profile(quick: bool = False) -> Steps:
    """The 56-minute test profile [degC]: steps of 8 to 20 K up and down between 40 and 65 degC.

    The first level is held 5 minutes (the costs are averaged from 10 minutes on, as in the paper); each
    later level 6 to 9 minutes, long enough to settle after the longest ramp (20 K at about 7 K/min). With
    ``quick`` a 14-minute version with three steps (for ``make test``).
    """
    if quick:
        return Steps((0.0, 240.0, 480.0, 660.0), (50.0, 58.0, 46.0, 52.0), 840.0)
    minutes = (0, 5, 13, 21, 28, 36, 43, 50)
    levels = (50.0, 60.0, 52.0, 65.0, 45.0, 55.0, 40.0, 48.0)
    return Steps(tuple(60.0 * m for m in minutes), levels, 56 * 60.0)


def make_controllers(linear: LinearModel, nnarx: NNARX, Kp: float, Ki: float,
                     horizon: int = 30, lam: float = 50.0) -> dict:
    """Fresh controllers of the comparison: the PI of data collection and the MPC with either model."""
    return {"PI": PIController(Kp=Kp, Ki=Ki), "Linear MPC": MPC(linear, horizon=horizon, lam=lam),
            "NN-MPC": MPC(nnarx, horizon=horizon, lam=lam)}


def run(controller, profile: Steps, seed: int, variant: str = "water", delay: int | str | None = None,
        budget_s: float = BUDGET_S, faults=(), progress: bool = False) -> pd.DataFrame:
    """One closed-loop experiment on a fresh plant (all fluid at the first reference level)."""
    if variant not in VARIANTS:
        raise ValueError(f"run: unknown plant variant {variant!r}; expected one of {sorted(VARIANTS)}")
    if delay is None:
        delay = 0 if controller.period_s == 1 else MPC_DELAY_S
    plant = TCUPlant(VARIANTS[variant], seed=seed, T0=profile.levels[0])
    return run_closed_loop(plant, controller, profile, int(profile.duration), delay=delay, budget_s=budget_s,
                           faults=faults, progress=progress)


def run_all(controllers: dict, profile: Steps, seed: int, **kwargs) -> dict[str, pd.DataFrame]:
    """:func:`run` for every controller, on plants with the same seed."""
    return {name: run(c, profile, seed, **kwargs) for name, c in controllers.items()}


def results_table(logs: dict[str, pd.DataFrame], lam: float = 50.0, t0_min: float = 10.0,
                  t_end_min: float = 56.0, budget_s: float = BUDGET_S) -> pd.DataFrame:
    """Table 1: tracking, energy and total cost per controller, with the paper's numbers beside ours.

    Only quantities that do not depend on wall times enter (so the table is byte-reproducible), plus the
    flag ``near_budget`` that says whether any solve took more than half of the budget.
    """
    rows = []
    for name, log in logs.items():
        c = metrics.costs(log, lam=lam, t0_min=t0_min, t_end_min=t_end_min)
        s = metrics.solver_statistics(log, budget_s=budget_s)
        paper = metrics.PAPER_TABLE.get(name, {})
        rows.append({"controller": name, "tracking": c["tracking"], "energy": c["energy"],
                     "total": c["total"], "paper_tracking": paper.get("tracking", np.nan),
                     "paper_energy": paper.get("energy", np.nan), "paper_total": paper.get("total", np.nan),
                     "fallbacks": s["fallbacks"],
                     "budget_overruns": s["budget_overruns"], "near_budget": s["near_budget"]})
    return pd.DataFrame(rows)


def solver_table(logs: dict[str, pd.DataFrame], budget_s: float = BUDGET_S) -> pd.DataFrame:
    """Per-controller solver statistics (wall times: these vary from run to run and machine to machine)."""
    return pd.DataFrame([{"controller": name, **metrics.solver_statistics(log, budget_s=budget_s)}
                         for name, log in logs.items()])


def to_markdown(table: pd.DataFrame) -> str:
    """Table 1 as Markdown (ours and the paper's side by side), two decimals as in the paper."""
    lines = ["| controller | tracking | energy | total | paper tracking | paper energy | paper total |",
             "|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        lines.append(f"| {r.controller} | {r.tracking:.2f} | {r.energy:.2f} | {r.total:.2f} | "
                     f"{r.paper_tracking:.2f} | {r.paper_energy:.2f} | {r.paper_total:.2f} |")
    return "\n".join(lines) + "\n"


def to_latex(table: pd.DataFrame) -> str:
    """Table 1 as a LaTeX booktabs tabular (lowest cost of each column in bold, as in the paper)."""
    best = {c: table[c].idxmin() for c in ("tracking", "energy", "total")}

    def cell(i, c):
        v = f"{table.loc[i, c]:.2f}"
        return f"$\\mathbf{{{v}}}$" if best[c] == i else f"${v}$"

    lines = [r"\begin{tabular}{lccc ccc}", r"\toprule",
             r" & \multicolumn{3}{c}{this study (simulated TCU)} & \multicolumn{3}{c}{paper (real TCU)} \\",
             r"\cmidrule(lr){2-4}\cmidrule(lr){5-7}",
             r"Controller & Tracking & Energy & Total & Tracking & Energy & Total \\", r"\midrule"]
    for i in table.index:
        r = table.loc[i]
        lines.append(f"{r.controller} & {cell(i, 'tracking')} & {cell(i, 'energy')} & {cell(i, 'total')} & "
                     f"${r.paper_tracking:.2f}$ & ${r.paper_energy:.2f}$ & ${r.paper_total:.2f}$ \\\\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def write_results(folder: str | Path, table: pd.DataFrame, solver: pd.DataFrame | None = None) -> list[Path]:
    """Write ``table1.csv``, ``table1.md``, ``table1.tex`` (and ``solver_stats.csv``) atomically.

    ``table1.csv`` holds full precision (``%.10g``) and is byte-reproducible; ``solver_stats.csv`` holds wall
    times and is not.
    """
    folder = Path(folder)
    out = [io.write_csv(folder / "table1.csv", table),
           io.write_text(folder / "table1.md", to_markdown(table)),
           io.write_text(folder / "table1.tex", to_latex(table))]
    if solver is not None:
        out.append(io.write_csv(folder / "solver_stats.csv", solver, float_format="%.4g"))
    return out


def delay_study(nnarx: NNARX, profile: Steps, seed: int, delays=(0, 1, 3), t0_min: float = 10.0,
                t_end_min: float = 56.0, horizon: int = 30, lam: float = 50.0, **kwargs) -> pd.DataFrame:
    """NN-MPC costs for several fixed computation delays [s] (the paper's Section V remark)."""
    rows = []
    for d in delays:
        log = run(MPC(nnarx, horizon=horizon, lam=lam), profile, seed, delay=d, **kwargs)
        rows.append({"delay_s": d, **metrics.costs(log, lam=lam, t0_min=t0_min, t_end_min=t_end_min)})
    return pd.DataFrame(rows)


def seed_study(linear: LinearModel, nnarx: NNARX, Kp: float, Ki: float, profile: Steps, seeds,
               t0_min: float = 10.0, t_end_min: float = 56.0, horizon: int = 30, lam: float = 50.0,
               **kwargs) -> pd.DataFrame:
    """Costs of every controller on plants with several seeds (noise, drift, calibration bias).

    Returns one row per (seed, controller); :func:`paired_summary` turns it into means and paired
    differences.
    """
    rows = []
    for s in seeds:
        controllers = make_controllers(linear, nnarx, Kp, Ki, horizon=horizon, lam=lam)
        for name, log in run_all(controllers, profile, int(s), **kwargs).items():
            rows.append({"seed": int(s), "controller": name,
                         **metrics.costs(log, lam=lam, t0_min=t0_min, t_end_min=t_end_min)})
    return pd.DataFrame(rows)


def paired_summary(study: pd.DataFrame, baseline: str = "PI") -> pd.DataFrame:
    """Mean and standard deviation of each cost over seeds, and the mean paired difference to ``baseline``.

    The difference is paired (same seed, same noise), so its spread is much smaller than the spread of the
    costs themselves; ``wins`` counts the seeds on which the controller beat the baseline.
    """
    rows = []
    base = study[study.controller == baseline].set_index("seed")
    for name, g in study.groupby("controller", sort=False):
        g = g.set_index("seed")
        row = {"controller": name, "seeds": len(g)}
        for c in ("tracking", "energy", "total"):
            d = g[c] - base[c]
            row[f"{c} mean"] = g[c].mean()
            row[f"{c} sd"] = g[c].std(ddof=1) if len(g) > 1 else np.nan
            row[f"{c} - {baseline}"] = d.mean()
            row[f"{c} wins"] = int((d < 0).sum())
        rows.append(row)
    return pd.DataFrame(rows)


README_BEGIN = "<!-- results:begin (written by notebooks/05_experiments.ipynb; do not edit by hand) -->"
README_END = "<!-- results:end -->"


def update_readme(readme: str | Path, block: str) -> Path:
    """Replace the text between :data:`README_BEGIN` and :data:`README_END` in ``readme`` with ``block``.

    Raises
    ------
    ValueError
        The markers are missing (the README is not touched).
    """
    readme = Path(readme)
    text = readme.read_text()
    i, j = text.find(README_BEGIN), text.find(README_END)
    if i < 0 or j < i:
        raise ValueError(f"{readme}: results markers not found ({README_BEGIN!r} ... {README_END!r})")
    new = text[:i + len(README_BEGIN)] + "\n" + block.strip("\n") + "\n" + text[j:]
    return io.write_text(readme, new)


def summary_markdown(summary: pd.DataFrame, baseline: str = "PI") -> str:
    """:func:`paired_summary` as a Markdown table (mean cost, and mean paired difference with wins)."""
    lines = [f"| controller | tracking | energy | total | total - {baseline} | total wins |",
             "|---|---|---|---|---|---|"]
    for r in summary.to_dict("records"):
        lines.append(f"| {r['controller']} | {r['tracking mean']:.2f} | {r['energy mean']:.2f} | "
                     f"{r['total mean']:.2f} | {r[f'total - {baseline}']:+.2f} | "
                     f"{r['total wins']}/{r['seeds']} |")
    return "\n".join(lines)


def delay_markdown(table: pd.DataFrame) -> str:
    """:func:`delay_study` as a Markdown table."""
    lines = ["| delay [s] | tracking | energy | total |", "|---|---|---|---|"]
    for r in table.itertuples():
        lines.append(f"| {r.delay_s} | {r.tracking:.2f} | {r.energy:.2f} | {r.total:.2f} |")
    return "\n".join(lines)


#: The paper's ordering (Table 1): which controller has the lowest cost of each kind.
PAPER_ORDER = {"tracking": "PI", "energy": "NN-MPC", "total": "NN-MPC"}


def ordering_verdict(table: pd.DataFrame) -> str:
    """One sentence per cost: which controller is lowest here, and whether the paper's ordering holds."""
    low = {c: table.loc[table[c].idxmin(), "controller"] for c in PAPER_ORDER}
    return " ".join(f"Lowest {c}: {low[c]} (paper: {PAPER_ORDER[c]}; "
                    f"{'holds' if low[c] == PAPER_ORDER[c] else 'does not hold'})." for c in PAPER_ORDER)


def readme_block(table: pd.DataFrame, summary: pd.DataFrame, delay_table: pd.DataFrame, seed: int,
                 window: tuple[float, float]) -> str:
    """The README's results section, written by notebook 05 from the run's numbers."""
    per = lambda col: ", ".join(f"{r.controller} {getattr(r, col)}" for r in table.itertuples())
    n_seeds = int(summary["seeds"].max())
    return ("### Table 1 on the simulated TCU\n\n" + to_markdown(table) + "\n" + ordering_verdict(table) +
            f" Plant seed {seed}; costs averaged over [{window[0]:g}, {window[1]:g}) min; fallbacks: "
            f"{per('fallbacks')}; budget overruns: {per('budget_overruns')}; any solve near the budget: "
            f"{'yes' if table.near_budget.any() else 'no'}.\n\n"
            f"Over {n_seeds} plant seeds (mean cost, and mean paired difference to PI; wins = seeds on which "
            "the controller beat PI):\n\n" + summary_markdown(summary) + "\n\n"
            f"NN-MPC with other computation delays (seed {seed}):\n\n" + delay_markdown(delay_table) + "\n\n"
            + delay_verdict(table, delay_table) + "\n")


def delay_verdict(table: pd.DataFrame, delay_table: pd.DataFrame) -> str:
    """How the NN-MPC's total cost at each delay compares with the PI's (from the run's numbers)."""
    pi_total = float(table.loc[table.controller == "PI", "total"].iloc[0])
    parts = [f"{r.delay_s} s: {r.total:.2f} ({'below' if r.total < pi_total else 'above'} PI's "
             f"{pi_total:.2f})" for r in delay_table.itertuples()]
    return "NN-MPC total cost by delay: " + "; ".join(parts) + "."
