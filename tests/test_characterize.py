"""The plant's measured character agrees with the analytic heat balances of tcu_lib.plant (two routes)."""

import numpy as np
import pytest

from tcu_lib import plant
from tcu_lib.plant import WATER
from tcu_lib.study import characterize


@pytest.mark.parametrize("T", [40.0, 70.0])
def test_heating_ramp_rate_matches_heat_balance(T):
    # In a sustained full-heat ramp every node moves at the rate of the mean loop temperature; the residual
    # difference comes from losses varying across the non-uniform loop and the 21 s fit window (< 1 %).
    sim = characterize.rate_at(WATER, T, 1, 0)
    assert sim == pytest.approx(plant.full_power_rates(WATER, T)["heat"], rel=0.01)


def test_cooling_is_faster_when_hot_on_both_routes():
    sim = [characterize.rate_at(WATER, T, 0, 1) for T in (40.0, 80.0)]
    ana = [plant.full_power_rates(WATER, T)["cool"] for T in (40.0, 80.0)]
    assert sim[1] < 2 * sim[0] < 0 and ana[1] < 2 * ana[0] < 0


def test_pulse_transit_matches_hose_delay():
    # peaks are found on the 1 s grid and dispersion skews the return pulse: agreement within 2 s
    d = characterize.loop_delay(WATER)
    assert abs(d["feed_to_return_peak_s"] - plant.hose_delay(WATER)) <= 2.0


def test_noise_level_matches_sheppard_corrected_sigma():
    n = characterize.noise_level(WATER, seed=1, seconds=4000)
    expected = np.hypot(WATER.sigma_y, WATER.quant / np.sqrt(12))
    # 4000 correlated-free samples: the std estimate has a relative sd of about 1/sqrt(2n) = 1.1 %; the
    # quantization grid makes the actual error depend on where the truth sits (up to ~15 %, see test_plant)
    assert n["std_K"] == pytest.approx(expected, rel=0.2)


def test_rate_at_needs_exactly_one_input():
    with pytest.raises(ValueError, match="exactly one of heat=1"):
        characterize.rate_at(WATER, 50.0, 1, 1)


def test_gain_grid_reports_every_pair():
    g = characterize.pi_gain_grid(WATER, (0.2, 0.4), (0.002,), duration_s=600, levels=(45.0, 55.0))
    assert list(g.Kp) == [0.2, 0.4] and (g["IAE [K s]"] > 0).all()
    # a stiffer proportional gain tracks a step with less integrated error on this plant
    assert g["IAE [K s]"].iloc[1] < g["IAE [K s]"].iloc[0]
