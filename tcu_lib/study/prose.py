r"""The README's generated blocks of notebooks 05 and 06, written from their results files.

Every number and every claim of a block comes from files the notebooks write into their results folder
(and from the model files of notebook 02), so a block is a function of the committed ``results/`` and
``models/``: a notebook writes its files, renders its block from them with a function of this module and,
in ``make paper``'s full run only, writes it between the README's markers (:mod:`tcu_lib.study.report`);
``tests/test_prose.py`` renders every block again from the committed files and fails when the README says
something else. The sentences are chosen by the numbers (which row is lowest, whether a ratio is above the
hold target, which faults the monitor noticed), not written around them.

=========  ======================  ==========================================================================
block      rendered by             from the files (the notebook that writes them)
=========  ======================  ==========================================================================
results    :func:`results_text`    :data:`RESULTS_FILES` (05)
ordering   :func:`ordering_text`   :data:`ORDERING_FILES` (05), ``identification.json`` and ``models/`` (02)
monitor    :func:`monitor_text`    ``experiments_meta.json`` (05)
faults     :func:`faults_text`     :data:`FAULT_FILES` (06)
=========  ======================  ==========================================================================

Length: the ordering block is a dozen short functions of number-chosen sentences over the same files; kept
in one module so that the block reads in the order it is written.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from .. import io, plant
from ..models.linear import LinearModel
from ..settings import MPC_DELAY_S
from . import experiments as ex
from .audit import DEPLOYED, HOLD_DEPLOYED, HOLD_EQ4, MLE, join, load_identification, sig
from .report import PAPER_ORDER, readme_block

#: Notebook 05's results files (beside ``table1.csv``, ``holds.csv`` and ``plateau_offsets.csv``).
SEED_STUDY, SEED_SUMMARY, DELAY_STUDY = "seed_study.csv", "seed_summary.csv", "delay_study.csv"
HOLD, NOISE_SWEEP, PROFILE_SWEEP = "hold.csv", "noise_sweep.csv", "profile_sweep.csv"
META, HOLDS, PLATEAUS, TABLE1 = "experiments_meta.json", "holds.csv", "plateau_offsets.csv", "table1.csv"
#: The files of the results block and of the ordering block (both notebook 05).
RESULTS_FILES = (TABLE1, SEED_SUMMARY, DELAY_STUDY, HOLD, META)
ORDERING_FILES = (TABLE1, SEED_SUMMARY, DELAY_STUDY, HOLD, HOLDS, NOISE_SWEEP, PROFILE_SWEEP, PLATEAUS, META)
#: Notebook 06's files of the faults block.
FAULTS, FAULTS_META = "faults.csv", "faults_meta.json"
FAULT_FILES = (FAULTS, FAULTS_META)
#: The deployed linear MPC's hold target (issue 11): within this factor of the plant's need.
HOLD_TARGET = 1.5
#: The noise sweep's two dynamics (notebook 05's names).
PAPER_DYNAMICS, LOSS_DYNAMICS = "eq. (4) as in the paper", "with the heat-loss term (deployed)"
PI, NN, MLE_ROW, DEP_ROW = "PI", "NN-MPC", ex.LINEAR_MLE, ex.LINEAR_ALS


def load(folder: str | Path, names, notebook: str = "05") -> dict[str, Any]:
    """The results files ``names`` of ``folder``: CSV files as frames, JSON files as dictionaries, keyed by
    the file name without its suffix.

    Raises
    ------
    FileNotFoundError
        A file is missing (the folder, the files and the notebook that writes them are in the message).
    """
    folder = Path(folder)
    missing = [f for f in names if not (folder / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{folder} lacks {', '.join(missing)}: notebook {notebook} writes them "
                                "(run it into that study folder, or make paper)")
    return {f.rsplit(".", 1)[0]: (pd.read_csv(folder / f) if f.endswith(".csv")
                                  else json.loads((folder / f).read_text())) for f in names}


# ---------------------------------------------------------------------------------------- notebook 05 writes
def experiments_meta(unit, *, seed: int, window: tuple[float, float], n_seeds: int, hold_T: float,
                     hold_min: float, lam: float, monitor: Mapping[str, float], mpc_period_s: float) -> dict:
    """What notebook 05's tables do not hold: its settings, the monitor's check of its fault-free runs
    (``peak_cusum_K``, ``cusum_limit_K``, ``alarm_seconds``, ``runs``) and the unit's closed-form figures
    the text needs (the idle temperature, where pump heat balances the losses, and the loop's transit
    time, :mod:`tcu_lib.plant`)."""
    counts = ("alarm_seconds", "runs")
    return {"seed": int(seed), "window_min": [float(window[0]), float(window[1])], "n_seeds": int(n_seeds),
            "hold_T": float(hold_T), "hold_min": float(hold_min), "lam": float(lam),
            "mpc_period_s": float(mpc_period_s), "mpc_delay_s": float(MPC_DELAY_S),
            "monitor": {k: (int(v) if k in counts else float(v)) for k, v in monitor.items()},
            "plant": {"name": unit.name,
                      "idle_T": float(plant.steady_state_temperature(unit, 0.0, 0.0)["T_feed_true"]),
                      "loop_transit_s": float(plant.loop_transit_time(unit))}}


def write_experiments(folder: str | Path, *, study: pd.DataFrame, summary: pd.DataFrame,
                      delays: pd.DataFrame, hold: pd.DataFrame, sweeps: Mapping[str, pd.DataFrame],
                      profile_costs: pd.DataFrame, meta: Mapping[str, Any]) -> list[Path]:
    """Write the frames notebook 05 has in memory (its seed study and their summary, the delay study, the
    hold at ``meta["hold_T"]``, the noise sweeps with a column ``dynamics``, the profile sweep) and
    :func:`experiments_meta` into ``folder``, atomically."""
    folder = Path(folder)
    sweep = pd.concat([s.assign(dynamics=name) for name, s in sweeps.items()], ignore_index=True)
    sweep = sweep[["dynamics", *[c for c in sweep.columns if c != "dynamics"]]]
    return [io.write_csv(folder / SEED_STUDY, study), io.write_csv(folder / SEED_SUMMARY, summary),
            io.write_csv(folder / DELAY_STUDY, delays), io.write_csv(folder / HOLD, hold),
            io.write_csv(folder / NOISE_SWEEP, sweep), io.write_csv(folder / PROFILE_SWEEP, profile_costs),
            io.write_json(folder / META, dict(meta))]


# ------------------------------------------------------------------------------------ the results block
def results_text(folder: str | Path) -> str:
    """The README's results block (:func:`tcu_lib.study.report.readme_block`) from notebook 05's files."""
    d = load(folder, RESULTS_FILES)
    m = d["experiments_meta"]
    return readme_block(d["table1"], d["seed_summary"], d["delay_study"], seed=m["seed"],
                        window=tuple(m["window_min"]), hold=d["hold"], hold_T=m["hold_T"],
                        hold_min=m["hold_min"])


def monitor_text(folder: str | Path) -> str:
    """The README's monitor block (The MPC, plausibility monitor): notebook 05's check of the limits."""
    m = load(folder, (META,))["experiments_meta"]
    mon = m["monitor"]
    peak, limit = mon["peak_cusum_K"], mon["cusum_limit_K"]
    alarms = ("no fault-free run raises an alarm" if mon["alarm_seconds"] == 0 else
              f"its fault-free runs raise alarms in {mon['alarm_seconds']} seconds")
    return (f"Notebook 05 checks the model check's limit on its fault-free runs ({mon['runs']} runs: Table 1 "
            f"and the seed study over {m['n_seeds']} plant seeds): the largest CUSUM over the seed study is "
            f"{peak:.2f} K against the limit of {limit:g} K ({limit / peak:.1f} times it), and {alarms}.")


# ----------------------------------------------------------------------------------- the ordering block
def _rows(t: pd.DataFrame) -> dict[str, pd.Series]:
    return {r["controller"]: r for _, r in t.iterrows()}


def _place(values: Mapping[str, float], name: str) -> str:
    """Where ``values[name]`` lies among the others: the most, the least or between two of them."""
    v, others = values[name], {k: x for k, x in values.items() if k != name}
    if not others:
        return "the only"
    if v > max(others.values()):
        return "the most"
    if v < min(others.values()):
        return "the least"
    below = max((k for k in others if others[k] < v), key=lambda k: others[k])
    above = min((k for k in others if others[k] >= v), key=lambda k: others[k])
    return f"between {below} and {above}"


def _uses(place: str) -> str:
    """``uses the most energy of the paper's rows``, or ``lies between PI and NN-MPC in energy``."""
    return (f"lies {place} in energy" if place.startswith("between")
            else f"uses {place} energy of the paper's rows")


