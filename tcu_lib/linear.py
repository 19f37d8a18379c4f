r"""The paper's linear TCU model (eq. 4) and its maximum-likelihood identification (Section III-B).

Model (paper eq. 4), one step per resampled row, :math:`\tau_t = 6` s:

.. math::

    x_{k+1} = A x_k + B u_k + n_k, \qquad y_k = C x_k + n^y_k,

    A = \begin{bmatrix} 1 & 0 \\ a & 1-a \end{bmatrix}, \quad
    B = \begin{bmatrix} b_h & b_c \\ 0 & 0 \end{bmatrix}, \quad
    C = \begin{bmatrix} 0 & 1 \end{bmatrix},

with :math:`u_k = [u^{heat}_k, u^{cool}_k]'`, :math:`y_k = T^{feed}_k`, process noise
:math:`n_k = [n_1, n_2]' \sim \mathcal N(0, Q)` and measurement noise :math:`n^y_k \sim \mathcal N(0, R)`.
:math:`x^1` is an integrator (the heater/cooler side temperature), :math:`x^2` the feed temperature.

Identification follows the cited method (Kashyap 1970; Simpson et al. 2023, see background.md section 3.1):
:func:`fit_mle` maximises the Gaussian likelihood in innovations form

.. math::

    -\log L = \tfrac12 \sum_{k \ge n_b} \Big( \frac{e_k^2}{S_k} + \log S_k + \log 2\pi \Big),

where :math:`e_k` and :math:`S_k` come from the time-varying Kalman filter below and :math:`n_b` is the
burn-in. All reported log-likelihoods INCLUDE the :math:`\log 2\pi` constant (so they are true log
densities, comparable with ``scipy.stats.multivariate_normal``); the optimiser drops it.

Conventions (fixed; the tests check them):

* **Timing.** Row ``k`` of an experiment is :math:`(y_k, u_k)`: :math:`y_k` is measured at :math:`t_k`
  before :math:`u_k` acts (see the study brief). The filter carries the *predicted* state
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

The time-varying filter is written once, as a CasADi ``SX`` step function (:func:`_kf_step`), and rolled
over each experiment with ``mapaccum`` (a compact graph: no 2000-step unrolling). IPOPT gets exact first and
second derivatives of that graph; standard errors come from the exact Hessian in the natural parameters.
"""

from __future__ import annotations

import functools
import json
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
import pandas as pd
from filterpy.kalman import KalmanFilter

from . import io, paths

#: Value of the ``kind`` field of a saved linear model (other model kinds use other values).
KIND = "tcu_lib.linear.LinearModel"
#: Version of the JSON layout written by :meth:`LinearModel.save`.
FORMAT_VERSION = 1
#: Sampling period of the identification data and of the model [s] (paper Section III-A, tau_t = 6 s).
DT = 6.0
#: Default initial covariance P_0 = P0_SCALE * I [K^2]: a 10 K standard deviation for both states.
P0_SCALE = 100.0
#: Default burn-in: samples at the start of each experiment that are filtered but not counted [-].
BURN_IN = 10
#: A fitted variance below this [K^2] (a standard deviation under 3e-5 K, far below any sensor resolution)
#: is "on the edge": the likelihood wants it at zero.
VARIANCE_EDGE = 1e-9
#: ``a`` closer than this to 0 or 1 is on the edge of (0, 1).
A_EDGE = 1e-6
#: Fewest counted samples (after burn-in, all experiments together) fit_mle accepts: ~8 per parameter.
MIN_SAMPLES = 50
#: Columns an experiment must have (the resampled 6 s layout of tcu_lib.data.resample).
REQUIRED_COLUMNS = ("t", "T_feed", "u_heat", "u_cool")
#: Names of the six estimated parameters, in the order of fit_info["covariance"].
PARAM_NAMES = ("a", "b_h", "b_c", "q1", "q2", "R")


