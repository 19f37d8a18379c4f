"""Figures of tcu_lib.plotting that are more than a call: the front of notebook 07 in two panels."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from tcu_lib import plotting  # noqa: E402

PAPER = {"PI": {"tracking": 5.30, "energy": 4.48}, "NN-MPC": {"tracking": 5.97, "energy": 2.80}}


def _front() -> pd.DataFrame:
    rows = []
    for name, base in (("Linear MPC, deployed", 7.0), ("NN-MPC", 7.5)):
        for lam in (0.0, 5.0, 50.0, 200.0):
            energy = 60.0 if lam == 0 else base + 10.0 / (lam + 5.0)
            rows.append(dict(controller=name, setting=f"lambda {lam:g}", lam=lam, tracking=9.0 + lam / 100,
                             energy=energy, seeds=2))
    for setting, tracking, energy in (("Kp 0.4, Ki 0.002", 8.9, 8.5), ("Kp 0.15, Ki 0.01", 9.4, 30.0)):
        rows.append(dict(controller="PI", setting=setting, lam=50.0, tracking=tracking, energy=energy,
                         seeds=2))
    return pd.DataFrame(rows)


def test_the_front_has_all_of_it_left_and_the_useful_range_right():
    front = _front()
    fig = plotting.front_figure(front, PAPER, ("Linear MPC, deployed", "NN-MPC"))
    left, right = fig.axes[:2]
    assert left.get_xscale() == "log" and right.get_xscale() == "linear"
    lo, hi = right.get_xlim()
    zoomed = front[front.controller != "PI"].query("lam >= 5")
    assert lo <= zoomed.energy.min() and zoomed.energy.max() <= hi
    assert hi < 60.0, "lambda = 0 (energy 60) must not stretch the right panel"
    # every zoomed MPC point carries its lambda; the paper's points are on the left only
    labels = sorted(t.get_text() for t in right.texts)
    assert labels == sorted(f"{lam:g}" for lam in zoomed.lam)
    right_x = {round(x, 6) for line in right.get_lines() for x in line.get_xdata()}
    assert 8.5 in right_x and 30.0 not in right_x, "the PI tuning near the MPCs in the zoom, the far one not"
    assert not {2.80, 4.48} & right_x
    left_x = {round(x, 6) for line in left.get_lines() for x in line.get_xdata()}
    assert {2.80, 4.48, 60.0, 30.0} <= left_x


def test_the_front_needs_its_mpcs_rows():
    with pytest.raises(ValueError, match=r"no rows of \['Linear MPC, MLE noise model'\]"):
        plotting.front_figure(_front(), PAPER, ("Linear MPC, MLE noise model",))
