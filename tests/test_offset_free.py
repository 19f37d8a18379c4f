"""The offset-free MPC (tcu_lib.control.estimators.DisturbanceModel, MPC(disturbance=...)).

Its parts against independent routes (the observer's poles against the Riccati equation's filter run by hand,
the heat-balance disturbance recovered from data made with a known one, the heater-gain disturbance of the
NNARX recovered from the network's own simulation, the economic reference against eq. (15)); then the
closed loop on the simulated unit with the study's committed models: the holds of 30 minutes from 40 to 75
degC (mean measured feed minus reference over the last 15, plant seed 11) within 0.1 K for both MPCs, and
Table 1's profile, where the deployed linear MPC without the option misses plateaus by more than a kelvin.
"""

from __future__ import annotations

import numpy as np
import pytest

from tcu_lib import paths
from tcu_lib.control import MPC, DisturbanceModel, EquilibriumSolver, HistoryEstimator, KalmanEstimator
from tcu_lib.control.estimators import KAPPA_RANGE, detectable, disturbance_variance, observer_poles
from tcu_lib.control.mpc import TARGET_TOL
from tcu_lib.loop.pi import PIController
from tcu_lib.loop.references import Steps
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.study import experiments as ex

LOSS = LinearModel(a=0.3, b_h=0.7, b_c=-1.5, Q=np.diag([1e-3, 5e-4]), R=2e-3, ell=0.01, T_loss=45.0)
PAPER = LinearModel(a=0.3, b_h=0.7, b_c=-1.5, Q=np.diag([1e-3, 5e-4]), R=2e-3)


@pytest.fixture(scope="module")
def committed():
    """The study's committed models (the hold tests run on what notebook 05 runs)."""
    return {"deployed": LinearModel.load(paths.MODELS / "linear_deployed.json"),
            "nnarx": NNARX.load(paths.MODELS / "nnarx.json")}


# ---- the disturbance model and the linear estimator ---------------------------------------------------

def test_time_constant_must_be_positive():
    with pytest.raises(ValueError, match="DisturbanceModel: time_constant_s: expected a number > 0, got 0.0"):
        DisturbanceModel(0.0)
    assert DisturbanceModel(60.0).pole(6.0) == pytest.approx(np.exp(-0.1), rel=1e-15)


def test_detectable_needs_the_heat_loss_term():
    assert detectable(LOSS) and not detectable(PAPER)
    with pytest.raises(ValueError, match="offset-free estimation needs eq. \\(4\\) with the heat-loss term"):
        KalmanEstimator(PAPER, disturbance=DisturbanceModel())
    with pytest.raises(ValueError, match="offset-free estimation needs eq. \\(4\\) with the heat-loss term"):
        MPC(PAPER, disturbance=DisturbanceModel())
    with pytest.raises(ValueError, match="MPC: disturbance must be a DisturbanceModel or None"):
        MPC(LOSS, disturbance=60.0)


@pytest.mark.parametrize("tau", [30.0, 60.0, 240.0])
def test_the_filters_slowest_pole_is_the_time_constants(tau):
    """q_d is chosen so that the slowest pole of the steady-state filter of the augmented eq. (4) is
    exp(-6 / tau): checked against the Riccati equation solved by iteration of the filter itself."""
    d = DisturbanceModel(tau)
    q = disturbance_variance(LOSS, LOSS.Q, LOSS.R, d)
    assert observer_poles(LOSS, LOSS.Q, LOSS.R, q)[-1] == pytest.approx(d.pole(6.0), abs=1e-9)
    # the same filter by iterating filterpy's predict/update to its steady state
    est = KalmanEstimator(LOSS, disturbance=d)
    kf = est._start(50.0)
    for _ in range(3000):
        kf.predict(u=np.zeros(2))
        kf.update(50.0)
    A = kf.F
    L = kf.K
    poles = np.sort(np.abs(np.linalg.eigvals(A @ (np.eye(3) - L @ kf.H))))
    assert poles[-1] == pytest.approx(d.pole(6.0), abs=1e-6)


def test_no_variance_is_fast_enough_for_an_impossible_time_constant():
    with pytest.raises(ValueError, match="no disturbance variance up to 100 R makes the filter's slowest"):
        disturbance_variance(LOSS, LOSS.Q, LOSS.R, DisturbanceModel(1.0))


