"""Table 1 and the study's generated text: Markdown, LaTeX (booktabs) and CSV, written atomically.

Everything here renders numbers computed by :mod:`tcu_lib.study.experiments`; nothing is computed anew.
The generated blocks of the README and of docs/ lie between the markers of :data:`BLOCKS`;
:mod:`tcu_lib.study.prose` and :mod:`tcu_lib.study.verdict` render them from the results files, and only
``make paper`` writes them (notebooks 05-07 with ``update_readme``, :func:`write_block`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .. import io


def _num(v: float, math_mode: bool = False) -> str:
    """Two decimals as in the paper; a row without a paper value (NaN) shows a dash."""
    if math.isnan(v):
        return "--" if math_mode else "–"
    return f"${v:.2f}$" if math_mode else f"{v:.2f}"


def to_markdown(table: pd.DataFrame) -> str:
    """Table 1 as Markdown (ours and the paper's side by side), two decimals as in the paper."""
    lines = ["| controller | tracking | energy | total | paper tracking | paper energy | paper total |",
             "|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        lines.append(f"| {r.controller} | {r.tracking:.2f} | {r.energy:.2f} | {r.total:.2f} | "
                     f"{_num(r.paper_tracking)} | {_num(r.paper_energy)} | {_num(r.paper_total)} |")
    return "\n".join(lines) + "\n"


def frame_markdown(df: pd.DataFrame, decimals: int = 2) -> str:
    """Any table as Markdown: floats with ``decimals`` decimals, NaN as a dash, booleans as yes/no."""
    def cell(v) -> str:
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return "–" if math.isnan(v) else f"{v:.{decimals}f}"
        return str(v)

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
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
                     f"{_num(r.paper_tracking, True)} & {_num(r.paper_energy, True)} & "
                     f"{_num(r.paper_total, True)} \\\\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def provenance(data_folder: str | Path, model_files: list[str | Path], variant: str,
               parameters: dict) -> dict:
    """What a results table was made from: the plant variant, the data set (its manifest's SHA-256 and each
    experiment's), the model files' SHA-256 and the notebook's parameters (file names only, no folders, so
    the record is the same wherever the study ran)."""
    folder = Path(data_folder)
    manifest = folder / "manifest.json"
    experiments = json.loads(manifest.read_text())["experiments"]
    return {"variant": variant,
            "data": {"manifest_sha256": io.sha256_file(manifest),
                     "experiments": {e["file"]: e["sha256"] for e in experiments}},
            "models": {Path(f).name: io.sha256_file(f) for f in model_files},
            "parameters": {k: v for k, v in parameters.items() if not k.endswith("_dir")}}


def write_results(folder: str | Path, table: pd.DataFrame, solver: pd.DataFrame | None = None,
                  record: dict | None = None) -> list[Path]:
    """Write ``table1.csv``, ``table1.md``, ``table1.tex`` (and ``solver_stats.csv``, and
    ``table1_provenance.json`` from :func:`provenance`) atomically.

    ``table1.csv`` holds full precision (``%.10g``) and is byte-reproducible; ``solver_stats.csv`` holds wall
    times and is not.
    """
    folder = Path(folder)
    out = [io.write_csv(folder / "table1.csv", table),
           io.write_text(folder / "table1.md", to_markdown(table)),
           io.write_text(folder / "table1.tex", to_latex(table))]
    if solver is not None:
        out.append(io.write_csv(folder / "solver_stats.csv", solver, float_format="%.4g"))
    if record is not None:
        out.append(io.write_json(folder / "table1_provenance.json", record))
    return out


@dataclass(frozen=True)
class Block:
    """A generated block of the study's text: ``name``, the repository page that holds it (``page``, relative
    to the study folder's root), and the notebook that writes it. Its markers are :attr:`begin` and
    :attr:`end`."""

    name: str
    page: str
    notebook: str

    @property
    def begin(self) -> str:
        return f"<!-- {self.name}:begin (written by notebooks/{self.notebook}; do not edit by hand) -->"

    @property
    def end(self) -> str:
        return f"<!-- {self.name}:end -->"