def _ranked(t: pd.DataFrame, col: str, name: str) -> str:
    rank = int((t[col] < t.loc[t.controller == name, col].iloc[0]).sum()) + 1
    if rank in (1, len(t)):
        return "the lowest" if rank == 1 else "the highest"
    return f"number {rank} from the lowest"


def _seeds(n) -> str:
    return f"{int(n)} seed" + ("" if int(n) == 1 else "s")


def _names(names) -> str:
    """Controller names in italics (their own commas would blur a plain list)."""
    return join([f"*{n}*" for n in names])


def _temps(values) -> str:
    return join([f"{v:g}" for v in values])


def ordering_text(folder: str | Path, models: str | Path, identification: str | Path | None = None) -> str:
    """The README's block "Does the paper's ordering hold on the simulated TCU?" from notebook 05's files in
    ``folder``, notebook 02's models in ``models`` and its ``identification.json`` (in ``identification``,
    default: ``folder``)."""
    d = load(folder, ORDERING_FILES)
    d["ident"] = load_identification(folder if identification is None else identification)
    d["mle"], d["dep"] = (LinearModel.load(Path(models) / f) for f in ("linear.json", "linear_deployed.json"))
    d["rows"], d["summ"], d["hold_rows"] = _rows(d["table1"]), _rows(d["seed_summary"]), _rows(d["hold"])
    d["paper"] = d["table1"][d["table1"].paper_total.notna()]
    out = [f"The block above is written by notebook 05 from the run; what explains it (numbers of that run, "
           f"plant seed {d['experiments_meta']['seed']}, and of notebook 02's models):", ""]
    for bullet in (_tracking, _energy, _mle_row, _deployed_row, _audit, _over_temperatures, _deployed_pays,
                   _offset_free, _condition, _total):
        text = bullet(d)
        if text:
            out.append(text)
    return "\n".join(out)


