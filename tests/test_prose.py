"""The study's prose agrees with its results.

Every generated block of the README and docs/ (:data:`tcu_lib.study.report.BLOCKS`, between its markers) is
rendered again from the committed ``results/`` and ``models/`` and must equal its page's text; a block whose
files the committed results lack fails with "results/<file> is missing: run make paper". The numbers of the
study outside the blocks (the plant's closed-form rates, the trap scan of the NN-MPC, the docs' figures of the
deployed model, the overshooting PI) are computed here again and compared with the text. The results files are
checked against each other by independent routes (the summary against the seed study, the hold against the
hold table, ...), and the renderers are checked on small results folders of their own: their sentences follow
the numbers.
"""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest

from tcu_lib import io, paths, plant
from tcu_lib.control import MPC
from tcu_lib.control.feasibility import trap_scan
from tcu_lib.loop.pi import PIController
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.linear.als import steady_kalman_gain
from tcu_lib.models.nnarx import NNARX
from tcu_lib.pipeline import COMMITTED_VARIANT
from tcu_lib.study import audit, prose, report, verdict
from tcu_lib.study import experiments as ex
from tcu_lib.study.sensitivity import PI_OVERSHOOT

UNIT = plant.VARIANTS[COMMITTED_VARIANT]

#: How each generated block of :data:`tcu_lib.study.report.BLOCKS` is rendered from the committed files, and
#: the files it needs.
RENDER = {
    "headline": (lambda: verdict.headline_text(paths.RESULTS), verdict.HEADLINE_FILES),
    "results": (lambda: prose.results_text(paths.RESULTS), prose.RESULTS_FILES),
    "ordering": (lambda: prose.ordering_text(paths.RESULTS, paths.MODELS),
                 (*prose.ORDERING_FILES, audit.IDENTIFICATION_FILE)),
    "monitor": (lambda: prose.monitor_text(paths.RESULTS), (prose.META,)),
    "faults": (lambda: prose.faults_text(paths.RESULTS), prose.FAULT_FILES),
    "sensitivity": (lambda: verdict.sensitivity_text(paths.RESULTS), verdict.FILES),
}
#: Generated blocks of the pages that are not the study's prose, and the test that checks each.
OTHER_BLOCKS = {"performance": "tests/test_perf.py (written by make bench from benchmarks/results/)"}
#: Every page that may hold a generated block: the README and the pages of docs/.
PAGES = [paths.ROOT / "README.md", *sorted((paths.ROOT / "docs").glob("*.md"))]
DOCS_PLANT = (paths.ROOT / "docs" / "plant.md").read_text()
DOCS_MPC = (paths.ROOT / "docs" / "mpc.md").read_text()
DOCS_RESULTS = (paths.ROOT / "docs" / "results.md").read_text()


def need(*files: str) -> None:
    """Fail (not skip) when a committed results file is missing: the prose cannot be checked without it."""
    for f in files:
        if not (paths.RESULTS / f).is_file():
            pytest.fail(f"results/{f} is missing: run make paper")


def search(pattern: str, text: str) -> re.Match | None:
    """``re.search`` with every space of ``pattern`` standing for any run of whitespace (lines wrap)."""
    return re.search(pattern.replace(" ", r"\s+"), text)


# ============================================================================ the generated blocks
@pytest.mark.parametrize("name", list(report.BLOCKS))
def test_block_is_rendered_from_the_committed_results(name):
    render, files = RENDER[name]
    need(*files)
    page = report.BLOCKS[name].page
    try:
        actual = report.read_block(name, paths.ROOT)
    except ValueError as e:
        pytest.fail(str(e))
    expected = render().strip("\n")
    assert actual == expected, (f"{page}'s {name} block is not what its files say "
                                f"({prose.first_difference(expected, actual)}): run make paper")


def test_every_marker_of_the_pages_is_a_known_block_in_its_page():
    """A block added to a page without a renderer here fails; so does a block on another page than
    :data:`report.BLOCKS` names, or twice."""
    assert set(RENDER) == set(report.BLOCKS)
    found = {}
    for page in PAGES:
        for name in re.findall(r"<!-- (\w+):begin", page.read_text()):
            assert name not in found, f"block {name!r} in {found[name]} and {page.name}"
            found[name] = page.relative_to(paths.ROOT).as_posix()
    for name in OTHER_BLOCKS:
        found.pop(name, None)
    assert found == {n: b.page for n, b in report.BLOCKS.items()}