class FitError(RuntimeError):
    """The maximum-likelihood fit failed: the optimiser did not converge, or the optimum is degenerate."""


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
def _kf_step() -> ca.Function:
    """One step of the time-varying Kalman filter and the likelihood, as filterpy runs it.

    ``(s, d, p) -> (s_next, o)`` with accumulator ``s = [x_{k|k-1} (2), P_{k|k-1} (4, column-major),
    running sum of 1/2 (e^2/S + log S)]``, data ``d = [y_k, u_heat_k, u_cool_k, w_k]`` (``w_k`` = 1 when row
    k is counted, 0 in the burn-in), natural parameters ``p = [a, b_h, b_c, q1, q2, R]`` and per-step output
    ``o = [e_k, S_k]``.
    """
    s = ca.SX.sym("s", 7)
    d = ca.SX.sym("d", 4)
    p = ca.SX.sym("p", 6)
    a, b_h, b_c, q1, q2, R = (p[i] for i in range(6))
    y, u, w = d[0], d[1:3], d[3]
    x = s[0:2]
    P = ca.reshape(s[2:6], 2, 2)
    # Eq. (4): A = [[1, 0], [a, 1-a]], B = [[b_h, b_c], [0, 0]], C = [0, 1]
    A = ca.vertcat(ca.horzcat(1, 0), ca.horzcat(a, 1 - a))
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
    # x = Ax + Bu
    x = A @ x + B @ u
    # P = APA' + Q
    P = A @ P @ A.T + Q

    s_next = ca.vertcat(x, ca.reshape(P, 4, 1), nll)
    return ca.Function("kf_step", [s, d, p], [s_next, ca.vertcat(e, S)], ["s", "d", "p"], ["s_next", "o"])


@functools.cache
def _kf_roll(n: int) -> ca.Function:
    """:func:`_kf_step` applied ``n`` times (CasADi ``mapaccum``: a compact graph, not an unrolled loop).

    ``base`` = 50 nests the loop in blocks of 50 steps; on 2000 samples it made IPOPT's exact Hessian about
    1.8x faster than the default 10 (measured with benchmarks/bench_linear.py's data).
    """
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


def _nll_expr(records: list[_Record], p: ca.MX, P0: np.ndarray) -> ca.MX:
    """Sum over experiments of 1/2 sum_k w_k (e_k^2/S_k + log S_k), as a CasADi expression of p."""
    total = 0
    for rec in records:
        s_all, _ = _kf_roll(rec.n)(_s0(rec.x0, P0), rec.D, ca.repmat(p, 1, rec.n))
        total = total + s_all[6, -1]
    return total


# --------------------------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------------------------


def _as_list(experiments: Any) -> list:
    if isinstance(experiments, pd.DataFrame):
        return [experiments]
    if isinstance(experiments, (list, tuple)) and len(experiments) > 0:
        return list(experiments)
    raise ValueError("experiments: expected a pandas DataFrame or a non-empty list of them "
                     f"(columns {', '.join(REQUIRED_COLUMNS)}), got {type(experiments).__name__}"
                     + (" of length 0" if isinstance(experiments, (list, tuple)) else ""))


