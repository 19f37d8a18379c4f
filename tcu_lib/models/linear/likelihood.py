r"""The time-varying Kalman filter of the likelihood of eq. (4): one recursion for the fit and the checks.

Model (paper eq. 4), one step per resampled row, :math:`\tau_t = 6` s:

.. math::

    x_{k+1} = A x_k + B u_k + n_k, \qquad y_k = C x_k + n^y_k,

    A = \begin{bmatrix} 1 & 0 \\ a & 1-a \end{bmatrix}, \quad
    B = \begin{bmatrix} b_h & b_c \\ 0 & 0 \end{bmatrix}, \quad
    C = \begin{bmatrix} 0 & 1 \end{bmatrix},

with :math:`u_k = [u^{heat}_k, u^{cool}_k]'`, :math:`y_k = T^{feed}_k`, process noise
:math:`n_k = [n_1, n_2]' \sim \mathcal N(0, Q)` and measurement noise :math:`n^y_k \sim \mathcal N(0, R)`.
:math:`x^1` is an integrator (the heater/cooler side temperature), :math:`x^2` the feed temperature.

Identification follows the cited method (Kashyap 1970; Simpson et al. 2023; ``docs/linear_mle.md``):
:func:`fit_mle` maximises the Gaussian likelihood in innovations form

.. math::

    -\log L = \tfrac12 \sum_{k \ge n_b} \Big( \frac{e_k^2}{S_k} + \log S_k + \log 2\pi \Big),

where :math:`e_k` and :math:`S_k` come from the time-varying Kalman filter below and :math:`n_b` is the
burn-in. All reported log-likelihoods INCLUDE the :math:`\log 2\pi` constant (so they are true log
densities, comparable with ``scipy.stats.multivariate_normal``); the optimiser drops it.

Conventions (fixed; the tests check them):

* **Timing.** Row ``k`` of an experiment is :math:`(y_k, u_k)`: :math:`y_k` is measured at :math:`t_k`
  before :math:`u_k` acts (:mod:`tcu_lib.data.experiments`). The filter carries the *predicted* state
  :math:`\hat x_{k|k-1}, P_{k|k-1}`. At row k it first updates with :math:`y_k` (innovation
  :math:`e_k = y_k - C\hat x_{k|k-1}`, :math:`S_k = C P_{k|k-1} C' + R`, giving the filtered
  :math:`\hat x_{k|k}`), then predicts with :math:`u_k`. This is filterpy's ``kf.update(y_k)`` followed by
  ``kf.predict(u=u_k)``, and the MPC uses the filtered :math:`\hat x_{k|k}` (``kf.x`` after ``update``).
* **Initialisation.** For every experiment :math:`\hat x_{0|-1} = [y_0, y_0]'` (both temperatures at the
  first measurement) and :math:`P_{0|-1} = P_0 = p_0 I` with :math:`p_0 = 100\ \mathrm K^2` (10 K standard
  deviation: "don't know" for the integrating state :math:`x^1`, while staying far from round-off
  trouble). The first :math:`n_b` = ``burn_in`` = 10 samples (60 s) are filtered but left out of the sum, so
  the likelihood is, up to the diffuse start, the density of the later outputs given the first
  :math:`n_b` ones. :math:`x^1` is seen through :math:`x^2_{k+1} - (1-a)x^2_k = a x^1_k`, so two samples
  already pin it down; 10 leave a wide margin.
* **Covariance update.** Joseph form, exactly as filterpy's ``KalmanFilter.update``. The recursion of the
  likelihood and the filter returned by :meth:`LinearModel.kalman_filter` therefore give the same
  innovations to round-off (about 1e-14 K).
* **Noise model.** :math:`Q = \mathrm{diag}(q_1, q_2)` is estimated DIAGONAL. With one output the
  stochastic part of :math:`y` is determined by its spectrum,
  :math:`\Phi_y(z) = [a^2 q_1 + |z-1|^2 q_2 + |(z-1)(z-1+a)|^2 R] / |(z-1)(z-1+a)|^2`,
  whose numerator is a symmetric Laurent polynomial of degree 2: only 3 noise numbers are identifiable.
  Diagonal Q plus R are exactly 3 (and the map is one to one for :math:`0<a<1`); a full Q would add
  :math:`q_{12}`, which only shifts the same two coefficients, leaving a line of equivalent (Q, R).
  :class:`LinearModel` itself accepts any symmetric positive definite Q.

With the optional heat-loss term (``docs/linear_loss.md``) the prediction is affine,
:math:`\hat x_{k+1|k} = A \hat x_{k|k} + B u_k + c` with :math:`A_{11} = 1 - \ell` and
:math:`c = [d, 0]'`, :math:`d = \ell T_{loss}`; the filter parameters are then
:math:`p = (a, b_h, b_c, q_1, q_2, R, \ell, d)`. The paper's model keeps its own step function (6 parameters),
so its likelihood graph is the same as without the option.

The time-varying filter is written once, as a CasADi ``SX`` step function (:func:`_kf_step`), and rolled
over each experiment with ``mapaccum`` (a compact graph: no 2000-step unrolling). IPOPT gets exact first and
second derivatives of that graph; standard errors come from the exact Hessian in the natural parameters.

:func:`likelihood_ratio_test` compares two nested fits (the paper's model against the one with the heat loss:
statistic, p-value, AICs).
"""
from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import casadi as ca
import numpy as np
from scipy import stats

