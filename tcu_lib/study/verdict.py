"""The sensitivity study's verdict in words, written from its results files (notebook 07, README).

Every number and every claim of the text comes from the files notebook 07 writes into its results folder
(:data:`FILES`), so the README's block is a function of the committed results: :func:`sensitivity_text`
renders it, notebook 07 writes it between the README's markers, and ``tests/test_prose.py`` renders it again
from the committed ``results/`` and fails when the README says something else. The sentences are chosen by
the numbers (which controller is lowest, which cells are cheaper, dearer or undecided after the family
correction), not written around them.

A cell's verdict is *cheaper* or *dearer* when its interval of the NN-MPC's total minus the PI's excludes 0
(per cell), and *after Holm* when Holm's adjusted p-value over all cells of the map is below the level too
(:mod:`tcu_lib.study.stats`); otherwise *undecided*.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import io

#: The results files the text is written from (in notebook 07's results folder).
FILES = ("sensitivity_table1.csv", "verdict_map.csv", "verdict_changes.csv", "delay.csv", "front.csv",
         "sensitivity_meta.json")
#: Written unless the study's intervals are the percentile bootstrap (which :func:`~tcu_lib.study.stats.
#: calibration` does not simulate): the interval's coverage and Holm's family error by simulation.
CALIBRATION = "interval_calibration.csv"
#: Names of the interval methods in words.
METHOD_WORDS = {"t-hall": "the union of Student's t and Hall's skewness-corrected t",
                "hall": "Student's t with Hall's skewness correction", "t": "Student's t",
                "percentile": "the percentile bootstrap"}


def write_meta(folder: str | Path, meta: dict[str, Any]) -> Path:
    """Write ``sensitivity_meta.json`` (the study's settings and figures the tables do not hold; a NaN is
    written as null)."""
    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, float) and v != v:
            return None
        return v

    return io.write_json(Path(folder) / "sensitivity_meta.json", clean(meta))


def load(folder: str | Path) -> dict[str, Any]:
    """The results files of :data:`FILES` from ``folder`` (frames and the meta dictionary).

    Raises
    ------
    FileNotFoundError
        A file is missing (its name and the folder are in the message).
    """
    folder = Path(folder)
    missing = [f for f in FILES if not (folder / f).is_file()]
    if missing:
        raise FileNotFoundError(f"sensitivity_text: {folder} lacks {missing} (run notebook 07 into it)")
    out: dict[str, Any] = {f.split(".")[0]: pd.read_csv(folder / f) for f in FILES if f.endswith(".csv")}
    out["meta"] = json.loads((folder / "sensitivity_meta.json").read_text())
    cal = folder / CALIBRATION
    out["interval_calibration"] = pd.read_csv(cal) if cal.is_file() else None
    return out


def fmt_ci(mean: float, low: float, high: float) -> str:
    """``+1.23 [+0.50, +2.01]``."""
    return f"{mean:+.2f} [{low:+.2f}, {high:+.2f}]"


def _cells(part: pd.DataFrame) -> str:
    return "; ".join(f"{r['row']}, steps {r['steps']}: {fmt_ci(r['total - PI'], r['ci_low'], r['ci_high'])}"
                     for r in part.to_dict("records"))


def _counts(col: pd.Series) -> str:
    n = col.value_counts()
    return (f"cheaper in {int(n.get('cheaper', 0))}, dearer in {int(n.get('dearer', 0))}, undecided in "
            f"{int(n.get('undecided', 0))}")


def _join(words: Sequence[str], sep: str = ", ") -> str:
    words = list(words)
    if not words:
        return "none"
    return words[0] if len(words) == 1 else sep.join(words[:-1]) + " and " + words[-1]


def _cell_names(part: pd.DataFrame) -> str:
    return _join([f"{r['row']} at {r['steps']}" for r in part.to_dict("records")], "; ")


def table1_markdown(t1: pd.DataFrame, n: int) -> list[str]:
    """Table 1 over the plant seeds, with each row's interval and its verdict after Holm's adjustment."""
    lines = [f"**Table 1 over {n} plant seeds** (mean costs; total minus PI's, seed-paired, with its 95 % "
             "interval; *after Holm*: the difference's sign where Holm's adjusted p-value over the table's "
             "comparisons is below 5 %, else undecided; share of seeds won):", "",
             "| controller | tracking | energy | total | total - PI [95 % CI] | after Holm | wins |",
             "|---|---|---|---|---|---|---|"]
    for r in t1.to_dict("records"):
        pi = r["controller"] == "PI"
        diff = "" if pi else fmt_ci(r["total - PI"], r["total ci_low"], r["total ci_high"])
        holm = "" if pi else _word(r["total - PI"], bool(r["total significant_holm"]), "dearer", "cheaper")
        wins = "" if pi else f"{r['total wins']:.0%}"
        lines.append(f"| {r['controller']} | {r['tracking mean']:.2f} | {r['energy mean']:.2f} | "
                     f"{r['total mean']:.2f} | {diff} | {holm} | {wins} |")
    return lines


def _word(mean: float, significant: bool, up: str, down: str) -> str:
    return "undecided" if not significant else (up if mean > 0 else down)


def sensitivity_text(folder: str | Path) -> str:
    """The README's block of notebook 07, from the results files in ``folder`` (module notes)."""
    d = load(folder)
    t1, vmap, changes, delays, front, meta = (d["sensitivity_table1"], d["verdict_map"], d["verdict_changes"],
                                              d["delay"], d["front"], d["meta"])
    cal = d["interval_calibration"]
    n1 = int(t1.n.max())
    method = METHOD_WORDS[meta["method"]]
    lines = table1_markdown(t1, n1)
    # ---- the map -----------------------------------------------------------------------------------------
    cells, seeds = len(vmap), int(meta["map_seeds"])
    lines += ["", f"**Verdict map** ({cells} cells of {seeds} plant seeds each; 95 % intervals by {method}; "
              f"step size implied by the paper's tracking/energy ratio: {meta['implied_size_K']:.1f} K). The "
              f"row's MPC against the PI, cell by cell: {_counts(vmap.verdict)}; after Holm's adjustment "
              f"over the {cells} cells: {_counts(vmap.verdict_holm)}."]
    for word in ("cheaper", "dearer"):
        part = vmap[vmap.verdict_holm == word]
        if len(part):
            lines += ["", f"{'Cheaper' if word == 'cheaper' else 'Dearer'} than the PI after Holm: "
                      f"{_cells(part)}."]
    only = vmap[(vmap.verdict != "undecided") & (vmap.verdict_holm == "undecided")]
    if len(only):
        lines += ["", f"Significant cell by cell but not after Holm: {_cells(only)}."]
    for label, why in meta.get("skipped", {}).items():
        lines += ["", f"Row left out of the map: {label} (its identification data do not support eq. (4): "
                  f"{why.split(';')[0]})."]
    # ---- what changed and the reference grid -------------------------------------------------------------
    old = int(meta["old_seeds"])
    kept = int((changes.old == changes.holm).sum())
    kept_decided = int(((changes.old == changes.holm) & (changes.holm != "undecided")).sum())
    lost = changes[(changes.old != "undecided") & (changes.holm == "undecided")]
    gained = changes[(changes.old == "undecided") & (changes.holm != "undecided")]
    decided = (changes.old != "undecided") & (changes.holm != "undecided")
    flipped = changes[decided & (changes.old != changes.holm)]
    via = changes[(changes.old != "undecided") & (changes["interval, old seeds"] == "undecided")]
    had, has = int((changes.old != "undecided").sum()), int((changes.holm != "undecided").sum())
    lines += ["", f"**What changed.** Read as the map was read before (its first {old} plant seeds a cell, "
              f"the percentile bootstrap), {had} of the {cells} cells had a verdict; now "
              f"({seeds} seeds, {method}, Holm) {has} have one. "
              f"{kept_decided} cells kept a verdict, {len(lost)} lost it"
              + (f" ({_cell_names(lost)})" if len(lost) else "")
              + f", {len(gained)} gained one"
              + (f" ({_cell_names(gained)})" if len(gained) else "")
              + f", {len(flipped)} changed sign and {kept - kept_decided} stayed undecided. Of the verdicts "
              f"lost, {len(via.index.intersection(lost.index))} go already with the interval on the same "
              f"{old} seeds: the percentile bootstrap was too narrow for them; the rest go with the seeds "
              "and the family correction."]
    if cal is not None:
        lines += ["", _calibration_sentence(cal, meta, seeds)]
    if "agrees" in changes:
        nref = int(meta["reference_seeds"])
        agree = changes[changes.agrees.astype(bool)]
        differ = changes[~changes.agrees.astype(bool)]
        differs = [f"{r['row']} at {r['steps']} ({r['holm']} here, {r['reference holm']} there)"
                   for r in differ.to_dict("records")]
        opposite = int(((changes.holm == "cheaper") & (changes["reference holm"] == "dearer")).sum()
                       + ((changes.holm == "dearer") & (changes["reference holm"] == "cheaper")).sum())
        lines += ["", f"**Against the reference grid** ({nref} plant seeds a cell, the same cells): the "
                  f"map's verdict after Holm agrees in {len(agree)} of {cells} cells"
                  + (f"; it differs in {_join(differs, '; ')}" if differs else "")
                  + f". In {opposite} of them the two grids call a cell the opposite way (one cheaper, the "
                  "other dearer). Cell by cell (no correction) the verdicts agree in "
                  f"{int(changes['agrees per cell'].astype(bool).sum())} of {cells}."]
    # ---- the delay hypothesis ------------------------------------------------------------------------------
    dd = delays[delays.delay != "1 s"]
    parts = "; ".join(f"{r['delay']}, steps {r['steps']}: "
                      f"{fmt_ci(r['tracking - 1 s'], r['tracking ci_low'], r['tracking ci_high'])}"
                      + ("" if r["tracking significant_holm"] else " (undecided after Holm)")
                      for r in dd.to_dict("records"))
    lines += ["", "**Delay hypothesis** (NN-MPC tracking with its input 0 or 3 s after the measurement "
              f"instead of 1 s, seed-paired change [K^2]): {parts}."]
    lines += ["", "**The verdict in a few sentences** (written from the tables above):", ""]
    lines += [f"- {s}" for s in _sentences(t1, vmap, delays, front, meta)]
    return "\n".join(lines)


