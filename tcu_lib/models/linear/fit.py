r"""Maximum-likelihood identification of eq. (4) and its noise model (paper Section III-B).

:func:`fit_mle` maximises the Gaussian likelihood of :mod:`~tcu_lib.models.linear.likelihood` over
:math:`(a, b_h, b_c, q_1, q_2, R)` with IPOPT and exact first and second derivatives (CasADi AD through the
``mapaccum`` of the filter step); standard errors come from the exact Hessian in the natural parameters.
``docs/linear_mle.md`` relates this to the cited algorithm (Simpson et al. 2023).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import casadi as ca
import numpy as np

from ...settings import MODEL_PERIOD_S
from .likelihood import _nll_expr, _records, _validate
from .model import BURN_IN, P0_SCALE, PARAM_NAMES, LinearModel, _real, _spd

#: A fitted variance below this [K^2] (a standard deviation under 3e-5 K, far below any sensor resolution)
#: is "on the edge": the likelihood wants it at zero.
VARIANCE_EDGE = 1e-9
#: ``a`` closer than this to 0 or 1 is on the edge of (0, 1).
A_EDGE = 1e-6
#: Fewest counted samples (after burn-in, all experiments together) fit_mle accepts: ~8 per parameter.
MIN_SAMPLES = 50


class FitError(RuntimeError):
    """The maximum-likelihood fit failed: the optimiser did not converge, or the optimum is degenerate."""


def _check_informative(out: list[tuple[np.ndarray, np.ndarray]], burn_in: int) -> None:
    """Refuse data from which eq. (4) cannot be identified (too short, unexcited or constant)."""
    n_counted = sum(len(y) - burn_in for y, _ in out)
    if n_counted < MIN_SAMPLES:
        raise ValueError(f"experiments 0..{len(out) - 1}: too few samples, {n_counted} after the burn-in "
                         f"of {burn_in} per experiment; need at least {MIN_SAMPLES}")
    label = "experiment 0" if len(out) == 1 else f"experiments 0..{len(out) - 1}"
    y_all = np.concatenate([y for y, _ in out])
    U = np.vstack([u for _, u in out])
    for j, (c, par) in enumerate((("u_heat", "b_h"), ("u_cool", "b_c"))):
        if np.ptp(U[:, j]) < 1e-9:
            raise ValueError(f"{label}, column {c!r}: constant input ({U[0, j]:g}) in all data, so {par} "
                             "is not identifiable; the data must excite both heating and cooling")
    if np.linalg.matrix_rank(U, tol=1e-9 * len(U)) < 2:
        raise ValueError(f"{label}, columns 'u_heat' and 'u_cool': proportional inputs, so b_h and b_c "
                         "cannot be told apart")
    if np.ptp(y_all) < 1e-9:
        raise ValueError(f"{label}, column 'T_feed': constant output ({y_all[0]:g}); nothing to fit")


def _natural(theta):
    """Map unconstrained theta to [a, b_h, b_c, q1, q2, R]: a = logistic, b_h = e^., b_c = -e^., vars = e^."""
    return ca.vertcat(1 / (1 + ca.exp(-theta[0])), ca.exp(theta[1]), -ca.exp(theta[2]), ca.exp(theta[3:6]))


def _initial_guess(data: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    r"""Rough start for the optimiser from a least-squares fit of the differenced model.

    With :math:`d_k = y_{k+1} - y_k`, eq. (4) without noise gives
    :math:`d_{k+1} = (1-a) d_k + a b_h u^{heat}_k + a b_c u^{cool}_k`. Noise biases this regression, so the
    values are only clipped into the admissible set and handed to IPOPT.
    """
    rows, rhs = [], []
    for y, u in data:
        d = np.diff(y)
        rows.append(np.column_stack([d[:-1], u[:-2]]))
        rhs.append(d[1:])
    X, z = np.vstack(rows), np.concatenate(rhs)
    coef, *_ = np.linalg.lstsq(X, z, rcond=None)
    a = float(np.clip(1.0 - coef[0], 0.05, 0.95))
    b_h = coef[1] / a if coef[1] > 0 else 1.0
    b_c = coef[2] / a if coef[2] < 0 else -1.0
    # split the residual variance evenly over the three noise terms (IPOPT sorts them out)
    var = max(float(np.var(z - X @ coef)) / 3.0, 1e-8)
    return np.array([a, b_h, b_c, var, var, var])


def fit_mle(experiments: Any, *, burn_in: int = BURN_IN, P0: Any = None, dt: float = MODEL_PERIOD_S,
            initial: LinearModel | None = None, ipopt_options: dict | None = None) -> LinearModel:
    r"""Maximum-likelihood estimate of eq. (4) and its noise model from one or more experiments.

    Minimises, over :math:`\theta = (a, b_h, b_c, q_1, q_2, R)`,

    .. math::

        -\log L(\theta) = \tfrac12 \sum_i \sum_{k \ge n_b} \Big(\frac{e_k^2}{S_k} + \log S_k\Big)
        + \text{const}

    (Kashyap 1970, as in Simpson et al. 2023), with the Kalman recursion of the module notes, using IPOPT
    with exact first and second derivatives (CasADi AD through the ``mapaccum`` of the filter step).
    Parametrisation: :math:`a = 1/(1+e^{-\vartheta_1})`, :math:`b_h = e^{\vartheta_2}`,
    :math:`b_c = -e^{\vartheta_3}`, :math:`q_1, q_2, R = e^{\vartheta_{4..6}}`, so every iterate is
    admissible.

    Parameters
    ----------
    experiments : DataFrame or list of DataFrame
        Resampled experiments (columns t, T_feed, u_heat, u_cool; rows ``dt`` apart).
    burn_in : int
        Rows per experiment filtered but not counted (default 10).
    P0 : array_like (2, 2), optional
        Initial covariance of the filter (default ``100 * I`` K^2).
    dt : float
        Sampling period of the data and the model [s].
    initial : LinearModel, optional
        Starting point; default a least-squares guess from the differenced model.
    ipopt_options : dict, optional
        Extra IPOPT options (e.g. ``{"tol": 1e-10}``).

    Returns
    -------
    LinearModel
        With ``fit_info``: ``status``, ``success``, ``iterations``, ``n_samples`` (counted), ``n_rows``,
        ``n_experiments``, ``neg_log_likelihood`` (with the 2 pi constant), ``std_errors`` (dict),
        ``covariance`` (6x6, order ``param_names``), ``param_names``, ``burn_in``, ``optimizer``,
        ``warnings``.

    Raises
    ------
    ValueError
        Bad input (names the experiment index and column).
    FitError
        IPOPT did not report success, or the Hessian at the optimum is not positive definite.
    """
    dt = _real(dt, "dt", "fit_mle: ")
    data = _validate(experiments, dt, burn_in, for_fit=True)
    _check_informative(data, burn_in)
    P0 = P0_SCALE * np.eye(2) if P0 is None else _spd(P0, "P0", "fit_mle: ")
    recs = _records(data, burn_in, None)
    n_counted = sum(rec.n - burn_in for rec in recs)

    p0 = _initial_guess(data) if initial is None else initial.params
    # inverse of _natural
    theta0 = np.array([math.log(p0[0] / (1 - p0[0])), math.log(p0[1]), math.log(-p0[2]), *np.log(p0[3:])])
    theta = ca.MX.sym("theta", 6)
    nlp: dict[str, Any] = {"x": theta, "f": _nll_expr(recs, _natural(theta), P0)}
    # bounds on theta keep the filter away from round-off trouble: a in [6e-6, 1 - 6e-6], |b| in [1e-6, 1e3]
    # K per step, variances in [1e-14, 1e4] K^2; an optimum on a bound is reported as a warning below.
    lbx = [-12.0, math.log(1e-6), math.log(1e-6)] + [math.log(1e-14)] * 3
    ubx = [12.0, math.log(1e3), math.log(1e3)] + [math.log(1e4)] * 3
    opts: dict[str, Any] = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                            "ipopt.max_iter": 200, "ipopt.tol": 1e-9}
    opts.update({f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()})
    solver = ca.nlpsol("mle_eq4", "ipopt", nlp, opts)
    sol = solver(x0=theta0, lbx=lbx, ubx=ubx)
    stats = solver.stats()
    status = stats["return_status"]
    if status != "Solve_Succeeded":
        raise FitError(f"fit_mle: IPOPT did not converge (status {status!r} after {stats['iter_count']} "
                       "iterations); try another initial guess or more informative data")
    theta_hat = np.array(sol["x"]).ravel()
    p_hat = np.array(_natural(ca.DM(theta_hat))).ravel()

    # Standard errors: inverse of the exact Hessian of -log L in the natural parameters at the optimum.
    p = ca.MX.sym("p", 6)
    f_nat = _nll_expr(recs, p, P0)
    grad_hess = ca.Function("grad_hess", [p], [ca.gradient(f_nat, p), ca.hessian(f_nat, p)[0]])
    g, Hm = (np.array(v) for v in grad_hess(p_hat))
    g = g.ravel()
    Hm = 0.5 * (Hm + Hm.T)

    # A misspecified model can drive a variance to zero (e.g. all noise into the random walk q1, none into
    # q2 or R): the optimum then sits on the edge of the admissible set, where the gradient does not vanish
    # and the Hessian in that direction is not a curvature of the likelihood's peak. Such parameters
    # (variances below VARIANCE_EDGE, a within A_EDGE of 0 or 1) are reported, held at their value, and
    # left out of the Hessian; the standard errors of the others come from the Hessian of the free block.
    edge = np.zeros(6, dtype=bool)
    edge[0] = p_hat[0] < A_EDGE or p_hat[0] > 1.0 - A_EDGE
    edge[3:] = p_hat[3:] < VARIANCE_EDGE
    free = ~edge
    H_free = Hm[np.ix_(free, free)]
    eig = np.linalg.eigvalsh(H_free)
    if eig[0] <= 0:
        raise FitError(f"fit_mle: the Hessian of -log L at the optimum is not positive definite (smallest "
                       f"eigenvalue {eig[0]:.3g}): the parameters are not identifiable from these data")
    cov = np.full((6, 6), np.nan)
    cov[np.ix_(free, free)] = np.linalg.inv(H_free)
    se = np.sqrt(np.diag(cov))

    notes = [f"{n} = {v:.3g} is on the edge of the admissible set (the likelihood prefers it at its limit): "
             "it is held there and has no standard error"
             for n, v, e in zip(PARAM_NAMES, p_hat, edge, strict=True) if e]
    # At an interior optimum the gradient in the natural parameters vanishes. IPOPT sees the gradient in
    # theta, g_theta = g * dp/dtheta, and dp/dtheta -> 0 at an edge, so a parameter the data push towards an
    # edge can end with g != 0 without being caught above. Flag a free parameter whose first-order change of
    # -log L over one standard error, |g_i| SE_i, exceeds 1e-3 (interior optima give ~1e-12 here).
    notes += [f"{n} = {v:.4g} is close to the edge of the admissible set (|d(-log L)/d{n}| * SE = "
              f"{abs(gi) * e:.2g}); its standard error is not meaningful"
              for n, v, gi, e, f in zip(PARAM_NAMES, p_hat, g, se, free, strict=True)
              if f and abs(gi) * e > 1e-3]
    for note in notes:
        warnings.warn(f"fit_mle: {note}", stacklevel=2)

    nll = float(np.array(sol["f"]).item()) + 0.5 * n_counted * math.log(2.0 * math.pi)
    fit_info = {"status": status, "success": bool(stats["success"]), "iterations": int(stats["iter_count"]),
                "optimizer": "IPOPT (CasADi, exact Hessian)", "n_samples": int(n_counted),
                "n_rows": int(sum(rec.n for rec in recs)), "n_experiments": len(recs),
                "burn_in": int(burn_in),
                "neg_log_likelihood": nll, "param_names": list(PARAM_NAMES),
                "std_errors": {n: (float(v) if np.isfinite(v) else None)
                               for n, v in zip(PARAM_NAMES, se, strict=True)},
                "covariance": [[float(c) if np.isfinite(c) else None for c in row] for row in cov],
                "on_edge": [n for n, e in zip(PARAM_NAMES, edge, strict=True) if e], "warnings": notes}
    return LinearModel(a=p_hat[0], b_h=p_hat[1], b_c=p_hat[2], Q=np.diag(p_hat[3:5]), R=p_hat[5], dt=dt,
                       P0=P0, burn_in=burn_in, fit_info=fit_info)