def _tracking(d: dict) -> str:
    meta, paper, t1 = d["experiments_meta"], d["paper"], d["table1"]
    low = paper.loc[paper.tracking.idxmin()]
    text = (f"- **{low.controller} tracks best of the paper's rows** ({low.tracking:.2f})"
            + (", as in the paper." if low.controller == PAPER_ORDER["tracking"]
               else f"; in the paper the {PAPER_ORDER['tracking']} does."))
    if low.controller == PI:
        text += (f" With a {meta['plant']['loop_transit_s']:.0f} s loop and 1 s control it reacts to every "
                 f"disturbance at once; the MPCs see the plant every {meta['mpc_period_s']:g} s and act "
                 f"{meta['mpc_delay_s']:g} s after measuring.")
    better = t1[(t1.paper_total.isna()) & (t1.tracking < low.tracking)]
    if len(better):
        text += (" Beyond the paper's rows, " + join([f"*{r.controller}* ({r.tracking:.2f})"
                                                      for r in better.itertuples()]) + " track better still.")
    return text


def _energy(d: dict) -> str:
    paper, hold, T_h = d["paper"], d["hold_rows"], d["experiments_meta"]["hold_T"]
    low = paper.loc[paper.energy.idxmin()]
    text = (f"- **{low.controller} uses the least energy of the paper's rows** ({low.energy:.2f})"
            + (", as in the paper." if low.controller == PAPER_ORDER["energy"]
               else f"; in the paper the {PAPER_ORDER['energy']} does."))
    if low.controller == NN and NN in hold:
        r = hold[NN]["ratio"]
        text += (" Its equilibrium (notebook 04, section 1) knows the small duty the unit needs to hold a "
                 f"temperature: holding {T_h:g} °C it spends {r:.2f}x the plant's need instead of correcting "
                 "noise." if abs(r - 1) <= 0.1
                 else f" Holding {T_h:g} °C it spends {r:.2f}x the plant's need.")
    return text