def _shape_words(skewness: float) -> str:
    """Words for a sample skewness: within 0.5 of 0 is close to symmetric (a normal sample of the map's size
    has a sampling spread of about that; :data:`tcu_lib.study.stats.POPULATIONS` starts its skewed shapes
    at 1)."""
    if abs(skewness) < 0.5:
        return "close to symmetric"
    return f"{'right' if skewness > 0 else 'left'}-skewed, as some of the simulated shapes"


def _calibration_sentence(cal: pd.DataFrame, meta: dict[str, Any], seeds: int) -> str:
    """What the simulation says of the interval at the study's numbers of seeds, and the study's own shape."""
    sym = cal[cal.skewness == 0]
    skew = cal[cal.skewness != 0]
    at = cal[cal.n == seeds]
    shape = meta.get("shape") or {}
    own = ""
    if shape.get("skewness") is not None:
        own = (f" The map's own seed-paired differences have a skewness of {shape['skewness']:+.2f} and an "
               f"excess kurtosis of {shape['excess_kurtosis']:+.2f} ({shape['values']} values, each cell "
               f"standardised): {_shape_words(shape['skewness'])}.")
    return ("**The interval, checked** (`tcu_lib.study.stats.calibration`, "
            "results/interval_calibration.csv): at "
            f"{_join([str(n) for n in sorted(set(cal.n))])} seeds it covers the true mean in "
            f"{cal.coverage.min():.1%}-{cal.coverage.max():.1%} of simulated cells at 95 % nominal, over "
            f"symmetric, light- and heavy-tailed and skewed differences; Holm's adjustment over "
            f"{int(meta.get('calibration_family', 0))} null cells calls any of them significant in "
            f"{sym[sym.n == seeds].family_error.max():.1%} of the maps or fewer for symmetric differences at "
            f"{seeds} seeds, and in up to {skew[skew.n == seeds].family_error.max():.1%} for strongly skewed "
            f"ones (an exponential's skewness of 2; {at.family_error.max():.1%} at most over all "
            f"shapes).{own}")