# ================================================================= numbers of the pages outside the blocks
def test_the_plant_page_quotes_the_closed_form_rates():
    m = search(r"heats at about (\d+) K/min and cools at about (-\d+), (-\d+) and (-\d+) K/min at (\d+), "
               r"(\d+) and (\d+) °C, and the fluid takes about (\d+) s around the loop", DOCS_PLANT)
    assert m, "docs/plant.md's summary no longer quotes the rates in the form this test reads"
    heat, transit = int(m[1]), int(m[8])
    cools, temps = [int(m[i]) for i in (2, 3, 4)], [float(m[i]) for i in (5, 6, 7)]
    rates = [plant.full_power_rates(UNIT, T) for T in temps]
    assert [round(r["heat"]) for r in rates] == [heat] * 3, rates
    assert [round(r["cool"]) for r in rates] == cools, rates
    assert round(plant.loop_transit_time(UNIT)) == transit


@pytest.mark.slow
def test_the_local_minima_bullet_matches_the_trap_scan():
    """docs/mpc.md's trap scan (tests/test_mpc.py asserts its premise; the counts are checked here)."""
    from test_mpc import SCAN_STARTS

    m = search(r"scanning (\d+) steps of (\d+)-(\d+) K from rest at (\d+)-(\d+) °C: (\d+) trapped with a "
               r"single start, (\d+) with the start toward the target", DOCS_MPC)
    assert m, "docs/mpc.md's paragraph 'Local minima of the NN-MPC' no longer has the form this test reads"
    n, lo, hi, first, last, single, multi = (int(m[i]) for i in range(1, 8))
    assert (first, last) == (min(SCAN_STARTS), max(SCAN_STARTS)) and (lo, hi) == (5, 20)
    nn = NNARX.load(paths.ROOT / "tests" / "reference" / "nnarx_one_step.json")
    one = trap_scan(MPC(nn, multi_start=False), starts=SCAN_STARTS)
    both = trap_scan(MPC(nn), starts=SCAN_STARTS)
    assert (len(one), int(one.trapped.sum()), int(both.trapped.sum())) == (n, single, multi)


def test_the_notes_quote_the_maximum_likelihood_fit():
    assert search(r"drives \$q_2\$ and \$R\$ to zero", DOCS_RESULTS)
    assert search("its innovations are not white", DOCS_RESULTS)
    mle = LinearModel.load(paths.MODELS / "linear.json")
    assert {"q2", "R"} <= set(mle.fit_info["on_edge"]) and "q1" not in mle.fit_info["on_edge"]
    need(audit.IDENTIFICATION_FILE)
    w = audit.load_identification(paths.RESULTS)["whiteness"][audit.MLE]
    assert w["Ljung-Box p whole"] < 0.05, w


# ======================================================================================== numbers of docs/
def test_docs_linear_loss_quotes_the_deployed_model():
    text = (paths.ROOT / "docs" / "linear_loss.md").read_text()
    dep = LinearModel.load(paths.MODELS / "linear_deployed.json")
    m = re.search(r"likelihood ratio ([\d.]+), p = ([\d.e+-]+)", dep.fit_info["structure"])
    stat, p = float(m[1]), float(m[2])
    m = search(r"\$\\Lambda = (\d+)\$, \$p \\approx (\d) \\cdot 10\^\{(-\d+)\}\$\), "
               r"with \$\\ell = ([\d.]+)\$ per step and \$T_\{loss\} = (\d+)\$ °C", text)
    assert m, "docs/linear_loss.md, section 6: the sentence with the test's numbers changed its form"
    assert round(stat) == int(m[1])
    mant, expo = f"{p:.0e}".split("e")
    assert (int(mant), int(expo)) == (int(m[2]), int(m[3]))
    assert f"{dep.ell:.4f}" == m[4] and round(dep.T_loss) == int(m[5])
    idle = plant.steady_state_temperature(UNIT, 0.0, 0.0)["T_feed_true"]
    assert search(f"idles at about {idle:.1f} °C", text)
    ratio = dep.ell / audit.unit_loss_slope(UNIT, dt=dep.dt)
    assert search(rf"is about {ratio:.1f} times the unit's loss slope", text), ratio
    duty_model = dep.ell * (55.0 - dep.T_loss) / dep.b_h
    duty_unit = plant.steady_duty(UNIT, 55.0)["heat"]
    assert search(rf"\\ell \(55 - T_{{loss}}\) / b_h = {duty_model:.3f}\$, is the unit's "
                  rf"{duty_unit:.3f}\.", text)


