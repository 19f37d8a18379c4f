"""Synthetic systems and helpers shared by the tests and the benchmarks (not the study's TCU model).

* :func:`linear_closed_loop`: eq. (4) itself, with known parameters and noise, under a simple controller,
  for the consistency checks of the maximum-likelihood fit.
* :func:`linear_closed_loop_heater_only`: the same for a unit without cooling valve (``u_cool`` = 0), for
  the absent-cooler fit and, with a model that has a heat loss, the loss term (``docs/linear_loss.md``).
* :func:`nnarx_test_system`: a small nonlinear thermal system at 6 s (temperature-dependent cooling), for the
  NNARX tests and training benchmark.
* :func:`reference_script`: ``tests/reference/make_reference.py`` as a module (settings of the stored runs).
* :func:`reference_models`: the small models of ``tests/reference`` by role, ready for
  ``experiments.make_controllers(**reference_models(), ...)``.
* :func:`real_log` and :func:`real_log_set`: simulated PI logs turned into what a real heater-only unit's
  logger writes (jittered time stamps, inputs in percent, no simulator truths, optional stalls), for the
  tests of :mod:`tcu_lib.data.regrid`.

The benchmarks import this module from ``tests/`` so that they measure exactly the systems the tests check.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pandas as pd

from tcu_lib import paths
from tcu_lib.data import examples
from tcu_lib.models.linear import LinearModel

#: Folder of the stored reference models and trajectories.
REFERENCE = paths.ROOT / "tests" / "reference"
#: Sampling period of both synthetic systems [s].
DT = 6.0


def linear_closed_loop(model: LinearModel, n: int, rng: np.random.Generator, Kp: float = 0.3,
                hold: int = 100, drift: float = 0.0) -> pd.DataFrame:
    """Eq. (4) with noise under a saturated proportional law on the noisy output (split range as eq. 3).

    The reference is piecewise constant, redrawn uniformly in [30, 70] degC every ``hold`` steps; the law
    u_pi = Kp (r - y) uses the MEASURED y, so inputs and noise are correlated as in real closed-loop data.
    ``drift`` > 0 adds a constant term to x^1 in every step, redrawn uniformly in [-drift, drift] K per step
    with each reference (an error of the model that is steady at one operating point, as the heat losses
    that eq. 4 lacks; drawn after the reference, so drift = 0 leaves the other draws as they were).
    """
    L = np.linalg.cholesky(model.Q)
    x = np.array([40.0, 40.0])
    rows = []
    d = 0.0
    for k in range(n):
        if k % hold == 0:
            r = rng.uniform(30.0, 70.0)
            if drift > 0:
                d = rng.uniform(-drift, drift)
        y = x[1] + np.sqrt(model.R) * rng.standard_normal()
        u_pi = np.clip(Kp * (r - y), -1.0, 1.0)
        u = np.array([max(u_pi, 0.0), max(-u_pi, 0.0)])
        rows.append((model.dt * k, y, u[0], u[1]))
        x = model.step(x, u) + L @ rng.standard_normal(2) + np.array([d, 0.0])
    return pd.DataFrame(rows, columns=["t", "T_feed", "u_heat", "u_cool"])


def nnarx_test_system(n: int, rng: np.random.Generator, T0: float = 30.0,
                         noise: float = 0.02) -> pd.DataFrame:
    """n rows at 6 s of the test system, driven by a random split-range signal (held 10..40 steps).

    T_w[k+1] = T_w + dt/tau_w (T - T_w) + g_h u_h^1.5                 heater wall [degC]
    T[k+1]   = T + dt/tau_f (T_w - T) - dt c u_c (T - T_cw) - dt/tau_a (T - T_amb)
    y_k      = T_k + noise
    Steady state at full heat is about 70 degC; the signal keeps T between about 20 and 60 degC.
    """
    tau_w, tau_f, tau_a = 30.0, 90.0, 300.0  # [s] wall, wall-to-fluid, losses to ambient
    g_h, c, T_cw, T_amb = 5.0, 1.0 / 150.0, 15.0, 20.0  # [K/step], [1/s], [degC], [degC]
    v = np.empty(n)
    k = 0
    while k < n:
        hold = int(rng.integers(10, 41))
        v[k:k + hold] = rng.uniform(-0.5, 1.0)
        k += hold
    u_h, u_c = np.maximum(v, 0.0), np.maximum(-v, 0.0)
    T_w = T = T0
    y = np.empty(n)
    for k in range(n):
        y[k] = T + noise * rng.standard_normal()
        T_w, T = (T_w + DT / tau_w * (T - T_w) + g_h * u_h[k] ** 1.5,
                  T + DT / tau_f * (T_w - T) - DT * c * u_c[k] * (T - T_cw) - DT / tau_a * (T - T_amb))
    return pd.DataFrame({"t": DT * np.arange(n), "T_feed": y, "u_heat": u_h, "u_cool": u_c})


def reference_script():
    """``tests/reference/make_reference.py`` as a module (it defines the settings and the stored runs)."""
    if "make_reference" not in sys.modules:
        path = paths.ROOT / "tests" / "reference" / "make_reference.py"
        spec = importlib.util.spec_from_file_location("make_reference", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules["make_reference"] = module
        spec.loader.exec_module(module)
    return sys.modules["make_reference"]


def reference_models() -> dict:
    """The models of ``tests/reference`` (made by its script): ``linear`` (maximum likelihood), ``deployed``
    (:func:`tcu_lib.models.linear.deploy.deployed_linear_model`) and ``nnarx``, keyed like the arguments of
    :func:`tcu_lib.study.experiments.make_controllers`."""
    from tcu_lib.models.nnarx import NNARX

    return {"linear": LinearModel.load(REFERENCE / "linear.json"),
            "deployed": LinearModel.load(REFERENCE / "linear_deployed.json"),
            "nnarx": NNARX.load(REFERENCE / "nnarx.json")}


#: Columns the logger of a heater-only unit writes: no simulator truths, no digital commands of the delta
#: modulator, no PI notes and no cooling input (``real_log(cooler=True)`` adds ``u_cool``).
# the "real" logs of the tests are the library's example logs (tcu_lib.data.examples), not a copy of them
REAL_LOG_COLUMNS = examples.REAL_LOG_COLUMNS
real_log = examples.as_real_log
real_log_set = examples.example_log_set


def linear_closed_loop_heater_only(model: LinearModel, n: int, rng: np.random.Generator, Kp: float = 0.3,
                                   hold: int = 100) -> pd.DataFrame:
    """:func:`linear_closed_loop` for a unit without cooling valve: ``u_cool`` is 0 in every row.

    The same references and noise draws; the law is u_heat = clip(Kp (r - y), 0, 1). Only a heat-loss term of
    the model (``ell``, ``T_loss``) or the noise lowers the temperature, so give the model one for data that
    follow the references down as well as up.
    """
    L = np.linalg.cholesky(model.Q)
    x = np.array([40.0, 40.0])
    rows = []
    for k in range(n):
        if k % hold == 0:
            r = rng.uniform(30.0, 70.0)
        y = x[1] + np.sqrt(model.R) * rng.standard_normal()
        u = np.array([min(max(Kp * (r - y), 0.0), 1.0), 0.0])
        rows.append((model.dt * k, y, u[0], u[1]))
        x = model.step(x, u) + L @ rng.standard_normal(2)
    return pd.DataFrame(rows, columns=["t", "T_feed", "u_heat", "u_cool"])
