r"""Noise covariances of eq. (4) by autocovariance least squares (ALS), and the data it is applied to.

The Kalman filter of the linear MPC needs :math:`Q = \mathrm{diag}(q_1, q_2)` and :math:`R`. The paper takes
them from the maximum-likelihood fit (:func:`~tcu_lib.models.linear.fit_mle`); on this plant that fit puts all
the noise into the random walk of :math:`x^1` and none into :math:`R`, because the likelihood of the whole
identification data set is dominated by the model's errors on 10-20 K ramps (``docs/linear_mle.md``). The
deployed filter takes its covariances from the method of Odelson, Rajamani and Rawlings (*A new
autocovariance least-squares method for estimating noise covariances*, Automatica 42, 2006):

Run any stable predictor :math:`\hat x_{k+1} = A\hat x_k + B u_k + L(y_k - C\hat x_k)` over the data. Its
innovations :math:`\mathcal Y_k = y_k - C\hat x_k` have, for the true :math:`(Q, R)`, the autocovariances

.. math::

    \mathcal C_0 = C P C' + R, \qquad
    \mathcal C_j = C \bar A^j P C' - C \bar A^{j-1} L R \quad (j \ge 1), \qquad
    P = \bar A P \bar A' + Q + L R L', \quad \bar A = A - LC,

which are *linear* in :math:`(q_1, q_2, R)`. The sample autocovariances :math:`\hat{\mathcal C}_0 ..
\hat{\mathcal C}_{n-1}` then give :math:`(q_1, q_2, R)` by non-negative least squares (:func:`als`). The
estimate is consistent for any stabilising :math:`L` when the model is right.

Centring: the sample autocovariances are taken about each segment's own mean innovation (``center=True``, the
default), as the definition of an autocovariance has it, and the least-squares map is then the one of the
expected centred autocovariances (:func:`centred_map`): it accounts for the centring exactly (without it,
centring 90-sample segments moved q1 by -15 % and q2 by +25 % on data simulated from eq. 4). A model that is
right has zero-mean innovations and loses nothing by the centring but one number per segment. Eq. (4) on this
plant is wrong in one known way: it has no heat losses, so in a hold where the heater works against them the
model predicts a rise of about :math:`b_h u^{heat}` per step that never comes, and the filter answers with
innovations of a steady mean :math:`\approx -b_h u^{heat} / L_1`. Measured on the study's 12 holds with the
ALS filter of the paper's dynamics (:func:`hold_innovations`; notebook 02 prints the table): means of -0.04 to
-0.10 K in 9 holds, +0.10 and +0.12 K in two, 3 to 15 standard errors of the mean of white innovations away
from zero in 11 of them. The deployed model's heat-loss term
(:func:`~tcu_lib.models.linear.deploy.deployed_linear_model`) does not remove them: its fitted line of losses
errs in the holds too (means up to 0.24 K). Such a mean is a deterministic error of the model, not noise:
uncentred, its square appears as a positive autocovariance at every lag, which eq. (4)'s white noises cannot
represent, and the least-squares fit books it as extra :math:`q_1` (the study's holds, paper's dynamics: q1/R
= 2.4 uncentred, 0.54 centred). ``center=False`` keeps the uncentred products.

Which data: ALS assumes the linear model holds, which for this nonlinear unit is true near an operating
point, not across a ramp. :func:`settled_holds` cuts the identification experiments to their settled holds
(the reference constant, the first minutes after each step dropped): the routine steady operation ALS was
designed for. :func:`measurement_noise_floor` estimates :math:`R` from the 1 s log itself (half the variance
of one-second differences of the measurement in those holds): the noise that no 6 s model can predict.

Without a reference (an open-loop PRBS or step test, the most common identification experiment: no column
``r``) there are no settled holds. Such an experiment excites the unit around no fixed operating point, so
there is no hold whose steady model error the centring could remove: :func:`deployed_noise_model` then
takes ALS on the innovations of the whole experiments, uncentred, with :math:`R` from the one-second
*second* differences of the whole 1 s logs (:func:`measurement_noise_second_differences`: ramps up and
down, which an open-loop log has throughout, add their slope to first differences and next to nothing to
second ones), and records that choice and its reason in ``fit_info["noise_model"]``. Measured on the
60-minute PRBS of the simulated heater-only unit of ``tests/test_byo_openloop.py`` (45 minutes train, the
loss model's dynamics): :math:`R` = 1.55e-3 K^2 against the sensor's 1.73e-3 (noise and 0.1 K rounding),
q1 = 1.2e-4, q2 = 5.5e-5 K^2; the maximum-likelihood fit of the same data holds :math:`R` on its bound
(8e-12) and puts the noise into q2 (1.6e-3). Both filters have a gain of 0.24 on :math:`\hat x^1` there and
white innovations on the validation part (Ljung-Box p = 0.79 and 0.75).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.linalg
import scipy.optimize

from ...checks import integer, positive
from ...data.experiments import as_experiment_list, experiment_arrays
from ...data.resampling import resample
from .model import LinearModel

#: Lags of the sample autocovariance used by default (1 minute at 6 s: the filter's error decays within it).
N_LAGS = 10
#: Samples at the start of each segment left out while the predictor forgets its initial state.
BURN_IN = 10
#: A variance estimated at its bound (0) is stored as this [K^2], so that Q and R stay positive definite.
VARIANCE_FLOOR = 1e-12


@dataclass(frozen=True)
class ALSResult:
    """Outcome of :func:`als`.

    Attributes
    ----------
    q1, q2, R : float
        Estimated noise variances [K^2] (``R`` as given when it was fixed).
    autocovariance : ndarray (n_lags,)
        The sample autocovariances of the innovations [K^2].
    fitted : ndarray (n_lags,)
        The autocovariances of the estimate.
    n_samples : int
        Innovations used (after each segment's burn-in).
    R_fixed : bool
        ``R`` was given, not estimated.
    """

    q1: float
    q2: float
    R: float
    autocovariance: np.ndarray
    fitted: np.ndarray
    n_samples: int
    R_fixed: bool

    @property
    def Q(self) -> np.ndarray:
        """:math:`\\mathrm{diag}(q_1, q_2)` [K^2]."""
        return np.diag([self.q1, self.q2])


def steady_kalman_gain(model: LinearModel, Q: np.ndarray, R: float) -> np.ndarray:
    r"""Steady Kalman (update) gain :math:`K = P C' (C P C' + R)^{-1}` of eq. (4) with covariances (Q, R),
    shape (2, 1), :math:`P` the prior covariance of the filter's Riccati equation: the share of each
    innovation that the filter adds to :math:`\hat x^1` and :math:`\hat x^2`."""
    A, C = model.A, model.C
    P = scipy.linalg.solve_discrete_are(A.T, C.T, np.asarray(Q, dtype=float), np.array([[float(R)]]))
    return P @ C.T / ((C @ P @ C.T).item() + R)


def steady_predictor_gain(model: LinearModel, Q: np.ndarray, R: float) -> np.ndarray:
    """Steady predictor gain :math:`L = A K` of the Kalman filter with covariances (Q, R), shape (2, 1)."""
    return model.A @ steady_kalman_gain(model, Q, R)


def innovations(model: LinearModel, L: np.ndarray, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Innovations :math:`y_k - C\\hat x_k` of the predictor with gain ``L`` over one segment, from
    :math:`\\hat x_0 = [y_0, y_0]`."""
    A, B, c = model.A, model.B, model.c
    x = np.array([y[0], y[0]], dtype=float)
    out = np.empty(len(y))
    for k in range(len(y)):
        e = y[k] - x[1]
        out[k] = e
        # x_{k+1} = A x_k + B u_k + c + L e_k  (c = 0 without the heat-loss term)
        x = A @ x + B @ u[k] + c + L[:, 0] * e
    return out


def autocovariance_map(model: LinearModel, L: np.ndarray, n_lags: int) -> np.ndarray:
    r"""The linear map from :math:`(q_1, q_2, R)` to the innovations' autocovariances :math:`\mathcal C_0 ..
    \mathcal C_{n-1}` of the predictor with gain ``L``: shape (n_lags, 3), one column per unit variance."""
    A_bar = model.A - L @ model.C
    C = model.C
    cols = []
    for Qb, Rb in ((np.diag([1.0, 0.0]), 0.0), (np.diag([0.0, 1.0]), 0.0), (np.zeros((2, 2)), 1.0)):
        # P = A_bar P A_bar' + Q + L R L'
        P = scipy.linalg.solve_discrete_lyapunov(A_bar, Qb + L @ L.T * Rb)
        col = [(C @ P @ C.T).item() + Rb]
        Aj = np.eye(2)
        for _ in range(1, n_lags):
            # C_j = C A_bar^j P C' - C A_bar^(j-1) L R
            col.append((C @ (A_bar @ Aj) @ P @ C.T).item() - (C @ Aj @ L).item() * Rb)
            Aj = A_bar @ Aj
        cols.append(col)
    return np.array(cols).T


def centred_map(model: LinearModel, L: np.ndarray, n_lags: int, lengths: Sequence[int]) -> np.ndarray:
    r"""The expected *centred* sample autocovariances, pooled over segments of the given lengths, as a linear
    map of :math:`(q_1, q_2, R)`: shape (n_lags, 3), the counterpart of :func:`autocovariance_map` for
    innovations centred by each segment's mean.

    For one segment of n innovations with autocovariances :math:`\mathcal C_l` (Toeplitz covariance
    :math:`\Gamma`) and :math:`P = I - \mathbf 1 \mathbf 1' / n`, the centred vector has covariance
    :math:`P \Gamma P`, and the sum of its lag-j products has the expectation

    .. math::  S_j = (n - j)\,\mathcal C_j - \frac 1n \Big(\sum_{k=0}^{n-j-1} \rho_k
               + \sum_{k=j}^{n-1} \rho_k\Big) + \frac{(n - j)\, s}{n^2}, \qquad
               \rho_k = \sum_{m=0}^{n-1} \mathcal C_{|k-m|}, \quad s = \sum_k \rho_k;

    pooled: :math:`\sum_{seg} S_j / \sum_{seg} (n - j)`. Autocovariances beyond the lag where
    :math:`\rho(A - LC)^l` falls below 1e-12 are taken as 0.
    """
    n_max = max(lengths)
    radius = float(np.max(np.abs(np.linalg.eigvals(model.A - L @ model.C))))
    decay = int(np.ceil(np.log(1e-12) / np.log(radius))) if radius > 0 else 1
    Cfull = autocovariance_map(model, L, max(min(n_max, decay + 1), n_lags))  # (lags, 3)
    num, den = np.zeros((n_lags, 3)), np.zeros(n_lags)
    j = np.arange(n_lags)
    for n in lengths:
        C = np.zeros((n, 3))
        C[:min(n, len(Cfull))] = Cfull[:n]
        cs = np.cumsum(C, axis=0)
        k = np.arange(n)
        rho = cs[k] + cs[n - 1 - k] - C[0]  # row sums of Gamma
        cr = np.vstack([np.zeros((1, 3)), np.cumsum(rho, axis=0)])  # cr[i] = sum_{k<i} rho_k
        s_tot = cr[n]
        head = cr[n - j]  # sum_{k=0}^{n-j-1} rho_k
        tail = s_tot - cr[j]  # sum_{k=j}^{n-1} rho_k
        num += (n - j)[:, None] * C[j] - (head + tail) / n + np.outer(n - j, s_tot) / n**2
        den += n - j
    return num / den[:, None]


def als(model: LinearModel, segments: Sequence, *, L: np.ndarray | None = None, n_lags: int = N_LAGS,
        R: float | None = None, burn_in: int = BURN_IN, center: bool = True) -> ALSResult:
    r"""Estimate :math:`(q_1, q_2, R)` of eq. (4) by autocovariance least squares.

    Parameters
    ----------
    model : LinearModel
        Supplies A, B, C (its own noise covariances are not used, except for the default gain).
    segments : DataFrame or list of DataFrames
        Resampled experiments or pieces of them (``t``, ``T_feed``, ``u_heat``, ``u_cool`` at 6 s).
    L : ndarray (2, 1), optional
        Predictor gain; default the steady gain of the model's own noise model (any stable gain will do).
    n_lags : int
        Autocovariance lags :math:`0..n-1` fitted.
    R : float, optional
        Fix the measurement noise variance (e.g. from :func:`measurement_noise_floor`) and estimate only
        :math:`q_1, q_2`.
    burn_in : int
        Innovations dropped at the start of each segment.
    center : bool
        Autocovariances about each segment's mean innovation (default; see the module notes), or of the raw
        innovations.

    Returns
    -------
    ALSResult

    Raises
    ------
    ValueError
        A segment shorter than ``burn_in + n_lags`` rows, bad data (:func:`~tcu_lib.data.experiments.
        experiment_arrays`), or an unstable ``L``.
    """
    n_lags = integer(n_lags, "als: n_lags", minimum=2)
    burn_in = integer(burn_in, "als: burn_in")
    if L is None:
        L = steady_predictor_gain(model, model.Q, max(model.R, 1e-9))
    L = np.asarray(L, dtype=float).reshape(2, 1)
    if np.max(np.abs(np.linalg.eigvals(model.A - L @ model.C))) >= 1.0:
        raise ValueError("als: the predictor gain L must make A - L C stable")
    E = []
    for i, seg in enumerate(as_experiment_list(segments, "als: segments")):
        y, u = experiment_arrays(seg, f"als: segment {i}", period_s=model.dt, min_rows=burn_in + n_lags)
        e = innovations(model, L, y[:, 0], u)[burn_in:]
        # centred: about the segment's mean innovation, a steady model error there (module notes)
        E.append(e - e.mean() if center else e)
    # sample autocovariances, pooled over the segments (each pair within one segment)
    C_hat = np.array([sum(float(e[j:] @ e[:len(e) - j]) for e in E) / sum(len(e) - j for e in E)
                      for j in range(n_lags)])
    M = centred_map(model, L, n_lags, [len(e) for e in E]) if center else autocovariance_map(model, L, n_lags)
    if R is None:
        theta, _ = scipy.optimize.nnls(M, C_hat)
    else:
        R = positive(R, "als: R", allow_zero=True)
        qs, _ = scipy.optimize.nnls(M[:, :2], C_hat - M[:, 2] * R)
        theta = np.append(qs, R)
    return ALSResult(q1=float(theta[0]), q2=float(theta[1]), R=float(theta[2]), autocovariance=C_hat,
                     fitted=M @ theta, n_samples=int(sum(len(e) for e in E)), R_fixed=R is not None)


def settled_holds(experiment: pd.DataFrame, settle_s: float = 180.0,
                  min_rows: int = 40) -> list[pd.DataFrame]:
    """The settled holds of one resampled experiment: the pieces with a constant reference, from
    ``settle_s`` after each step until the next, at least ``min_rows`` long (needs the ``r`` column)."""
    if "r" not in experiment:
        raise ValueError("settled_holds: the experiment has no reference column 'r'")
    r = experiment["r"].to_numpy(dtype=float)
    t = experiment["t"].to_numpy(dtype=float)
    starts = [0, *(np.flatnonzero(np.diff(r) != 0) + 1)]
    ends = [*starts[1:], len(r)]
    out = []
    for a, b in zip(starts, ends, strict=True):
        first = int(np.searchsorted(t, t[a] + settle_s))
        if b - first >= min_rows:
            out.append(experiment.iloc[first:b].reset_index(drop=True))
    return out


def has_reference(experiments: Sequence[pd.DataFrame], name: str) -> bool:
    """True when every experiment has the reference column ``r`` (settled holds exist), False when none
    has (an open-loop experiment).

    Raises
    ------
    ValueError
        Some experiments have it and others do not (``name`` and their indices in the message), or there
        are none.
    """
    flags = ["r" in e for e in experiments]
    if not flags:
        raise ValueError(f"{name}: no experiments")
    if all(flags):
        return True
    if not any(flags):
        return False
    raise ValueError(f"{name}: experiments {[i for i, f in enumerate(flags) if not f]} have no reference "
                     f"column 'r' and the others have one; expected all with a reference (settled holds) or "
                     f"none (open-loop experiments)")


def measurement_noise_second_differences(log: pd.DataFrame) -> float:
    r"""Measurement noise variance [K^2] of a 1 s log without holds: a sixth of the variance of the second
    differences of ``T_feed`` over the whole log.

    For :math:`y_k = x_k + v_k` with white :math:`v` of variance :math:`R`, :math:`\Delta^2 y_k =
    \Delta^2 x_k + v_k - 2 v_{k-1} + v_{k-2}` has the variance :math:`\mathrm{var}(\Delta^2 x) + 6R`. A
    process that ramps (:math:`\Delta^2 x = 0` but where the slope turns) adds next to nothing, unlike the
    first differences of :func:`measurement_noise_floor`, to which ramps of slopes :math:`\pm s` (heating,
    then cooling, as in a PRBS) add :math:`s^2/2`.

    Raises
    ------
    ValueError
        A log of fewer than 60 rows (a minute), or without ``T_feed``.
    """
    if "T_feed" not in log or len(log) < 60:
        raise ValueError(f"measurement_noise_second_differences: expected a 1 s log with column 'T_feed' and "
                         f"at least 60 rows, got {len(log)} rows with columns {list(log.columns)}")
    d2 = np.diff(log["T_feed"].to_numpy(dtype=float), 2)
    return float(np.var(d2) / 6.0)


def measurement_noise_floor(log: pd.DataFrame, settle_s: float = 180.0) -> float:
    """Measurement noise variance [K^2] of a 1 s log: half the variance of the one-second differences of
    ``T_feed`` in its settled holds (where the process moves by far less than the sensor's noise and
    resolution in one second)."""
    diffs = [np.diff(seg["T_feed"].to_numpy(dtype=float)) for seg in settled_holds(log, settle_s, 60)]
    if not diffs:
        raise ValueError("measurement_noise_floor: the log has no settled hold of a minute or more")
    d = np.concatenate(diffs)
    return float(np.var(d) / 2.0)


def hold_innovations(model: LinearModel, logs: Sequence[pd.DataFrame], *, settle_s: float = 180.0,
                     burn_in: int = BURN_IN, n_lags: int = N_LAGS) -> tuple[pd.DataFrame, np.ndarray]:
    """The innovations of ``model``'s own steady filter in the settled holds of ``logs`` (1 s logs): how far
    each hold's mean innovation is from zero, and how colored the centred innovations are.

    Returns
    -------
    (DataFrame, ndarray)
        One row per hold: ``log`` (its index), ``t0_s`` (start of the hold's used part), ``samples``,
        ``mean_K`` (the mean innovation), ``se_K`` (its standard error were the innovations white,
        std / sqrt(n)) and ``z`` = mean / se; and the autocorrelations of the innovations centred per hold,
        pooled over the holds, at lags ``0..n_lags - 1`` (lag 0 is 1).
    """
    L = steady_predictor_gain(model, model.Q, max(model.R, VARIANCE_FLOOR))
    rows, E = [], []
    for i, log in enumerate(logs):
        for seg in settled_holds(resample(log, period_s=model.dt), settle_s):
            y, u = experiment_arrays(seg, f"hold_innovations: log {i}", period_s=model.dt,
                                     min_rows=burn_in + n_lags)
            e = innovations(model, L, y[:, 0], u)[burn_in:]
            se = float(e.std() / np.sqrt(len(e)))
            rows.append({"log": i, "t0_s": float(seg["t"].iloc[burn_in]), "samples": len(e),
                         "mean_K": float(e.mean()), "se_K": se, "z": float(e.mean()) / se})
            E.append(e - e.mean())
    if not E:
        raise ValueError(f"hold_innovations: no settled hold after settle_s = {settle_s:g} s in the "
                         f"{len(logs)} logs")
    c = np.array([sum(float(e[j:] @ e[:len(e) - j]) for e in E) / sum(len(e) - j for e in E)
                  for j in range(n_lags)])
    return pd.DataFrame(rows), c / c[0]


def als_fixed_point(model: LinearModel, segments: Sequence, *, R: float | None = None, n_lags: int = N_LAGS,
                    max_iter: int = 200, rtol: float = 1e-6, center: bool = True,
                    dampings: Sequence[float] = (1.0, 0.5, 0.1)) -> ALSResult:
    """:func:`als` iterated on its own filter: the innovations of step i come from the steady Kalman gain of
    estimate i-1 (the first from the model's own noise model), until the estimate changes by less than
    ``rtol``. At the fixed point the covariances describe the innovations of the filter that uses them.

    The iteration may approach it oscillating (measured on short heater-only records: a factor of -0.7 per
    step, so about 40 steps to 1e-6); ``max_iter`` leaves room for a factor of -0.93. Where it does not
    converge within ``max_iter``, it is repeated with damping 0.5, then 0.1 (``dampings``, tried in order; 1
    is the plain iteration): the next filter moves that fraction of the way from the last one to the new
    estimate. An undamped iteration with slope s near the fixed point converges only for s > -1, one damped by
    d for s > 1 - 2/d. Measured on the example heater-only logs of :mod:`tcu_lib.byo` in quick mode: the
    estimate falls from 1.9e-4 to 0 as the filter's q1 goes from 1e-5 to 5e-5 K^2 (s about -7), so the
    undamped iteration alternates between q1 = 0 and 2.2e-4 and only damping 0.1 converges. Damping changes
    the path, not the point: a fixed point of one iteration is one of the others.
    """
    max_iter = integer(max_iter, "als_fixed_point: max_iter", minimum=1)
    if not dampings or not all(0.0 < d <= 1.0 for d in dampings):
        raise ValueError(f"als_fixed_point: dampings must be factors in (0, 1], got {dampings!r}")
    last = None
    for damping in dampings:
        res = als(model, segments, L=None, n_lags=n_lags, R=R, center=center)
        theta = np.array([res.q1, res.q2, res.R])
        for _ in range(max_iter):
            L = steady_predictor_gain(model, np.diag(np.maximum(theta[:2], VARIANCE_FLOOR)),
                                      max(theta[2], VARIANCE_FLOOR))
            new = als(model, segments, L=L, n_lags=n_lags, R=R, center=center)
            step = np.array([new.q1, new.q2, new.R])
            if np.allclose(step, theta, rtol=rtol, atol=1e-12):
                return new
            # undamped: the next filter is the new estimate's (exactly); damped: part of the way to it
            theta = step if damping == 1.0 else theta + damping * (step - theta)
            last = new
    assert last is not None  # max_iter >= 1
    raise ValueError(f"als_fixed_point: no fixed point within {max_iter} iterations with dampings "
                     f"{tuple(dampings)} (last q1 = {last.q1:.3g}, q2 = {last.q2:.3g}, R = {last.R:.3g})")


def deployed_noise_model(model: LinearModel, logs: Sequence[pd.DataFrame], *, settle_s: float = 180.0,
                         n_lags: int = N_LAGS, center: bool = True) -> tuple[LinearModel, ALSResult]:
    r"""The noise model of the deployed linear MPC, from the identification logs alone.

    :math:`R` is the measurement noise floor of the 1 s logs (:func:`measurement_noise_floor`, averaged over
    the logs that have a settled hold), :math:`q_1, q_2` the fixed point of ALS (:func:`als_fixed_point`) with
    that :math:`R` on the settled holds of the resampled logs, the innovations centred per hold (``center``,
    see the module notes). Nothing here looks at a closed-loop cost.

    Logs without a reference column ``r`` (open-loop experiments, :func:`has_reference`) have no settled
    holds: then :math:`R` is :func:`measurement_noise_second_differences` averaged over the logs and
    :math:`q_1, q_2` the fixed point of ALS with that :math:`R` on the whole resampled logs, uncentred
    (there is no hold whose steady error centring would remove; ``settle_s`` and ``center`` do not apply);
    ``fit_info["noise_model"]`` says so (``reference``: False, ``why``).

    Returns
    -------
    (LinearModel, ALSResult)
        ``model`` with these covariances (a variance ALS puts at its bound, 0, is stored as
        :data:`VARIANCE_FLOOR` so that Q stays positive definite; it has no effect on the gain), and the
        ALS result. ``fit_info["noise_model"]`` records the method and the numbers.

    Raises
    ------
    ValueError
        No log has a settled hold long enough (``settle_s`` too large for its holds); some logs with a
        reference and some without (:func:`has_reference`); without a reference, a log too short for
        :func:`measurement_noise_second_differences` or :func:`als` (``burn_in + n_lags`` rows at 6 s).
    """
    if not has_reference(logs, "deployed_noise_model: logs"):
        return _open_loop_noise_model(model, logs, n_lags=n_lags)
    holds = [(log, settled_holds(resample(log, period_s=model.dt), settle_s)) for log in logs]
    usable = [(log, segs) for log, segs in holds if segs]
    if not usable:
        raise ValueError(f"deployed_noise_model: no settled hold of {40 * model.dt:g} s or more after "
                         f"settle_s = {settle_s:g} s in any of the {len(logs)} logs; use a smaller settle_s")
    R = float(np.mean([measurement_noise_floor(log, settle_s) for log, _ in usable]))
    segments = [seg for _, segs in usable for seg in segs]
    res = als_fixed_point(model, segments, R=R, n_lags=n_lags, center=center)
    info = dict(model.fit_info or {})
    centring = "innovations centred per hold" if center else "uncentred innovations"
    info["noise_model"] = {"method": f"ALS fixed point on the settled holds ({centring}), R from 1 s "
                                     "differences",
                           "settle_s": settle_s, "n_lags": n_lags, "n_samples": res.n_samples,
                           "n_segments": len(segments), "q1": res.q1, "q2": res.q2, "R": res.R}
    Q = np.diag([max(res.q1, VARIANCE_FLOOR), max(res.q2, VARIANCE_FLOOR)])
    deployed = dataclasses.replace(model, Q=Q, R=max(res.R, VARIANCE_FLOOR), fit_info=info)
    return deployed, res


#: Why the noise model of open-loop logs is estimated as it is (``fit_info["noise_model"]["why"]``).
OPEN_LOOP_WHY = ("the logs have no reference column 'r', so there are no settled holds: an open-loop "
                 "experiment excites the unit around no fixed operating point, there is no hold whose steady "
                 "model error centring would remove, and ALS is taken on the innovations of the whole logs")


def _open_loop_noise_model(model: LinearModel, logs: Sequence[pd.DataFrame], *,
                           n_lags: int) -> tuple[LinearModel, ALSResult]:
    """:func:`deployed_noise_model` of logs without a reference: ALS on the whole logs, uncentred."""
    R = float(np.mean([measurement_noise_second_differences(log) for log in logs]))
    segments = [resample(log, period_s=model.dt) for log in logs]
    res = als_fixed_point(model, segments, R=R, n_lags=n_lags, center=False)
    info = dict(model.fit_info or {})
    info["noise_model"] = {"method": "ALS fixed point on the whole open-loop logs (uncentred innovations), R "
                                     "from 1 s second differences",
                           "reference": False, "why": OPEN_LOOP_WHY, "n_lags": n_lags,
                           "n_samples": res.n_samples, "n_segments": len(segments), "q1": res.q1,
                           "q2": res.q2, "R": res.R}
    Q = np.diag([max(res.q1, VARIANCE_FLOOR), max(res.q2, VARIANCE_FLOOR)])
    return dataclasses.replace(model, Q=Q, R=max(res.R, VARIANCE_FLOOR), fit_info=info), res
