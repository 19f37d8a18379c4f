r"""Maximum-likelihood identification of eq. (4) and its noise model (paper Section III-B).

:func:`fit_mle` maximises the Gaussian likelihood of :mod:`~tcu_lib.models.linear.likelihood` over
:math:`(a, b_h, b_c, q_1, q_2, R)` with IPOPT and exact first and second derivatives (CasADi AD through the
``mapaccum`` of the filter step); standard errors come from the exact Hessian in the natural parameters.
``docs/linear_mle.md`` relates this to the cited algorithm (Simpson et al. 2023).

Beyond the paper (``docs/linear_loss.md``): an input that is zero in all data is *absent* (``u_cool``:
``b_c`` fixed at 0, reported, not estimated); ``fit_mle(..., loss=True)`` adds the heat-loss term
:math:`-\ell (x^1 - T_{loss})` (``T_loss`` estimated, or fixed to a given ambient temperature), and
:func:`likelihood_ratio_test` / :func:`compare_loss_term` compare the two structures (LR statistic, its
p-value, AICs).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ...settings import MODEL_PERIOD_S
from .likelihood import LikelihoodRatioTest, _nll_expr, _records, _validate, likelihood_ratio_test
from .model import BURN_IN, LOSS_NAMES, P0_SCALE, PARAM_NAMES, LinearModel, _real, _spd

#: A fitted variance below this [K^2] (a standard deviation under 3e-5 K, far below any sensor resolution)
#: is "on the edge": the likelihood wants it at zero.
VARIANCE_EDGE = 1e-9
#: ``a`` closer than this to 0 or 1 is on the edge of (0, 1).
A_EDGE = 1e-6
#: Fewest counted samples (after burn-in, all experiments together) fit_mle accepts: ~8 per parameter.
MIN_SAMPLES = 50
#: ``ell`` below ELL_EDGE * a is on the edge ell = 0 of its bounds: the data show no heat loss.
ELL_EDGE = 1e-5


class FitError(RuntimeError):
    """The maximum-likelihood fit failed: the optimiser did not converge, or the optimum is degenerate."""


@dataclass(frozen=True)
class _Structure:
    """What :func:`fit_mle` estimates: the cooler (else b_c = 0), the loss term, T_loss (unless fixed)."""

    cooler: bool = True
    loss: bool = False
    T_fixed: float | None = None

    @property
    def default(self) -> bool:
        """The paper's six parameters (the code path of the paper's fit, unchanged)."""
        return self.cooler and not self.loss

    @property
    def phi_names(self) -> list[str]:
        """Free natural coordinates: the estimated parameters, with d = ell T_loss in place of T_loss."""
        names = ["a", "b_h"] + (["b_c"] if self.cooler else []) + ["q1", "q2", "R"]
        return names + (["ell"] + (["d"] if self.T_fixed is None else []) if self.loss else [])


def _check_informative(out: list[tuple[np.ndarray, np.ndarray]], burn_in: int) -> bool:
    """Refuse data from which eq. (4) cannot be identified (too short, unexcited or constant).

    Returns whether the cooler is present: False when ``u_cool`` is exactly zero in all data (absent input).
    """
    n_counted = sum(len(y) - burn_in for y, _ in out)
    if n_counted < MIN_SAMPLES:
        raise ValueError(f"experiments 0..{len(out) - 1}: too few samples, {n_counted} after the burn-in "
                         f"of {burn_in} per experiment; need at least {MIN_SAMPLES}")
    label = "experiment 0" if len(out) == 1 else f"experiments 0..{len(out) - 1}"
    y_all = np.concatenate([y for y, _ in out])
    U = np.vstack([u for _, u in out])
    cooler = not np.all(U[:, 1] == 0.0)
    for j, (c, par) in enumerate((("u_heat", "b_h"), ("u_cool", "b_c"))):
        if np.ptp(U[:, j]) < 1e-9 and (j == 0 or cooler):
            raise ValueError(f"{label}, column {c!r}: constant input ({U[0, j]:g}) in all data, so {par} "
                             "is not identifiable; the data must excite heating (and cooling, unless "
                             "u_cool is zero throughout: then the cooler is absent)")
    if cooler and np.linalg.matrix_rank(U, tol=1e-9 * len(U)) < 2:
        raise ValueError(f"{label}, columns 'u_heat' and 'u_cool': proportional inputs, so b_h and b_c "
                         "cannot be told apart")
    if np.ptp(y_all) < 1e-9:
        raise ValueError(f"{label}, column 'T_feed': constant output ({y_all[0]:g}); nothing to fit")
    return bool(cooler)


def _natural(theta):
    """Map unconstrained theta to [a, b_h, b_c, q1, q2, R]: a = logistic, b_h = e^., b_c = -e^., vars = e^."""
    return ca.vertcat(1 / (1 + ca.exp(-theta[0])), ca.exp(theta[1]), -ca.exp(theta[2]), ca.exp(theta[3:6]))


def _phi_of_theta(theta, st: _Structure):
    """theta -> free natural coordinates (:attr:`_Structure.phi_names`); ell = a theta_7, d = theta_8."""
    a = 1 / (1 + ca.exp(-theta[0]))
    i = 3 if st.cooler else 2
    out = [a, ca.exp(theta[1])] + ([-ca.exp(theta[2])] if st.cooler else []) + [ca.exp(theta[i:i + 3])]
    if st.loss:
        out.append(a * theta[i + 3])
        if st.T_fixed is None:
            out.append(theta[i + 4])
    return ca.vertcat(*out)


def _filter_of_phi(phi, st: _Structure):
    """Free natural coordinates -> the filter's parameters [a, b_h, b_c, q1, q2, R (, ell, d)]."""
    i = 3 if st.cooler else 2
    out = [phi[0], phi[1], phi[2] if st.cooler else 0, phi[i:i + 3]]
    if st.loss:
        ell = phi[i + 3]
        out += [ell, phi[i + 4] if st.T_fixed is None else ell * st.T_fixed]
    return ca.vertcat(*out)