from ...checks import integer
from ...data.experiments import as_experiment_list, experiment_arrays

if TYPE_CHECKING:
    from .model import LinearModel


class Innovations(NamedTuple):
    """Kalman-filter quantities of one experiment, one entry per row ``k`` (see the module timing notes)."""

    e: np.ndarray  #: innovations e_k = y_k - C x_{k|k-1} [K], shape (N,)
    S: np.ndarray  #: innovation variances S_k = C P_{k|k-1} C' + R [K^2], shape (N,)
    x_prior: np.ndarray  #: predicted states x_{k|k-1} [degC], shape (N, 2)
    counted: np.ndarray  #: True for rows that enter the likelihood (after the burn-in), shape (N,)


# --------------------------------------------------------------------------------------------------------
# The Kalman recursion of the likelihood (one CasADi function, shared by fit, log_likelihood, innovations)
# --------------------------------------------------------------------------------------------------------


@functools.cache
def _kf_step(loss: bool = False) -> ca.Function:
    """One step of the time-varying Kalman filter and the likelihood, as filterpy runs it.

    ``(s, d, p) -> (s_next, o)`` with accumulator ``s = [x_{k|k-1} (2), P_{k|k-1} (4, column-major),
    running sum of 1/2 (e^2/S + log S)]``, data ``d = [y_k, u_heat_k, u_cool_k, w_k]`` (``w_k`` = 1 when row
    k is counted, 0 in the burn-in), natural parameters ``p = [a, b_h, b_c, q1, q2, R]`` (``loss``: then
    ``ell, d_loss = ell T_loss``) and per-step output ``o = [e_k, S_k]``.
    """
    s = ca.SX.sym("s", 7)
    d = ca.SX.sym("d", 4)
    p = ca.SX.sym("p", 8 if loss else 6)
    a, b_h, b_c, q1, q2, R = (p[i] for i in range(6))
    y, u, w = d[0], d[1:3], d[3]
    x = s[0:2]
    P = ca.reshape(s[2:6], 2, 2)
    # Eq. (4): A = [[1, 0], [a, 1-a]], B = [[b_h, b_c], [0, 0]], C = [0, 1]; loss: A_11 = 1 - ell
    A = ca.vertcat(ca.horzcat(1 - p[6] if loss else 1, 0), ca.horzcat(a, 1 - a))
    B = ca.vertcat(ca.horzcat(b_h, b_c), ca.horzcat(0, 0))
    H = ca.DM([[0.0, 1.0]])
    Q = ca.diag(ca.vertcat(q1, q2))

    # --- update with y_k (filterpy KalmanFilter.update) ---
    # e = z - Hx   (innovation)
    e = y - H @ x
    # S = HPH' + R
    PHT = P @ H.T
    S = H @ PHT + R
    # K = PH'S^-1
    K = PHT / S
    # x = x + Ke   (filtered state x_{k|k})
    x = x + K @ e
    # P = (I-KH)P(I-KH)' + KRK'   (Joseph form, as filterpy)
    I_KH = ca.DM.eye(2) - K @ H
    P = I_KH @ P @ I_KH.T + K @ K.T * R
    # -log L contribution of row k (without the 1/2 log 2 pi constant)
    nll = s[6] + w * 0.5 * (e**2 / S + ca.log(S))

    # --- predict with u_k (filterpy KalmanFilter.predict) ---
    # x = Ax + Bu   (loss: + c, c = [ell T_loss, 0])
    x = A @ x + B @ u
    if loss:
        x = x + ca.vertcat(p[7], 0)
    # P = APA' + Q
    P = A @ P @ A.T + Q

    s_next = ca.vertcat(x, ca.reshape(P, 4, 1), nll)
    return ca.Function("kf_step", [s, d, p], [s_next, ca.vertcat(e, S)], ["s", "d", "p"], ["s_next", "o"])