#: Every generated block, by name: the README's headline, and the pages of docs/ that hold the rest.
BLOCKS = {b.name: b for b in (
    Block("headline", "README.md", "07_sensitivity.ipynb"),
    Block("results", "docs/results.md", "05_experiments.ipynb"),
    Block("ordering", "docs/results.md", "05_experiments.ipynb"),
    Block("sensitivity", "docs/results.md", "07_sensitivity.ipynb"),
    Block("monitor", "docs/mpc.md", "05_experiments.ipynb"),
    Block("faults", "docs/mpc.md", "06_robustness.ipynb"),
)}
README_BEGIN, README_END = BLOCKS["results"].begin, BLOCKS["results"].end


def write_block(name: str, text: str, root: str | Path) -> Path:
    """Write the generated block ``name`` (:data:`BLOCKS`) into its page under ``root`` (the study folder:
    the repository for ``make paper``; only its full run calls this)."""
    b = BLOCKS[name]
    return update_readme(Path(root) / b.page, text, b.begin, b.end)


def read_block(name: str, root: str | Path) -> str:
    """The text between the markers of block ``name`` in its page under ``root``.

    Raises
    ------
    ValueError
        The page lacks the markers.
    """
    b = BLOCKS[name]
    page = Path(root) / b.page
    text = page.read_text()
    i, j = text.find(b.begin), text.find(b.end)
    if i < 0 or j < i:
        raise ValueError(f"{page}: the markers of block {name!r} are missing ({b.begin!r} ... {b.end!r})")
    return text[i + len(b.begin):j].strip("\n")


def update_readme(readme: str | Path, block: str, begin: str = README_BEGIN, end: str = README_END) -> Path:
    """Replace the text between the markers ``begin`` and ``end`` (default: notebook 05's results block) in
    the page ``readme`` with ``block`` (:func:`write_block` names the page and markers of a block).

    Raises
    ------
    ValueError
        The markers are missing (the README is not touched).
    """
    readme = Path(readme)
    text = readme.read_text()
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"{readme}: results markers not found ({begin!r} ... {end!r})")
    new = text[:i + len(begin)] + "\n" + block.strip("\n") + "\n" + text[j:]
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
    """One sentence per cost: which of the paper's controllers is lowest here, and whether the paper's
    ordering holds; then where each row without a paper value (the deployed linear MPC) ranks."""
    paper = table[table.paper_total.notna()]
    low = {c: paper.loc[paper[c].idxmin(), "controller"] for c in PAPER_ORDER}
    text = " ".join(f"Lowest {c} of the paper's rows: {low[c]} (paper: {PAPER_ORDER[c]}; "
                    f"{'holds' if low[c] == PAPER_ORDER[c] else 'does not hold'})." for c in PAPER_ORDER)
    for r in table[table.paper_total.isna()].itertuples():
        ranks = {c: int((table[c] < getattr(r, c)).sum()) + 1 for c in PAPER_ORDER}
        text += (f" {r.controller} ranks " + ", ".join(f"{ranks[c]} of {len(table)} in {c}" for c in ranks)
                 + ".")
    return text


def hold_markdown(hold: pd.DataFrame) -> str:
    """:func:`tcu_lib.study.noise.hold_energy` per controller as a Markdown table."""
    lines = ["| controller | energy | heating | cooling | plant's need | energy / need |",
             "|---|---|---|---|---|---|"]
    for r in hold.itertuples():
        lines.append(f"| {r.controller} | {r.energy:.2f} | {r.heat:.2f} | {r.cool:.2f} | {r.need:.2f} | "
                     f"{r.ratio:.2f} |")
    return "\n".join(lines)


def readme_block(table: pd.DataFrame, summary: pd.DataFrame, delay_table: pd.DataFrame, seed: int,
                 window: tuple[float, float], hold: pd.DataFrame | None = None,
                 hold_T: float | None = None, hold_min: float | None = None) -> str:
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
            + delay_verdict(table, delay_table) + "\n"
            + ("" if hold is None else f"\nHolding {hold_T:g} degC for {hold_min:g} minutes (energy of eq. "
               f"14 against the plant's steady need, seed {seed}):\n\n" + hold_markdown(hold) + "\n"))


def delay_verdict(table: pd.DataFrame, delay_table: pd.DataFrame) -> str:
    """How the NN-MPC's total cost at each delay compares with the PI's (from the run's numbers)."""
    pi_total = float(table.loc[table.controller == "PI", "total"].iloc[0])
    parts = [f"{r.delay_s} s: {r.total:.2f} ({'below' if r.total < pi_total else 'above'} PI's "
             f"{pi_total:.2f})" for r in delay_table.itertuples()]
    return "NN-MPC total cost by delay: " + "; ".join(parts) + "."
