"""Tests of tcu_lib.experiments: the Section V profile, Table 1 and its output, the seed study, determinism.

Numbers are checked against hand-computed values on small hand-made logs (and against
:func:`tcu_lib.metrics.costs`, the other route to the same costs); the closed loops use the small models of
``tests/reference/`` (made by ``tests/reference/make_reference.py``), not the study's ``models/``.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pandas as pd
import pytest
from synthetic import reference_models, reference_script

from tcu_lib import paths, settings
from tcu_lib.control import MPC
from tcu_lib.events import Fallback
from tcu_lib.loop.references import Steps
from tcu_lib.study import experiments, metrics, report
from tcu_lib.study.report import README_BEGIN, README_END

MLE, ALS = experiments.LINEAR_MLE, experiments.LINEAR_ALS

REFERENCE = paths.ROOT / "tests" / "reference"


_script = reference_script  # tests/synthetic.py


# ------------------------------------------------------------------------------------------ the profile
def test_experiment_profile_56_minutes_between_40_and_65():
    p = experiments.experiment_profile()
    assert p.duration == 56 * 60.0 and p.times[0] == 0.0
    levels, times = np.array(p.levels), np.array(p.times + (p.duration,))
    assert levels.min() >= 40.0 and levels.max() <= 65.0
    steps = np.abs(np.diff(levels))
    assert steps.min() >= 5.0 and steps.max() <= 20.0  # "steps of 5 to 20 K"
    holds = np.diff(times) / 60.0  # [min]
    assert holds[0] == 5.0 and holds[1:].min() >= 6.0 and holds[1:].max() <= 9.0
    # up and down: both signs of step occur, and r(t) is the level of its segment
    assert (np.diff(levels) > 0).any() and (np.diff(levels) < 0).any()
    assert [p(t) for t in (0.0, 299.0, 300.0, 3359.0)] == [50.0, 50.0, 60.0, 48.0]
    # the cost window of the paper (10 to 56 min) lies inside the experiment
    assert 10 * 60.0 < p.duration and 56 * 60.0 <= p.duration


def test_experiment_profile_quick_is_14_minutes():
    q = experiments.experiment_profile(quick=True)
    assert q.duration == 14 * 60.0 and q.times[0] == 0.0
    assert len(q.levels) == 4  # three steps
    assert min(q.levels) >= 40.0 and max(q.levels) <= 65.0


# -------------------------------------------------------------------------------------------- Table 1
def _log(err_in: np.ndarray | float, u_heat: float, u_cool: float, solve_times=None, events=None,
         n: int = 3600) -> pd.DataFrame:
    """``events`` maps a row to (fallback code, event text)."""
    """A 1 s log of ``n`` s at r = 50 degC: T_feed - r = ``err_in`` inside the 10..56 min window and 30 K
    outside (with full inputs there), so that any leak of the window shows in the costs."""
    t = np.arange(n, dtype=float)
    inside = (t >= 600.0) & (t < 3360.0)
    err = np.where(inside, np.resize(np.asarray(err_in, dtype=float), n), 30.0)
    df = pd.DataFrame({"t": t, "r": 50.0, "T_feed": 50.0 + err,
                       "u_heat": np.where(inside, u_heat, 1.0), "u_cool": np.where(inside, u_cool, 1.0)})
    if solve_times is not None:
        st = np.full(n, np.nan)
        st[::6] = 0.01
        for k, v in solve_times.items():
            st[k] = v
        df["solve_time"] = st
    df["fallback"], df["event"] = 0, ""
    for k, (code, text) in (events or {}).items():
        df.loc[k, "fallback"], df.loc[k, "event"] = int(code), text
    return df


@pytest.fixture(scope="module")
def logs() -> dict[str, pd.DataFrame]:
    return {
        # e = 2 K: tracking 4; energy 50 * 0.1 = 5; total 9
        "PI": _log(2.0, 0.1, 0.0, events={700: (Fallback.NONE, "pi:saturated")}),
        # e = +-1 K: tracking 1; energy 50 * (0.02 + 0.04) = 3; total 4; one solve above half the budget
        # (3.5 s > 1.5 s), one fallback and one overrun event
        MLE: _log(np.array([1.0, -1.0]), 0.02, 0.04, solve_times={1200: 3.5},
                           events={900: (Fallback.SAFE_INPUT, "fallback: safe input (0.0, 0.0)"),
                                   1200: (Fallback.BUDGET_OVERRUN,
                                          "budget_overrun: 3.500 s > 3.0 s, previous input kept")}),
        # e = 0: tracking 0; energy 50 * 0.2 = 10; total 10; slowest solve exactly half the budget: not "near"
        "NN-MPC": _log(0.0, 0.1, 0.1, solve_times={1800: 1.5}),
        # the controller the paper does not have: e = 3 K, tracking 9, energy 0
        ALS: _log(3.0, 0.0, 0.0),
    }


HAND = {"PI": (4.0, 5.0, 9.0), MLE: (1.0, 3.0, 4.0), "NN-MPC": (0.0, 10.0, 10.0), ALS: (9.0, 0.0, 9.0)}


def test_results_table_by_hand_and_against_metrics(logs):
    table = experiments.results_table(logs)
    assert list(table.columns) == ["controller", "tracking", "energy", "total", "paper_tracking",
                                   "paper_energy", "paper_total", "fallbacks", "budget_overruns",
                                   "near_budget", "alarms"]
    assert table.controller.tolist() == list(logs)
    for row in table.itertuples():
        c = metrics.costs(logs[row.controller])
        # the same numbers as metrics.costs, and as the hand values (sums of 2760 equal terms: 1e-12)
        assert (row.tracking, row.energy, row.total) == (c["tracking"], c["energy"], c["total"])
        assert (row.tracking, row.energy, row.total) == pytest.approx(HAND[row.controller], abs=1e-12)
        paper = metrics.PAPER_TABLE.get(row.controller)
        got = (row.paper_tracking, row.paper_energy, row.paper_total)
        if paper is None:
            assert all(math.isnan(v) for v in got)
        else:
            assert got == (paper["tracking"], paper["energy"], paper["total"])
    by = table.set_index("controller")
    assert by.fallbacks.tolist() == [0, 2, 0, 0]  # the fallback event and the overrun (previous input kept)
    assert by.budget_overruns.tolist() == [0, 1, 0, 0]
    # near_budget: any solve > 0.5 x 3 s; 3.5 s is, exactly 1.5 s is not, no solve times is not
    assert by.near_budget.tolist() == [False, True, False, False]
    assert by.alarms.tolist() == [0, 0, 0, 0]  # no monitor, no alarm column


def test_alarm_rows_counts_seconds_with_an_active_alarm(logs):
    log = logs["PI"].assign(alarm="")
    log.loc[[5, 6, 900], "alarm"] = ["gap", "feed_rate,gap", "model"]
    assert experiments.alarm_rows(log) == 3 and experiments.alarm_rows(logs["PI"]) == 0
    assert experiments.results_table({"PI": log}).alarms.tolist() == [3]


def test_results_table_passes_lambda_and_window(logs):
    table = experiments.results_table({"PI": logs["PI"]}, lam=0.0)
    assert (table.energy[0], table.total[0]) == (0.0, pytest.approx(4.0, abs=1e-12))
    # a window that reaches into the first 10 minutes sees the 30 K error there: 300 rows of 900 s 2 K to 30 K
    table = experiments.results_table({"PI": logs["PI"]}, t0_min=5.0, t_end_min=20.0)
    assert table.tracking[0] == pytest.approx((300 * 30.0**2 + 600 * 2.0**2) / 900, abs=1e-9)


def test_to_markdown_two_decimals(logs):
    table = experiments.results_table({k: logs[k] for k in experiments.CONTROLLERS})
    assert report.to_markdown(table) == (
        "| controller | tracking | energy | total | paper tracking | paper energy | paper total |\n"
        "|---|---|---|---|---|---|---|\n"
        "| PI | 4.00 | 5.00 | 9.00 | 5.30 | 4.48 | 9.78 |\n"
        "| Linear MPC, MLE noise model | 1.00 | 3.00 | 4.00 | 5.66 | 3.93 | 9.59 |\n"
        "| Linear MPC, deployed | 9.00 | 0.00 | 9.00 | – | – | – |\n"
        "| NN-MPC | 0.00 | 10.00 | 10.00 | 5.97 | 2.80 | 8.77 |\n")


def test_ordering_verdict_over_the_papers_rows_and_the_rank_of_the_others(logs):
    """The paper's claim is judged on its own three rows (tracking NN-MPC 0 < MLE 1 < PI 4: not PI, does not
    hold; energy MLE 3 < PI 5 < NN 10: not NN-MPC; total MLE 4 < PI 9 < NN 10); the ALS row (9, 0, 9) is
    ranked among all four: 4th in tracking, 1st in energy, 2nd in total (PI's 9 is not lower)."""
    table = experiments.results_table({k: logs[k] for k in experiments.CONTROLLERS})
    assert report.ordering_verdict(table) == (
        "Lowest tracking of the paper's rows: NN-MPC (paper: PI; does not hold). "
        f"Lowest energy of the paper's rows: {MLE} (paper: NN-MPC; does not hold). "
        f"Lowest total of the paper's rows: {MLE} (paper: NN-MPC; does not hold). "
        f"{ALS} ranks 4 of 4 in tracking, 1 of 4 in energy, 2 of 4 in total.")


def test_readme_block_holds_every_table(logs):
    table = experiments.results_table({k: logs[k] for k in experiments.CONTROLLERS})
    study = pd.DataFrame([{"seed": s, "controller": c, "tracking": 1.0 + s, "energy": 2.0, "total": 3.0 + s}
                          for s in (0, 1) for c in experiments.CONTROLLERS])
    delays = pd.DataFrame({"delay_s": [0, 1], "tracking": [1.0, 2.0], "energy": [3.0, 3.0],
                           "total": [4.0, 5.0]})
    hold = pd.DataFrame({"controller": ["PI"], "energy": [2.0], "heat": [2.0], "cool": [0.0], "need": [1.0],
                         "ratio": [2.0]})
    block = report.readme_block(table, experiments.paired_summary(study), delays, seed=7, window=(10, 56),
                                hold=hold, hold_T=55.0, hold_min=20.0)
    assert report.to_markdown(table) in block and report.ordering_verdict(table) in block
    assert "Over 2 plant seeds" in block and "| 1 | 2.00 | 3.00 | 5.00 |" in block
    assert block.endswith("Holding 55 degC for 20 minutes (energy of eq. 14 against the plant's steady need, "
                          "seed 7):\n\n| controller | energy | heating | cooling | plant's need | "
                          "energy / need |\n|---|---|---|---|---|---|\n"
                          "| PI | 2.00 | 2.00 | 0.00 | 1.00 | 2.00 |\n")
    assert "Holding" not in report.readme_block(table, experiments.paired_summary(study), delays, seed=7,
                                                window=(10, 56))


def test_to_latex_booktabs_and_bold_minimum(logs):
    table = experiments.results_table({k: logs[k] for k in experiments.CONTROLLERS})
    tex = report.to_latex(table)
    lines = tex.splitlines()
    assert lines[0].startswith(r"\begin{tabular}") and lines[-1] == r"\end{tabular}"
    for rule in (r"\toprule", r"\midrule", r"\bottomrule", r"\cmidrule"):
        assert rule in tex
    rows = {ln.split(" & ")[0]: ln.removesuffix(r" \\").split(" & ")[1:]
            for ln in lines if ln.split(" & ")[0] in experiments.CONTROLLERS}
    assert set(rows) == set(experiments.CONTROLLERS)
    cell = re.compile(r"^\$(\\mathbf\{)?-?\d+\.\d\d\}?\$$|^--$")  # two decimals in math mode, or a dash
    for cells in rows.values():
        assert len(cells) == 6 and all(cell.match(c) for c in cells), cells
        assert not any("mathbf" in c for c in cells[3:])  # the paper's columns are never bold
    # lowest of each of our columns: tracking NN-MPC (0), energy ALS (0), total MLE (4)
    bold = {(name, j) for name, cells in rows.items() for j, c in enumerate(cells) if "mathbf" in c}
    assert bold == {("NN-MPC", 0), (ALS, 1), (MLE, 2)}
    assert rows[ALS][3:] == ["--", "--", "--"]  # no paper value: a dash
    assert rows["NN-MPC"][0] == r"$\mathbf{0.00}$" and rows["PI"][2] == "$9.00$"
    assert rows["PI"][3:] == ["$5.30$", "$4.48$", "$9.78$"]


# ---------------------------------------------------------------------------------------- writing files
def test_write_results_atomic_and_round_trips(tmp_path, logs):
    table = experiments.results_table(logs)
    solver = experiments.solver_table(logs)
    folder = tmp_path / "new" / "results"  # created by the write
    out = report.write_results(folder, table, solver)
    names = ["table1.csv", "table1.md", "table1.tex", "solver_stats.csv"]
    assert [p.name for p in out] == names
    assert sorted(os.listdir(folder)) == sorted(names)  # no temporary file left behind
    back = pd.read_csv(folder / "table1.csv")
    # %.10g keeps 10 significant digits: relative rounding <= 5e-10
    pd.testing.assert_frame_equal(back, table, check_exact=False, rtol=1e-9, check_dtype=False)
    assert (folder / "table1.md").read_text() == report.to_markdown(table)
    assert (folder / "table1.tex").read_text() == report.to_latex(table)
    st = pd.read_csv(folder / "solver_stats.csv")
    # %.4g: 4 significant digits (relative rounding <= 5e-4)
    pd.testing.assert_frame_equal(st, solver, check_exact=False, rtol=1e-3, check_dtype=False)
    assert report.write_results(tmp_path / "no_solver", table)[-1].name == "table1.tex"
    assert sorted(os.listdir(tmp_path / "no_solver")) == ["table1.csv", "table1.md", "table1.tex"]


class _Unwritable:
    """A cell pandas cannot format: writing it fails half-way through table1.csv."""

    def __str__(self):
        raise RuntimeError("cell cannot be written")


def test_write_results_failure_leaves_old_files_intact(tmp_path, logs):
    table = experiments.results_table(logs)
    report.write_results(tmp_path, table)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    bad = table.astype({"controller": object})
    bad.loc[2, "controller"] = _Unwritable()  # rows 0-1 are formatted before the failure
    with pytest.raises(RuntimeError, match="cell cannot be written"):
        report.write_results(tmp_path, bad)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # untouched, no temp file


def test_update_readme_replaces_only_the_block(tmp_path):
    readme = tmp_path / "README.md"
    head, tail = "# Title\n\nintro text\n", "\n\n## After\nmore text\n"
    readme.write_text(f"{head}{README_BEGIN}\nold | table\n{README_END}{tail}")
    report.update_readme(readme, "\n| new | table |\n\n")
    assert readme.read_text() == f"{head}{README_BEGIN}\n| new | table |\n{README_END}{tail}"
    report.update_readme(readme, "| new | table |")  # idempotent
    assert readme.read_text() == f"{head}{README_BEGIN}\n| new | table |\n{README_END}{tail}"
    # an empty block between adjacent markers
    readme.write_text(f"{head}{README_BEGIN}{README_END}{tail}")
    report.update_readme(readme, "x")
    assert readme.read_text() == f"{head}{README_BEGIN}\nx\n{README_END}{tail}"


@pytest.mark.parametrize("text", ["# no markers at all\n", f"only the start {README_BEGIN}\n",
                                  f"only the end {README_END}\n", f"{README_END} reversed {README_BEGIN}\n"])
def test_update_readme_without_markers_raises_and_leaves_the_file(tmp_path, text):
    readme = tmp_path / "README.md"
    readme.write_text(text)
    with pytest.raises(ValueError, match=rf"{re.escape(str(readme))}: results markers not found"):
        report.update_readme(readme, "| new |")
    assert readme.read_text() == text
    assert os.listdir(tmp_path) == ["README.md"]


@pytest.mark.parametrize("name", sorted(report.BLOCKS))
def test_every_generated_block_has_its_markers_once_in_order_in_its_page(name):
    b = report.BLOCKS[name]
    text = (paths.ROOT / b.page).read_text()
    assert text.count(b.begin) == 1 and text.count(b.end) == 1, f"{b.page}: the markers of block {name!r}"
    assert text.index(b.begin) < text.index(b.end)
    assert report.read_block(name, paths.ROOT).strip(), f"{b.page}: block {name!r} is empty"


# ------------------------------------------------------------------------------------------- seed study
def test_paired_summary_by_hand():
    study = pd.DataFrame(
        [(s, "PI", tr, en) for s, tr, en in ((0, 5.0, 4.0), (1, 6.0, 4.0), (2, 7.0, 4.0))]
        + [(s, "Linear MPC", tr, en) for s, tr, en in ((0, 5.5, 3.0), (1, 5.5, 3.5), (2, 8.0, 4.5))]
        + [(s, "NN-MPC", 6.0, 2.0) for s in (0, 1, 2)],
        columns=["seed", "controller", "tracking", "energy"])
    study["total"] = study.tracking + study.energy
    # rows in another order: the differences must be paired by seed, not by position
    study = study.sample(frac=1.0, random_state=np.random.default_rng(1)).reset_index(drop=True)
    first = list(dict.fromkeys(study.controller))  # order of first appearance
    s = experiments.paired_summary(study).set_index("controller")
    assert s.index.tolist() == first and (s.seeds == 3).all()
    # hand values: mean, sd (ddof 1), mean of the paired difference to PI, seeds with a negative difference
    # PI: tracking 5, 6, 7; energy 4, 4, 4; total 9, 10, 11
    # Linear MPC: tracking 5.5, 5.5, 8 (d = 0.5, -0.5, 1); energy 3, 3.5, 4.5 (d = -1, -0.5, 0.5);
    #             total 8.5, 9, 12.5 (d = -0.5, -1, 1.5)
    # NN-MPC: tracking 6 (d = 1, 0, -1); energy 2 (d = -2); total 8 (d = -1, -2, -3)
    hand = {
        "PI": {"tracking": (6.0, 1.0, 0.0, 0), "energy": (4.0, 0.0, 0.0, 0), "total": (10.0, 1.0, 0.0, 0)},
        "Linear MPC": {"tracking": (19 / 3, math.sqrt(25 / 12), 1 / 3, 1),
                       "energy": (11 / 3, math.sqrt(7 / 12), -1 / 3, 2),
                       "total": (10.0, math.sqrt(4.75), 0.0, 2)},
        "NN-MPC": {"tracking": (6.0, 0.0, 0.0, 1), "energy": (2.0, 0.0, -2.0, 3),
                   "total": (8.0, 0.0, -2.0, 3)},
    }
    for name, cols in hand.items():
        for c, (mean, sd, diff, wins) in cols.items():
            got = (s.loc[name, f"{c} mean"], s.loc[name, f"{c} sd"], s.loc[name, f"{c} - PI"])
            assert got == pytest.approx((mean, sd, diff), abs=1e-12), (name, c)
            assert s.loc[name, f"{c} wins"] == wins, (name, c)


def test_paired_summary_one_seed_has_no_sd():
    study = pd.DataFrame({"seed": [4, 4], "controller": ["PI", "NN-MPC"], "tracking": [5.0, 6.0],
                          "energy": [4.0, 2.0], "total": [9.0, 8.0]})
    s = experiments.paired_summary(study).set_index("controller")
    assert math.isnan(s.loc["NN-MPC", "total sd"])
    assert s.loc["NN-MPC", "total - PI"] == -1.0 and s.loc["NN-MPC", "total wins"] == 1


# ------------------------------------------------------------------------------ determinism of the loop
#: 5 minutes, a 6 K step at 2 min (within the reference NNARX's training range).
SHORT = Steps((0.0, 120.0), (50.0, 56.0), 300.0)
#: Columns that hold measured wall times (they differ from run to run).
WALL_TIME_COLUMNS = ["solve_time", "ipopt_time"]


@pytest.fixture(scope="module")
def ref_models() -> dict:
    return reference_models()


def _fresh(ref_models, name):
    mr = _script()
    return experiments.make_controllers(**ref_models, Kp=mr.KP, Ki=mr.KI)[name]


def _without_wall_times(log: pd.DataFrame) -> pd.DataFrame:
    # an overrun event quotes the wall time; none may occur in this short loop (its solves take ~10 ms)
    assert not log["event"].str.contains("budget_overrun").any(), "a solve overran the 3 s budget"
    return log.drop(columns=[c for c in WALL_TIME_COLUMNS if c in log])


@pytest.mark.parametrize("name", experiments.CONTROLLERS)
@pytest.mark.slow
def test_closed_loop_is_deterministic(ref_models, name):
    controller = _fresh(ref_models, name)
    a = experiments.run(controller, SHORT, seed=11)
    b = experiments.run(_fresh(ref_models, name), SHORT, seed=11)
    if name != "PI":
        assert set(WALL_TIME_COLUMNS) <= set(a.columns)  # the MPC logs its solve times
    # identical frames, bit for bit (NaN equal to NaN), once the wall times are dropped
    pd.testing.assert_frame_equal(_without_wall_times(a), _without_wall_times(b), check_exact=True)
    # run() does not reset a controller: a reused one repeats the run only after reset()
    controller.reset()
    pd.testing.assert_frame_equal(_without_wall_times(experiments.run(controller, SHORT, seed=11)),
                                  _without_wall_times(a), check_exact=True)
    # another plant seed: other noise, drift and bias, so another measured trajectory
    c = experiments.run(_fresh(ref_models, name), SHORT, seed=12)
    assert not np.array_equal(a.T_feed.to_numpy(), c.T_feed.to_numpy())
    assert not np.array_equal(a.T_feed_true.to_numpy(), c.T_feed_true.to_numpy())


@pytest.mark.slow
def test_closed_loop_tracks_the_step(ref_models):
    """The determinism above is about real loops: each controller brings T_feed to the 56 degC step."""
    for name in experiments.CONTROLLERS:
        log = experiments.run(_fresh(ref_models, name), SHORT, seed=11)
        last = log[log.t >= 240]
        # within 0.5 K over the last minute: sensor noise and 0.1 K quantisation, plus the rough NNARX's
        # steady-state error of a few tenths
        assert abs(last.T_feed.mean() - 56.0) < 0.5, (name, last.T_feed.mean())


def test_run_rejects_an_unknown_variant(ref_models):
    with pytest.raises(ValueError, match=r"run: unknown plant variant 'glycol'; expected one of \["):
        experiments.run(_fresh(ref_models, "PI"), SHORT, seed=0, variant="glycol")


@pytest.mark.slow
def test_seed_and_delay_studies_use_the_given_lambda_and_horizon(ref_models):
    # The side studies must run the same MPC as the table: with lam = 20 and horizon = 20 the delay study's
    # row at the table's delay equals the NN-MPC costs of a direct run with those settings (exactly: the
    # same deterministic solves), and so does the seed study's row for that seed.
    linear, nnarx = ref_models["linear"], ref_models["nnarx"]
    lam, horizon, window = 20.0, 20, {"t0_min": 1.0, "t_end_min": 5.0}
    direct = experiments.run(MPC(nnarx, horizon=horizon, lam=lam), SHORT, seed=11)
    expected = metrics.costs(direct, lam=lam, **window)
    delays = experiments.delay_study(nnarx, SHORT, 11, delays=(settings.MPC_DELAY_S,), horizon=horizon,
                                     lam=lam, **window)
    assert delays.iloc[0]["total"] == expected["total"]
    study = experiments.seed_study(linear, nnarx, 0.4, 0.002, SHORT, [11], horizon=horizon, lam=lam, **window)
    assert study.set_index("controller").loc["NN-MPC", "total"] == expected["total"]
