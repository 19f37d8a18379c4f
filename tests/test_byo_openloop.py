"""Identification from one open-loop log without a reference (issue 31): ``tcu_lib.byo`` on one PRBS log.

* :func:`tcu_lib.byo.split_log` and ``import_logs`` on one log: the last quarter validates, the split is in
  the manifest, the two parts are the regridded log itself; a log too short to split, a fraction outside
  (0, 1) and a fraction with several logs are refused with messages that name them.
* The noise model of open-loop logs (:func:`tcu_lib.models.linear.als.deployed_noise_model` without ``r``):
  :math:`R` from second differences against its analytic value, ALS on eq. (4) itself simulated open loop
  against the true covariances, a data set mixing logs with and without a reference refused.
* End to end: ``python -m tcu_lib.byo LOG.csv`` (one open-loop PRBS of the simulated heater-only unit, no
  ``r``, ``u_cool`` absent) through notebooks 02-04 in quick mode: the split, the models written, the
  deployed noise model's choice recorded in ``linear_deployed.json`` and said in notebook 02's output, its
  :math:`R` against the simulated sensor's own noise and rounding.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from tcu_lib import byo
from tcu_lib.data import dataset, load_real_log
from tcu_lib.data.examples import as_real_log
from tcu_lib.io import write_csv
from tcu_lib.loop.modulation import DeltaModulator
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.linear.als import (
    OPEN_LOOP_WHY,
    deployed_noise_model,
    has_reference,
    measurement_noise_floor,
    measurement_noise_second_differences,
)
from tcu_lib.plant import VARIANTS, TCUPlant

#: Length of the open-loop experiment [s]: 45 minutes train, 15 validate.
DURATION_S = 3600


def prbs_open_loop(duration_s: int, seed: int, clock_s: int = 60, high: float = 0.4,
                   T0: float = 50.0) -> pd.DataFrame:
    """An open-loop PRBS on the simulated heater-only unit, as a 1 s log without a reference: the heater
    duty switches between 0 and ``high`` at multiples of ``clock_s`` with probability 1/2 (seeded), the
    delta modulator of eq. (1) turns it into the heater's on/off command; the row at t holds the
    measurement taken at t and the duty applied over [t, t + 1 s). With the defaults the unit moves between
    50 and 67 degC and the heat-loss term of notebook 02 can be fitted (with ``high=0.5`` the unit climbs
    to 73-75 degC and that fit fails, so notebook 02 deploys eq. 4 as in the paper)."""
    rng = np.random.default_rng(seed)
    plant = TCUPlant(VARIANTS["heater_only"], seed=seed, T0=T0)
    dm = DeltaModulator(channels=("heat",))
    rows, level = [], 0.0
    for k in range(duration_s):
        if k % clock_s == 0 and rng.random() < 0.5:
            level = high - level
        T_feed, T_return = plant.measurement
        rows.append((float(k), T_feed, T_return, level, 0.0))
        plant.step(int(dm.step(level)[0]), 0)
    return pd.DataFrame(rows, columns=["t", "T_feed", "T_return", "u_heat", "u_cool"])


@pytest.fixture(scope="module")
def prbs_file(tmp_path_factory):
    """The PRBS written as a real heater-only unit's logger writes it (jittered stamps, percent, no ``r``,
    no ``u_cool``)."""
    log = prbs_open_loop(DURATION_S, seed=2)
    real = as_real_log(log, np.random.default_rng(7))
    assert list(real.columns) == ["t", "T_feed", "T_return", "u_heat"]  # no reference, no cooling valve
    assert 49.0 < real.T_feed.min() and real.T_feed.max() < 80.0  # a PRBS about no fixed point, below 90
    return write_csv(tmp_path_factory.mktemp("prbs") / "prbs.csv", real, float_format=None)


def test_one_log_splits_at_the_stated_fraction(prbs_file, tmp_path):
    manifest = byo.import_logs([prbs_file], tmp_path / "data", input_scale=100.0, absent=("u_cool",))
    rec = json.loads(manifest.read_text())
    got = load_real_log(prbs_file, input_scale=100.0, absent_inputs=("u_cool",))
    (piece,) = got.pieces  # no gap: one piece of 3599 rows (the first stamp lies after 0 s)
    n = len(piece)
    # the cut: 6 * round(0.75 n / 6) rows train (a whole number of 6 s windows), the rest validates
    k = 6 * round(0.75 * n / 6)
    assert (n, k) == (3599, 2700)
    split = rec["split"]
    assert split == {"log": str(prbs_file), "validation_fraction": 0.25, "piece": 0, "rows": n,
                     "train_rows": k, "validation_rows": n - k, "t_split_s": float(k),
                     "t_split_log_s": got.record["pieces"][0]["t_offset_s"] + k}
    assert [(e["role"], e["duration_s"]) for e in rec["experiments"]] == [("train", k), ("validation", n - k)]
    data = dataset.load_dataset(tmp_path / "data")
    (train,), (val,) = data.train.values(), data.validation.values()
    assert "r" not in train and "r" not in val
    # the two parts are the regridded log itself, the validation's clock restarted at 0
    cols = ["T_feed", "T_return", "u_heat", "u_cool"]
    np.testing.assert_allclose(train[cols].to_numpy(), piece[cols].to_numpy()[:k], rtol=0, atol=1e-9)
    np.testing.assert_allclose(val[cols].to_numpy(), piece[cols].to_numpy()[k:], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(val.t.to_numpy(), np.arange(n - k, dtype=float))
    assert rec["source"] == "real logs" and rec["validation_log"] == str(prbs_file)


def test_a_stated_fraction_moves_the_cut(prbs_file, tmp_path):
    rec = json.loads(byo.import_logs([prbs_file], tmp_path / "d", input_scale=100.0, absent=("u_cool",),
                                     validation_fraction=0.4).read_text())
    assert rec["split"]["train_rows"] == 6 * round(0.6 * 3599 / 6) == 2160
    assert rec["split"]["validation_fraction"] == 0.4


def test_split_errors_name_the_log_and_what_is_needed(prbs_file, tmp_path):
    short = tmp_path / "short.csv"
    df = pd.read_csv(prbs_file)
    write_csv(short, df[df.t < 1500.0], float_format=None)  # 25 minutes: a quarter is 6 minutes < 10
    with pytest.raises(ValueError, match=rf"{short}: too short to split into training and validation: its "
                                         r"longest piece has 1499 rows of 1 s \(1499 s\); with "
                                         r"validation_fraction 0.25 each part needs at least 600 rows "
                                         r"\(600 s\), so at least about 2400 rows"):
        byo.import_logs([short], tmp_path / "d1", input_scale=100.0, absent=("u_cool",))
    for bad in (0.0, 1.0, 1.5, -0.25):
        with pytest.raises(ValueError, match=rf"validation_fraction must be in \(0, 1\), got {bad!r}"):
            byo.import_logs([prbs_file], tmp_path / "d2", input_scale=100.0, absent=("u_cool",),
                            validation_fraction=bad)
    got = load_real_log(prbs_file, input_scale=100.0, absent_inputs=("u_cool",))
    with pytest.raises(ValueError, match=r"split_log: validation_fraction must be in \(0, 1\), got nan"):
        byo.split_log(got.pieces, got.record, float("nan"), source="x")
    with pytest.raises(ValueError, match=r"validation_fraction splits one log; got 2 logs"):
        byo.import_logs([prbs_file, short], tmp_path / "d3", input_scale=100.0, absent=("u_cool",),
                        validation_fraction=0.25)
    assert not (tmp_path / "d1").exists() and not (tmp_path / "d3").exists()  # nothing written


def test_the_command_refuses_a_log_too_short_to_split(prbs_file, tmp_path, capsys):
    short = tmp_path / "short.csv"
    df = pd.read_csv(prbs_file)
    write_csv(short, df[df.t < 1500.0], float_format=None)
    code = byo.main([str(short), "--root", str(tmp_path / "unit"), "--input-scale", "100", "--absent",
                     "u_cool"])
    assert code == 2
    assert f"REFUSED: {short}: too short to split" in capsys.readouterr().err


def test_second_differences_see_the_noise_not_the_ramps():
    """White noise of 0.05 K on ramps of +-0.05 K/s that turn every 60 s (an open-loop log): the second
    differences give R = 0.0025 K^2 (the ramps' turns add 0.1^2 / 60 / 6 = 3e-5, about 1 %), the first
    differences of the same log R + s^2/2 = 0.00375 K^2."""
    rng = np.random.default_rng(3)
    t = np.arange(3600.0)
    phase = t % 120.0
    x = 40.0 + np.where(phase < 60.0, 0.05 * phase, 0.05 * (120.0 - phase))
    log = pd.DataFrame({"t": t, "T_feed": x + 0.05 * rng.standard_normal(len(t))})
    assert measurement_noise_second_differences(log) == pytest.approx(0.0025, rel=0.08)
    assert float(np.var(np.diff(log.T_feed)) / 2) == pytest.approx(0.0025 + 0.05**2 / 2, rel=0.08)
    with pytest.raises(ValueError, match=r"measurement_noise_second_differences: expected a 1 s log with "
                                         r"column 'T_feed' and at least 60 rows, got 59 rows"):
        measurement_noise_second_differences(log.iloc[:59])
    with pytest.raises(ValueError, match=r"settled_holds: the experiment has no reference column 'r'"):
        measurement_noise_floor(log)  # the holds' estimate needs a reference


#: Eq. (4) at 1 s, for the open-loop noise model against the truth.
TRUE_1S = LinearModel(a=0.2, b_h=0.05, b_c=0.0, Q=np.diag([4e-4, 1e-4]), R=4e-3, dt=1.0)


def _eq4_open_loop(n: int, rng: np.random.Generator) -> pd.DataFrame:
    """Eq. (4) (:data:`TRUE_1S`) under a PRBS heater duty of 0 / 0.5, a 1 s log without a reference."""
    L = np.linalg.cholesky(TRUE_1S.Q)
    x, rows, level = np.array([50.0, 50.0]), [], 0.0
    for k in range(n):
        if k % 30 == 0 and rng.random() < 0.5:
            level = 0.5 - level
        rows.append((float(k), x[1] + np.sqrt(TRUE_1S.R) * rng.standard_normal(), level, 0.0))
        x = TRUE_1S.step(x, np.array([level, 0.0])) + L @ rng.standard_normal(2)
    return pd.DataFrame(rows, columns=["t", "T_feed", "u_heat", "u_cool"])


def test_open_loop_noise_model_recovers_the_true_covariances():
    """ALS on the whole open-loop log with R from second differences. Monte Carlo of 6 seeds (ratio to the
    truth): q1 1.00 (SD 0.08), R 1.02 (SD 0.04), q2 0.70 (SD 0.34: weakly identified, not checked); the
    bounds are about 3 SD. The choice is recorded in fit_info."""
    log = _eq4_open_loop(3600, np.random.default_rng(0))
    model, res = deployed_noise_model(TRUE_1S, [log])
    assert res.R == pytest.approx(4e-3, rel=0.12) and res.q1 == pytest.approx(4e-4, rel=0.25)
    assert res.R == pytest.approx(measurement_noise_second_differences(log)) and res.R_fixed
    nm = model.fit_info["noise_model"]
    assert nm["reference"] is False and nm["why"] == OPEN_LOOP_WHY and nm["n_segments"] == 1
    assert nm["method"].startswith("ALS fixed point on the whole open-loop logs (uncentred")
    assert model.R == res.R and model.Q[0, 0] == res.q1
    # with a reference the hold path runs (and the open-loop keys are not written)
    with_r = log.assign(r=np.repeat(50.0 + 5.0 * (np.arange(6) % 2), 600))
    held, _ = deployed_noise_model(TRUE_1S, [with_r], settle_s=60.0)
    assert "reference" not in held.fit_info["noise_model"]
    assert held.fit_info["noise_model"]["method"].startswith("ALS fixed point on the settled holds")


def test_logs_with_and_without_a_reference_are_refused_together():
    log = _eq4_open_loop(600, np.random.default_rng(1))
    assert has_reference([log.assign(r=50.0)], "x") and not has_reference([log], "x")
    with pytest.raises(ValueError, match=r"deployed_noise_model: logs: experiments \[1\] have no reference "
                                         r"column 'r' and the others have one"):
        deployed_noise_model(TRUE_1S, [log.assign(r=50.0), log])
    with pytest.raises(ValueError, match=r"x: no experiments"):
        has_reference([], "x")


@pytest.mark.notebook
def test_byo_on_one_open_loop_log_through_notebooks_02_to_04(prbs_file, tmp_path):
    root = tmp_path / "unit"
    code = byo.main([str(prbs_file), "--root", str(root), "--input-scale", "100", "--absent", "u_cool",
                     "--validation-fraction", "0.25", "--quick"])
    assert code == 0
    manifest = json.loads((root / "data" / "manifest.json").read_text())
    assert manifest["split"]["train_rows"] == 2700 and manifest["split"]["validation_rows"] == 899
    for name in ("linear.json", "linear_deployed.json", "nnarx.json"):
        assert (root / "models" / name).is_file(), name
    assert (root / "figures" / "04_equilibrium.png").is_file()
    linear = json.loads((root / "models" / "linear.json").read_text())
    assert linear["b_c"] == 0.0  # no cooling valve
    deployed = json.loads((root / "models" / "linear_deployed.json").read_text())
    nm = deployed["fit_info"]["noise_model"]
    assert nm["reference"] is False and nm["why"] == OPEN_LOOP_WHY
    assert deployed["fit_info"]["structure"].startswith("eq. (4) with the heat-loss term: likelihood ratio")
    # R against the simulated sensor's own noise and 0.1 K rounding (sigma_y^2 + quant^2 / 12)
    unit = VARIANTS["heater_only"]
    sensor = unit.sigma_y**2 + unit.quant**2 / 12.0
    assert nm["R"] == pytest.approx(sensor, rel=0.2)
    assert deployed["R"] == nm["R"]
    nb02 = (root / "build" / "02_linear_model_mle.ipynb").read_text()
    assert "noise model deployed: ALS fixed point on the whole open-loop logs" in nb02
    assert "no settled holds (the data set has no reference column" in nb02