def _mle_row(d: dict) -> str:
    rows, paper, hold, T_h = d["rows"], d["paper"], d["hold_rows"], d["experiments_meta"]["hold_T"]
    if MLE_ROW not in rows:
        return ""
    ours = _place({r.controller: r.energy for r in paper.itertuples()}, MLE_ROW)
    theirs = _place({r.controller: r.paper_energy for r in paper.itertuples()}, MLE_ROW)
    m = d["ident"]["filters"][MLE]
    text = (f"- **The paper's linear MPC {_uses(ours)}** ({rows[MLE_ROW].energy:.2f}; the paper has it "
            f"{theirs}).")
    if "R" in m["on_edge"]:
        text += (" The audit of notebooks 02 and 05 finds the mechanism: maximum likelihood puts the noise "
                 f"of eq. (4) into the random walk $q_1$ of the integrator $x^1$ (q1 = {m['q1']:.2g} K², R "
                 f"at its bound {m['R']:.0e}), because the likelihood is dominated by the model's errors on "
                 "the ramps.")
    else:
        text += f" Its filter: q1 = {m['q1']:.2g} K², R = {m['R']:.2g} K²."
    text += f" The Kalman gain on $\\hat x^1$ is then {m['K1']:.2f}"
    if round(m["K1"], 2) > 1:
        text += (", above 1: every reading, with its noise and 0.1 K steps, moves the estimate of the "
                 "integrator, and the terminal equality of eq. (16) makes the MPC remove each such deviation "
                 "within the horizon whatever lambda is"
                 + (", by cooling when it points up (eq. 4 has no losses that would do it for free) and "
                    "heating afterwards." if d["mle"].T_loss is None else "."))
    else:
        text += "."
    if MLE_ROW in hold:
        h = hold[MLE_ROW]
        text += (f" Holding {T_h:g} °C it spends {h['ratio']:.2f}x what the plant needs ({h['heat']:.2f} "
                 f"heating, {h['cool']:.2f} cooling, against a need of {h['need']:.2f}).")
    return text


def _deployed_row(d: dict) -> str:
    rows, summ, hold, ident, t1 = d["rows"], d["summ"], d["hold_rows"], d["ident"], d["table1"]
    if DEP_ROW not in rows:
        return ""
    f, sensor = ident["filters"][DEPLOYED], (ident.get("unit") or {}).get("sensor_variance_K2")
    lr, loss = ident.get("loss_test"), d["dep"].T_loss is not None
    text = ("- **The deployed linear MPC** (beyond the paper) is the linear MPC an engineer would put on the "
            f"unit, with {'two changes' if loss else 'one change'} to the paper's, decided on the "
            "identification "
            "data alone. *Its noise model*: autocovariance least squares on the settled holds, with R fixed "
            f"from one-second differences of the 1 s logs ({f['R']:.3g} K²"
            + (f", {f['R'] / sensor:.2f}x the sensor's own noise and rounding" if sensor else "")
            + ") and the innovations' autocovariances taken about each hold's own mean (a steady model error "
            f"per hold is not noise; notebook 02 prints those means): q1 = {f['q1']:.3g} K², q2 = "
            f"{f['q2']:.2g} K², q1/R = {f['q1/R']:.2f}, a gain of {f['K1']:.2f} on $\\hat x^1$.")
    if loss:
        why = ("" if lr is None else
               ", because the likelihood-ratio test rejects the paper's model"
               f"{' by far' if lr['p_value'] < 1e-6 else ''} (statistic {lr['statistic']:.0f}, p = "
               f"{lr['p_value']:.0e}; `deployed_structure=\"{ident['deployed_structure']}\"` in notebook 02)")
        text += (" *Its dynamics*: eq. (4) with the heat-loss term $-\\ell (x^1 - T_{loss})$ of "
                 f"`docs/linear_loss.md`{why}.")
    r = rows[DEP_ROW]
    text += (f" Table 1: tracking {r.tracking:.2f}, energy {r.energy:.2f} ({_ranked(t1, 'energy', DEP_ROW)} "
             f"of the {len(t1)} rows), total {r.total:.2f}")
    if DEP_ROW in summ:
        s = summ[DEP_ROW]
        text += (f"; over {_seeds(s['seeds'])} {s['total - PI']:+.2f} "
                 f"{'above' if s['total - PI'] > 0 else 'below'} PI's total ({int(s['total wins'])} of "
                 f"{_seeds(s['seeds'])} below it)")
    text += "."
    if DEP_ROW in hold:
        h = hold[DEP_ROW]
        text += (f" Holding {d['experiments_meta']['hold_T']:g} °C it spends {h['ratio']:.2f}x the plant's "
                 "need"
                 + (", with the heater alone." if h["cool"] == 0 else f" ({h['cool']:.2f} of it cooling)."))
    return text