def _sentences(t1: pd.DataFrame, vmap: pd.DataFrame, delays: pd.DataFrame, front: pd.DataFrame,
               meta: dict[str, Any]) -> list[str]:
    """The short verdict, every claim chosen by the numbers."""
    out = []
    n1 = int(t1.n.max())
    rows = t1.set_index("controller")
    paper = [c for c in ("PI", "Linear MPC, MLE noise model", "NN-MPC") if c in rows.index]
    best = rows.loc[paper, "total mean"].idxmin()
    nn = rows.loc["NN-MPC"]
    nn_word = _word(nn["total - PI"], bool(nn["total significant_holm"]), "dearer than the PI",
                    "cheaper than the PI")
    nn_word = "neither cheaper nor dearer than the PI" if nn_word == "undecided" else nn_word
    holds = "holds" if best == "NN-MPC" and nn_word == "cheaper than the PI" else "does not hold"
    out.append(f"On the study's profile (steps of 8-20 K) over {n1} plant seeds the lowest mean total of the "
               f"paper's three rows is the {best}'s ({rows.loc[best, 'total mean']:.2f}); the NN-MPC is "
               f"{nn_word} after Holm ({fmt_ci(nn['total - PI'], nn['total ci_low'], nn['total ci_high'])}, "
               f"lower on {nn['total wins']:.0%} of the seeds). The paper's ordering of the totals (NN-MPC "
               f"lowest) {holds} here.")
    extra = []
    for c in rows.index:
        if c in paper:
            continue
        r = rows.loc[c]
        extra.append(f"{c}: {_word(r['total - PI'], bool(r['total significant_holm']), 'dearer', 'cheaper')} "
                     f"({fmt_ci(r['total - PI'], r['total ci_low'], r['total ci_high'])})")
    if extra:
        out.append("Beyond the paper's rows, against the PI after Holm: " + "; ".join(extra) + ".")
    # step size, per column of the map, the rows that change the controller's conditions
    cols = list(dict.fromkeys(vmap.steps))
    per = []
    for c in cols:
        v = vmap[vmap.steps == c].verdict_holm.value_counts()
        per.append(f"steps of {c}: cheaper in {int(v.get('cheaper', 0))}, dearer in "
                   f"{int(v.get('dearer', 0))}, "
                   f"undecided in {int(v.get('undecided', 0))} of {int(v.sum())} rows")
    out.append("By step size, after Holm: " + "; ".join(per) + ".")
    large = vmap[vmap.steps == "8-20 K"]
    base = large[large.row == "baseline"]
    if len(base):
        b = base.iloc[0]
        word = {"cheaper": "cheaper than the PI", "dearer": "dearer than the PI"}.get(
            b["verdict_holm"], "neither cheaper nor dearer than the PI")
        out.append(f"At the baseline with steps of 8-20 K the NN-MPC is {word} after Holm "
                   f"({fmt_ci(b['total - PI'], b['ci_low'], b['ci_high'])}); rows where it is cheaper there: "
                   f"{_join(list(large[large.verdict_holm == 'cheaper'].row))}; dearer: "
                   f"{_join(list(large[large.verdict_holm == 'dearer'].row))}.")
    seeds = large[large.row.str.startswith("NNARX seed") | (large.row == "baseline")]
    if len(seeds) > 1:
        out.append(f"The NNARX training seed (0-{len(seeds) - 1}) moves the 8-20 K cell between "
                   f"{seeds['total - PI'].min():+.2f} and {seeds['total - PI'].max():+.2f}.")
    d = delays[(delays.delay != "1 s")]
    if len(d):
        lo = d[d.delay == "0 s"]
        if len(lo):
            sig = lo["tracking significant_holm"].astype(bool)
            if (lo["tracking - 1 s"] < 0).all() and sig.all():
                dirn = "lowers the NN-MPC's tracking at every step size, significantly after Holm"
            elif (lo["tracking - 1 s"] < 0).all():
                dirn = ("lowers the NN-MPC's tracking at every step size (not significantly everywhere after "
                        "Holm)")
            else:
                dirn = "does not lower the NN-MPC's tracking at every step size"
            changes_0 = [f"{r['steps']}: {r['tracking - 1 s']:+.2f}" for r in lo.to_dict("records")]
            out.append(f"The paper's delay hypothesis: an input 0 s instead of 1 s after the measurement "
                       f"{dirn} ({_join(changes_0, '; ')} K^2).")
    f = front[(front.controller == "NN-MPC") & (front.lam > 0)]
    if len(f):
        b = f.loc[f.total.idxmin()]
        out.append(f"The front: over lambda {f.lam.min():g}-{f.lam.max():g} the NN-MPC's energy spans "
                   f"{f.energy.min():.2f}-{f.energy.max():.2f} and its tracking {f.tracking.min():.2f}-"
                   f"{f.tracking.max():.2f} ({int(f.seeds.max())} "
                   f"seed{'s' if int(f.seeds.max()) != 1 else ''}); "
                   f"its lowest total is at lambda "
                   f"{b.lam:g} ({b.total:.2f}).")
    return out