@functools.cache
def _kf_roll(n: int, loss: bool = False) -> ca.Function:
    """:func:`_kf_step` applied ``n`` times (CasADi ``mapaccum``: a compact graph, not an unrolled loop).

    ``base`` = 50 nests the loop in blocks of 50 steps; on 2000 samples it made IPOPT's exact Hessian about
    1.8x faster than the default 10 (measured with benchmarks/bench_linear.py's data).
    """
    if loss:
        return _kf_step(True).mapaccum(f"kf_roll_loss_{n}", n, 1, {"base": 50})
    return _kf_step().mapaccum(f"kf_roll_{n}", n, 1, {"base": 50})


@dataclass(frozen=True)
class _Record:
    """One validated experiment as the filter needs it."""

    D: np.ndarray  # (4, N): rows y, u_heat, u_cool, w
    x0: np.ndarray  # (2,) initial predicted state
    n: int


def _records(data: list[tuple[np.ndarray, np.ndarray]], burn_in: int,
             x0: np.ndarray | Sequence[np.ndarray] | None) -> list[_Record]:
    """Pack validated (y, u) arrays with weights and initial states."""
    if x0 is not None:
        x0s = np.asarray(x0, dtype=float)
        x0s = np.broadcast_to(x0s, (len(data), 2)) if x0s.shape == (2,) else x0s
        if x0s.shape != (len(data), 2) or not np.all(np.isfinite(x0s)):
            raise ValueError(f"x0: expected a finite (2,) array or one per experiment ({len(data)}, 2), "
                             f"got shape {np.shape(x0)}")
    out = []
    for i, (y, u) in enumerate(data):
        w = np.ones_like(y)
        w[:burn_in] = 0.0
        # x_{0|-1} = [y_0, y_0]': both temperatures start at the first measurement (module notes)
        xi = np.array([y[0], y[0]]) if x0 is None else x0s[i]
        out.append(_Record(np.vstack([y, u[:, 0], u[:, 1], w]), xi, len(y)))
    return out


def _s0(x0: np.ndarray, P0: np.ndarray) -> np.ndarray:
    """Initial accumulator [x_{0|-1}, P_{0|-1} (column-major), 0]."""
    return np.concatenate([x0, P0.ravel(order="F"), [0.0]])