def _audit(d: dict) -> str:
    sweep, T_h = d["noise_sweep"], d["experiments_meta"]["hold_T"]
    ps, ls = sweep[sweep.dynamics == PAPER_DYNAMICS], sweep[sweep.dynamics == LOSS_DYNAMICS]
    if not len(ps):
        return ""
    costs = ps.ratio.max() > HOLD_TARGET
    flat = bool(len(ls)) and ls.ratio.max() <= HOLD_TARGET
    claim = ("the gain of the filter costs energy only together with the paper's lossless dynamics"
             if costs and flat else "the gain of the filter costs energy with either dynamics" if costs
             else f"no filter of the sweep costs more than {HOLD_TARGET:g}x the need")
    text = f"- **What the audit found** (notebook 05, section 6, and `tcu_lib.study.noise`): {claim}."
    if costs and flat:
        text += (" Without losses every temperature is a steady state at zero input and the model can lower "
                 "$x^1$ only with the cooler, so each upward deviation of the estimate is removed by cooling "
                 "and paid for by heating: the noise is rectified into energy.")
    pairs = zip(ps["q1/R"], ps.ratio, strict=True)
    text += (f" The sweep that changes only the filter's q1 (R and q2 of the deployed filter), holding "
             f"{T_h:g} °C: with the paper's dynamics the hold costs "
             + join([f"{sig(v)}x the need at q1/R = {q:g}" if i == 0 else f"{sig(v)}x at {q:g}"
                     for i, (q, v) in enumerate(pairs)]))
    if len(ls):
        text += (f"; with the heat-loss term {ls.ratio.min():.2f}-{ls.ratio.max():.2f}x at every q1/R from "
                 f"{ls['q1/R'].min():g} to {ls['q1/R'].max():g}"
                 + (", and no cooling at all" if ls.cool.max() == 0
                    else f", cooling at most {ls.cool.max():.2f}"))
    return text + "."


def _over_temperatures(d: dict) -> str:
    """The hold table over temperatures: energy over need per row, and where the need is smallest."""
    holds, idle = d["holds"], d["experiments_meta"]["plant"]["idle_T"]
    temps = sorted(holds["T"].unique())
    if len(temps) < 2:
        return ""
    names = [n for n in (DEP_ROW, MLE_ROW, PI, NN) if n in set(holds.controller)]
    per = lambda n: ", ".join(sig(v) for v in holds[holds.controller == n].sort_values("T").ratio)
    need = holds.groupby("T").need.first()
    t_min = float(need.idxmin())
    text = (f"- **Over temperatures** (notebook 05's hold table, {_temps(temps)} °C), energy over the "
            "plant's need: " + "; ".join(f"*{n}* {per(n)}" for n in names) + ".")
    text += (f" The need is smallest at {t_min:g} °C ({need.min():.3f}, against {need.max():.2f} at "
             f"{float(need.idxmax()):g} °C)")
    if t_min == min(temps, key=lambda T: abs(T - idle)):
        high = [n for n in names if holds[holds.controller == n].set_index("T").ratio.idxmax() == t_min]
        text += (f", the hold nearest the idle temperature of {idle:.1f} °C, where the unit's pump heat "
                 "balances its losses"
                 + (f"; there the ratios of {_names(high)} are their largest" if high else ""))
    return text + "."