def shape_of_differences(diffs: pd.DataFrame, value: str = "difference", by: Sequence[str] = ("row", "steps")
                         ) -> dict[str, float]:
    """Pooled skewness and excess kurtosis of the seed-paired differences, each cell standardised by its
    own mean and standard deviation (the shape the interval must cover; :mod:`tcu_lib.study.stats`)."""
    z = []
    for _, g in diffs.groupby(list(by), sort=True):
        v = g[value].to_numpy(dtype=float)
        if len(v) > 2 and v.std(ddof=1) > 0:
            z.append((v - v.mean()) / v.std(ddof=1))
    if not z:
        return {"skewness": float("nan"), "excess_kurtosis": float("nan"), "values": 0}
    a = np.concatenate(z)
    c = a - a.mean()
    m2 = float((c ** 2).mean())
    return {"skewness": float((c ** 3).mean() / m2 ** 1.5),
            "excess_kurtosis": float((c ** 4).mean() / m2 ** 2 - 3), "values": int(a.size)}


#: The files of the README's headline (notebook 05's Table 1 beside notebook 07's files).
HEADLINE_FILES = ("table1.csv", "table1_provenance.json", "sensitivity_table1.csv", "verdict_map.csv",
                  "sensitivity_meta.json")


def headline_text(folder: str | Path) -> str:
    """The README's headline, from the results files in ``folder``: Table 1 of one run with the paper's
    numbers beside ours, and what the study over seeds and conditions says of the paper's claim (the
    details: docs/results.md)."""
    folder = Path(folder)
    missing = [f for f in HEADLINE_FILES if not (folder / f).is_file()]
    if missing:
        raise FileNotFoundError(f"headline_text: {folder} lacks {missing} (run notebooks 05 and 07 into it)")
    t = pd.read_csv(folder / "table1.csv")
    t1 = pd.read_csv(folder / "sensitivity_table1.csv").set_index("controller")
    vmap = pd.read_csv(folder / "verdict_map.csv")
    meta = json.loads((folder / "sensitivity_meta.json").read_text())
    seed = json.loads((folder / "table1_provenance.json").read_text())["parameters"]["seed"]

    def paper(v: float) -> str:
        return "–" if pd.isna(v) else f"{v:.2f}"

    lines = [f"**Table 1 on the simulated TCU** (one run, plant seed {seed}; beside it the paper's Table 1, "
             "measured on a real unit with a profile it does not publish, so only the orderings compare):",
             "",
             "| controller | tracking | energy | total | paper: tracking | energy | total |",
             "|---|---|---|---|---|---|---|"]
    for r in t.to_dict("records"):
        lines.append(f"| {r['controller']} | {r['tracking']:.2f} | {r['energy']:.2f} | {r['total']:.2f} | "
                     f"{paper(r['paper_tracking'])} | {paper(r['paper_energy'])} | "
                     f"{paper(r['paper_total'])} |")
    paper_rows = [c for c in ("PI", "Linear MPC, MLE noise model", "NN-MPC") if c in set(t.controller)]
    one = t.set_index("controller").loc[paper_rows]
    best, best_energy = one.total.idxmin(), one.energy.idxmin()
    nn = t1.loc["NN-MPC"]
    word = _word(nn["total - PI"], bool(nn["total significant_holm"]), "dearer", "cheaper")
    word = {"dearer": "higher than the PI's", "cheaper": "lower than the PI's"}.get(
        word, "neither lower nor higher than the PI's")
    n1, cells = int(t1.n.max()), len(vmap)
    v = vmap.verdict_holm.value_counts()
    small = vmap[vmap.steps == "4-5 K"].verdict_holm
    large = vmap[vmap.steps == "8-20 K"].verdict_holm
    holds = {True: "holds", False: "does not hold"}
    lines += ["", f"- In this run the paper's energy ranking {holds[best_energy == 'NN-MPC']} (lowest energy "
              f"of the paper's rows: {best_energy}; the paper's: NN-MPC) and its total ranking "
              f"{holds[best == 'NN-MPC']} (lowest total: {best}; the paper's: NN-MPC).",
              f"- Over {n1} plant seeds the NN-MPC's total is {word} after Holm's correction "
              f"({fmt_ci(nn['total - PI'], nn['total ci_low'], nn['total ci_high'])}).",
              f"- Over {cells} conditions of the verdict map ({int(meta['map_seeds'])} seeds each) the "
              f"NN-MPC (or its offset-free form, a row of the map) is cheaper than the PI in "
              f"{int(v.get('cheaper', 0))}, dearer in {int(v.get('dearer', 0))} and undecided in "
              f"{int(v.get('undecided', 0))} after Holm's correction: cheaper in "
              f"{int((small == 'cheaper').sum())} of {len(small)} rows with steps of 4-5 K, in "
              f"{int((large == 'cheaper').sum())} of {len(large)} with steps of 8-20 K."]
    return "\n".join(lines)
