r"""The paper's linear TCU model, eq. (4), with its noise model and its filterpy Kalman filter.

Model (paper eq. 4), one step per resampled row, :math:`\tau_t = 6` s:

.. math::

    x_{k+1} = A x_k + B u_k + n_k, \qquad y_k = C x_k + n^y_k,

    A = \begin{bmatrix} 1 & 0 \\ a & 1-a \end{bmatrix}, \quad
    B = \begin{bmatrix} b_h & b_c \\ 0 & 0 \end{bmatrix}, \quad
    C = \begin{bmatrix} 0 & 1 \end{bmatrix},

with :math:`u_k = [u^{heat}_k, u^{cool}_k]'`, :math:`y_k = T^{feed}_k`, process noise
:math:`n_k = [n_1, n_2]' \sim \mathcal N(0, Q)` and measurement noise :math:`n^y_k \sim \mathcal N(0, R)`.
:math:`x^1` is an integrator (the heater/cooler side temperature), :math:`x^2` the feed temperature.

Two optional structures beyond the paper (``docs/linear_loss.md``; the defaults are the paper's model):

* **Absent cooler.** ``b_c = 0`` exactly marks a unit without cooling valve: :math:`u^{cool}` has no effect
  and the MPC keeps it at 0. Any other ``b_c`` must be negative, as in the paper.
* **Heat loss toward** :math:`T_{loss}`: with ``T_loss`` given, the first row of eq. (4) becomes
  :math:`x^1_{k+1} = x^1_k + b_h u^{heat}_k + b_c u^{cool}_k - \ell (x^1_k - T_{loss}) + n_1`, i.e.
  :math:`A_{11} = 1 - \ell` and the affine term :math:`c = [\ell T_{loss}, 0]'`:
  :math:`x_{k+1} = A x_k + B u_k + c + n_k`.

The likelihood and its filter conventions are in :mod:`~tcu_lib.models.linear.likelihood`, the
maximum-likelihood fit in :mod:`~tcu_lib.models.linear.fit`; ``docs/linear_mle.md`` explains both.
The model file (:meth:`LinearModel.save`) is JSON with the fields, the fit's report and the SHA-256 of the
data files it was fitted on; a model with the loss term is written as format version 2 (with a ``loss``
object), so that a reader of version 1 refuses it instead of dropping the term.

The noise-free dynamics on numpy arrays are :meth:`LinearModel.step` and :meth:`LinearModel.rollout` (one
start state or many); ``simulate``, ``predict`` and the open-loop comparison of Fig. 7
(:mod:`tcu_lib.study.compare`) run them. The CasADi form for the MPC is :meth:`LinearModel.to_casadi`; the
Kalman filters (this module's, the likelihood's) add their correction to the same prediction
:math:`A x + B u + c`.

Length: about 700 lines. The class keeps the model, its filter, simulation, exports and its file format in
one place (each optional structure touches all of them); the likelihood and the fit are in their own modules.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pandas as pd
from filterpy.kalman import KalmanFilter

from ... import io, paths
from ...settings import MODEL_PERIOD_S
from .likelihood import Innovations, _kf_roll, _nll_expr, _Record, _records, _s0, _validate

#: Value of the ``kind`` field of a saved linear model (other model kinds use other values).
KIND = "tcu_lib.linear.LinearModel"  # a format tag, kept from the first release of the file format
#: Version of the JSON layout :meth:`LinearModel.save` writes for the paper's model (also without cooler).
FORMAT_VERSION = 1
#: Version written for a model with the heat-loss term (the ``loss`` object); :meth:`LinearModel.load` reads
#: both.
FORMAT_VERSION_LOSS = 2
#: Default initial covariance P_0 = P0_SCALE * I [K^2]: a 10 K standard deviation for both states.
P0_SCALE = 100.0
#: Default burn-in: samples at the start of each experiment that are filtered but not counted [-].
BURN_IN = 10
#: Names of the six estimated parameters, in the order of fit_info["covariance"].
PARAM_NAMES = ("a", "b_h", "b_c", "q1", "q2", "R")
#: Names of the two parameters of the heat-loss term, after PARAM_NAMES in a loss model.
LOSS_NAMES = ("ell", "T_loss")
#: The two inputs, in the order of u.
INPUT_NAMES = ("u_heat", "u_cool")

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
    """filterpy's KalmanFilter; ``predict`` also takes ``u`` as a flat (2,) array and adds an affine term.

    filterpy keeps ``x`` as a (2, 1) column; ``predict(u=...)`` with a flat (2,) ``u`` would broadcast
    ``F x + B u`` to a (2, 2) array silently. Reshaping ``u`` to a column here removes that trap. ``c``
    (None, or the (2, 1) constant of a model with the heat-loss term) is added to the predicted state:
    ``x = F x + B u + c``. With ``c = None`` nothing else changes.
    """

    c: np.ndarray | None = None
    x: np.ndarray  # (2, 1), set by filterpy
    x_prior: np.ndarray

    def predict(self, u=None, B=None, F=None, Q=None):
        """filterpy's ``KalmanFilter.predict`` (x = Fx + Bu (+ c), P = FPF' + Q) with ``u`` made a column."""
        if u is not None:
            u = np.asarray(u, dtype=float).reshape(-1, 1)
        super().predict(u=u, B=B, F=F, Q=Q)
        if self.c is not None:
            # x_{k+1|k} = A x_{k|k} + B u_k + c  (the affine term of the heat loss)
            self.x = self.x + self.c
            self.x_prior = self.x.copy()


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
        Cooling effect per step at full cooling, < 0 [K per 6 s step]; exactly 0 for a unit without cooling
        valve (the input is absent: no effect, and the MPC keeps it at 0).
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
    ell : float
        Heat-loss rate toward ``T_loss``, :math:`0 \le \ell < a` [1 per 6 s step]; must be 0 (the paper's
        model) when ``T_loss`` is None.
    T_loss : float or None
        Temperature the heater-side state relaxes to without input [degC]; None (default) for the paper's
        model without the loss term.

    Notes
    -----
    ``nx = 2`` states ``x = [x^1, x^2]`` [degC], inputs ``u = [u_heat, u_cool]`` in [0, 1], output
    ``y = T_feed`` [degC]. The module docstring states the filter's timing and initialisation. With the loss
    term (``T_loss`` given):

    .. math::

        x^1_{k+1} = x^1_k + b_h u^{heat}_k + b_c u^{cool}_k - \ell (x^1_k - T_{loss}) + n_1

    ``ell < a`` labels the two poles :math:`1 - \ell` and :math:`1 - a` (the input-output map is the same
    with their roles swapped; ``docs/linear_loss.md``).
    """

    a: float
    b_h: float
    b_c: float
    Q: np.ndarray
    R: float
    dt: float = MODEL_PERIOD_S
    P0: Any = None  # (2, 2) array after validation; None selects the default P0_SCALE * I
    burn_in: int = BURN_IN
    fit_info: dict | None = field(default=None, compare=False)
    #: data files of the fit as saved/loaded: [{"path": ..., "sha256": ...}] (set by :meth:`load`)
    data_files: list = field(default_factory=list, compare=False)
    ell: float = 0.0
    T_loss: float | None = None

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
        if self.b_c == 0.0:
            self.b_c = 0.0  # absent cooler (also normalises -0.0)
        elif not self.b_c < 0.0:
            raise ValueError(f"{where}field 'b_c': cooling must lower the temperature (b_c < 0), or be "
                             f"absent (b_c = 0 exactly, a unit without cooling valve), got {self.b_c}")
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
        self.ell = _real(self.ell, "ell", where)
        if self.T_loss is None:
            if self.ell != 0.0:
                raise ValueError(f"{where}field 'ell': a heat-loss rate needs the loss temperature T_loss "
                                 f"(the model without loss term has ell = 0), got ell = {self.ell} with "
                                 "T_loss None")
            self.ell = 0.0
        else:
            self.T_loss = _real(self.T_loss, "T_loss", where)
            if not 0.0 <= self.ell < self.a:
                raise ValueError(f"{where}field 'ell': the heat-loss rate must satisfy 0 <= ell < a = "
                                 f"{self.a:g} per step (ell >= a swaps the roles of the two poles), got "
                                 f"{self.ell}")

    # ---- structure ----

    @property
    def has_loss(self) -> bool:
        """True for the model with the heat-loss term (``T_loss`` given)."""
        return self.T_loss is not None

    @property
    def absent_inputs(self) -> tuple[str, ...]:
        """Names of the absent inputs: ``("u_cool",)`` when ``b_c == 0``, else ``()``."""
        return ("u_cool",) if self.b_c == 0.0 else ()

    @property
    def u_max(self) -> np.ndarray:
        """Upper bounds of the inputs for the MPC: 1, or 0 for an absent input [-]."""
        return np.array([1.0, 0.0 if self.b_c == 0.0 else 1.0])

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of :attr:`params`: ``a, b_h, b_c, q1, q2, R`` (then ``ell, T_loss`` with the loss term)."""
        return PARAM_NAMES + (LOSS_NAMES if self.has_loss else ())

    # ---- matrices and views for other libraries ----

    @property
    def A(self) -> np.ndarray:
        """State matrix of eq. (4), ``[[1 - ell, 0], [a, 1-a]]`` (``ell = 0``: the paper's integrator)."""
        return np.array([[1.0 - self.ell, 0.0], [self.a, 1.0 - self.a]])

    @property
    def c(self) -> np.ndarray:
        """Affine term of the dynamics, ``[ell T_loss, 0]`` [K per step] (zero without the loss term)."""
        return np.array([self.ell * self.T_loss if self.T_loss is not None else 0.0, 0.0])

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
        """The estimated numbers ``[a, b_h, b_c, q1, q2, R]`` (``q1, q2`` = diagonal of Q), then
        ``[ell, T_loss]`` with the loss term (order :attr:`param_names`)."""
        base = np.array([self.a, self.b_h, self.b_c, self.Q[0, 0], self.Q[1, 1], self.R])
        return np.concatenate([base, [self.ell, self.T_loss]]) if self.T_loss is not None else base

    def _filter_params(self) -> np.ndarray:
        """The likelihood filter's parameters: ``[a, b_h, b_c, q1, q2, R]`` (+ ``ell, ell T_loss``)."""
        base = np.array([self.a, self.b_h, self.b_c, self.Q[0, 0], self.Q[1, 1], self.R])
        return np.concatenate([base, [self.ell, self.c[0]]]) if self.has_loss else base

    def to_control(self):
        """The model as a discrete python-control ``StateSpace`` with sampling time ``dt``.

        With the loss term the system has a third input ``"one"``, to be held at 1: its column is the affine
        term :attr:`c` (python-control's ``StateSpace`` is linear).
        """
        import control  # type: ignore[import-untyped]  # python-control ships no type information

        if self.has_loss:
            return control.ss(self.A, np.column_stack([self.B, self.c]), self.C, np.zeros((1, 3)), self.dt,
                              inputs=["u_heat", "u_cool", "one"], outputs=["T_feed"], states=["x1", "x2"],
                              name="linear_eq4_loss")
        return control.ss(self.A, self.B, self.C, np.zeros((1, 2)), self.dt, inputs=["u_heat", "u_cool"],
                          outputs=["T_feed"], states=["x1", "x2"], name="linear_eq4")

    def to_casadi(self) -> dict[str, ca.Function]:
        """CasADi functions for the MPC: ``"f": (x[2], u[2]) -> x_next`` and ``"g": x -> y`` (eq. 4).

        With the loss term ``f`` is affine: ``x_next = A x + B u + c``.
        """
        x = ca.SX.sym("x", 2)
        u = ca.SX.sym("u", 2)
        # x_{k+1} = A x_k + B u_k (+ c with the loss term)
        x_next = ca.DM(self.A) @ x + ca.DM(self.B) @ u
        if self.has_loss:
            x_next = x_next + ca.DM(self.c)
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
            MPC) and ``kf.predict(u=u_k)``. ``predict`` also accepts a flat (2,) ``u`` and, with the loss
            term, adds the affine term ``kf.c`` = :attr:`c` (see ``_KalmanFilterEq4``).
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
        if self.has_loss:
            kf.c = self.c.reshape(2, 1)
        return kf

    # ---- simulation ----

    def step(self, x: Any, u: Any, noise: Any = None) -> np.ndarray:
        r"""One step of eq. (4), :math:`x_{k+1} = A x_k + B u_k + c + n_k`, for one state or many at once.

        The model's simulation on numpy arrays: :meth:`rollout` repeats this step, and :meth:`simulate`,
        :meth:`predict` and :func:`tcu_lib.study.compare.open_loop_predictions` run :meth:`rollout`. (The
        Kalman filters write the same prediction with their correction in their own code: ``kalman_filter``'s
        predict, the likelihood's CasADi recursion, the steady-gain predictors of
        :func:`~tcu_lib.models.linear.als.innovations` and of the monitor.)

        Parameters
        ----------
        x : array_like (2,) or (W, 2)
            State :math:`x_k` [degC], or W states (one per row).
        u : array_like (2,) or (W, 2)
            Input :math:`u_k = [u^{heat}_k, u^{cool}_k]` [-], broadcast against ``x``.
        noise : array_like (2,) or (W, 2), optional
            Process noise :math:`n_k` [K]; default none (the noise-free step).

        Returns
        -------
        ndarray (2,) or (W, 2)
            :math:`x_{k+1}`, computed as ``x @ A.T + u @ B.T``, then ``+ c`` with the loss term (:attr:`c`;
            without it nothing is added), then ``+ noise`` (added to ``c`` first).

        Raises
        ------
        ValueError
            ``x``, ``u`` or ``noise`` not of shape (2,) or (W, 2).

        Notes
        -----
        One state and W >= 2 states at once agree to round-off, not always to the last bit: numpy evaluates
        ``x @ A.T`` of one state (also of shape (1, 2)) as a matrix-vector product and of several as a matrix
        product (BLAS gemv and gemm, which may round differently).
        """
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        for name, v in (("x", x), ("u", u)):
            if v.ndim not in (1, 2) or v.shape[-1] != 2:
                raise ValueError(f"step: {name} must have shape (2,) or (W, 2), got {v.shape}")
        # x_{k+1} = A x_k + B u_k
        x_next = x @ self.A.T + u @ self.B.T
        if noise is not None:
            noise = np.asarray(noise, dtype=float)
            if noise.ndim not in (1, 2) or noise.shape[-1] != 2:
                raise ValueError(f"step: noise must have shape (2,) or (W, 2), got {noise.shape}")
            # + c + n_k (the affine term of the loss added to the noise first)
            return x_next + (noise + self.c if self.has_loss else noise)
        # + c (the affine term of the heat loss)
        return x_next + self.c if self.has_loss else x_next

    def rollout(self, x0: Any, u: Any, noise: Any = None) -> np.ndarray:
        r"""States of eq. (4) from ``x0`` under the inputs ``u``, from one start state or from many at once.

        :math:`x_{k+1} = A x_k + B u_k + c + n_k` (:meth:`step`), :math:`k = 0 .. N-1`; noise-free unless
        ``noise`` is given. The output of state :math:`x_k` is :math:`y_k = C x_k` = ``x[..., k, 1]``.

        Parameters
        ----------
        x0 : array_like (2,) or (W, 2)
            Start state :math:`x_0` [degC], or W start states (one per row).
        u : array_like (N, 2) or (W, N, 2)
            Inputs :math:`u_0 .. u_{N-1}` [-]: one sequence (for every start state), or one per start state.
        noise : array_like, optional
            Process noise :math:`n_0 .. n_{N-1}` [K] of the shape of the states' steps, (N, 2) or (W, N, 2)
            (:meth:`simulate` draws it); default none.

        Returns
        -------
        ndarray (N + 1, 2) or (W, N + 1, 2)
            States :math:`x_0 .. x_N` (``x[..., 0, :]`` = ``x0``).

        Raises
        ------
        ValueError
            ``x0``, ``u`` or ``noise`` of another shape (the message names the parameter and the shape
            expected).

        Examples
        --------
        Without input the loss alone relaxes :math:`x^1` toward :math:`T_{loss}` (here by 1 % of the gap per
        step) and :math:`x^2` follows it:

        >>> import numpy as np
        >>> m = LinearModel(a=0.5, b_h=0.7, b_c=-2.0, Q=np.eye(2), R=0.01, ell=0.01, T_loss=20.0)
        >>> m.rollout([60.0, 60.0], np.zeros((2, 2))).round(6).tolist()
        [[60.0, 60.0], [59.6, 60.0], [59.204, 59.8]]
        >>> m.rollout([[60.0, 60.0], [20.0, 20.0]], np.zeros((2, 2)))[1, -1].tolist()  # T_loss: at rest
        [20.0, 20.0]
        """
        x0, u = np.asarray(x0, dtype=float), np.asarray(u, dtype=float)
        if x0.ndim not in (1, 2) or x0.shape[-1] != 2:
            raise ValueError(f"rollout: x0 must have shape (2,) or (W, 2), got {x0.shape}")
        if u.ndim not in (2, 3) or u.shape[-1] != 2 or (u.ndim == 3 and (x0.ndim != 2 or len(u) != len(x0))):
            starts = f"W = {len(x0)}" if x0.ndim == 2 else "x0 is one state"
            raise ValueError(f"rollout: u must have shape (N, 2), or (W, N, 2) with one sequence per start "
                             f"state of x0 ({starts}), got {u.shape}")
        lead, n = x0.shape[:-1], u.shape[-2]
        if noise is not None:
            noise = np.asarray(noise, dtype=float)
            if noise.shape != (*lead, n, 2):
                raise ValueError(f"rollout: noise must have shape {(*lead, n, 2)} (one n_k per step and "
                                 f"start state), got {noise.shape}")
        x = np.empty((*lead, n + 1, 2))
        x[..., 0, :] = x0
        for k in range(n):
            # x_{k+1} = A x_k + B u_k + c (+ n_k)
            n_k = None if noise is None else noise[..., k, :]
            x[..., k + 1, :] = self.step(x[..., k, :], u[..., k, :], n_k)
        return x

    def output(self, x: Any) -> float:
        """Noise-free output of eq. (4): ``y = C x`` [degC]."""
        return float(np.asarray(x, dtype=float)[1])

    def simulate(self, u: Any, x0: Any,
                 rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Simulate eq. (4) open loop over the inputs ``u`` (N, 2): :meth:`rollout` with, optionally, noise.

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

        Raises
        ------
        ValueError
            ``u`` not of shape (N, 2), or ``x0`` not of shape (2,).
        """
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[1] != 2:
            raise ValueError(f"simulate: u must have shape (N, 2), got {u.shape}")
        if np.shape(x0) != (2,):
            raise ValueError(f"simulate: x0 must have shape (2,), got {np.shape(x0)}")
        if rng is None:
            x = self.rollout(x0, u)  # x_{k+1} = A x_k + B u_k (+ c)
            return x, x[:-1, 1].copy()  # y_k = C x_k
        # n_k = L z_k with Q = L L' and z_k ~ N(0, I); n^y_k = sqrt(R) z'_k
        w = rng.standard_normal((len(u), 2)) @ np.linalg.cholesky(self.Q).T
        v = rng.standard_normal(len(u)) * math.sqrt(self.R)
        # x_{k+1} = A x_k + B u_k (+ c) + n_k
        x = self.rollout(x0, u, w)
        # y_k = C x_k + n^y_k
        return x, x[:-1, 1] + v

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
            roll = _kf_roll(rec.n, True) if self.has_loss else _kf_roll(rec.n)
            s_all, o = roll(_s0(rec.x0, P0), rec.D, ca.repmat(ca.DM(self._filter_params()), 1, rec.n))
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
        nll = float(_nll_expr(recs, ca.DM(self._filter_params()), P0, self.has_loss))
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
        """Estimates and standard errors (if fitted) of :attr:`param_names` (NaN: fixed, or on an edge)."""
        se = (self.fit_info or {}).get("std_errors", {})
        std = [np.nan if se.get(n) is None else se[n] for n in self.param_names]
        return pd.DataFrame({"estimate": self.params, "std_error": std}, index=list(self.param_names))

    # ---- persistence ----

    def to_dict(self) -> dict:
        """JSON-ready fields (see :meth:`save`); the optional structures add ``absent_inputs``, ``loss``."""
        d = {"kind": KIND, "format_version": FORMAT_VERSION_LOSS if self.has_loss else FORMAT_VERSION,
             "equation": ("paper eq. (4) with the heat loss -ell (x1 - T_loss)" if self.has_loss
                          else "paper eq. (4)"),
             "dt": self.dt, "a": self.a, "b_h": self.b_h, "b_c": self.b_c, "Q": self.Q.tolist(),
             "R": self.R, "P0": self.P0.tolist(), "burn_in": self.burn_in,
             "x0_rule": "x_{0|-1} = [y_0, y_0] per experiment", "fit_info": self.fit_info}
        if self.absent_inputs:
            d["absent_inputs"] = list(self.absent_inputs)
        if self.has_loss:
            d["loss"] = {"ell": self.ell, "T_loss": self.T_loss, "units": "ell: 1 per step, T_loss: degC"}
        return d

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
        files = io.file_records(data_files, f"LinearModel.save: {paths.resolve(path)}")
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
        version = obj.get("format_version")
        if version not in (FORMAT_VERSION, FORMAT_VERSION_LOSS) or isinstance(version, bool):
            raise ValueError(f"{where}field 'format_version' is {version!r}, expected {FORMAT_VERSION} (or "
                             f"{FORMAT_VERSION_LOSS} for a model with the heat-loss term)")
        for name in ("dt", "a", "b_h", "b_c", "Q", "R", "P0", "burn_in", "fit_info", "data_files"):
            if name not in obj:
                raise ValueError(f"{where}field {name!r} is missing")
        model = cls.__new__(cls)
        for name in ("a", "b_h", "b_c", "Q", "R", "dt", "P0", "burn_in", "fit_info"):
            setattr(model, name, obj[name])
        model.ell, model.T_loss = 0.0, None
        if (version == FORMAT_VERSION_LOSS) != ("loss" in obj):
            raise ValueError(f"{where}field 'loss': format_version {version} "
                             + ("requires the 'loss' object" if "loss" not in obj else "has no loss term "
                                f"(a model with the 'loss' object is format_version {FORMAT_VERSION_LOSS})"))
        if "loss" in obj:
            loss = obj["loss"]
            if not isinstance(loss, dict) or not {"ell", "T_loss"} <= set(loss):
                raise ValueError(f"{where}field 'loss': expected an object with 'ell' and 'T_loss', got "
                                 f"{loss!r}")
            model.ell, model.T_loss = loss["ell"], loss["T_loss"]
            if model.T_loss is None:
                raise ValueError(f"{where}field 'T_loss': expected a finite number, got None")
        model._check(where)
        absent = obj.get("absent_inputs", list(model.absent_inputs))
        if absent != list(model.absent_inputs):
            raise ValueError(f"{where}field 'absent_inputs' is {absent!r}, but b_c = {model.b_c} means "
                             f"{list(model.absent_inputs)} (b_c = 0 exactly marks an absent cooler)")
        files = io.check_file_records(obj["data_files"], where, verify=verify_data)
        model.data_files = files
        return model