def _deployed_pays(d: dict) -> str:
    """What the deployed row pays for its energy: its fitted losses, the holds' mean innovations, its
    offset."""
    t1, hold, ident, dep_m = d["table1"], d["hold_rows"], d["ident"], d["dep"]
    if DEP_ROW not in d["rows"]:
        return ""
    idle, T_h = d["experiments_meta"]["plant"]["idle_T"], d["experiments_meta"]["hold_T"]
    rank = _ranked(t1, "tracking", DEP_ROW)
    text = (f"- **What the deployed row pays instead is tracking** (its Table 1 tracking is {rank} of the "
            f"{len(t1)} rows)." if rank != "the lowest" else
            f"- **The deployed row's tracking** is {rank} of the {len(t1)} rows.")
    slope = (ident.get("unit") or {}).get("loss_slope_per_step")
    if dep_m.T_loss is not None:
        word = "steeper" if slope and dep_m.ell > slope else "flatter"
        text += (f" Its fitted line of losses is {word} than the unit's"
                 + (f" (ell {dep_m.ell:.4f} per step, {dep_m.ell / slope:.1f} times the unit's {slope:.4f})"
                    if slope else "")
                 + f", with $T_{{loss}}$ = {dep_m.T_loss:.0f} °C against the idle temperature of {idle:.1f} "
                   "°C.")
    hi = ident.get("hold_innovations", {})
    if HOLD_DEPLOYED in hi and HOLD_EQ4 in hi:
        a, b = hi[HOLD_DEPLOYED]["max_abs_mean_K"], hi[HOLD_EQ4]["max_abs_mean_K"]
        text += (f" The training holds' mean innovations are {'larger' if a > b else 'smaller'} with it (up "
                 f"to {a:.2f} K against {b:.2f} K with the paper's dynamics).")
    if DEP_ROW in hold:
        h = hold[DEP_ROW]
        others = [n for n in (NN, PI) if n in hold]
        text += ((" Without an integrator in the model it" if dep_m.T_loss is not None else " It")
                 + f" holds {T_h:g} °C with a mean offset of {h['offset']:+.2f} K measured "
                 f"({h['offset_true']:+.2f} K true) and a true mean square error of "
                 f"{h['tracking_true']:.2f} K²"
                 + (" (" + ", ".join(f"{n} {hold[n]['tracking_true']:.2f}" for n in others) + ")"
                    if others else "") + ".")
    return text


def _offset_free(d: dict) -> str:
    """The offset-free rows against their own rows without the option: holds, plateaus, Table 1."""
    holds, plateaus, rows, summ = d["holds"], d["plateau_offsets"], d["rows"], d["summ"]
    pairs = [(b, o) for b, o in ((DEP_ROW, ex.LINEAR_ALS_OF), (NN, ex.NNARX_OF))
             if o in set(holds.controller) and b in set(holds.controller)]
    if not pairs:
        return ""
    big = lambda df, name, col: float(df[df.controller == name][col].abs().max())
    bias = holds.bias
    text = ("- **The offset-free rows** (beyond the paper; notebook 05, section 7). Holding "
            f"{_temps(sorted(holds['T'].unique()))} °C, the largest mean offset from the reference, measured "
            "(true):")
    for b, o in pairs:
        hb, ho = big(holds, b, "offset"), big(holds, o, "offset")
        text += (f" {b} {hb:.2f} K ({big(holds, b, 'offset_true'):.2f} K), with the option {ho:.2f} K "
                 f"({big(holds, o, 'offset_true'):.2f} K)"
                 + ("; the option removes most of the measured offset." if ho < 0.5 * hb else "."))
    text += (f" The feed sensor's calibration bias of this seed is {bias.min():+.2f}"
             + (f" to {bias.max():+.2f}" if bias.max() - bias.min() >= 0.005 else "")
             + " K, which no controller that reads the sensor removes.")
    pl = [(b, o) for b, o in pairs if o in set(plateaus.controller) and b in set(plateaus.controller)]
    if pl:
        text += (" At the ends of the profile's plateaus, the largest measured offset: " + "; ".join(
            f"{b} {big(plateaus, b, 'offset'):.2f} K, with the option {big(plateaus, o, 'offset'):.2f} K"
            for b, o in pl) + ".")
    tab = [f"{o} {rows[o].tracking:.2f} / {rows[o].energy:.2f} / {rows[o].total:.2f} (without the option "
           f"{rows[b].tracking:.2f} / {rows[b].energy:.2f} / {rows[b].total:.2f}"
           + (f"; over the seeds {summ[o]['total - PI']:+.2f} against PI's total" if o in summ else "") + ")"
           for b, o in pairs if o in rows and b in rows]
    if tab:
        text += " Table 1 (tracking / energy / total): " + "; ".join(tab) + "."
    return text