def _theta_bounds(st: _Structure) -> tuple[list[float], list[float]]:
    """Box bounds on theta (see fit_mle); ell in [0, (1 - 6e-6) a], d in [-1e3, 1e3] K per step."""
    lb = [-12.0, math.log(1e-6)] + ([math.log(1e-6)] if st.cooler else []) + [math.log(1e-14)] * 3
    ub = [12.0, math.log(1e3)] + ([math.log(1e3)] if st.cooler else []) + [math.log(1e4)] * 3
    if st.loss:
        lb, ub = lb + [0.0], ub + [1.0 - 6e-6]
        if st.T_fixed is None:
            lb, ub = lb + [-1e3], ub + [1e3]
    return lb, ub


def _theta_of_phi(phi: np.ndarray, st: _Structure) -> np.ndarray:
    """Inverse of :func:`_phi_of_theta` (for the starting point)."""
    i = 3 if st.cooler else 2
    th = [math.log(phi[0] / (1 - phi[0])), math.log(phi[1])] + ([math.log(-phi[2])] if st.cooler else [])
    th += list(np.log(phi[i:i + 3]))
    if st.loss:
        th.append(phi[i + 3] / phi[0])
        if st.T_fixed is None:
            th.append(float(phi[i + 4]))
    return np.array(th)


