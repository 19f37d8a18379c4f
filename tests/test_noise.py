"""Hold experiments (tcu_lib.study.noise): what each controller spends holding 55 degC for 20 minutes.

On the small models of tests/reference (made by its script), seed 7. Measured when this test was written
(energy / the plant's steady need of 1.045 at lambda = 50): PI 1.60, linear MPC with the MLE noise model 3.86,
with the ALS noise model 1.75 (2.79 before the ALS autocovariances were centred per hold), NN-MPC 1.03. On the
study's own models (notebook 05) the two linear MPCs are further apart (see the README's hold table).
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


@pytest.mark.xfail(strict=True, reason="issue 11's target, not met: the ALS filter's q1/R (0.64 here, 0.54 "
                   "on the study's data) is above the 0.3 at which a hold costs 1.3x; see README 'Results'")
def test_deployed_linear_mpc_holds_within_1_5x_of_the_need(holds):
    assert holds[experiments.LINEAR_ALS]["ratio"] < 1.5


def test_the_sweep_shows_the_mechanism(models):
    """Only the filter's q1 changes: the gain on x1 and the hold energy rise with q1 / R. At q1/R = 0.01 the
    filter barely follows the sensor (K1 near sqrt(q1/R) = 0.1, the random-walk filter's small-ratio limit)
    and the MPC holds on the need (measured 0.99x); at 30 it pays several times the need (4.8x)."""
    sweep = noise.noise_sweep(models["deployed"], (0.01, 0.3, 3.0, 30.0), T_HOLD, [SEED])
    assert np.all(np.diff(sweep.K1) > 0) and np.all(np.diff(sweep.ratio) > 0), sweep
    assert sweep.K1.iloc[0] == pytest.approx(0.1, rel=0.1)
    assert sweep.ratio.iloc[0] < 1.1 and sweep.ratio.iloc[-1] > 3.0
    assert np.allclose(sweep.q1, sweep["q1/R"] * models["deployed"].R, rtol=1e-12)


def test_bad_arguments(models):
    mpc = MPC(models["linear"])
    with pytest.raises(ValueError, match=r"settle_s must be in \[0, duration_s = 600\) s, got 600"):
        noise.hold_energy(mpc, T_HOLD, SEED, duration_s=600.0, settle_s=600.0)
    with pytest.raises(ValueError, match="hold_energy: duration_s"):
        noise.hold_energy(mpc, T_HOLD, SEED, duration_s=-1.0)
    with pytest.raises(ValueError, match="unknown plant variant 'glycol'"):
        noise.hold_energy(mpc, T_HOLD, SEED, variant="glycol")