def _condition(d: dict) -> str:
    rows, paper, ident = d["rows"], d["paper"], d["ident"]
    if not all(n in rows for n in (MLE_ROW, DEP_ROW, PI, NN)):
        return ""
    lo, hi = sorted((rows[PI].energy, rows[NN].energy))
    theirs = _place({r.controller: r.paper_energy for r in paper.itertuples()}, MLE_ROW)
    ours = {n: _place({PI: rows[PI].energy, NN: rows[NN].energy, n: rows[n].energy}, n)
            for n in (MLE_ROW, DEP_ROW)}
    gap = rows[DEP_ROW].energy - rows[NN].energy
    reproduced = [n for n in (MLE_ROW, DEP_ROW) if lo < rows[n].energy < hi]
    text = (f"- **Under which condition the paper's ordering holds.** The paper has its linear MPC {theirs} "
            f"in energy. Our paper's row uses {ours[MLE_ROW]} of the three; the deployed row "
            f"{ours[DEP_ROW]}, {abs(gap):.2f} {'below' if gap < 0 else 'above'} NN-MPC at seed "
            f"{d['experiments_meta']['seed']}. ")
    text += ("So the paper's place is reproduced by neither of our rows as they stand; on this plant it "
             "depends on how the linear model's filter and its losses are chosen, which the paper does not "
             "report."
             if not reproduced else f"The paper's place is reproduced by {_names(reproduced)}.")
    prof, pi_total = d["profile_sweep"], rows[PI].total
    below, above = prof[prof.total < pi_total], prof[prof.total >= pi_total]

    def where(p: pd.DataFrame) -> str:
        if not len(p):
            return "for none"
        costs = ", ".join(f"{t:.2f} at {q:g}" for q, t in zip(p["q1/R"], p.total, strict=True))
        return f"for q1/R = {_temps(p['q1/R'])} ({costs})"

    text += (" On the whole profile the deployed MPC's total with filters of other q1/R (its own: "
             f"{ident['filters'][DEPLOYED]['q1/R']:.2f}) is below PI's {pi_total:.2f} {where(below)} and "
             f"above it {where(above)}; we report that curve and do not deploy a filter read off it, since "
             "that would tune the noise model to the closed-loop cost.")
    return text


def _total(d: dict) -> str:
    rows, summ, meta = d["rows"], d["summ"], d["experiments_meta"]
    if NN not in rows or PI not in rows:
        return ""
    pi_total = rows[PI].total
    text = (f"- **Total cost:** NN-MPC {rows[NN].total:.2f} against PI's {pi_total:.2f} "
            f"({rows[NN].total - pi_total:+.2f} at seed {meta['seed']}")
    if NN in summ:
        s = summ[NN]
        text += (f"; over {_seeds(s['seeds'])} {s['total - PI']:+.2f}, lower on {int(s['total wins'])} of "
                 f"{int(s['seeds'])}")
    text += ")."
    delays = d["delay_study"].set_index("delay_s")
    if len(delays) > 1 and meta["mpc_delay_s"] in delays.index:
        base = delays.loc[meta["mpc_delay_s"]]
        parts = [f"{k:g} s after the measurement {r.tracking:.2f}, and its total {r.total:.2f} "
                 f"{'below' if r.total < pi_total else 'above'} PI's"
                 for k, r in delays.iterrows() if k != meta["mpc_delay_s"]]
        text += (" The delay study shows how much of NN-MPC's tracking is the computation delay: with its "
                 f"input {meta['mpc_delay_s']:g} s after the measurement (the study's) its tracking is "
                 f"{base.tracking:.2f}, with the input " + "; ".join(parts)
                 + ". This is the paper's own suspicion, tested.")
    return text


# ---------------------------------------------------------------------------------------------- notebook 06
#: The fault kinds in words (:data:`tcu_lib.loop.faults.KINDS`; ``{v}`` is the fault's value).
FAULT_WORDS = {"sensor_dropout": "a feed-sensor dropout",
               "sensor_stuck": "a frozen logger (both readings stuck)",
               "sensor_spike": "a spike of {v:g} K on the feed sensor",
               "cooling_water_step": "cooling water {v:g} K warmer",
               "heater_degraded": "a heater at {v:.0%} of its power",
               "valve_stuck_closed": "a closed cooling valve",
               "solver_timeout": "a solver that overruns the budget", "solver_failure": "a failing solver",
               "reference_unreachable": "an unreachable reference ({v:g} °C)"}


