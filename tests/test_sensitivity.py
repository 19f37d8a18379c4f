"""The sensitivity study's grids and analyses (the sweep itself: tests/test_sweep.py)."""

import numpy as np
import pandas as pd
import pytest

from tcu_lib.study import sensitivity as sens
from tcu_lib.study.identify import Condition


def models_for(map_rows):
    m = sens.ModelSet()
    for i, r in enumerate(dict.fromkeys(row.condition for row in map_rows)):
        m.add(r, {"Kp": 0.4, "Ki": 0.002, "linear": f'{{"l": {i}}}', "deployed": f'{{"d": {i}}}',
                  "nnarx": f'{{"n": {i}}}'})
    return m


def test_the_rows_change_one_thing_of_the_baseline():
    rows = sens.rows()
    base = rows[0].condition
    assert rows[0].label == "baseline" and base == Condition()
    for r in rows[1:]:
        changed = [f for f in ("variant", "overrides", "nnarx_seed")
                   if getattr(r.condition, f) != getattr(base, f)]
        changed += (["delay"] * (r.delay_s is not None) + ["pi"] * (r.pi is not None)
                    + ["controller"] * (r.controller != "NN-MPC"))
        assert len(changed) == 1, (r.label, changed)
    labels = [r.label for r in rows]
    assert {"MPC delay: 0 s", "MPC delay: 3 s", "sensor noise: 0.15 K", "plant: oil", "plant: long circuit",
            "PI tuning: overshooting 2 K", "NNARX seed: 1", "NNARX seed: 2", "NNARX seed: 3",
            "NN-MPC: offset-free"} <= set(labels)
    assert [r.controller for r in rows if r.controller != "NN-MPC"] == [sens.ex.NNARX_OF]
    # another unit as the baseline: its own variant is not a row, water is
    other = [r.label for r in sens.rows(Condition(variant="oil"))]
    assert "plant: water" in other and "plant: oil" not in other


def test_runs_shared_by_cells_are_one_configuration():
    """The PI does not depend on the MPC's delay or on the NNARX seed, nor the NN-MPC on the PI's tuning:
    those rows share the baseline's runs (equal configurations), so the sweep runs them once."""
    rows = sens.rows()
    models = models_for(rows)
    cfgs = sens.map_configs(models, rows, sens.STEP_SIZES, seeds=[7, 8])
    pi = {c for c in cfgs if c.controller == "PI"}
    nn = {c for c in cfgs if c.controller == "NN-MPC"}
    of = {c for c in cfgs if c.controller == sens.ex.NNARX_OF}
    per_cell = len(sens.STEP_SIZES) * 2
    # distinct PI runs: the baseline's unit, the noisy sensor, two other plants, the overshooting PI; the
    # NN-MPC's: every row but the PI tuning's (the baseline's) and the offset-free one's (its own MPC)
    assert len(pi) == 5 * per_cell and len(nn) == (len(rows) - 2) * per_cell and len(of) == per_cell
    delays = {c.delay_s for c in nn}
    assert delays == {0, 1, 3}


def test_every_mpc_run_names_the_sweeps_solver():
    """The grids build every MPC run with the solvers of the model set (default: the sweep's fast ones), the
    PI with none; a set with IPOPT gives the same grid on the study's default solver."""
    rows = sens.rows(quick=True)
    base = rows[0].condition
    for solvers in (sens.SWEEP_SOLVERS, {"NN-MPC": "ipopt", "linear": "ipopt"}):
        models = models_for(rows)
        models.solvers = dict(solvers)
        profile = sens.Profile(quick=True)
        cfgs = (sens.table1_configs(models, base, [7], profile)
                + sens.front_configs(models, base, [7], profile)
                + sens.map_configs(models, rows, sens.STEP_SIZES, seeds=[7]))
        got = {(c.controller, c.solver) for c in cfgs}
        linear = solvers["linear"]
        # the test's deployed model has no heat-loss term: no offset-free linear MPC
        assert got == {("PI", ""), ("NN-MPC", solvers["NN-MPC"]), (sens.ex.LINEAR_MLE, linear),
                       (sens.ex.LINEAR_ALS, linear), (sens.ex.NNARX_OF, solvers["NN-MPC"])}
    assert sens.SWEEP_SOLVERS == {"NN-MPC": "compiled", "linear": "qpoases"}


def test_the_implied_step_size_inverts_a_power_law():
    """Synthetic PI rows whose tracking/energy ratio is c * s**p exactly: the implied size is the s at
    which the ratio is the paper's."""
    c, p = 0.02, 1.5
    rows = []
    for lo, hi in sens.STEP_SIZES.values():
        s = (lo + hi) / 2
        rows += [{"controller": "PI", "profile_step_min": lo, "profile_step_max": hi,
                  "tracking": c * s ** p * e, "energy": e} for e in (3.0, 5.0)]
    target = sens.PAPER_PI["tracking"] / sens.PAPER_PI["energy"]
    expected = (target / c) ** (1 / p)
    assert sens.implied_step_size(pd.DataFrame(rows), sens.STEP_SIZES) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match=r"no PI runs with steps of 4.0-5.0 K"):
        sens.implied_step_size(pd.DataFrame(rows[2:]), sens.STEP_SIZES)


