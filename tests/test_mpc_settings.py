"""The MPC's settings object (tcu_lib.control.mpc_settings.MPCSettings) and the two ways to build an MPC.

Checks: the defaults are the paper's and the study's (tcu_lib.settings); the keyword form, the positional form
and ``settings=`` build the same controller with the same solutions (an independent route to each other);
the model-dependent defaults are resolved as documented; every invalid field is refused with an error that
names it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tcu_lib.control import MPC, DisturbanceModel
from tcu_lib.control import mpc_settings as ms
from tcu_lib.control.mpc_settings import RHO, MPCSettings
from tcu_lib.control.prediction import PredictionModel
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.settings import BUDGET_S, HORIZON, LAMBDA

#: Eq. (4) with typical numbers of the water unit (as tests/test_mpc.py); LOSS with the heat-loss term (as
#: tests/test_offset_free.py).
PAPER = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
LOSS = LinearModel(a=0.3, b_h=0.7, b_c=-1.5, Q=np.diag([1e-3, 5e-4]), R=2e-3, ell=0.01, T_loss=45.0)


@pytest.fixture(scope="module")
def nn() -> NNARX:
    """A small NNARX (N = 2) with its scaling fitted on a ramp of outputs 30..70 degC (its r_range)."""
    rng = np.random.default_rng(0)
    n = 200
    y = np.linspace(30.0, 70.0, n)[:, None]
    u = rng.uniform(0.0, 1.0, (n, 2))
    return NNARX(N=2, hidden=3, seed=0).fit_scaling([(y, u)])


def test_the_defaults_are_the_papers_and_the_studys():
    s = MPCSettings()
    assert (s.horizon, s.lam, s.rho) == (HORIZON, LAMBDA, RHO) == (30, 50.0, 1e4)
    assert (s.formulation, s.terminal, s.derivatives, s.solver, s.qp_solver) == (
        "lifted", "soft", "hand", "ipopt", None)
    assert s.dual_warm_start and s.second_guess
    assert all(getattr(s, name) is None for name in ("multi_start", "r_range", "parallel_starts", "strict",
                                                     "disturbance", "ipopt_options"))
    assert (s.max_iter, s.max_wall_time, s.tol) == (1000, 2.5, 1e-8) and s.max_wall_time < BUDGET_S


def test_settings_are_frozen_and_the_mpcs_fields_read_only():
    s = MPCSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.horizon = 10  # type: ignore[misc]
    mpc = MPC(PAPER, horizon=8)
    with pytest.raises(AttributeError):
        mpc.horizon = 10  # type: ignore[misc]
    # every field the MPC exposes is its settings' field
    for f in dataclasses.fields(MPCSettings):
        if f.name not in ("ipopt_options", "parallel_starts"):
            assert getattr(mpc, f.name) == getattr(mpc.settings, f.name), f.name


def test_fields_are_normalised_once():
    opts = {"max_iter": 7}
    s = MPCSettings(horizon=np.int64(12), lam=5, r_range=[40, 60], ipopt_options=opts,
                    multi_start=np.bool_(1), strict=False)
    assert type(s.horizon) is int and s.horizon == 12
    assert type(s.lam) is float and s.lam == 5.0
    assert s.r_range == (40.0, 60.0) and all(type(v) is float for v in s.r_range)
    assert s.multi_start is True and s.strict is False
    opts["max_iter"] = 1  # the settings keep a copy
    assert s.ipopt_options == {"max_iter": 7} and s.ipopt_options is not opts


def test_keywords_positional_and_settings_build_the_same_controller():
    kw = MPC(PAPER, horizon=12, lam=5.0, terminal="hard", tol=1e-10)
    pos = MPC(PAPER, 12, 5.0, terminal="hard", tol=1e-10)
    obj = MPC(PAPER, settings=MPCSettings(horizon=12, lam=5.0, terminal="hard", tol=1e-10))
    again = MPC(PAPER, settings=kw.settings)  # the settings in effect rebuild the controller
    assert kw.settings == pos.settings == obj.settings == again.settings
    sols = [m.solve([40.0, 40.0], 45.0) for m in (kw, pos, obj, again)]
    for sol in sols[1:]:  # the same solve, bit for bit
        assert sol.u_plan.tobytes() == sols[0].u_plan.tobytes() and sol.starts == sols[0].starts
    assert sols[0].success and sols[0].terminal == "hard" and sols[0].u_plan.shape == (12, 2)


def test_settings_and_keywords_together_are_refused():
    with pytest.raises(ValueError, match=r"MPC: give the settings either as settings= or as keywords, not "
                                         r"both \(got settings and \['horizon', 'terminal'\]\)"):
        MPC(PAPER, 10, settings=MPCSettings(), terminal="hard")
    with pytest.raises(ValueError, match=r"MPC: settings must be an MPCSettings, got dict"):
        MPC(PAPER, settings={"horizon": 10})  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="unexpected keyword argument 'horizont'"):
        MPC(PAPER, horizont=10)


def test_resolved_fills_in_the_model_dependent_defaults(nn, monkeypatch):
    lin, net = PredictionModel(PAPER), PredictionModel(nn)
    r_lin = MPCSettings().resolved(lin)
    assert r_lin.multi_start is False and r_lin.r_range == (-math.inf, math.inf)
    r_nn = MPCSettings().resolved(net)
    # the NNARX's training output range: y_bias -/+ y_scale of its min-max scaling, 30..70 degC here
    assert r_nn.multi_start is True and r_nn.r_range == pytest.approx((30.0, 70.0), rel=1e-12)
    # explicit choices win
    assert MPCSettings(multi_start=False, r_range=(40, 50)).resolved(net).r_range == (40.0, 50.0)
    assert MPCSettings(multi_start=False).resolved(net).multi_start is False
    # a QP solver: one solve per tick
    q = MPCSettings(qp_solver="qpoases", second_guess=True, multi_start=True).resolved(lin)
    assert q.second_guess is False and q.multi_start is False
    # strict from the environment
    monkeypatch.setenv("TCU_STRICT", "0")
    assert MPCSettings().resolved(lin).strict is False
    monkeypatch.setenv("TCU_STRICT", "1")
    assert MPCSettings().resolved(lin).strict is True
    assert MPCSettings(strict=False).resolved(lin).strict is False
    # parallel starts: compiled solver with more than one start, and two CPUs
    monkeypatch.setattr(ms, "parallel_by_default", lambda: True)
    assert MPCSettings(solver="compiled").resolved(net).parallel_starts is True
    single = MPCSettings(solver="compiled", multi_start=False, second_guess=False)
    assert single.resolved(net).parallel_starts is False  # one start per tick: nothing to run at once
    assert MPCSettings().resolved(net).parallel_starts is False  # IPOPT
    monkeypatch.setattr(ms, "parallel_by_default", lambda: False)
    assert MPCSettings(solver="compiled").resolved(net).parallel_starts is False
    assert MPCSettings(solver="compiled", parallel_starts=True).resolved(net).parallel_starts is True
    # resolving twice changes nothing
    assert r_nn.resolved(net) == r_nn


def test_the_mpc_exposes_the_resolved_settings(nn):
    mpc = MPC(nn, horizon=4)
    assert mpc.settings == MPCSettings(horizon=4).resolved(mpc.m)
    assert mpc.settings.multi_start is True and mpc.multi_start is True
    assert mpc.r_range == mpc.m.default_r_range
    lin = MPC(PAPER, horizon=5, qp_solver="qpoases")
    assert lin.settings.second_guess is False and lin.second_guess is False and lin._solver_warm is None


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"horizon": 0}, r"MPC: horizon must be an integer >= 1, got 0"),
    ({"horizon": True}, r"MPC: horizon must be an integer >= 1, got True"),
    ({"horizon": 2.5}, r"MPC: horizon must be an integer >= 1, got 2\.5"),
    ({"lam": -1.0}, r"MPC: lam: expected a number >= 0, got -1"),
    ({"lam": math.nan}, r"MPC: lam: expected a finite number, got nan"),
    ({"rho": 0.0}, r"MPC: rho: expected a number > 0, got 0\.0"),
    ({"max_wall_time": -1.0}, r"MPC: max_wall_time: expected a number > 0, got -1"),
    ({"tol": 0.0}, r"MPC: tol: expected a number > 0, got 0\.0"),
    ({"max_iter": 0}, r"MPC: max_iter must be an integer >= 1, got 0"),
    ({"max_iter": 10.0}, r"MPC: max_iter must be an integer >= 1, got 10\.0"),
    ({"formulation": "collocation"}, r"MPC: formulation must be one of \('lifted', 'multiple_shooting', "
                                     r"'single_shooting'\), got 'collocation'"),
    ({"terminal": "loose"}, r"MPC: terminal must be 'soft' or 'hard', got 'loose'"),
    ({"derivatives": "numeric"}, r"MPC: derivatives must be one of \('hand', 'casadi'\), got 'numeric'"),
    ({"dual_warm_start": "yes"}, r"MPC: dual_warm_start must be True or False, got 'yes'"),
    ({"second_guess": 1}, r"MPC: second_guess must be True or False, got 1"),
    ({"multi_start": 0}, r"MPC: multi_start must be True, False or None, got 0"),
    ({"strict": "no"}, r"MPC: strict must be True, False or None, got 'no'"),
    ({"r_range": (50.0, 40.0)}, r"MPC: r_range must be \(low, high\) with low < high, got \(50\.0, 40\.0\)"),
    ({"r_range": (40.0,)}, r"MPC: r_range must be \(low, high\), got \(40\.0,\)"),
    ({"r_range": 40.0}, r"MPC: r_range must be \(low, high\), got 40\.0"),
    ({"r_range": (math.nan, 50.0)}, r"MPC: r_range must be \(low, high\) with low < high, got \(nan, "
                                    r"50\.0\)"),
    ({"qp_solver": "osqp"}, r"MPC: qp_solver must be one of \('hpipm', 'qpoases', 'compiled'\) or None, got "
                            r"'osqp'"),
    ({"qp_solver": "compiled", "formulation": "multiple_shooting"},
     r"MPC: qp_solver='compiled' solves the condensed QP \(formulation 'lifted' or 'single_shooting'\), got "
     r"formulation 'multiple_shooting'"),
    ({"ipopt_options": [("max_iter", 2)]}, r"MPC: ipopt_options must be a dict of IPOPT option names"),
    ({"ipopt_options": {1: 2}}, r"MPC: ipopt_options must be a dict of IPOPT option names"),
    ({"solver": "fast"}, r"MPC: solver must be one of \('ipopt', 'compiled'\), got 'fast'"),
    ({"parallel_starts": "yes", "solver": "compiled"}, r"MPC: parallel_starts must be True, False or None, "
                                                       r"got 'yes'"),
    ({"parallel_starts": True}, r"MPC: parallel_starts needs solver='compiled'"),
    ({"disturbance": 60.0}, r"MPC: disturbance must be a DisturbanceModel or None, got 60\.0"),
])
def test_every_invalid_field_is_refused_naming_it(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPCSettings(**kwargs)
    with pytest.raises(ValueError, match=match):  # the keyword form validates in the same place
        MPC(PAPER, **kwargs)


def test_settings_that_do_not_fit_the_model_are_refused(nn):
    with pytest.raises(ValueError, match=r"MPC: horizon must be >= N = 2 for the NNARX .* got 1"):
        MPC(nn, horizon=1)
    with pytest.raises(ValueError, match=r"MPC: qp_solver applies to the linear model .* got "
                                         r"qp_solver='qpoases'"):
        MPC(nn, horizon=4, qp_solver="qpoases")
    with pytest.raises(ValueError, match=r"MPC: solver='compiled' solves the lifted NNARX problem only "
                                         r".* got a linear model with formulation 'lifted'"):
        MPCSettings(solver="compiled").resolved(PredictionModel(PAPER))
    with pytest.raises(ValueError, match=r"got a nnarx model with formulation 'single_shooting'"):
        MPCSettings(solver="compiled", formulation="single_shooting").resolved(PredictionModel(nn))
    with pytest.raises(ValueError, match=r"offset-free estimation needs eq. \(4\) with the heat-loss term"):
        MPC(PAPER, settings=MPCSettings(disturbance=DisturbanceModel()))
    ok = MPC(LOSS, horizon=5, disturbance=DisturbanceModel(30.0))
    assert ok.disturbance == DisturbanceModel(30.0) and ok.settings.disturbance is ok.disturbance


def test_ipopt_options_reach_ipopt():
    """The settings' ipopt_options are IPOPT's: two iterations at most, so a long solve stops early."""
    capped = MPC(PAPER, horizon=10, dual_warm_start=False, ipopt_options={"max_iter": 2})
    sol = capped.solve([40.0, 40.0], 47.0)
    assert sol.status == "Maximum_Iterations_Exceeded" and sol.iterations == 2 and not sol.success
    assert MPC(PAPER, horizon=10).solve([40.0, 40.0], 47.0).iterations > 2