def write_faults_meta(folder: str | Path, *, seed: int, fault_start_s: int, fault_end_s: int, step_s: float,
                      values: Mapping[str, float | None], cusum_limit_K: float) -> Path:
    """Write notebook 06's settings the fault table does not hold (``faults_meta.json``): the plant seed,
    the fault window, when the reference steps (``step_s``), each kind's value and the CUSUM limit."""
    return io.write_json(Path(folder) / FAULTS_META, {
        "seed": int(seed), "fault_start_s": int(fault_start_s), "fault_end_s": int(fault_end_s),
        "step_s": float(step_s), "cusum_limit_K": float(cusum_limit_K),
        "values": {k: (None if v is None else float(v)) for k, v in values.items()}})


def faults_text(folder: str | Path) -> str:
    """The README's faults block (The MPC, plausibility monitor): what noticed each fault of notebook 06's
    fault table, and when; written from ``faults.csv`` and ``faults_meta.json``."""
    d = load(folder, FAULT_FILES, notebook="06")
    t, meta = d["faults"], d["faults_meta"]
    start, step = meta["fault_start_s"], meta["step_s"] - meta["fault_start_s"]

    def words(kind: str) -> str:
        return FAULT_WORDS.get(kind, kind).format(v=meta["values"].get(kind) or 0.0)

    out = [f"In the fault table (notebook 06, plant seed {meta['seed']}; each fault from {start} to "
           f"{meta['fault_end_s']} s, a reference step {step:g} s after it began; `detected_by` names the "
           "first alarm or fallback):", ""]
    unnoticed = []
    for kind, g in t.groupby("fault", sort=False):
        hit = g[g.detected_after_s.notna()]
        if not len(hit):
            unnoticed.append(words(kind))
            continue
        groups = []
        for by, gg in hit.groupby("detected_by", sort=False):
            s = gg.detected_after_s
            when = ("at once" if s.max() == 0 else f"after {s.min():.0f} s" if s.min() == s.max()
                    else f"after {s.min():.0f}-{s.max():.0f} s")
            groups.append(f"`{by}` under {_names(gg.controller)} {when}")
        w = words(kind)
        text = f"- {w[0].upper() + w[1:]}: " + "; ".join(groups)
        if len(hit) < len(g):
            text += f"; unnoticed under {_names(g[g.detected_after_s.isna()].controller)}"
        if kind == "sensor_stuck" and hit.detected_after_s.min() > step:
            text += (f" ({hit.detected_after_s.min() - step:.0f}-{hit.detected_after_s.max() - step:.0f} s "
                     "after the step: the stuck check needs the actuators at work)")
        if kind == "valve_stuck_closed" and hit.detected_by.str.contains("stuck").any():
            text += (" (a reading that does not move while the actuators work: the monitor cannot tell a "
                     "dead actuator from a stuck sensor, and the safe reaction is harmless there)")
        if kind in ("sensor_stuck", "valve_stuck_closed"):
            text += ("; true tracking during the fault " + ", ".join(
                f"*{r.controller}* {r.tracking_during:.1f} K² ({r.tracking_during_nofault:.1f} without it)"
                for r in g.itertuples()))
        out.append(text + ".")
    if unnoticed:
        out.append(f"- Unnoticed under every controller: {join(unnoticed)} (their innovations stay within "
                   f"the CUSUM limit of {meta['cusum_limit_K']:g} K).")
    return "\n".join(out)


def first_difference(expected: str, actual: str) -> str:
    """Where two texts first differ: the line number and both lines (for a test's message)."""
    a, b = expected.splitlines(), actual.splitlines()
    for i in range(max(len(a), len(b))):
        x, y = (a[i] if i < len(a) else "<missing>"), (b[i] if i < len(b) else "<missing>")
        if x != y:
            return f"line {i + 1} of the block:\n  rendered: {x!r}\n  README:   {y!r}"
    return "no difference"