def test_the_heat_balance_disturbance_is_recovered_and_handed_over_as_an_output_offset():
    """Data from eq. (4) with a constant heat error d = 0.05 K per step in x^1 (noise-free): the estimate of d
    converges to it; the MPC's state is the nominal model's in shifted coordinates, x - delta, with the
    output offset C delta, delta = (I - A)^-1 e1 d, and the two add up to the filter's own output."""
    d_true = 0.05
    est = KalmanEstimator(LOSS, disturbance=DisturbanceModel(60.0))
    x = np.array([50.0, 50.0])
    u = np.array([0.2, 0.0])
    out = None
    for _ in range(600):
        out = est.step(LOSS.output(x), u)
        x = LOSS.step(x, u) + np.array([d_true, 0.0])
    assert est.info["d_heat"] == pytest.approx(d_true, rel=1e-4)
    delta = np.linalg.solve(np.eye(2) - LOSS.A, np.array([d_true, 0.0]))
    assert out[2] == pytest.approx(delta[1], rel=1e-4) and est.info["d_hat"] == out[2]
    assert out[1] + out[2] == pytest.approx(est.info["x2_hat"], abs=1e-12)
    # the nominal model predicts the shifted state's next step exactly (the offset stays an offset)
    np.testing.assert_allclose(LOSS.step(out[:2], u), out[:2], atol=1e-3)


# ---- the NNARX's heater-gain disturbance --------------------------------------------------------------

def test_the_heater_gain_is_recovered_from_the_networks_own_simulation(committed):
    """The network simulates a unit whose heater delivers 1.2 times the duty (kappa = 0.2), held at the
    network's equilibrium of 55 degC by the duty that gives it there: the estimate converges to 0.2 from 0."""
    from tcu_lib.models.nnarx import state_from_history

    nn = committed["nnarx"]
    eq = EquilibriumSolver(nn).solve(55.0)  # the effective duty that holds 55 degC in the network
    gain = np.array([1.2, 1.0])
    u = eq.u / gain  # what the unit is given; it delivers eq.u
    est = HistoryEstimator(nn, disturbance=DisturbanceModel(60.0))
    eta = nn.to_casadi()["eta"]
    y_hist, u_hist = [eq.y] * nn.N, [eq.u] * nn.N
    out = None
    for _ in range(200):
        out = est.step(y_hist[-1], u)
        x = state_from_history(np.array(y_hist[-nn.N:]), np.array(u_hist[-nn.N:]))
        y_hist.append(float(eta(x, u * gain)))
        u_hist.append(u * gain)
    assert out[-1] == pytest.approx(0.2, abs=1e-3) and est.info["kappa_hat"] == out[-1]
    assert KAPPA_RANGE[0] <= out[-1] <= KAPPA_RANGE[1]
    # the window the MPC gets holds the effective heater duty
    assert out[1] == pytest.approx(u[0] * (1 + out[-1]), rel=1e-12)
    # a new reference restarts it (the offset-free MPC does this through the estimator it made)
    assert est.restart_disturbance()[-1] == 0.0 and est.info["kappa_hat"] == out[-1]


def test_the_heater_gain_learns_only_while_heating_and_settled(committed):
    nn = committed["nnarx"]
    est = HistoryEstimator(nn, disturbance=DisturbanceModel(60.0))
    est.step(50.0, np.array([0.0, 0.3]))
    for _ in range(12):  # settled, but the heater off: nothing to learn about the heater
        assert est.step(50.0, np.array([0.0, 0.3]))[-1] == 0.0
    for y in np.arange(50.0, 60.0, 0.5):  # heating, but a ramp: a dynamic error, not a steady one
        assert est.step(float(y), np.array([1.0, 0.0]))[-1] == 0.0
    assert est.step(60.0, np.array([1.0, 0.0]))[-1] == 0.0
    # and it does learn at a settled, heated state: 60 degC held by 0.8 times the network's own duty there
    u = EquilibriumSolver(nn).solve(60.0).u * np.array([0.8, 1.0])
    kappas = [est.step(60.0, u)[-1] for _ in range(40)]
    assert kappas[0] == 0.0 and kappas[-1] == pytest.approx(0.25, abs=0.02)


# ---- the MPC ---------------------------------------------------------------------------------------------

def test_the_economic_reference_puts_eq15s_output_at_the_target():
    """The offset-free MPC solves eq. (16) for the reference r' whose economic equilibrium has the output
    r - d_hat: eq. (15) of r' at the target, to TARGET_TOL; eq. (15) of the target itself is below it by the
    economic offset lambda ell / (2 b_h) (the heat-loss model above T_loss)."""
    mpc = MPC(LOSS, disturbance=DisturbanceModel())
    eq15 = EquilibriumSolver(LOSS)
    for target in (50.0, 60.0, 70.0):
        r = mpc._economic_reference(target)
        assert abs(eq15.solve(r).y - target) <= TARGET_TOL
        assert target - eq15.solve(target).y == pytest.approx(50 * LOSS.ell / (2 * LOSS.b_h), rel=1e-9)


