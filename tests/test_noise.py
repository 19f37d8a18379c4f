"""Hold experiments (tcu_lib.study.noise): what each controller spends holding 55 degC for 20 minutes.

On the small models of tests/reference (made by its script), seed 7. Measured when this test was written
(energy / the plant's steady need of 1.045 at lambda = 50): PI 1.60, linear MPC with the MLE noise model 3.86,
the deployed linear MPC (heat-loss term and ALS noise model) 0.96 (with the paper's dynamics and the ALS
noise model 1.75), NN-MPC 1.03. On the study's own models (notebook 05) see the README's hold table.
"""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import reference_models

from tcu_lib.control import MPC
from tcu_lib.study import experiments, noise

GAINS = {"Kp": 0.4, "Ki": 0.002}
T_HOLD, SEED = 55.0, 7


@pytest.fixture(scope="module")
def models() -> dict:
    return reference_models()


@pytest.fixture(scope="module")
def holds(models) -> dict[str, dict]:
    return {name: noise.hold_energy(c, T_HOLD, SEED)
            for name, c in experiments.make_controllers(**models, **GAINS).items()}


def test_hold_energy_against_the_plants_need(holds):
    """Nobody holds for less than the plant needs (5 %: the unit's stored heat may change by the tracking
    error over the 20 minutes); the NN-MPC, whose equilibrium knows the duty, is within 10 % of it; the
    deployed filter wastes less than the paper's; the MPCs' energy is all heat plus cooling."""
    for name, h in holds.items():
        assert h["ratio"] > 0.95, (name, h)
        assert h["energy"] == pytest.approx(h["heat"] + h["cool"], rel=1e-12)
        assert h["ratio"] == pytest.approx(h["energy"] / h["need"], rel=1e-12)
    assert holds["NN-MPC"]["ratio"] < 1.1
    mle, als = holds[experiments.LINEAR_MLE], holds[experiments.LINEAR_ALS]
    assert als["energy"] < 0.8 * mle["energy"] and als["cool"] < mle["cool"], (als, mle)
    print({name: round(h["ratio"], 2) for name, h in holds.items()})  # reported beside each other


def test_deployed_linear_mpc_holds_within_1_5x_of_the_need(holds):
    """Issue 11's target: the deployed linear MPC holds within 1.5x of the need (measured 0.96x: the heater
    alone, no cooling), the paper's row beside it (3.86x)."""
    deployed, mle = holds[experiments.LINEAR_ALS], holds[experiments.LINEAR_MLE]
    assert deployed["ratio"] < 1.5 and deployed["cool"] == 0.0, deployed
    print(f"hold / need: deployed {deployed['ratio']:.2f}, MLE noise model {mle['ratio']:.2f}")


@pytest.mark.parametrize("T", [40.0, 65.0])
def test_the_deployed_linear_mpc_holds_on_the_need_elsewhere_too(models, T):
    """Not a property of 55 degC alone: at 40 degC the unit needs a little cooling (its pump heats more than
    it loses), at 65 degC heat; the deployed MPC uses only that actuator, within 1.5x of the need (measured
    1.05x and 1.00x) and not much below it (0.9x: a controller that held back would let the temperature
    drift, true mean square error measured 0.11 and 0.07 K^2; 0.5 K^2 bounds it)."""
    h = noise.hold_energy(MPC(models["deployed"]), T, SEED)
    assert 0.9 < h["ratio"] < 1.5 and h["tracking_true"] < 0.5, h
    assert (h["heat"] == 0.0) if T == 40.0 else (h["cool"] == 0.0), h


@pytest.mark.slow
def test_the_sweep_shows_the_mechanism(models):
    """Only the filter's q1 changes (R and q2 of the deployed filter). With the paper's dynamics the gain on
    x1 and the hold energy rise with q1 / R: at q1/R = 0.01 the filter barely follows the sensor (K1 near
    sqrt(q1/R) = 0.1, the random-walk filter's small-ratio limit) and the MPC holds on the need (measured
    0.99x); at 30 it pays several times the need (4.9x). With the deployed model's heat-loss term the same
    filters cost the need (measured 0.94-0.98x; 0.9-1.1 allowed) and never cool: the lossless model can
    lower x^1 only with the cooler, the model with losses by holding the heater back."""
    dep = models["deployed"]
    assert dep.T_loss is not None  # the reference data's likelihood-ratio test chose the loss term
    ratios = (0.01, 0.3, 3.0, 30.0)
    sweep = noise.noise_sweep(models["linear"], ratios, T_HOLD, [SEED], R=dep.R, q2=dep.Q[1, 1])
    assert np.all(np.diff(sweep.K1) > 0) and np.all(np.diff(sweep.ratio) > 0), sweep
    assert sweep.K1.iloc[0] == pytest.approx(0.1, rel=0.1)
    assert sweep.ratio.iloc[0] < 1.1 and sweep.ratio.iloc[-1] > 3.0
    assert np.allclose(sweep.q1, sweep["q1/R"] * dep.R, rtol=1e-12)
    flat = noise.noise_sweep(dep, ratios, T_HOLD, [SEED])
    assert np.all(np.diff(flat.K1) > 0) and flat.ratio.between(0.9, 1.1).all(), flat
    assert (flat.cool == 0).all(), flat


def test_hold_table_is_hold_energy_per_controller_and_temperature(models):
    """One row per controller and temperature, each the hold of a fresh controller: the same numbers as
    :func:`noise.hold_energy` called directly (to the bit: the runs are deterministic)."""
    factories = experiments.controller_factories(**models, **GAINS)
    two = {name: factories[name] for name in ("PI", experiments.LINEAR_ALS)}
    table = noise.hold_table(two, (45.0, 65.0), SEED, duration_s=400.0, settle_s=100.0)
    assert list(table["T"]) == [45.0, 45.0, 65.0, 65.0]
    assert list(table.controller) == ["PI", experiments.LINEAR_ALS] * 2
    for _, row in table.iterrows():
        h = noise.hold_energy(two[row["controller"]](), row["T"], SEED, duration_s=400.0, settle_s=100.0)
        assert all(row[k] == h[k] for k in ("ratio", "heat", "cool", "need", "tracking_true")), (row, h)


def test_bad_arguments(models):
    mpc = MPC(models["linear"])
    with pytest.raises(ValueError, match=r"settle_s must be in \[0, duration_s = 600\) s, got 600"):
        noise.hold_energy(mpc, T_HOLD, SEED, duration_s=600.0, settle_s=600.0)
    with pytest.raises(ValueError, match="hold_energy: duration_s"):
        noise.hold_energy(mpc, T_HOLD, SEED, duration_s=-1.0)
    with pytest.raises(ValueError, match="unknown plant variant 'glycol'"):
        noise.hold_energy(mpc, T_HOLD, SEED, variant="glycol")
    with pytest.raises(ValueError, match="noise_sweep: R"):
        noise.noise_sweep(models["linear"], [0.5], T_HOLD, [SEED], R=0.0)
    with pytest.raises(ValueError, match="noise_sweep: q2"):
        noise.noise_sweep(models["linear"], [0.5], T_HOLD, [SEED], q2=-1e-3)