def test_docs_plant_idle_temperature_is_the_closed_form_one():
    """docs/plant.md's idle temperature, by two routes: the steady state with heater and cooler off, and
    T_amb + P_pump / UA_tot with UA_tot from the slope of the full-heat rate times the heat capacity."""
    text = (paths.ROOT / "docs" / "plant.md").read_text()
    m = search(r"pump heat alone holds the unit at \$T_\{amb\} \+ P_\{pump\}/UA_\{tot\}\$ = ([\d.]+) °C",
               text)
    assert m, "docs/plant.md no longer quotes the idle temperature in the form this test reads"
    assert f"{plant.steady_state_temperature(UNIT, 0.0, 0.0)['T_feed_true']:.1f}" == m[1]
    ua = audit.unit_loss_slope(UNIT, dt=1.0) * plant.heat_capacity_total(UNIT, 55.0)
    assert f"{UNIT.T_amb + UNIT.P_pump / ua:.1f}" == m[1]


def _mean_overshoot(Kp: float, Ki: float) -> float:
    profile = ex.experiment_profile()
    log = ex.run(PIController(Kp=Kp, Ki=Ki), profile, 7)
    ends = [*profile.times[1:], profile.duration]
    over = []
    for i in range(1, len(profile.levels)):
        up = np.sign(profile.levels[i] - profile.levels[i - 1])
        w = log[(log.t >= profile.times[i]) & (log.t < ends[i])]
        over.append(max(0.0, float((up * (w.T_feed - w.r)).max())))
    return float(np.mean(over))


def test_the_overshooting_pi_overshoots_about_2_K_and_ours_a_few_tenths():
    """sensitivity.PI_OVERSHOOT's comment and its row's label ("overshooting 2 K"): the mean overshoot of
    the measured feed temperature after the study profile's steps, plant seed 7."""
    theirs, ours = _mean_overshoot(*PI_OVERSHOOT), _mean_overshoot(0.4, 0.002)
    assert round(theirs) == 2 and 0.1 <= ours < 0.5, (theirs, ours)


# ================================================== the committed results files against each other
def _read(name: str) -> pd.DataFrame:
    need(name)
    return pd.read_csv(paths.RESULTS / name)


def test_the_seed_summary_is_the_paired_summary_of_the_seed_study():
    study, summary = _read(prose.SEED_STUDY), _read(prose.SEED_SUMMARY)
    again = ex.paired_summary(study)
    pd.testing.assert_frame_equal(summary, again, check_dtype=False, rtol=1e-9)


def test_table1_is_the_seed_studys_first_seed_and_the_delay_studys_1_s():
    """Table 1 runs on the seed study's first plant seed, every controller the same run; the delay study's
    NN-MPC at the study's delay is Table 1's NN-MPC (no alarm, so the monitor changed nothing)."""
    t1, study, delays = _read(prose.TABLE1), _read(prose.SEED_STUDY), _read(prose.DELAY_STUDY)
    meta = json.loads((paths.RESULTS / prose.META).read_text())
    first = study[study.seed == meta["seed"]].set_index("controller")
    for r in t1.itertuples():
        assert first.loc[r.controller, "total"] == pytest.approx(r.total, rel=1e-9), r.controller
    d1 = delays.set_index("delay_s").loc[int(meta["mpc_delay_s"])]
    nn = t1.set_index("controller").loc["NN-MPC"]
    assert d1.tracking == pytest.approx(nn.tracking, rel=1e-9)
    assert d1.energy == pytest.approx(nn.energy, rel=1e-9)


def test_the_monitors_check_is_the_seed_studys():
    t1, study = _read(prose.TABLE1), _read(prose.SEED_STUDY)
    mon = json.loads((paths.RESULTS / prose.META).read_text())["monitor"]
    assert mon["peak_cusum_K"] == pytest.approx(study.peak_cusum.max(), rel=1e-9)
    assert mon["alarm_seconds"] == int(study.alarms.sum() + t1.alarms.sum())
    assert mon["runs"] == len(study) + len(t1)