def _start(data: list[tuple[np.ndarray, np.ndarray]], st: _Structure,
           initial: LinearModel | None) -> np.ndarray:
    """Starting point in the free natural coordinates: ``initial``'s values, else the least-squares guess;
    the loss term from ``initial`` if it has one, else ell = 1 % of a (fixed T_loss: from the mean input) and
    d such that the mean drift of x1 vanishes at the mean temperature."""
    p0 = _initial_guess(data) if initial is None else initial.params[:6]
    phi = [p0[0], p0[1]] + ([min(p0[2], -1e-6)] if st.cooler else []) + list(p0[3:6])
    if st.loss:
        y_bar = float(np.mean(np.concatenate([y for y, _ in data])))
        b = np.array([p0[1], p0[2] if st.cooler else 0.0])
        drive = float(np.mean(np.vstack([u for _, u in data]) @ b))  # mean of b_h u_heat + b_c u_cool
        if initial is not None and initial.has_loss and initial.ell > 0.0:
            ell = initial.ell
        elif st.T_fixed is not None and (y_bar - st.T_fixed) * drive > 0.0:
            ell = drive / (y_bar - st.T_fixed)  # mean balance: mean drive = ell (mean y - T_loss)
        else:
            ell = 0.01 * p0[0]
        ell = float(np.clip(ell, 1e-4 * p0[0], 0.5 * p0[0]))
        phi.append(ell)
        if st.T_fixed is None:
            T0 = y_bar - drive / ell  # the mean balance, unless initial has a loss temperature
            if initial is not None and initial.T_loss is not None:
                T0 = initial.T_loss
            phi.append(ell * T0)
    return np.array(phi, dtype=float)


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
            initial: LinearModel | None = None, ipopt_options: dict | None = None, loss: bool = False,
            T_loss: float | None = None) -> LinearModel:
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

    Options beyond the paper (``docs/linear_loss.md``):

    * **Absent cooler.** If ``u_cool`` is exactly 0 in all data, ``b_c`` is fixed at 0 (not estimated, no
      standard error), with the warning and ``fit_info["warnings"]`` entry "u_cool not excited: b_c fixed
      at 0" and ``fit_info["fixed_parameters"] = {"b_c": 0.0}``. ``u_heat`` must always be excited.
    * **Heat loss** (``loss=True``): the first row of eq. (4) gains :math:`-\ell (x^1_k - T_{loss})`,

      .. math::  x^1_{k+1} = x^1_k + b_h u^{heat}_k + b_c u^{cool}_k - \ell (x^1_k - T_{loss}) + n_1,

      estimated by the same likelihood in the coordinates :math:`\ell = a \vartheta_7`,
      :math:`\vartheta_7 \in [0, 1 - 6 \cdot 10^{-6}]` (:math:`0 \le \ell < a` labels the two poles; the
      bound :math:`\ell = 0` is the paper's model, kept exactly with ``bound_relax_factor`` 0) and
      :math:`\vartheta_8 = d = \ell T_{loss}` [K per step], which stay identifiable as :math:`\ell \to 0`;
      :math:`T_{loss} = d/\ell` with its standard error by the delta method. With ``T_loss`` given only
      :math:`\ell` is estimated. ``docs/linear_loss.md`` discusses identifiability.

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
    loss : bool
        Estimate the heat-loss term (default False: the paper's model).
    T_loss : float, optional
        With ``loss=True``: fix the loss temperature to this value [degC] (e.g. the measured ambient) and
        estimate only ``ell``; default: estimate ``T_loss`` too.

    Returns
    -------
    LinearModel
        With ``fit_info``: ``status``, ``success``, ``iterations``, ``n_samples`` (counted), ``n_rows``,
        ``n_experiments``, ``neg_log_likelihood`` (with the 2 pi constant), ``std_errors`` (dict),
        ``covariance`` (6x6, order ``param_names``; 8x8 with the loss term), ``param_names``, ``burn_in``,
        ``optimizer``, ``on_edge``, ``warnings``; beyond the paper's structure also ``fixed_parameters``
        (name -> value) and, with the loss term, ``structure``.

    Raises
    ------
    ValueError
        Bad input (names the experiment index and column, or the argument).
    FitError
        IPOPT did not report success, or the Hessian at the optimum is not positive definite.
    """
    dt = _real(dt, "dt", "fit_mle: ")
    if not isinstance(loss, bool):
        raise ValueError(f"fit_mle: loss must be True or False, got {loss!r}")
    if T_loss is not None:
        if not loss:
            raise ValueError(f"fit_mle: T_loss = {T_loss!r} given without loss=True (a fixed loss "
                             "temperature belongs to the heat-loss term)")
        T_loss = _real(T_loss, "T_loss", "fit_mle: ")
    data = _validate(experiments, dt, burn_in, for_fit=True)
    st = _Structure(cooler=_check_informative(data, burn_in), loss=loss, T_fixed=T_loss)
    P0 = P0_SCALE * np.eye(2) if P0 is None else _spd(P0, "P0", "fit_mle: ")
    recs = _records(data, burn_in, None)
    n_counted = sum(rec.n - burn_in for rec in recs)

    if st.default:
        p0 = _initial_guess(data) if initial is None else initial.params[:6]
        p0[2] = min(p0[2], -1e-6)  # an initial model without cooler, on data with cooling
        # inverse of _natural
        theta0 = np.array([math.log(p0[0] / (1 - p0[0])), math.log(p0[1]), math.log(-p0[2]),
                           *np.log(p0[3:])])
        theta = ca.MX.sym("theta", 6)
        nlp: dict[str, Any] = {"x": theta, "f": _nll_expr(recs, _natural(theta), P0)}
        # bounds on theta keep the filter away from round-off trouble: a in [6e-6, 1 - 6e-6], |b| in
        # [1e-6, 1e3] K per step, variances in [1e-14, 1e4] K^2; an optimum on a bound is reported as a
        # warning below.
        lbx = [-12.0, math.log(1e-6), math.log(1e-6)] + [math.log(1e-14)] * 3
        ubx = [12.0, math.log(1e3), math.log(1e3)] + [math.log(1e4)] * 3
    else:
        theta0 = _theta_of_phi(_start(data, st, initial), st)
        theta = ca.MX.sym("theta", len(theta0))
        nlp = {"x": theta, "f": _nll_expr(recs, _filter_of_phi(_phi_of_theta(theta, st), st), P0, st.loss)}
        lbx, ubx = _theta_bounds(st)
        theta0 = np.clip(theta0, lbx, ubx)
    opts: dict[str, Any] = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                            "ipopt.max_iter": 200, "ipopt.tol": 1e-9}
    if st.loss:
        opts["ipopt.bound_relax_factor"] = 0.0  # ell = a s with s >= 0 exactly (the bound is ell = 0)
    opts.update({f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()})
    solver = ca.nlpsol("mle_eq4", "ipopt", nlp, opts)
    sol = solver(x0=theta0, lbx=lbx, ubx=ubx)
    stats = solver.stats()
    status = stats["return_status"]
    if status == "Solved_To_Acceptable_Level" and not st.default:
        # the extended structures (loss term, absent input) on short or poorly exciting records: IPOPT met its
        # acceptable tolerances (1e-6 relative, 15 iterations in a row) but not tol = 1e-9; the optimum is
        # usable, the standard errors below are as good as the Hessian there
        warnings.warn(f"fit_mle: IPOPT stopped at its acceptable level after {stats['iter_count']} "
                      "iterations (tolerance 1e-6 instead of 1e-9)", stacklevel=2)
    elif status != "Solve_Succeeded":
        raise FitError(f"fit_mle: IPOPT did not converge (status {status!r} after {stats['iter_count']} "
                       "iterations); try another initial guess or more informative data")
    theta_hat = np.array(sol["x"]).ravel()
    names = st.phi_names
    k = len(names)
    # p_hat: the free natural coordinates (the paper's six parameters for the default structure)
    if st.default:
        p_hat = np.array(_natural(ca.DM(theta_hat))).ravel()
    else:
        p_hat = np.array(_phi_of_theta(ca.DM(theta_hat), st)).ravel()

    # Standard errors: inverse of the exact Hessian of -log L in the natural parameters at the optimum.
    p = ca.MX.sym("p", k)
    f_nat = _nll_expr(recs, p, P0) if st.default else _nll_expr(recs, _filter_of_phi(p, st), P0, st.loss)
    grad_hess = ca.Function("grad_hess", [p], [ca.gradient(f_nat, p), ca.hessian(f_nat, p)[0]])
    g, Hm = (np.array(v) for v in grad_hess(p_hat))
    g = g.ravel()
    Hm = 0.5 * (Hm + Hm.T)

    # A misspecified model can drive a variance to zero (e.g. all noise into the random walk q1, none into
    # q2 or R): the optimum then sits on the edge of the admissible set, where the gradient does not vanish
    # and the Hessian in that direction is not a curvature of the likelihood's peak. Such parameters
    # (variances below VARIANCE_EDGE, a within A_EDGE of 0 or 1, ell below ELL_EDGE a: no loss in the data)
    # are reported, held at their value, and left out of the Hessian; the standard errors of the others come
    # from the Hessian of the free block.
    edge = np.zeros(k, dtype=bool)
    edge[0] = p_hat[0] < A_EDGE or p_hat[0] > 1.0 - A_EDGE
    iv = names.index("q1")
    edge[iv:iv + 3] = p_hat[iv:iv + 3] < VARIANCE_EDGE
    if st.loss:
        il = names.index("ell")
        edge[il] = p_hat[il] < ELL_EDGE * p_hat[0] or p_hat[il] > (1.0 - A_EDGE) * p_hat[0]
    free = ~edge
    H_free = Hm[np.ix_(free, free)]
    eig = np.linalg.eigvalsh(H_free)
    if eig[0] <= 0:
        raise FitError(f"fit_mle: the Hessian of -log L at the optimum is not positive definite (smallest "
                       f"eigenvalue {eig[0]:.3g}): the parameters are not identifiable from these data")
    cov = np.full((k, k), np.nan)
    cov[np.ix_(free, free)] = np.linalg.inv(H_free)
    se = np.sqrt(np.diag(cov))

    notes = [] if st.cooler else ["u_cool not excited: b_c fixed at 0 (u_cool is zero in all data: a unit "
                                  "without cooling valve; the MPC keeps it at 0)"]
    notes += [f"{n} = {v:.3g} is on the edge of the admissible set (the likelihood prefers it at its limit): "
              "it is held there and has no standard error"
              for n, v, e in zip(names, p_hat, edge, strict=True) if e]
    # At an interior optimum the gradient in the natural parameters vanishes. IPOPT sees the gradient in
    # theta, g_theta = g * dp/dtheta, and dp/dtheta -> 0 at an edge, so a parameter the data push towards an
    # edge can end with g != 0 without being caught above. Flag a free parameter whose first-order change of
    # -log L over one standard error, |g_i| SE_i, exceeds 1e-3 (interior optima give ~1e-12 here).
    notes += [f"{n} = {v:.4g} is close to the edge of the admissible set (|d(-log L)/d{n}| * SE = "
              f"{abs(gi) * e:.2g}); its standard error is not meaningful"
              for n, v, gi, e, f in zip(names, p_hat, g, se, free, strict=True)
              if f and abs(gi) * e > 1e-3]
    if st.loss and st.T_fixed is None and edge[names.index("ell")]:
        notes.append("T_loss = d/ell is not identified with ell on the edge: these data show no heat loss "
                     "(compare_loss_term tests the structure); it has no standard error")
    for note in notes:
        warnings.warn(f"fit_mle: {note}", stacklevel=2)

    if st.default:
        param_names, est, cov_rep, se_rep = list(PARAM_NAMES), p_hat, cov, se
    else:
        param_names, est, cov_rep = _reported(p_hat, cov, edge, st)
        se_rep = np.sqrt(np.diag(cov_rep))
    nll = float(np.array(sol["f"]).item()) + 0.5 * n_counted * math.log(2.0 * math.pi)
    fit_info = {"status": status, "success": bool(stats["success"]), "iterations": int(stats["iter_count"]),
                "optimizer": "IPOPT (CasADi, exact Hessian)", "n_samples": int(n_counted),
                "n_rows": int(sum(rec.n for rec in recs)), "n_experiments": len(recs),
                "burn_in": int(burn_in),
                "neg_log_likelihood": nll, "param_names": param_names,
                "std_errors": {n: (float(v) if np.isfinite(v) else None)
                               for n, v in zip(param_names, se_rep, strict=True)},
                "covariance": [[float(c) if np.isfinite(c) else None for c in row] for row in cov_rep],
                "on_edge": [n for n, e in zip(names, edge, strict=True) if e], "warnings": notes}
    if not st.default:
        fixed = ({} if st.cooler else {"b_c": 0.0}) | ({} if st.T_fixed is None else {"T_loss": st.T_fixed})
        fit_info["fixed_parameters"] = fixed
        if st.loss:
            fit_info["structure"] = {"loss": "-ell (x1 - T_loss) in the first row of eq. (4)",
                                     "T_loss": "estimated" if st.T_fixed is None else "fixed"}
    return LinearModel(a=est[0], b_h=est[1], b_c=est[2], Q=np.diag(est[3:5]), R=est[5], dt=dt,
                       P0=P0, burn_in=burn_in, fit_info=fit_info,
                       ell=est[6] if st.loss else 0.0, T_loss=est[7] if st.loss else None)


def _reported(phi: np.ndarray, cov_phi: np.ndarray, edge: np.ndarray,
              st: _Structure) -> tuple[list[str], np.ndarray, np.ndarray]:
    r"""Estimates and covariance in the reported parameters (:attr:`LinearModel.param_names`) from those in
    the free natural coordinates: fixed parameters (b_c of an absent cooler, a given T_loss) have no
    covariance (NaN); :math:`T_{loss} = d / \ell` by the delta method, gradient :math:`(-T_{loss}/\ell,
    1/\ell)` in :math:`(\ell, d)`; NaN where it depends on a coordinate held on an edge."""
    names_phi = st.phi_names
    names = list(PARAM_NAMES + (LOSS_NAMES if st.loss else ()))
    f = dict(zip(names_phi, phi, strict=True))
    est = {"b_c": 0.0, **f}
    J = np.zeros((len(names), len(names_phi)))
    for i, n in enumerate(names):
        if n in names_phi:
            J[i, names_phi.index(n)] = 1.0
    if st.loss:
        ell = f["ell"]
        if st.T_fixed is None:
            est["T_loss"] = f["d"] / ell
            J[names.index("T_loss"), names_phi.index("ell")] = -est["T_loss"] / ell
            J[names.index("T_loss"), names_phi.index("d")] = 1.0 / ell
        else:
            est["T_loss"] = st.T_fixed
    ok = ~edge
    cov = J[:, ok] @ cov_phi[np.ix_(ok, ok)] @ J[:, ok].T
    # no covariance for a fixed parameter (a zero row of J) or one that depends on an edge coordinate
    none = ~np.any(J != 0.0, axis=1) | np.any(J[:, edge] != 0.0, axis=1)
    cov[none, :] = np.nan
    cov[:, none] = np.nan
    return names, np.array([est[n] for n in names], dtype=float), cov


# --------------------------------------------------------------------------------------------------------
# Which structure: the likelihood-ratio test and the AIC
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LossComparison:
    """Result of :func:`compare_loss_term`: both fits and the test between them."""

    restricted: LinearModel  #: the paper's eq. (4) (no loss term)
    full: LinearModel  #: eq. (4) with the heat loss
    test: LikelihoodRatioTest

    @property
    def aic_prefers_loss(self) -> bool:
        """True if the AIC of the loss model is lower."""
        return self.test.aic_full < self.test.aic_restricted


def compare_loss_term(experiments: Any, *, T_loss: float | None = None,
                      **fit_options: Any) -> LossComparison:
    r"""Fit eq. (4) with and without the heat-loss term and test the term (:func:`likelihood_ratio_test`).

    The paper's model is fitted first; the loss model starts from it (so that its maximum is at least the
    restricted one: the restricted model is the limit :math:`\ell \to 0`). Without a loss in the data,
    :math:`\ell` usually ends on its edge (about half of the time): the fit's notes on that are expected and
    kept in ``full.fit_info["warnings"]``, not re-emitted; other warnings pass through.

    Parameters
    ----------
    experiments : DataFrame or list of DataFrame
        The identification data.
    T_loss : float, optional
        Fix the loss temperature [degC] (then the loss model adds one parameter, ``ell``; else two).
    **fit_options
        Passed to both :func:`fit_mle` calls (``burn_in``, ``P0``, ``dt``, ``ipopt_options``).

    Returns
    -------
    LossComparison
        ``restricted``, ``full``, ``test`` (statistic, df, p_value, p_value_chi2, aic_restricted, aic_full).
    """
    for key in ("loss", "initial"):
        if key in fit_options:
            raise ValueError(f"compare_loss_term: {key!r} is set by compare_loss_term itself")
    restricted = fit_mle(experiments, **fit_options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        full = fit_mle(experiments, loss=True, T_loss=T_loss, initial=restricted, **fit_options)
    for w in caught:
        text = str(w.message)
        if not (text.startswith("fit_mle: ell") or text.startswith("fit_mle: T_loss")
                or text.startswith("fit_mle: u_cool not excited")):
            warnings.warn(text, w.category, stacklevel=2)
    return LossComparison(restricted, full, likelihood_ratio_test(restricted, full, experiments))