def _validate(experiments: Any, dt: float, burn_in: int,
              for_fit: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """Check experiments and return (y, u) arrays; a ValueError names the experiment index and column."""
    if not isinstance(burn_in, (int, np.integer)) or isinstance(burn_in, bool) or burn_in < 0:
        raise ValueError(f"burn_in: expected an integer >= 0, got {burn_in!r}")
    out = []
    for i, df in enumerate(_as_list(experiments)):
        if not isinstance(df, pd.DataFrame):
            raise ValueError(f"experiment {i}: expected a pandas DataFrame, got {type(df).__name__}")
        missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
        if missing:
            raise ValueError(f"experiment {i}: missing column(s) {missing}; an experiment needs "
                             f"{list(REQUIRED_COLUMNS)} at {dt:g} s (tcu_lib.data.resample)")
        cols = {}
        for c in REQUIRED_COLUMNS:
            try:
                v = df[c].to_numpy(dtype=float)
            except (TypeError, ValueError) as err:
                raise ValueError(f"experiment {i}, column {c!r}: not numeric ({err})") from None
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size:
                raise ValueError(f"experiment {i}, column {c!r}: {bad.size} NaN/inf value(s), first at row "
                                 f"{bad[0]}; drop or fill them before identification")
            cols[c] = v
        n_min = burn_in + (2 if for_fit else 1)
        if len(df) < n_min:
            raise ValueError(f"experiment {i}: too few samples ({len(df)} rows); need at least burn_in + "
                             f"{n_min - burn_in} = {n_min}")
        steps = np.diff(cols["t"])
        off = np.flatnonzero(np.abs(steps - dt) > 1e-6 * dt)
        if off.size:
            j = off[0]
            raise ValueError(f"experiment {i}, column 't': rows must be {dt:g} s apart (resample with "
                             f"tcu_lib.data.resample), found a step of {steps[j]:g} s at row {j + 1}")
        for c in ("u_heat", "u_cool"):
            outside = np.flatnonzero((cols[c] < -1e-9) | (cols[c] > 1 + 1e-9))
            if outside.size:
                j = outside[0]
                raise ValueError(f"experiment {i}, column {c!r}: inputs must lie in [0, 1], found "
                                 f"{cols[c][j]:g} at row {j}")
        out.append((cols["T_feed"], np.column_stack([cols["u_heat"], cols["u_cool"]])))
    if for_fit:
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
    return out


# --------------------------------------------------------------------------------------------------------
# Validation of model fields (constructor and load share it)
# --------------------------------------------------------------------------------------------------------


def _real(v: Any, name: str, where: str) -> float:
    is_number = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
    if not is_number or not math.isfinite(v):
        raise ValueError(f"{where}field {name!r}: expected a finite number, got {v!r}")
    return float(v)


def _spd(v: Any, name: str, where: str) -> np.ndarray:
    try:
        M = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}field {name!r}: expected a 2x2 matrix of numbers, got {v!r}") from None
    if M.shape != (2, 2) or not np.all(np.isfinite(M)):
        raise ValueError(f"{where}field {name!r}: expected a finite 2x2 matrix, got shape {M.shape}")
    if not np.allclose(M, M.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"{where}field {name!r}: must be symmetric, got {M.tolist()}")
    if np.linalg.eigvalsh(M)[0] <= 0:
        raise ValueError(f"{where}field {name!r}: must be positive definite, eigenvalues "
                         f"{np.linalg.eigvalsh(M).tolist()}")
    return M


# --------------------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------------------


class _KalmanFilterEq4(KalmanFilter):
    """filterpy's KalmanFilter; ``predict`` also takes ``u`` as a flat (2,) array.

    filterpy keeps ``x`` as a (2, 1) column; ``predict(u=...)`` with a flat (2,) ``u`` would broadcast
    ``F x + B u`` to a (2, 2) array silently. Reshaping ``u`` to a column here removes that trap; nothing else
    changes.
    """

    def predict(self, u=None, B=None, F=None, Q=None):
        """filterpy's ``KalmanFilter.predict`` (x = Fx + Bu, P = FPF' + Q) with ``u`` made a column."""
        if u is not None:
            u = np.asarray(u, dtype=float).reshape(-1, 1)
        super().predict(u=u, B=B, F=F, Q=Q)