def test_the_hold_is_the_hold_tables_row_at_its_temperature():
    hold, holds = _read(prose.HOLD), _read(prose.HOLDS)
    T = json.loads((paths.RESULTS / prose.META).read_text())["hold_T"]
    at = holds[holds["T"] == T].set_index("controller")
    assert len(at), f"results/holds.csv has no hold at {T:g} degC"
    for r in hold.to_dict("records"):
        for k in ("ratio", "heat", "cool", "need", "tracking_true", "offset", "offset_true", "bias"):
            expected = at.loc[r["controller"], k]
            assert r[k] == pytest.approx(expected, rel=1e-9, abs=1e-12), (r["controller"], k)


def test_the_identification_record_agrees_with_the_model_files():
    need(audit.IDENTIFICATION_FILE)
    rec = audit.load_identification(paths.RESULTS)
    for name, file in ((audit.MLE, "linear.json"), (audit.DEPLOYED, "linear_deployed.json")):
        m, f = LinearModel.load(paths.MODELS / file), rec["filters"][name]
        K = steady_kalman_gain(m, m.Q, m.R)[:, 0]
        assert (f["K1"], f["K2"]) == (pytest.approx(K[0], rel=1e-9), pytest.approx(K[1], rel=1e-9)), name
        assert (f["q1"], f["R"]) == (m.Q[0, 0], m.R)
    lr = rec["loss_test"]
    dep = LinearModel.load(paths.MODELS / "linear_deployed.json")
    assert f"likelihood ratio {lr['statistic']:.1f}" in dep.fit_info["structure"]


# ============================================================== the renderers on small folders of their own
CONTROLLERS = ("PI", ex.LINEAR_MLE, ex.LINEAR_ALS, "NN-MPC", ex.LINEAR_ALS_OF, ex.NNARX_OF)
#: tracking, energy of Table 1 (the committed run of the earlier code for the first four; two made up)
TABLE = {"PI": (8.83, 8.56), ex.LINEAR_MLE: (9.20, 13.62), ex.LINEAR_ALS: (9.77, 7.76),
         "NN-MPC": (9.66, 7.82), ex.LINEAR_ALS_OF: (9.10, 7.90), ex.NNARX_OF: (9.30, 7.95)}
PAPER = {"PI": (5.30, 4.48), ex.LINEAR_MLE: (5.66, 3.93), "NN-MPC": (5.97, 2.80)}