def test_a_state_without_the_disturbance_is_a_controller_error_not_a_crash():
    mpc = MPC(LOSS, disturbance=DisturbanceModel())
    u = mpc.step(np.array([50.0, 50.0]), 55.0)
    assert u == (0.0, 0.0)
    assert "mpc_error: ValueError: MPC.step: an offset-free MPC takes [x; d] of shape (3,)" in mpc.event


def test_the_nnarx_plans_the_heaters_effective_duty(committed):
    """With kappa_hat = -0.2 the heater delivers 0.8 of the duty: the plan's effective duty is bounded by 0.8
    and the unit gets the plan's duty divided by 0.8."""
    nn = committed["nnarx"]
    mpc = MPC(nn, solver="compiled", disturbance=DisturbanceModel())
    est = mpc.make_estimator()
    x = est.step(45.0, np.zeros(2))
    x[-1] = -0.2
    u = mpc.step(x, 60.0)  # a step up: full heat
    assert mpc.last.u_plan[:, 0].max() <= 0.8 + 1e-9
    assert u[0] == pytest.approx(min(1.0, mpc.last.u0[0] / 0.8), abs=1e-7)


def test_equilibrium_with_lower_input_bounds(committed):
    eq = EquilibriumSolver(committed["nnarx"])
    assert eq.solve(75.0, u_max=[0.05, 1.0]).u[0] <= 0.05 and not eq.solve(75.0, u_max=[0.05, 1.0]).reachable
    with pytest.raises(ValueError, match="u_max applies to the NNARX"):
        EquilibriumSolver(LOSS).solve(50.0, u_max=[0.5, 1.0])
    with pytest.raises(ValueError, match="u_max must be two finite bounds >= 0"):
        eq.solve(50.0, u_max=[np.nan, 1.0])


# ---- closed loop on the simulated unit ---------------------------------------------------------------

HOLD_TEMPERATURES = tuple(float(T) for T in range(40, 80, 5))


def hold_offset(controller, T: float, seed: int = 11) -> tuple[float, float]:
    """Mean measured and true feed minus reference over the last 15 of 30 minutes at T."""
    log = ex.run(controller, Steps((0.0,), (T,), 1800.0), seed)
    w = log[log.t >= 900]
    return float((w.T_feed - w.r).mean()), float((w.T_feed_true - w.r).mean())


@pytest.mark.parametrize("name", ["deployed", "nnarx"])
@pytest.mark.slow
def test_holds_from_40_to_75_degC_are_offset_free(committed, name):
    """30-minute holds, plant seed 11 (the issue's protocol): with the option the mean measured offset is
    within 0.1 K at every temperature; without it at least one temperature misses by more; the true offset of
    the offset-free MPC stays within 0.1 K of the PI's (which holds the measured mean at r, so its true offset
    is the sensor's calibration bias)."""
    model = committed[name]
    kw = {"qp_solver": "compiled"} if name == "deployed" else {"solver": "compiled"}
    with_, without = [], []
    for T in HOLD_TEMPERATURES:
        of, of_true = hold_offset(MPC(model, disturbance=DisturbanceModel(), **kw), T)
        pi, pi_true = hold_offset(PIController(Kp=0.4, Ki=0.002), T)
        with_.append(of)
        assert abs(of) <= 0.1, (T, of)
        assert abs(of_true - pi_true) <= 0.1, (T, of_true, pi_true)
    for T in (50.0, 75.0):
        without.append(hold_offset(MPC(model, **kw), T)[0])
    assert max(abs(v) for v in without) > 0.1 > max(abs(v) for v in with_)


@pytest.mark.slow
def test_table1_plateaus_with_and_without_the_option(committed):
    """Table 1's profile, plant seed 7: the deployed linear MPC without the option ends a plateau more than
    a kelvin below the reference; with it every plateau ends within 0.2 K (measured) and the mean over the
    plateaus is a tenth of the plain MPC's; the offset-free NN-MPC's mean is within 0.1 K."""
    profile = ex.experiment_profile()
    runs = {"dep": MPC(committed["deployed"], qp_solver="compiled"),
            "dep OF": MPC(committed["deployed"], qp_solver="compiled", disturbance=DisturbanceModel()),
            "NN OF": MPC(committed["nnarx"], solver="compiled", disturbance=DisturbanceModel())}
    logs = {k: ex.run(c, profile, 7) for k, c in runs.items()}
    p = ex.plateau_offsets(logs, profile).pivot(index="controller", columns="plateau", values="offset")
    assert p.loc["dep"].abs().max() > 1.0
    assert p.loc["dep OF"].abs().max() < 0.2
    assert p.loc["dep OF"].abs().mean() < 0.1 * p.loc["dep"].abs().mean()
    assert p.loc["NN OF"].abs().mean() < 0.1
