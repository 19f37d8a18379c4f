"""Speed of the eq. (4) maximum-likelihood fit (tcu_lib.linear.fit_mle) on about 2000 samples at 6 s.

Data: eq. (4) itself with known parameters, in closed loop under a saturated proportional law on the noisy
output (as in tests/test_linear.py), seed 0, 2000 samples (3.3 h at 6 s).

Rows, all measured in this process:

* ``filterpy pass``: one likelihood evaluation by looping filterpy's KalmanFilter over the record. It is the
  unit of the "x filterpy passes" column, so the figures can be compared across machines.
* ``log_likelihood``: one evaluation through the CasADi recursion the fit uses.
* ``fit_mle (cold)``: the first fit in the process (builds the CasADi graph for this record length).
* ``fit_mle (warm)``: median of 5 further fits.
* ``baseline: scipy L-BFGS-B + finite differences``: what one writes without derivatives: the same
  likelihood (numpy Kalman loop, same start, same parametrisation) minimised by scipy with 2-point finite
  difference gradients. Its optimum is compared with ours.

Run: ``.venv/bin/python benchmarks/bench_linear.py [--quick]`` (``--quick`` skips the baseline and records
nothing). Prints the tables and records them (:mod:`tcu_lib.perf`, ``benchmarks/results/``).
Target: a fit on ~2000 samples takes at most 2 s on 2 cores.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
import pandas as pd
from filterpy.kalman import KalmanFilter
from scipy.optimize import minimize

from tcu_lib import paths, perf
from tcu_lib.control.starts import available_cpus
from tcu_lib.models.linear import LinearModel, fit_mle
from tcu_lib.models.linear.fit import _initial_guess
from tcu_lib.models.linear.likelihood import _validate

sys.path.insert(0, str(paths.ROOT / "tests"))  # the synthetic systems the tests check
from synthetic import linear_closed_loop as closed_loop  # noqa: E402

TRUTH = LinearModel(a=0.4, b_h=0.8, b_c=-2.0, Q=np.diag([0.01, 0.004]), R=0.01)
N = 2000


def filterpy_loglik(model: LinearModel, df: pd.DataFrame) -> float:
    """log L by filterpy's KalmanFilter (update with y_k, then predict with u_k; burn-in not counted)."""
    y, u = df["T_feed"].to_numpy(), df[["u_heat", "u_cool"]].to_numpy()
    kf = model.kalman_filter(y[0])
    ll = 0.0
    for k in range(len(y)):
        kf.update(y[k])
        if k >= model.burn_in:
            ll += kf.log_likelihood
        KalmanFilter.predict(kf, u=u[k].reshape(2, 1))
    return ll


def numpy_nll(theta: np.ndarray, y: np.ndarray, u: np.ndarray, burn_in: int = 10) -> float:
    """1/2 sum (e^2/S + log S) of the same filter, in plain numpy, theta as in fit_mle."""
    a = 1.0 / (1.0 + math.exp(-theta[0]))
    b_h, b_c = math.exp(theta[1]), -math.exp(theta[2])
    q1, q2, R = np.exp(theta[3:6])
    A = np.array([[1.0, 0.0], [a, 1.0 - a]])
    B = np.array([[b_h, b_c], [0.0, 0.0]])
    Q = np.diag([q1, q2])
    x, P = np.array([y[0], y[0]]), 100.0 * np.eye(2)
    nll = 0.0
    for k in range(len(y)):
        e = y[k] - x[1]
        S = P[1, 1] + R
        K = P[:, 1] / S
        x = x + K * e
        I_KH = np.eye(2) - np.outer(K, [0.0, 1.0])
        P = I_KH @ P @ I_KH.T + np.outer(K, K) * R
        if k >= burn_in:
            nll += 0.5 * (e * e / S + math.log(S))
        x = A @ x + B @ u[k]
        P = A @ P @ A.T + Q
    return nll


def timed(fn, repeat: int = 1) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the slow finite-difference baseline")
    args = perf.add_arguments(parser).parse_args()
    rep = perf.Report("linear", "Linear model: the maximum-likelihood fit of eq. (4) (tcu_lib.models.linear)",
                      args, record=not args.quick)

    df = closed_loop(TRUTH, N, np.random.default_rng(0))
    cores = available_cpus()
    rep.note(f"eq. (4) closed-loop record: {N} samples at {TRUTH.dt:g} s; {cores} cores available")

    t_fp, ll_fp = timed(lambda: filterpy_loglik(TRUTH, df), repeat=3)
    t_ll, ll_cas = timed(lambda: TRUTH.log_likelihood(df), repeat=3)
    t_cold, model = timed(lambda: fit_mle(df))
    t_warm, model = timed(lambda: fit_mle(df), repeat=5)
    rows = [("filterpy pass (log L at the truth)", t_fp, None, ""),
            ("log_likelihood (CasADi recursion)", t_ll, None, ""),
            ("fit_mle (cold, first in process)", t_cold, model.fit_info["iterations"], ""),
            ("fit_mle (warm, median of 5)", t_warm, model.fit_info["iterations"], "")]
    rep.note(f"log L at the truth: filterpy {ll_fp:.10f}, CasADi {ll_cas:.10f} "
             f"(difference {ll_cas - ll_fp:.1e})")

    if not args.quick:
        (y, u), = _validate(df, TRUTH.dt, 10, for_fit=True)
        p0 = _initial_guess([(y, u)])
        theta0 = np.array([math.log(p0[0] / (1 - p0[0])), math.log(p0[1]), math.log(-p0[2]), *np.log(p0[3:])])
        t_bl, res = timed(lambda: minimize(numpy_nll, theta0, args=(y, u), method="L-BFGS-B",
                                           options={"maxiter": 500}))
        p = res.x
        base = LinearModel(a=1 / (1 + math.exp(-p[0])), b_h=math.exp(p[1]), b_c=-math.exp(p[2]),
                           Q=np.diag(np.exp(p[3:5])), R=math.exp(p[5]))
        d_ll = model.log_likelihood(df) - base.log_likelihood(df)
        rows.append(("baseline: scipy L-BFGS-B + finite diff.", t_bl, int(res.nit),
                     f"{res.nfev} f-evals; log L {d_ll:.1e} below ours; {res.message}"))

    rep.table("Routes to the fit (one process)", ["route", "time [s]", "x filterpy passes", "iter", "note"],
              [(name, t, t / t_fp, it, note) for name, t, it, note in rows], ["", ".3f", ".2f", "d", ""])
    if not args.quick:
        rep.ratio("baseline against fit_mle (warm)", t_bl / t_warm,
                  "scipy L-BFGS-B with finite differences / fit_mle warm, wall time, same record", ".1f")
    rep.check(f"fit on ~2000 samples <= 2 s (warm {t_warm:.2f} s, cold {t_cold:.2f} s)", t_warm <= 2.0)

    info = model.fit_info
    rep.table(f"Recovered against true ({info['n_samples']} counted samples, status {info['status']}, "
              f"{info['iterations']} IPOPT iterations, -log L = {info['neg_log_likelihood']:.3f})",
              ["param", "true", "estimate", "SE", "(est-true)/SE"],
              [(name, true, est, info["std_errors"][name], (est - true) / info["std_errors"][name])
               for name, true, est in zip(info["param_names"], TRUTH.params, model.params, strict=True)],
              ["", ".5f", ".5f", ".5f", ".2f"])
    rep.finish()

if __name__ == "__main__":
    main()