def results_folder(tmp_path, table=TABLE, sweep_paper=(0.99, 1.26, 2.20, 8.5), holds_ratio=None):
    """A results folder as notebooks 02 and 05 write it, with numbers like the study's."""
    res = tmp_path / "results"
    res.mkdir()
    t1 = pd.DataFrame([{"controller": c, "variant": "water", "tracking": tr, "energy": en, "total": tr + en,
                        "paper_tracking": PAPER.get(c, (np.nan, np.nan))[0],
                        "paper_energy": PAPER.get(c, (np.nan, np.nan))[1],
                        "paper_total": sum(PAPER[c]) if c in PAPER else np.nan, "fallbacks": 0,
                        "budget_overruns": 0, "near_budget": False, "alarms": 0}
                       for c, (tr, en) in table.items()])
    io.write_csv(res / prose.TABLE1, t1)
    study = pd.DataFrame([{"seed": s, "controller": c, "tracking": tr + 0.1 * i, "energy": en,
                           "total": tr + en + 0.1 * i, "alarms": 0, "peak_cusum": 3.0 + 0.1 * i}
                          for i, s in enumerate((7, 8)) for c, (tr, en) in table.items()])
    summary = ex.paired_summary(study)
    delays = pd.DataFrame({"delay_s": [0, 1, 3], "tracking": [9.31, 9.66, 10.37],
                           "energy": [7.77, 7.82, 7.90]})
    delays["total"] = delays.tracking + delays.energy
    temps = (40.0, 45.0, 55.0)
    need = {40.0: 0.27, 45.0: 0.03, 55.0: 1.05}
    ratio = holds_ratio or {"PI": (4.4, 23, 1.6), ex.LINEAR_MLE: (20, 122, 8.7),
                            ex.LINEAR_ALS: (0.93, 0.20, 0.98), "NN-MPC": (1.0, 5.0, 1.0),
                            ex.LINEAR_ALS_OF: (1.0, 1.5, 1.0), ex.NNARX_OF: (1.0, 4, 1.0)}
    holds = pd.DataFrame([{"controller": c, "T": T, "ratio": ratio[c][k], "heat": ratio[c][k] * need[T],
                           "cool": 0.0, "need": need[T], "tracking_true": 0.05,
                           "offset": 0.3 if c in (ex.LINEAR_ALS, "NN-MPC") else 0.01,
                           "offset_true": 0.28 if c in (ex.LINEAR_ALS, "NN-MPC") else -0.01, "bias": 0.02}
                          for T in temps for k in [temps.index(T)] for c in table])
    hold = holds[holds["T"] == 55.0].drop(columns="T").assign(energy=lambda f: f.heat + f.cool)
    ps = pd.DataFrame({"q1/R": [0.01, 0.3, 1.0, 30.0], "ratio": list(sweep_paper)})
    ls = pd.DataFrame({"q1/R": [0.01, 0.3, 1.0, 30.0], "ratio": [0.96, 0.97, 0.98, 0.99]})
    sweeps = {prose.PAPER_DYNAMICS: ps.assign(q1=ps["q1/R"] * 2e-3, K1=0.5, K2=0.5, heat=ps.ratio, cool=0.1,
                                              tracking_true=0.05),
              prose.LOSS_DYNAMICS: ls.assign(q1=ls["q1/R"] * 2e-3, K1=0.5, K2=0.5, heat=ls.ratio, cool=0.0,
                                             tracking_true=0.1)}
    profile = pd.DataFrame({"q1/R": [0.3, 1.0, 3.0], "tracking": [9.7, 9.6, 9.6], "energy": [7.8, 7.7, 7.7]})
    profile["total"] = profile.tracking + profile.energy
    plateaus = pd.DataFrame([{"controller": c, "plateau": 0, "level": 50.0, "end_min": 5.0,
                              "offset": 0.2 if c in (ex.LINEAR_ALS, "NN-MPC") else 0.0, "offset_true": 0.2}
                             for c in table])
    io.write_csv(res / prose.HOLDS, holds)
    io.write_csv(res / prose.PLATEAUS, plateaus)
    meta = prose.experiments_meta(UNIT, seed=7, window=(10.0, 56.0), n_seeds=2, hold_T=55.0, hold_min=20.0,
                                  lam=50.0, mpc_period_s=6.0,
                                  monitor={"peak_cusum_K": 3.1, "cusum_limit_K": 10.0, "alarm_seconds": 0,
                                           "runs": len(study) + len(t1)})
    prose.write_experiments(res, study=study, summary=summary, delays=delays, hold=hold, sweeps=sweeps,
                            profile_costs=profile, meta=meta)
    models = tmp_path / "models"
    models.mkdir()
    for f in ("linear.json", "linear_deployed.json"):
        shutil.copy(paths.MODELS / f, models / f)
    mle, dep = (LinearModel.load(models / f) for f in ("linear.json", "linear_deployed.json"))
    rec = audit.identification_record(mle, dep, structure="test", unit=UNIT, hold_stats={
        audit.HOLD_EQ4: (pd.DataFrame({"mean_K": [0.05, -0.12], "z": [4.0, -9.0]}), np.ones(3)),
        audit.HOLD_DEPLOYED: (pd.DataFrame({"mean_K": [0.24, -0.1], "z": [20.0, -9.0]}), np.ones(3))})
    rec["loss_test"] = {"statistic": 233.7, "df": 2, "p_value": 9.2e-52, "rejects_5pct": True,
                        "aic_without": -238.1, "aic_with": -467.9}
    audit.write_identification(res, rec)
    return res, models


def test_the_ordering_block_follows_the_numbers(tmp_path):
    res, models = results_folder(tmp_path)
    text = prose.ordering_text(res, models)
    assert "- **PI tracks best of the paper's rows** (8.83), as in the paper." in text
    assert "- **NN-MPC uses the least energy of the paper's rows** (7.82), as in the paper." in text
    assert ("**The paper's linear MPC uses the most energy of the paper's rows** (13.62; the paper has it "
            "between NN-MPC and PI)") in text
    assert "the gain of the filter costs energy only together with the paper's lossless dynamics" in text
    assert "0.99x the need at q1/R = 0.01, 1.26x at 0.3, 2.20x at 1 and 8.50x at 30" in text
    assert "The paper's place is reproduced by" not in text and "reproduced by neither of our rows" in text
    assert "lower on 0 of 2" in text
    assert "0 s after the measurement 9.31, and its total 17.08 below PI's" in text
    assert "the hold nearest the idle temperature of 44.4 °C" in text
    assert "**The offset-free rows**" in text and "the option removes most of the measured offset." in text
    # the block is a function of the files: the same text twice
    assert prose.ordering_text(res, models) == text