@pytest.mark.parametrize(("s", "expected"), [(10.0, (8.0, 12.0)), (18.3, (14.5, 22.0)), (40.0, (25.0, 25.0))])
def test_implied_sizes_are_a_range_inside_the_profile(s, expected):
    assert sens.implied_sizes(s) == expected


def test_select_names_missing_runs():
    t = pd.DataFrame({"key": ["a"], "total": [1.0]})
    cfg = sens.ExperimentConfig("PI")
    with pytest.raises(ValueError, match=r"select: 1 configuration\(s\) not in the sweep table"):
        sens.select(t, [cfg])


def test_the_overshooting_pi_overshoots_about_2_K():
    """PI_OVERSHOOT's comment, measured: after each step of the study profile (plant seed 7) the feed
    temperature passes the new level by 2.1 K on average (ours: 0.3 K). Band 1.5-2.7 K."""
    from tcu_lib.loop.pi import PIController
    from tcu_lib.study import experiments as ex

    prof = ex.experiment_profile()

    def mean_overshoot(Kp, Ki):
        log = ex.run(PIController(Kp=Kp, Ki=Ki), prof, 7)
        over = []
        for t0, a, b in zip(prof.times[1:], prof.levels[:-1], prof.levels[1:], strict=True):
            seg = log[(log.t >= t0) & (log.t < t0 + 360)]
            over.append(float(((seg.T_feed - b) * np.sign(b - a)).max()))
        return np.mean(over)

    assert 1.5 <= mean_overshoot(*sens.PI_OVERSHOOT) <= 2.7
    assert mean_overshoot(0.4, 0.002) < 0.5


# ---- the map's analysis and its text, on a synthetic sweep ---------------------------------------------

def synthetic_study(effect, map_seeds=10, reference=20, noise=0.05):
    """A Study whose sweep table holds, for every configuration of the map, Table 1 and the front, a total
    of ``effect(row label, steps)`` for the row's MPC above the PI's, plus seeded noise per seed (no runs)."""
    from tcu_lib.study.config import Profile
    from tcu_lib.study.sweep import config_columns

    base = Condition()
    rows_ = sens.rows(base)
    models = models_for(rows_)
    sizes = {**sens.STEP_SIZES, "10-15 K (paper's ratio)": (10.0, 15.0)}
    seeds = [7 + i for i in range(reference)]
    g = np.random.default_rng(0)
    table = {}
    for row in rows_:
        for size, sz in sizes.items():
            for c in sens.map_configs(models, [row], {size: sz}, seeds):
                pi = 20.0 + 0.1 * c.seed
                total = pi + (0.0 if c.controller == "PI"
                              else effect(row.label, size) + noise * g.standard_normal())
                table.setdefault(c.key(), {**config_columns(c), "tracking": total / 2, "energy": total / 2,
                                           "total": total})
    profile = Profile(name="study")
    t1 = sens.table1_configs(models, base, seeds, profile)
    for c in t1:
        total = 17.5 + 0.1 * c.seed + (0.0 if c.controller == "PI" else 0.2 + noise * g.standard_normal())
        table.setdefault(c.key(), {**config_columns(c), "tracking": 9.0, "energy": total - 9.0,
                                   "total": total})
    front = sens.front_configs(models, base, seeds[:2], profile)
    for c in front:
        table.setdefault(c.key(), {**config_columns(c), "tracking": 9.0 + c.lam / 100,
                                   "energy": 8.0 - c.lam / 100, "total": 17.0})
    return sens.Study(models, rows_, {}, sizes, 12.5, pd.DataFrame(list(table.values())), t1, front, [],
                      sens.MAP_PROFILE, seeds[:map_seeds], {}, seeds if reference > map_seeds else [])


def test_map_verdicts_per_cell_and_after_holm():
    """Cells with a large effect are cheaper or dearer both per cell and after Holm; a cell with no effect
    is undecided; Holm's p-values are the stats module's over every cell of the map."""
    from tcu_lib.study.stats import holm

    effect = {"baseline": -0.5, "plant: oil": 0.5}
    st = synthetic_study(lambda row, size: effect.get(row, 0.0))
    vmap = sens.map_table(st.table, st.models, st.map_rows, st.step_sizes, st.map_seeds)
    assert len(vmap) == len(st.map_rows) * 3 and (vmap.n == 10).all()
    assert set(vmap[vmap.row == "baseline"].verdict_holm) == {"cheaper"}
    assert set(vmap[vmap.row == "plant: oil"].verdict_holm) == {"dearer"}
    # the PI tuning's row shares the baseline's NN-MPC runs (and so its effect here)
    assert set(vmap[vmap.row == "PI tuning: overshooting 2 K"].verdict_holm) == {"cheaper"}
    null = vmap[~vmap.row.isin([*effect, "PI tuning: overshooting 2 K"])]
    assert (null.verdict_holm == "undecided").all()
    np.testing.assert_allclose(vmap.p_holm, holm(vmap.p_value))
    assert list(vmap.controller.unique()) == ["NN-MPC", sens.ex.NNARX_OF]
    assert list(vmap[vmap.row == "NN-MPC: offset-free"].controller.unique()) == [sens.ex.NNARX_OF]


