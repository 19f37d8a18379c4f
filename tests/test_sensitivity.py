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
        changed += ["delay"] * (r.delay_s is not None) + ["pi"] * (r.pi is not None)
        assert len(changed) == 1, (r.label, changed)
    labels = [r.label for r in rows]
    assert {"MPC delay: 0 s", "MPC delay: 3 s", "sensor noise: 0.15 K", "plant: oil", "plant: long circuit",
            "PI tuning: overshooting 2 K", "NNARX seed: 1", "NNARX seed: 2", "NNARX seed: 3"} <= set(labels)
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
    per_cell = len(sens.STEP_SIZES) * 2
    # distinct PI runs: the baseline's unit, the noisy sensor, two other plants, the overshooting PI
    assert len(pi) == 5 * per_cell and len(nn) == (len(rows) - 1) * per_cell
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
        assert got == {("PI", ""), ("NN-MPC", solvers["NN-MPC"]), (sens.ex.LINEAR_MLE, linear),
                       (sens.ex.LINEAR_ALS, linear)}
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