def _nll_expr(records: list[_Record], p: Any, P0: np.ndarray, loss: bool = False) -> Any:
    """Sum over experiments of 1/2 sum_k w_k (e_k^2/S_k + log S_k): a CasADi expression of ``p`` (MX), or its
    value for numbers (DM); ``loss`` selects the step with the heat-loss term (8 parameters)."""
    total: Any = 0
    for rec in records:
        roll = _kf_roll(rec.n, True) if loss else _kf_roll(rec.n)
        s_all, _ = roll(_s0(rec.x0, P0), rec.D, ca.repmat(p, 1, rec.n))
        total = total + s_all[6, -1]
    return total



# --------------------------------------------------------------------------------------------------------
# Experiments as the filter reads them
# --------------------------------------------------------------------------------------------------------


def _validate(experiments: Any, dt: float, burn_in: int,
              for_fit: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """(y, u) arrays of each experiment (:func:`tcu_lib.data.experiments.experiment_arrays`), each with at
    least ``burn_in`` + 1 rows (+ 2 for a fit); a ValueError names the experiment index and column."""
    integer(burn_in, "burn_in")
    n_min = burn_in + (2 if for_fit else 1)
    out = []
    for i, df in enumerate(as_experiment_list(experiments, "experiments")):
        y, u = experiment_arrays(df, f"experiment {i}", period_s=dt, min_rows=n_min)
        out.append((y[:, 0], u))
    return out


# --------------------------------------------------------------------------------------------------------
# Which structure: the likelihood-ratio test and the AIC
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LikelihoodRatioTest:
    r"""The likelihood-ratio test of a restricted model against a larger one fitted on the same data.

    Attributes
    ----------
    statistic : float
        :math:`\Lambda = 2 (\log L_{full} - \log L_{restricted}) \ge 0`.
    df : int
        Number of extra free parameters of the full model.
    p_value : float
        Asymptotic p-value. When the restriction puts :math:`\ell = 0` on the edge of :math:`\ell \ge 0`
        (``boundary``) this is the chi-bar-square mixture :math:`\tfrac12 \chi^2_{df-1} + \tfrac12
        \chi^2_{df}` (Self & Liang 1987; :math:`\chi^2_0` a point mass at 0), otherwise :math:`\chi^2_{df}`.
    p_value_chi2 : float
        The plain :math:`\chi^2_{df}` p-value: equal to ``p_value`` without a boundary, conservative (never
        below ``p_value``) with one.
    boundary : bool
        The restriction includes :math:`\ell = 0`, on the edge of the admissible set.
    extra_parameters : tuple of str
        The parameters the full model adds.
    log_likelihood_restricted, log_likelihood_full : float
        Both log-likelihoods on the data (with the 2 pi constant).
    aic_restricted, aic_full : float
        :math:`\mathrm{AIC} = 2k - 2 \log L` with k free parameters (fixed ones not counted).
    n_samples : int
        Counted samples (the same for both models).
    """

    statistic: float
    df: int
    p_value: float
    p_value_chi2: float
    boundary: bool
    extra_parameters: tuple[str, ...]
    log_likelihood_restricted: float
    log_likelihood_full: float
    aic_restricted: float
    aic_full: float
    n_samples: int

    def rejects(self, alpha: float = 0.05) -> bool:
        """True if the test rejects the restricted model at level ``alpha`` (``p_value < alpha``)."""
        return self.p_value < alpha


def _free_parameters(m: LinearModel, which: str) -> list[str]:
    """Estimated (not fixed) parameters of a model fitted by fit_mle."""
    if not hasattr(m, "param_names") or not isinstance(getattr(m, "fit_info", None), dict):
        raise ValueError(f"likelihood_ratio_test: {which} must be a LinearModel fitted by fit_mle (with "
                         f"fit_info), got {type(m).__name__}" + (" without fit_info"
                                                                   if hasattr(m, "param_names") else ""))
    fixed = m.fit_info.get("fixed_parameters", {})  # type: ignore[union-attr]  # a dict, checked above
    return [n for n in m.param_names if n not in fixed]


def likelihood_ratio_test(restricted: LinearModel, full: LinearModel,
                          experiments: Any) -> LikelihoodRatioTest:
    r"""Likelihood-ratio test of ``restricted`` against ``full``, both maximum-likelihood fits on the data.

    .. math::  \Lambda = 2 \big(\log L(\hat\theta_{full}) - \log L(\hat\theta_{restricted})\big)

    Typical use: the paper's eq. (4) against eq. (4) with the heat loss (:func:`compare_loss_term`); the
    null hypothesis :math:`\ell = 0` lies on the edge of :math:`\ell \ge 0`, so the asymptotic law of
    :math:`\Lambda` is :math:`\tfrac12\chi^2_{df-1} + \tfrac12\chi^2_{df}` (:class:`LikelihoodRatioTest`).

    Parameters
    ----------
    restricted, full : LinearModel
        Fitted by :func:`fit_mle` on these experiments; the free parameters of ``restricted`` must be a
        proper subset of those of ``full``, with the same burn-in.
    experiments : DataFrame or list of DataFrame
        The data both were fitted on.

    Returns
    -------
    LikelihoodRatioTest

    Raises
    ------
    ValueError
        A model not fitted, not nested, with another burn-in or fitted on another number of samples, or a
        full model whose likelihood is clearly below the restricted one's (not its maximum: refit it from
        the restricted model, ``fit_mle(..., initial=restricted)``).
    """
    free_r, free_f = _free_parameters(restricted, "restricted"), _free_parameters(full, "full")
    if not set(free_r) < set(free_f):
        raise ValueError(f"likelihood_ratio_test: the models are not nested: the free parameters of "
                         f"restricted {free_r} must be a proper subset of those of full {free_f}")
    if restricted.burn_in != full.burn_in:
        raise ValueError(f"likelihood_ratio_test: burn_in differs (restricted {restricted.burn_in}, full "
                         f"{full.burn_in}): the likelihoods would count other samples")
    ll_r, ll_f = restricted.log_likelihood(experiments), full.log_likelihood(experiments)
    n = sum(inn.counted.sum() for inn in restricted.innovations(experiments))
    for m, which in ((restricted, "restricted"), (full, "full")):
        fitted_n = (m.fit_info or {}).get("n_samples")
        if fitted_n != n:
            raise ValueError(f"likelihood_ratio_test: {which} was fitted on {fitted_n} "
                             f"samples, these experiments have {n}: the test needs the fits' own data")
    lam = 2.0 * (ll_f - ll_r)
    # IPOPT stops at tol 1e-9: at a boundary optimum (ell on its edge, the other extra parameter at 0)
    # the two maxima agree to about that; a clearly negative statistic means full is not its maximum
    if lam < -1e-6 * (1.0 + abs(ll_r)):
        raise ValueError(f"likelihood_ratio_test: log L of full ({ll_f:.6f}) is below that of restricted "
                         f"({ll_r:.6f}): full is not the maximum over a model class containing restricted "
                         "(refit it with fit_mle(..., initial=restricted))")
    lam = max(lam, 0.0)
    extra = tuple(n for n in free_f if n not in free_r)
    df = len(extra)
    boundary = "ell" in extra
    p_chi2 = float(stats.chi2.sf(lam, df))
    if boundary:
        # 1/2 chi2_{df-1} + 1/2 chi2_df; chi2_0 is a point mass at 0
        p_low = float(stats.chi2.sf(lam, df - 1)) if df > 1 else float(lam <= 0.0)
        p_value = 0.5 * p_low + 0.5 * p_chi2
    else:
        p_value = p_chi2
    return LikelihoodRatioTest(statistic=lam, df=df, p_value=p_value, p_value_chi2=p_chi2,
                               boundary=boundary, extra_parameters=extra,
                               log_likelihood_restricted=ll_r, log_likelihood_full=ll_f,
                               aic_restricted=2.0 * len(free_r) - 2.0 * ll_r,
                               aic_full=2.0 * len(free_f) - 2.0 * ll_f, n_samples=int(n))