def test_the_percentile_interval_leaves_the_adjusted_columns_empty():
    """The percentile bootstrap gives no p-value: Table 1 and the delay table keep the Holm columns (NaN,
    never significant) so that the tables have the same columns whatever the interval."""
    st = synthetic_study(lambda row, size: 0.0)
    for table in (sens.table1_summary, sens.delay_table):
        t_, p_ = table(st), table(st, method="percentile", rng=np.random.default_rng(0))
        assert list(p_.columns) == list(t_.columns), table.__name__
        holm_cols = [c for c in p_.columns if c.endswith("p_holm")]
        assert holm_cols and p_[holm_cols].isna().all().all()
        assert not p_[[c.replace("p_holm", "significant_holm") for c in holm_cols]].any().any()
    mpcs = sens.table1_summary(st).query("controller != 'PI'")
    assert mpcs["total significant_holm"].all()  # the synthetic +0.2 with t intervals: decided


def test_verdict_changes_reads_the_map_four_ways():
    st = synthetic_study(lambda row, size: -0.5 if row == "baseline" else 0.0)
    ch = sens.verdict_changes(st)
    assert list(ch.columns) == ["row", "steps", "old", "interval, old seeds", "cell", "holm",
                                "reference cell", "reference holm", "agrees", "agrees per cell"]
    base = ch[ch.row == "baseline"]
    assert set(base.holm) == {"cheaper"} and set(base["reference holm"]) == {"cheaper"} and base.agrees.all()
    # without a reference grid the comparison columns are absent
    st2 = synthetic_study(lambda row, size: 0.0, reference=10)
    assert "agrees" not in sens.verdict_changes(st2)


@pytest.mark.slow
def test_the_verdict_text_is_written_from_the_results_files(tmp_path):
    """The text names the counts and cells the files hold, and its sentences follow the numbers: an NN-MPC
    cheaper than the PI after Holm makes the paper's ordering hold, a dearer one not."""
    from tcu_lib import io
    from tcu_lib.study import verdict

    for sign, holds in ((-1.0, "holds"), (1.0, "does not hold")):
        st = synthetic_study(lambda row, size, s=sign: s * 0.5 if row == "baseline" else 0.0)
        # Table 1: the NN-MPC 0.2 dearer in the synthetic table; flip it with the sign
        t = st.table.copy()
        nn = t.controller == "NN-MPC"
        keys = {c.key() for c in st.table1 if c.controller == "NN-MPC"}
        sel = nn & t.key.isin(keys)
        t.loc[sel, "total"] = t.loc[sel, "total"] - 0.2 + sign * 0.6
        st.table = t
        folder = tmp_path / f"r{sign:+.0f}"
        folder.mkdir()
        io.write_csv(folder / "sensitivity_table1.csv", sens.table1_summary(st))
        vmap = sens.map_table(st.table, st.models, st.map_rows, st.step_sizes, st.map_seeds)
        io.write_csv(folder / "verdict_map.csv", vmap)
        io.write_csv(folder / "verdict_changes.csv", sens.verdict_changes(st))
        io.write_csv(folder / "delay.csv", sens.delay_table(st))
        io.write_csv(folder / "front.csv", sens.front_table(st))
        from tcu_lib.study.stats import calibration

        cal = calibration([10, 20], cells=200, maps=50, family=33,
                          populations=["normal", "exponential, skewness 2"])
        io.write_csv(folder / "interval_calibration.csv", cal)
        verdict.write_meta(folder, {"method": "t-hall", "confidence": 0.95, "table1_seeds": 20,
                                    "map_seeds": 10,
                                    "reference_seeds": 20, "old_seeds": 4, "implied_size_K": 12.5,
                                    "skipped": {}, "shape": {"skewness": float("nan")},
                                    "calibration_family": 33})
        text = verdict.sensitivity_text(folder)
        assert f"The paper's ordering of the totals (NN-MPC lowest) {holds} here." in text
        assert "(33 cells of 10 plant seeds each;" in text
        word = "cheaper" if sign < 0 else "dearer"
        assert f"At the baseline with steps of 8-20 K the NN-MPC is {word} than the PI after Holm" in text
        assert "agrees in 33 of 33 cells" in text
    with pytest.raises(FileNotFoundError, match=r"lacks \['sensitivity_table1.csv'"):
        verdict.sensitivity_text(tmp_path)