@dataclass(eq=False)  # eq=False: a field-wise == on numpy arrays would be ambiguous
class LinearModel:
    r"""The linear model of paper eq. (4) with its noise model.

    .. math::

        x^1_{k+1} = x^1_k + b_h u^{heat}_k + b_c u^{cool}_k + n_1, \quad
        x^2_{k+1} = x^2_k + a (x^1_k - x^2_k) + n_2, \quad
        T^{feed}_k = x^2_k + n_y

    Parameters
    ----------
    a : float
        Coupling of the feed temperature to the heater-side state, 0 < a < 1 [-].
    b_h : float
        Heating effect per step at full heating, > 0 [K per 6 s step].
    b_c : float
        Cooling effect per step at full cooling, < 0 [K per 6 s step].
    Q : array_like (2, 2)
        Process noise covariance of :math:`[n_1, n_2]`, symmetric positive definite [K^2].
    R : float
        Measurement noise variance of :math:`n_y`, > 0 [K^2].
    dt : float
        Sampling period [s] (6 s, paper Section III-A).
    P0 : array_like (2, 2), optional
        Initial covariance :math:`P_{0|-1}` of the Kalman filter [K^2]; default ``100 * I``.
    burn_in : int
        Samples per experiment filtered but not counted in the likelihood (default 10).
    fit_info : dict, optional
        Set by :func:`fit_mle`: optimiser status, iterations, sample counts, -log L, standard errors.

    Notes
    -----
    ``nx = 2`` states ``x = [x^1, x^2]`` [degC], inputs ``u = [u_heat, u_cool]`` in [0, 1], output
    ``y = T_feed`` [degC]. The module docstring states the filter's timing and initialisation.
    """

    a: float
    b_h: float
    b_c: float
    Q: np.ndarray
    R: float
    dt: float = DT
    P0: np.ndarray | None = None
    burn_in: int = BURN_IN
    fit_info: dict | None = field(default=None, compare=False)
    #: data files of the fit as saved/loaded: [{"path": ..., "sha256": ...}] (set by :meth:`load`)
    data_files: list = field(default_factory=list, compare=False)

    nx = 2  #: state dimension (used by the MPC)
    nu = 2  #: inputs u_heat, u_cool
    ny = 1  #: output T_feed

    def __post_init__(self) -> None:
        self._check("")

    def _check(self, where: str) -> None:
        """Validate and normalise every field; ``where`` prefixes the messages (e.g. the file name)."""
        self.a = _real(self.a, "a", where)
        if not 0.0 < self.a < 1.0:
            raise ValueError(f"{where}field 'a': must satisfy 0 < a < 1, got {self.a}")
        self.b_h = _real(self.b_h, "b_h", where)
        if not self.b_h > 0.0:
            raise ValueError(f"{where}field 'b_h': heating must raise the temperature (b_h > 0), "
                             f"got {self.b_h}")
        self.b_c = _real(self.b_c, "b_c", where)
        if not self.b_c < 0.0:
            raise ValueError(f"{where}field 'b_c': cooling must lower the temperature (b_c < 0), "
                             f"got {self.b_c}")
        self.Q = _spd(self.Q, "Q", where)
        self.R = _real(self.R, "R", where)
        if not self.R > 0.0:
            raise ValueError(f"{where}field 'R': measurement noise variance must be > 0, got {self.R}")
        self.dt = _real(self.dt, "dt", where)
        if not self.dt > 0.0:
            raise ValueError(f"{where}field 'dt': sampling period must be > 0 s, got {self.dt}")
        self.P0 = P0_SCALE * np.eye(2) if self.P0 is None else _spd(self.P0, "P0", where)
        nb = self.burn_in
        if isinstance(nb, bool) or not isinstance(nb, (int, np.integer)) or nb < 0:
            raise ValueError(f"{where}field 'burn_in': expected an integer >= 0, got {self.burn_in!r}")
        self.burn_in = int(self.burn_in)
        if self.fit_info is not None and not isinstance(self.fit_info, dict):
            raise ValueError(f"{where}field 'fit_info': expected an object or null, got {self.fit_info!r}")

    # ---- matrices and views for other libraries ----

    @property
    def A(self) -> np.ndarray:
        """State matrix of eq. (4), ``[[1, 0], [a, 1-a]]``."""
        return np.array([[1.0, 0.0], [self.a, 1.0 - self.a]])

    @property
    def B(self) -> np.ndarray:
        """Input matrix of eq. (4), ``[[b_h, b_c], [0, 0]]`` [K per step]."""
        return np.array([[self.b_h, self.b_c], [0.0, 0.0]])

    @property
    def C(self) -> np.ndarray:
        """Output matrix of eq. (4), ``[[0, 1]]``."""
        return np.array([[0.0, 1.0]])

    @property
    def params(self) -> np.ndarray:
        """The six estimated numbers ``[a, b_h, b_c, q1, q2, R]`` (``q1, q2`` = diagonal of Q)."""
        return np.array([self.a, self.b_h, self.b_c, self.Q[0, 0], self.Q[1, 1], self.R])

    def to_control(self):
        """The model as a discrete python-control ``StateSpace`` with sampling time ``dt``."""
        import control

        return control.ss(self.A, self.B, self.C, np.zeros((1, 2)), self.dt, inputs=["u_heat", "u_cool"],
                          outputs=["T_feed"], states=["x1", "x2"], name="linear_eq4")

    def to_casadi(self) -> dict[str, ca.Function]:
        """CasADi functions for the MPC: ``"f": (x[2], u[2]) -> x_next`` and ``"g": x -> y`` (eq. 4)."""
        x = ca.SX.sym("x", 2)
        u = ca.SX.sym("u", 2)
        # x_{k+1} = A x_k + B u_k
        x_next = ca.DM(self.A) @ x + ca.DM(self.B) @ u
        # y_k = C x_k
        y = ca.DM(self.C) @ x
        return {"f": ca.Function("f", [x, u], [x_next], ["x", "u"], ["x_next"]),
                "g": ca.Function("g", [x], [y], ["x"], ["y"])}

    def kalman_filter(self, y0: float | None = None, *, x0: Any = None, P0: Any = None) -> KalmanFilter:
        """The state estimator of the linear MPC: a filterpy ``KalmanFilter`` with this noise model.

        Parameters
        ----------
        y0 : float, optional
            First measurement; the filter starts at ``x = [y0, y0]'`` (the likelihood's convention).
        x0 : array_like (2,), optional
            Initial predicted state instead of ``[y0, y0]'``.
        P0 : array_like (2, 2), optional
            Initial covariance; default the model's ``P0``.

        Returns
        -------
        filterpy.kalman.KalmanFilter
            ``F = A``, ``B = B``, ``H = C``, ``Q = Q``, ``R = [[R]]``, ``x`` (2, 1), ``P``. Use it per
            row k as ``kf.update(y_k)`` (then ``kf.y`` = e_k, ``kf.S`` = S_k, ``kf.x`` = x_{k|k} for the
            MPC) and ``kf.predict(u=u_k)``. ``predict`` also accepts a flat (2,) ``u`` (see
            ``_KalmanFilterEq4``).
        """
        if x0 is None:
            if y0 is None:
                raise ValueError("kalman_filter: give the first measurement y0 (or an initial state x0)")
            x0 = [_real(y0, "y0", ""), float(y0)]
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (2,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"kalman_filter: x0 must be a finite (2,) array, got {x0!r}")
        kf = _KalmanFilterEq4(dim_x=2, dim_z=1, dim_u=2)
        kf.F = self.A
        kf.B = self.B
        kf.H = self.C
        kf.Q = self.Q.copy()
        kf.R = np.array([[self.R]])
        kf.x = x0.reshape(2, 1)
        kf.P = (self.P0 if P0 is None else _spd(P0, "P0", "kalman_filter: ")).copy()
        return kf

    # ---- simulation ----

    def step(self, x: Any, u: Any) -> np.ndarray:
        """Noise-free step of eq. (4): ``x_next = A x + B u``."""
        return self.A @ np.asarray(x, dtype=float) + self.B @ np.asarray(u, dtype=float)

    def output(self, x: Any) -> float:
        """Noise-free output of eq. (4): ``y = C x`` [degC]."""
        return float(np.asarray(x, dtype=float)[1])

    def simulate(self, u: Any, x0: Any,
                 rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Simulate eq. (4) open loop over the inputs ``u`` (N, 2).

        Parameters
        ----------
        u : array_like (N, 2)
            Inputs ``[u_heat, u_cool]`` per step.
        x0 : array_like (2,)
            Initial state [degC].
        rng : numpy.random.Generator, optional
            If given, process noise ~ N(0, Q) and measurement noise ~ N(0, R) are added; otherwise the
            simulation is noise-free.

        Returns
        -------
        x : ndarray (N + 1, 2)
            States x_0 .. x_N.
        y : ndarray (N,)
            Outputs y_0 .. y_{N-1}, aligned with ``u`` (row k = (y_k, u_k)).
        """
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[1] != 2:
            raise ValueError(f"simulate: u must have shape (N, 2), got {u.shape}")
        x = np.empty((len(u) + 1, 2))
        x[0] = np.asarray(x0, dtype=float)
        if rng is None:
            w, v = np.zeros((len(u), 2)), np.zeros(len(u))
        else:
            # n_k = L z_k with Q = L L' and z_k ~ N(0, I); n^y_k = sqrt(R) z'_k
            w = rng.standard_normal((len(u), 2)) @ np.linalg.cholesky(self.Q).T
            v = rng.standard_normal(len(u)) * math.sqrt(self.R)
        for k in range(len(u)):
            # x_{k+1} = A x_k + B u_k + n_k
            x[k + 1] = self.A @ x[k] + self.B @ u[k] + w[k]
        # y_k = C x_k + n^y_k
        y = x[:-1, 1] + v
        return x, y

    # ---- the likelihood and its filter ----

    def _records(self, experiments: Any, burn_in: int | None, x0: Any) -> list[_Record]:
        nb = self.burn_in if burn_in is None else burn_in
        return _records(_validate(experiments, self.dt, nb, for_fit=False), nb, x0)

    def innovations(self, experiments: Any, *, burn_in: int | None = None, x0: Any = None,
                    P0: Any = None) -> list[Innovations]:
        """Run the likelihood's Kalman recursion over each experiment and return its innovations.

        Same arguments as :meth:`log_likelihood`; one :class:`Innovations` per experiment.
        """
        P0 = self.P0 if P0 is None else _spd(P0, "P0", "innovations: ")
        out = []
        for rec in self._records(experiments, burn_in, x0):
            s_all, o = _kf_roll(rec.n)(_s0(rec.x0, P0), rec.D, ca.repmat(ca.DM(self.params), 1, rec.n))
            s_all, o = np.array(s_all), np.array(o)
            # column k of s_all is the prior of row k+1; the prior of row 0 is x0
            x_prior = np.vstack([rec.x0, s_all[0:2, :-1].T])
            out.append(Innovations(o[0], o[1], x_prior, rec.D[3] > 0))
        return out

    def log_likelihood(self, experiments: Any, *, burn_in: int | None = None, x0: Any = None,
                       P0: Any = None) -> float:
        r"""Gaussian log-likelihood of the experiments, the objective of :func:`fit_mle`.

        .. math::

            \log L = -\tfrac12 \sum_i \sum_{k \ge n_b} \big( e_k^2 / S_k + \log S_k + \log 2\pi \big)

        Parameters
        ----------
        experiments : DataFrame or list of DataFrame
            Resampled experiments (columns t, T_feed, u_heat, u_cool at ``dt``).
        burn_in : int, optional
            Rows per experiment left out of the sum (default: the model's ``burn_in``).
        x0 : array_like (2,) or (n_experiments, 2), optional
            Initial predicted state(s); default ``[y_0, y_0]`` of each experiment.
        P0 : array_like (2, 2), optional
            Initial covariance; default the model's ``P0``.

        Returns
        -------
        float
            log L, including the :math:`-\tfrac12 \log 2\pi` per counted sample.
        """
        nb = self.burn_in if burn_in is None else burn_in
        recs = self._records(experiments, nb, x0)
        P0 = self.P0 if P0 is None else _spd(P0, "P0", "log_likelihood: ")
        n = sum(rec.n - nb for rec in recs)
        # with numeric p the CasADi graph is evaluated right away (a DM comes back)
        nll = float(_nll_expr(recs, ca.DM(self.params), P0))
        return -(nll + 0.5 * n * math.log(2.0 * math.pi))

    def predict(self, experiment: pd.DataFrame, *, burn_in: int | None = None) -> pd.DataFrame:
        """One-step-ahead and open-loop predictions of ``T_feed`` on one experiment.

        ``y_one_step`` is the Kalman prediction :math:`C \\hat x_{k|k-1}` (uses y up to k-1).
        ``y_open_loop`` runs the filter over the burn-in only, then simulates eq. (4) noise-free with the
        measured inputs from :math:`\\hat x_{n_b|n_b-1}` (NaN during the burn-in).

        Returns
        -------
        DataFrame
            Columns ``t``, ``T_feed`` (measured), ``y_one_step``, ``y_open_loop``.
        """
        nb = self.burn_in if burn_in is None else burn_in
        inn = self.innovations(experiment, burn_in=nb)[0]
        u = experiment[["u_heat", "u_cool"]].to_numpy(dtype=float)
        x_sim, _ = self.simulate(u[nb:], inn.x_prior[nb])
        y_open = np.concatenate([np.full(nb, np.nan), x_sim[:-1, 1]])
        return pd.DataFrame({"t": experiment["t"].to_numpy(dtype=float),
                             "T_feed": experiment["T_feed"].to_numpy(dtype=float),
                             "y_one_step": inn.x_prior[:, 1], "y_open_loop": y_open})

    def summary(self) -> pd.DataFrame:
        """Estimates and standard errors (if fitted) of ``a, b_h, b_c, q1, q2, R``."""
        se = (self.fit_info or {}).get("std_errors", {})
        std = [np.nan if se.get(n) is None else se[n] for n in PARAM_NAMES]
        return pd.DataFrame({"estimate": self.params, "std_error": std}, index=list(PARAM_NAMES))

    # ---- persistence ----

    def to_dict(self) -> dict:
        """JSON-ready fields (see :meth:`save`)."""
        return {"kind": KIND, "format_version": FORMAT_VERSION, "equation": "paper eq. (4)",
                "dt": self.dt, "a": self.a, "b_h": self.b_h, "b_c": self.b_c, "Q": self.Q.tolist(),
                "R": self.R, "P0": self.P0.tolist(), "burn_in": self.burn_in,
                "x0_rule": "x_{0|-1} = [y_0, y_0] per experiment", "fit_info": self.fit_info}

    def save(self, path: str | Path, data_files: Sequence[str | Path] = ()) -> Path:
        """Write the model as JSON (atomically), with the data files it was fitted on and their SHA-256.

        Parameters
        ----------
        path : str or Path
            Destination, e.g. ``models/linear.json``; relative paths are taken from the repository root.
        data_files : sequence of str or Path
            Files the model was fitted on; each must exist. Stored relative to the repository root when
            inside it.

        Returns
        -------
        Path
            The written file.
        """
        files = []
        for f in data_files:
            fp = paths.resolve(f)
            if not fp.is_file():
                raise ValueError(f"save: data file {str(f)!r} does not exist")
            try:
                name = fp.resolve().relative_to(paths.ROOT).as_posix()
            except ValueError:
                name = fp.resolve().as_posix()
            files.append({"path": name, "sha256": io.sha256_file(fp)})
        return io.write_json(paths.resolve(path), {**self.to_dict(), "data_files": files})

    @classmethod
    def load(cls, path: str | Path, *, verify_data: bool = False) -> LinearModel:
        """Read a model written by :meth:`save`, validating every field.

        Parameters
        ----------
        path : str or Path
            The JSON file (relative paths from the repository root).
        verify_data : bool
            Also recompute the SHA-256 of the listed data files and require a match.

        Raises
        ------
        ValueError
            Naming the file and the field, on a corrupt, truncated, mismatched or stale file.
        """
        fp = paths.resolve(path)
        where = f"{fp}: "
        try:
            obj = json.loads(fp.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValueError(f"{where}no such model file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{where}not valid JSON (truncated or corrupt file?): {err}") from None
        if not isinstance(obj, dict):
            raise ValueError(f"{where}expected a JSON object, got {type(obj).__name__}")
        if obj.get("kind") != KIND:
            raise ValueError(f"{where}field 'kind' is {obj.get('kind')!r}, expected {KIND!r} (a file of "
                             "another model kind?)")
        if obj.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{where}field 'format_version' is {obj.get('format_version')!r}, expected "
                             f"{FORMAT_VERSION}")
        for name in ("dt", "a", "b_h", "b_c", "Q", "R", "P0", "burn_in", "fit_info", "data_files"):
            if name not in obj:
                raise ValueError(f"{where}field {name!r} is missing")
        model = cls.__new__(cls)
        for name in ("a", "b_h", "b_c", "Q", "R", "dt", "P0", "burn_in", "fit_info"):
            setattr(model, name, obj[name])
        model._check(where)
        files = obj["data_files"]
        if not isinstance(files, list) or not all(
                isinstance(e, dict) and isinstance(e.get("path"), str) and isinstance(e.get("sha256"), str)
                for e in files):
            raise ValueError(f"{where}field 'data_files': expected a list of {{'path', 'sha256'}} objects")
        if verify_data:
            for e in files:
                dp = paths.resolve(e["path"])
                if not dp.is_file():
                    raise ValueError(f"{where}field 'data_files': {e['path']} does not exist")
                if io.sha256_file(dp) != e["sha256"]:
                    raise ValueError(f"{where}field 'data_files': {e['path']} changed since the fit "
                                     "(SHA-256 mismatch); refit the model")
        model.data_files = files
        return model


# --------------------------------------------------------------------------------------------------------
# Maximum-likelihood fit
# --------------------------------------------------------------------------------------------------------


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


def fit_mle(experiments: Any, *, burn_in: int = BURN_IN, P0: Any = None, dt: float = DT,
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
    P0 = P0_SCALE * np.eye(2) if P0 is None else _spd(P0, "P0", "fit_mle: ")
    recs = _records(data, burn_in, None)
    n_counted = sum(rec.n - burn_in for rec in recs)

    p0 = _initial_guess(data) if initial is None else initial.params
    # inverse of _natural
    theta0 = np.array([math.log(p0[0] / (1 - p0[0])), math.log(p0[1]), math.log(-p0[2]), *np.log(p0[3:])])
    theta = ca.MX.sym("theta", 6)
    nlp = {"x": theta, "f": _nll_expr(recs, _natural(theta), P0)}
    # bounds on theta keep the filter away from round-off trouble: a in [6e-6, 1 - 6e-6], |b| in [1e-6, 1e3]
    # K per step, variances in [1e-14, 1e4] K^2; an optimum on a bound is reported as a warning below.
    lbx = [-12.0, math.log(1e-6), math.log(1e-6)] + [math.log(1e-14)] * 3
    ubx = [12.0, math.log(1e3), math.log(1e3)] + [math.log(1e4)] * 3
    opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.max_iter": 200,
            "ipopt.tol": 1e-9}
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