def test_the_ordering_block_changes_its_sentences_with_the_numbers(tmp_path):
    """The deployed row's energy between PI's and NN-MPC's: the paper's place is reproduced; the NN-MPC
    tracking best: the sentence says so; a flat sweep: no claim that the gain costs energy."""
    table = dict(TABLE, **{ex.LINEAR_ALS: (9.77, 8.0), "NN-MPC": (8.50, 7.82)})
    res, models = results_folder(tmp_path, table=table, sweep_paper=(0.99, 1.0, 1.1, 1.2))
    text = prose.ordering_text(res, models)
    assert "- **NN-MPC tracks best of the paper's rows** (8.50); in the paper the PI does." in text
    assert "The paper's place is reproduced by *Linear MPC, deployed*." in text
    assert "no filter of the sweep costs more than 1.5x the need" in text
    assert "only together with the paper's lossless dynamics" not in text


def test_the_results_and_monitor_blocks_from_files(tmp_path):
    res, _ = results_folder(tmp_path)
    block = prose.results_text(res)
    assert block.startswith("### Table 1 on the simulated TCU") and "Over 2 plant seeds" in block
    assert "Holding 55 degC for 20 minutes" in block and "| 3 | 10.37 | 7.90 | 18.27 |" in block
    mon = prose.monitor_text(res)
    assert ("the largest CUSUM over the seed study is 3.10 K against the limit of 10 K (3.2 times it), and "
            "no fault-free run raises an alarm.") in mon


def test_a_missing_results_file_is_named(tmp_path):
    res, models = results_folder(tmp_path)
    (res / prose.SEED_SUMMARY).unlink()
    with pytest.raises(FileNotFoundError, match=r"lacks seed_summary\.csv: notebook 05 writes them"):
        prose.ordering_text(res, models)
    (res / audit.IDENTIFICATION_FILE).unlink()
    with pytest.raises(FileNotFoundError, match=r"identification\.json is missing: notebook 02 writes it"):
        audit.load_identification(res)


def test_the_faults_block_says_what_noticed_each_fault(tmp_path):
    rows = []
    for kind, by, t in (("sensor_spike", "feed_rate,gap", 0.0),
                        ("sensor_stuck", "feed_stuck,return_stuck", 180.0),
                        ("heater_degraded", None, np.nan), ("valve_stuck_closed", "return_stuck", 175.0)):
        for c in ("PI", "NN-MPC"):
            by_c = "model" if kind == "valve_stuck_closed" and c == "NN-MPC" else by
            rows.append({"fault": kind, "controller": c, "tracking_during": 4.4,
                         "tracking_during_nofault": 2.0, "detected_by": by_c,
                         "detected_after_s": t + (10 if c == "NN-MPC" and t > 0 else 0)})
    io.write_csv(tmp_path / prose.FAULTS, pd.DataFrame(rows))
    prose.write_faults_meta(tmp_path, seed=11, fault_start_s=120, fault_end_s=420, step_s=270.0,
                            values={"sensor_spike": 20.0, "heater_degraded": 0.5}, cusum_limit_K=10.0)
    text = prose.faults_text(tmp_path)
    assert "- A spike of 20 K on the feed sensor: `feed_rate,gap` under *PI* and *NN-MPC* at once." in text
    assert "`feed_stuck,return_stuck` under *PI* and *NN-MPC* after 180-190 s (30-40 s after the step" in text
    assert ("- Unnoticed under every controller: a heater at 50% of its power (their innovations stay "
            "within the CUSUM limit of 10 K).") in text
    assert "`return_stuck` under *PI* after 175 s; `model` under *NN-MPC* after 185 s" in text
    assert "the monitor cannot tell a dead actuator from a stuck sensor" in text


# ============================================================================ the notebooks' sentences
def test_the_character_sentences_follow_the_table():
    rows = [("full-heat rate at 40 degC", 7.24, 7.23), ("full-heat rate at 80 degC", 6.68, 6.67),
            ("full-cool rate at 40 degC", -12.7, -11.6), ("full-cool rate at 80 degC", -38.3, -30.9)]
    table = pd.DataFrame(rows, columns=["quantity", "simulated", "analytic"])
    text = audit.character_text(table, UNIT)
    idle = plant.steady_state_temperature(UNIT, 0.0, 0.0)["T_feed_true"]
    assert "agree within 0.1%" in text and "faster than the loop's mean rate at every temperature" in text
    assert f"Below {idle:.1f} °C" in text and "At 80 °C the cooling ramp can only start" in text
    table.loc[3, "simulated"] = -20.0  # the feed slower than the mean at 80 degC
    assert "at every temperature" not in audit.character_text(table, UNIT)


