r"""State estimation for the MPC (paper Section IV-C), apart from the controller.

* :class:`KalmanEstimator`: the linear model's state :math:`\hat x_{k|k}` of eq. (4) from filterpy's Kalman
  filter with the model's noise covariances (or others given to it).
* :class:`HistoryEstimator`: the NNARX's state of eq. (7) is measured: the last N outputs and the last N
  inputs, recorded as they come.

Both follow :class:`tcu_lib.protocols.Estimator`: ``x = estimator.step(y, u_prev)`` at every controller
tick, with ``u_prev`` the input the loop kept over the previous period (after a discarded solve the previous
input, not the discarded one). Trouble never raises into the loop:

==============================  ==================================================================
situation                       what the estimator does (event prefix, flag)
==============================  ==================================================================
y NaN or infinite               Kalman: update skipped, :math:`\hat x_{k|k} = \hat x_{k|k-1}`; NNARX:
                                the model's one-step prediction replaces the lost sample
                                (``nonfinite_measurement``, LOST_MEASUREMENT); before any finite
                                measurement: no state (None)
estimate not finite             restarted from the measurement (``state_reset``, STATE_RESET)
==============================  ==================================================================
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from ..events import Fallback
from ..models.linear import LinearModel
from ..models.nnarx import NNARX, state_from_history


class KalmanEstimator:
    r"""The linear MPC's state estimate: filterpy's Kalman filter on eq. (4).

    At each tick: :math:`\hat x_{k|k-1} = A \hat x_{k-1|k-1} + B u_{k-1}`, :math:`P = A P A' + Q` (predict
    with the input the loop kept), then the update with :math:`y_k` (Joseph form). The first finite
    measurement starts the filter at :math:`\hat x_{0|-1} = [y_0, y_0]`, the likelihood's convention.

    Parameters
    ----------
    model : LinearModel
        Supplies A, B, C and, unless given here, the noise covariances.
    Q : array_like (2, 2), optional
        Process noise covariance of the filter [K^2]; default the model's.
    R : float, optional
        Measurement noise variance of the filter [K^2]; default the model's.

    Attributes
    ----------
    kf : filterpy.kalman.KalmanFilter or None
        The filter (None before the first finite measurement).
    info : dict
        ``x1_hat``, ``x2_hat`` [degC] of the last step.

    Examples
    --------
    >>> est = KalmanEstimator(LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01))
    >>> est.step(40.0, np.zeros(2)).round(3).tolist()
    [40.0, 40.0]
    """

    def __init__(self, model: LinearModel, *, Q: Any = None, R: float | None = None) -> None:
        if not isinstance(model, LinearModel):
            raise ValueError(f"KalmanEstimator: model must be a LinearModel, got {type(model).__name__}")
        self.model = model
        self.Q = None if Q is None else np.asarray(Q, dtype=float)
        self.R = None if R is None else float(R)
        if self.Q is not None or self.R is not None:
            # a copy of the model with the filter's covariances, validated like any model's
            import dataclasses

            self._filter_model = dataclasses.replace(model, Q=model.Q if self.Q is None else self.Q,
                                                     R=model.R if self.R is None else self.R)
        else:
            self._filter_model = model
        self.reset()

    def reset(self) -> None:
        """Forget the filter (it restarts at the next finite measurement)."""
        self.kf = None
        self.event = ""
        self.fallback = Fallback.NONE
        self.info: dict[str, float] = {}

    def step(self, y: float, u_prev: Any) -> np.ndarray | None:
        """:math:`\\hat x_{k|k}` after the measurement ``y`` [degC]; None before any finite measurement."""
        y = float(y)
        events: list[str] = []
        flags = Fallback.NONE
        finite_y = math.isfinite(y)
        if not finite_y:
            events.append(f"nonfinite_measurement: y = {y}")
            flags |= Fallback.LOST_MEASUREMENT
        x: np.ndarray | None
        kf = self.kf
        if kf is None and not finite_y:
            x = None
        else:
            if kf is None:
                self.kf = kf = self._filter_model.kalman_filter(y)  # x_{0|-1} = [y_0, y_0]
            else:
                # x_{k|k-1} = A x_{k-1|k-1} + B u_{k-1}, P = A P A' + Q, with the input the loop kept
                kf.predict(u=np.asarray(u_prev, dtype=float))
            if finite_y:
                # x_{k|k} = x_{k|k-1} + K (y_k - C x_{k|k-1})   (filterpy update, Joseph form)
                kf.update(y)
            else:
                events[-1] += "; Kalman update skipped, x_{k|k} = x_{k|k-1}"
            x = np.asarray(kf.x, dtype=float).ravel()
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(kf.P))):
                flags |= Fallback.STATE_RESET
                self.kf = None
                if not finite_y:
                    events.append("state_reset: Kalman estimate not finite; restarts at the next measurement")
                    x = None
                else:
                    events.append("state_reset: Kalman estimate not finite; filter restarted from y")
                    self.kf = kf = self._filter_model.kalman_filter(y)
                    kf.update(y)
                    x = np.asarray(kf.x, dtype=float).ravel()
        self.info = {} if x is None else {"x1_hat": float(x[0]), "x2_hat": float(x[1])}
        self.event = "; ".join(events)
        self.fallback = flags
        return x


class HistoryEstimator:
    r"""The NN-MPC's state, the measured window of eq. (7):
    :math:`x_k = [y_{k-N+1}; u_{k-N}; \dots; y_k; u_{k-1}]`.

    The first finite measurement fills the window: the N past outputs with it, the N past inputs with the
    input that acted before (``u_prev`` of that first step). A lost measurement is replaced by the model's
    one-step prediction :math:`\eta(x_{k-1}, u_{k-1})`.

    Parameters
    ----------
    model : NNARX
        Supplies N and the one-step prediction for lost samples.

    Examples
    --------
    >>> est = HistoryEstimator(NNARX(N=2, hidden=3, seed=0))
    >>> est.step(40.0, np.zeros(2)).tolist()
    [40.0, 0.0, 0.0, 40.0, 0.0, 0.0]
    """

    def __init__(self, model: NNARX) -> None:
        if not isinstance(model, NNARX):
            raise ValueError(f"HistoryEstimator: model must be an NNARX, got {type(model).__name__}")
        self.model = model
        self.N = model.N
        self._eta = model.to_casadi()["eta"]
        self.reset()

    def reset(self) -> None:
        """Forget the record (it restarts at the next finite measurement)."""
        self._y: deque[float] | None = None
        self._u: deque[np.ndarray] | None = None
        self.event = ""
        self.fallback = Fallback.NONE
        self.info: dict[str, float] = {}

    def step(self, y: float, u_prev: Any) -> np.ndarray | None:
        """:math:`x_k` after the measurement ``y`` [degC]; None before any finite measurement."""
        y = float(y)
        u_prev = np.asarray(u_prev, dtype=float).copy()
        events: list[str] = []
        flags = Fallback.NONE
        finite_y = math.isfinite(y)
        if not finite_y:
            events.append(f"nonfinite_measurement: y = {y}")
            flags |= Fallback.LOST_MEASUREMENT
        x: np.ndarray | None = None
        if self._y is None or self._u is None:
            if finite_y:
                events.append(f"history_initialised: the {self.N} past outputs set to y = {y:.2f}, inputs to "
                              "the input before the first tick")
                self._y = deque([y] * self.N, maxlen=self.N)
                self._u = deque([u_prev.copy() for _ in range(self.N)], maxlen=self.N)
                x = state_from_history(np.array(self._y), np.array(self._u))
        else:
            x_prev = None if finite_y else state_from_history(np.array(self._y), np.array(self._u))
            self._u.append(u_prev)
            if x_prev is not None:
                # y_k = eta(x_{k-1}, u_{k-1}): the model's one-step prediction replaces the lost sample
                y = float(self._eta(x_prev, u_prev))
                events[-1] += f"; replaced by the one-step prediction {y:.3f}"
            if not math.isfinite(y):
                flags |= Fallback.STATE_RESET
                self._y = self._u = None
                events.append("state_reset: record not finite; restarts at the next finite measurement")
            else:
                self._y.append(y)
                x = state_from_history(np.array(self._y), np.array(self._u))
        self.event = "; ".join(events)
        self.fallback = flags
        return x