def test_the_pi_grid_sentences_follow_the_grid():
    grid = pd.DataFrame({"Kp": [0.4, 0.4, 0.6, 0.6], "Ki": [0.002, 0.004, 0.002, 0.004],
                         "IAE [K s]": [100.0, 101.0, 99.0, 102.0], "overshoot [K]": [0.3, 0.5, 0.2, 0.4],
                         "oscillations": [1, 2, 0, 0], "input variation": [15.0, 16.0, 22.0, 23.0]})
    text = audit.pi_grid_text(grid, 0.4, 0.002)
    assert "the IAE of rank 2 of 4 (1.0% above the lowest), an overshoot of 0.30 K" in text
    assert "At Kp = 0.4 the overshoot rises with Ki" in text
    assert "At Ki = 0.002 the input variation rises" in text


def test_the_noise_model_sentences_follow_the_record():
    mle, dep = (LinearModel.load(paths.MODELS / f) for f in ("linear.json", "linear_deployed.json"))
    rec = audit.identification_record(mle, dep, structure="test", unit=UNIT)
    text = audit.noise_models_text(rec)
    K1 = steady_kalman_gain(mle, mle.Q, mle.R)[0, 0]
    assert f"gain on $\\hat x^1$ is {K1:.2f}" in text and ("above 1" in text) == (K1 > 1)
    assert "holds $R$ on its bound" in text and "has the heat-loss term" in text
    white = {audit.MLE: {"std whole": 0.9, "Ljung-Box p whole": 1e-50, "holds": 5, "std holds": 0.36,
                         "Ljung-Box p holds": 0.0, "rho holds": [1.0, -0.3, 0.0]},
             audit.DEPLOYED: {"std whole": 4.8, "Ljung-Box p whole": 0.0, "holds": 5, "std holds": 2.0,
                              "Ljung-Box p holds": 0.2, "rho holds": [1.0, 0.02, 0.0]}}
    text = audit.whiteness_text({"whiteness": white}, band=0.1)
    assert "in the holds it over-predicts its own errors (standard deviation 0.36)" in text
    assert "autocorrelation at lag 1 is -0.30, lags outside the 95 % band: 1" in text
    assert "in the holds it under-predicts its own errors (standard deviation 2.00)" in text
    assert "Neither noise model makes the innovations white" in text
    white[audit.DEPLOYED]["Ljung-Box p whole"] = 0.3
    assert "Neither" not in audit.whiteness_text({"whiteness": white}, band=0.1)


def test_the_identification_record_round_trips(tmp_path):
    mle, dep = (LinearModel.load(paths.MODELS / f) for f in ("linear.json", "linear_deployed.json"))
    rec = audit.identification_record(mle, dep, structure="test", unit=None,
                                      whiteness={audit.MLE: {"std holds": np.nan, "rho holds": None}},
                                      centring={"q1_centred": 1e-3, "q1_uncentred": 4e-3})
    path = audit.write_identification(tmp_path, rec)
    back = audit.load_identification(path)
    assert back == rec and back["unit"] is None and back["whiteness"][audit.MLE]["std holds"] is None
    assert "(4.00 times as much)" in audit.hold_means_text(back)


def test_the_equilibrium_sentences_follow_the_table():
    r = np.arange(36.0, 56.0, 4.0)
    plant_net, nn_net = 0.002 * (r - 43.0), 0.003 * (r - 46.0)
    table = pd.DataFrame({"r [degC]": r, "lin u_heat": 0.0, "lin u_cool": 0.0,
                          "nn u_heat": np.maximum(0, nn_net), "nn u_cool": np.maximum(0, -nn_net),
                          "plant u_heat": np.maximum(0, plant_net),
                          "plant u_cool": np.maximum(0, -plant_net)})
    text = audit.equilibrium_text(table, ["lin", "nn"])
    assert "lin: $u^{eq} = 0$ at every reference from 36 to 52 °C." in text
    assert "nn: its equilibrium cools below and heats above a temperature between 44 and 48 °C" in text
    assert "The plant itself cools below and heats above a temperature between 40 and 44 °C." in text
