r"""State estimation for the MPC (paper Section IV-C), apart from the controller.

* :class:`KalmanEstimator`: the linear model's state :math:`\hat x_{k|k}` of eq. (4) from filterpy's Kalman
  filter with the model's noise covariances (or others given to it).
* :class:`HistoryEstimator`: the NNARX's state of eq. (7) is measured: the last N outputs and the last N
  inputs, recorded as they come.

For offset-free MPC both take a :class:`DisturbanceModel`: they also estimate an integrating disturbance
and return :math:`[\hat x_k; \hat d_k]` with :math:`\hat d_k` an offset of the model's output,
:math:`y = g(x) + d` (module notes of :mod:`tcu_lib.control.mpc`: the MPC holds :math:`g(x)` at
:math:`r - \hat d_k`, so the unit's output holds r even where the model's steady gain is off).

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
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..checks import positive
from ..events import Fallback
from ..models.linear import LinearModel
from ..models.linear.model import _KalmanFilterEq4
from ..models.nnarx import NNARX, state_from_history

#: Prior standard deviation of the disturbance when a filter starts, in output units [K]: the model's steady
#: error is expected within a kelvin or so (the deployed model's settled holds: a few tenths, notebook 02).
DISTURBANCE_P0 = 1.0
#: The NNARX's heater-gain disturbance (:class:`HistoryEstimator`): it is learnt only at a steady state, when
#: the window's outputs span at most SETTLED_SPAN_K [K] (0.1 K readings and their noise; a ramp covers that in
#: a few seconds), the network itself expects the output to change by at most SETTLED_STEP_K [K] over the
#: next tick under the input just applied (not the first tick of a step), and the heater works at a mean duty
#: of HEATER_MIN [-] or more (below, a gain error changes nothing the window could show); it stays within
#: KAPPA_RANGE [-] (the heater delivers 50 % to 200 % of what the network learnt).
SETTLED_SPAN_K = 0.3
SETTLED_STEP_K = 0.1
HEATER_MIN = 0.005
KAPPA_RANGE = (-0.5, 1.0)


@dataclass(frozen=True)
class DisturbanceModel:
    r"""An integrating disturbance for offset-free MPC (Pannocchia and Rawlings 2003): its estimate's speed.

    The estimators model what the identified model gets wrong at a steady state (a loss slope, a heater's
    power, a steady gain) as a disturbance that integrates white noise, and estimate it with the state; the
    MPC then holds the unit's output, not the model's, at the reference (:mod:`tcu_lib.control.mpc`, module
    notes). At a steady state with a zero prediction error no offset remains, whatever the model's steady
    error, provided the augmented system is detectable and has as many disturbances as measured outputs (one;
    Maeder, Borrelli and Morari 2009). Which disturbance each model carries:

    * linear model (:class:`KalmanEstimator`): a heat-balance error at the tank, an integrating *input*
      disturbance of the first row of eq. (4), :math:`x^1_{k+1} = \dots + d_k`. With the heat-loss term
      (:math:`I - A` nonsingular) it is exactly an output offset of the nominal model in shifted coordinates
      (:math:`\delta = (I - A)^{-1} e_1 d`, :math:`x = x' + \delta`, :math:`y = C x' + C \delta`), which
      is what the MPC takes;
    * NNARX (:class:`HistoryEstimator`): an output offset, :math:`y = g(x) + d`, with the network's window
      holding the measured outputs minus the estimate.

    Parameters
    ----------
    time_constant_s : float
        Time constant :math:`\tau_d` [s] of the estimate: the slowest pole of the estimator's error is
        :math:`e^{-\tau_s / \tau_d}` per controller tick of :math:`\tau_s` = 6 s. Default 60 s, twice the
        fluid's 27 s round trip: a disturbance must change more slowly than the unit answers its inputs, or
        the estimator would take the model's dynamic errors around a step (the transport delay eq. (4)
        lacks) for a steady one. Chosen on that ground, not on closed-loop costs.
    """

    time_constant_s: float = 60.0

    def __post_init__(self):
        positive(self.time_constant_s, "DisturbanceModel: time_constant_s")

    def pole(self, dt: float) -> float:
        """The estimator error's slowest pole, :math:`e^{-dt / \tau_d}`, for a tick of ``dt`` seconds."""
        return math.exp(-float(dt) / float(self.time_constant_s))


def _augmented(model: LinearModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A_a, B_a, C_a)`` of eq. (4) with the heat-balance disturbance: ``[x; d]`` with ``d`` entering the
    first row and integrating."""
    n = model.A.shape[0]
    e1 = np.zeros((n, 1))
    e1[0, 0] = 1.0
    A_a = np.block([[model.A, e1], [np.zeros((1, n)), np.ones((1, 1))]])
    B_a = np.vstack([model.B, np.zeros((1, model.B.shape[1]))])
    C_a = np.hstack([model.C, np.zeros((1, 1))])
    return A_a, B_a, C_a


def detectable(model: LinearModel) -> bool:
    r"""Whether eq. (4) of ``model`` supports offset-free estimation: the heat-balance disturbance is
    detectable, :math:`\mathrm{rank} \begin{bmatrix} I - A & -e_1 \\ C & 0 \end{bmatrix} = n_x + 1`, and it
    is an output offset of the nominal model, which needs :math:`I - A` nonsingular.

    False for the paper's eq. (4), whose :math:`x^1` integrates (A has the eigenvalue 1): a constant heat
    error there makes the model's temperature drift without bound, not settle with an offset, and the MPC
    (which takes an output offset) cannot use it. True with the heat-loss term (:math:`A_{11} = 1 - \ell`).
    """
    n = model.A.shape[0]
    e1 = np.zeros((n, 1))
    e1[0, 0] = 1.0
    M = np.block([[np.eye(n) - model.A, -e1], [model.C, np.zeros((1, 1))]])
    full = int(np.linalg.matrix_rank(M, tol=1e-9)) == n + 1
    return full and int(np.linalg.matrix_rank(np.eye(n) - model.A, tol=1e-9)) == n


def observer_poles(model: LinearModel, Q: Any, R: float, q_d: float) -> np.ndarray:
    r"""Magnitudes of the poles of the steady-state Kalman filter of the augmented eq. (4) (sorted): the
    eigenvalues of :math:`A_a (I - L C_a)`, with :math:`L` from the discrete Riccati equation for the process
    noise :math:`\mathrm{diag}(Q, q_d)` and the measurement noise R."""
    import scipy.linalg as sla

    A_a, _, C_a = _augmented(model)
    Qa = sla.block_diag(np.asarray(Q, dtype=float), [[float(q_d)]])
    P = sla.solve_discrete_are(A_a.T, C_a.T, Qa, np.array([[float(R)]]))
    L = P @ C_a.T / float((C_a @ P @ C_a.T)[0, 0] + R)
    return np.sort(np.abs(np.linalg.eigvals(A_a @ (np.eye(A_a.shape[0]) - L @ C_a))))


def disturbance_variance(model: LinearModel, Q: Any, R: float, disturbance: DisturbanceModel) -> float:
    r"""The random-walk variance :math:`q_d` [K^2 per tick] of the heat-balance disturbance that puts the
    slowest pole of the steady-state filter at :meth:`DisturbanceModel.pole` (bisection on
    :math:`\log q_d` over :math:`[10^{-12}, 10^{2}]\,R`; the slowest pole falls as :math:`q_d` grows).

    Raises
    ------
    ValueError
        No :math:`q_d` in the range is fast enough (the model's own slowest pole is slower than the target).
    """
    target = disturbance.pole(model.dt)
    lo, hi = math.log(1e-12 * R), math.log(1e2 * R)
    if observer_poles(model, Q, R, math.exp(hi))[-1] > target:
        raise ValueError(f"disturbance_variance: no disturbance variance up to 100 R makes the filter's "
                         f"slowest pole {target:.4f} (time constant {disturbance.time_constant_s:g} s): "
                         "choose a longer time constant")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if observer_poles(model, Q, R, math.exp(mid))[-1] > target:
            lo = mid
        else:
            hi = mid
    return math.exp(hi)


class KalmanEstimator:
    r"""The linear MPC's state estimate: filterpy's Kalman filter on eq. (4).

    At each tick: :math:`\hat x_{k|k-1} = A \hat x_{k-1|k-1} + B u_{k-1} + c`, :math:`P = A P A' + Q` (predict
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
    disturbance : DisturbanceModel, optional
        Offset-free estimation: the filter runs on eq. (4) augmented with the heat-balance disturbance,
        :math:`x^1_{k+1} = \dots + d_k`, :math:`d_{k+1} = d_k + w_k` (:class:`DisturbanceModel`), with the
        process noise :math:`\mathrm{diag}(Q, q_d)`, :math:`q_d` from :func:`disturbance_variance` (the
        filter's slowest pole at the disturbance model's time constant), started at :math:`[y_0, y_0, 0]` with
        the prior standard deviation :data:`DISTURBANCE_P0` of the output offset. ``step`` returns the same
        estimate as an output offset of the nominal model: :math:`[\hat x - \delta; C\delta]`,
        :math:`\delta = (I - A)^{-1} e_1 \hat d`. Needs a model with the heat-loss term (:func:`detectable`).

    Attributes
    ----------
    kf : filterpy.kalman.KalmanFilter or None
        The filter (None before the first finite measurement).
    info : dict
        ``x1_hat``, ``x2_hat`` [degC] of the last step: the filter's own estimate of eq. (4); with a
        disturbance model also ``d_heat`` [K per step] (the heat-balance disturbance) and ``d_hat`` [K] (its
        output offset, :math:`C\delta`).

    Raises
    ------
    ValueError
        ``model`` is not a LinearModel, or a disturbance model is given for a model that cannot detect it
        (the paper's eq. (4)).

    Examples
    --------
    >>> est = KalmanEstimator(LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01))
    >>> est.step(40.0, np.zeros(2)).round(3).tolist()
    [40.0, 40.0]
    """

    def __init__(self, model: LinearModel, *, Q: Any = None, R: float | None = None,
                 disturbance: DisturbanceModel | None = None) -> None:
        if not isinstance(model, LinearModel):
            raise ValueError(f"KalmanEstimator: model must be a LinearModel, got {type(model).__name__}")
        if disturbance is not None and not detectable(model):
            raise ValueError("KalmanEstimator: offset-free estimation needs eq. (4) with the heat-loss term "
                             "(T_loss): without it x^1 integrates (A has an eigenvalue at 1), so a steady "
                             "heat-balance error makes the model's temperature drift instead of settling "
                             "with an offset the MPC could remove")
        self.model = model
        self.disturbance = disturbance
        self.Q = None if Q is None else np.asarray(Q, dtype=float)
        self.R = None if R is None else float(R)
        if self.Q is not None or self.R is not None:
            # a copy of the model with the filter's covariances, validated like any model's
            import dataclasses

            self._filter_model = dataclasses.replace(model, Q=model.Q if self.Q is None else self.Q,
                                                     R=model.R if self.R is None else self.R)
        else:
            self._filter_model = model
        if disturbance is not None:
            fm = self._filter_model
            self.q_d = disturbance_variance(fm, fm.Q, fm.R, disturbance)
            n = fm.A.shape[0]
            # delta = (I - A)^-1 e1 d: the steady shift of the state by a heat-balance disturbance d
            self._shift = np.linalg.solve(np.eye(n) - fm.A, np.eye(n)[:, 0])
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
                self.kf = kf = self._start(y)  # x_{0|-1} = [y_0, y_0] (and d = 0)
            else:
                # x_{k|k-1} = A x_{k-1|k-1} + B u_{k-1} + c, P = A P A' + Q, with the input the loop kept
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
                    self.kf = kf = self._start(y)
                    kf.update(y)
                    x = np.asarray(kf.x, dtype=float).ravel()
        self.info = {} if x is None else {"x1_hat": float(x[0]), "x2_hat": float(x[1])}
        if x is not None and self.disturbance is not None:
            # the heat-balance disturbance as an output offset of the nominal model: [x - delta; C delta]
            delta = self._shift * float(x[2])
            offset = float((self._filter_model.C @ delta)[0])
            self.info.update(d_heat=float(x[2]), d_hat=offset)
            x = np.concatenate([x[:2] - delta, [offset]])
        self.event = "; ".join(events)
        self.fallback = flags
        return x

    def _start(self, y: float):
        """A fresh filter at the first measurement: the model's own, or the augmented one of the disturbance
        model (docstring of the class)."""
        m = self._filter_model
        base = m.kalman_filter(y)
        if self.disturbance is None:
            return base
        A_a, B_a, C_a = _augmented(m)
        kf = _KalmanFilterEq4(dim_x=3, dim_z=1, dim_u=2)
        kf.F, kf.B, kf.H, kf.R = A_a, B_a, C_a, base.R.copy()
        kf.Q = np.block([[base.Q, np.zeros((2, 1))], [np.zeros((1, 2)), np.full((1, 1), self.q_d)]])
        kf.x = np.vstack([base.x, np.zeros((1, 1))])
        # the prior of d in heat units: an output offset of DISTURBANCE_P0 K is C delta = C (I - A)^-1 e1 d
        p_d = (DISTURBANCE_P0 / float((m.C @ self._shift)[0])) ** 2
        kf.P = np.block([[base.P, np.zeros((2, 1))], [np.zeros((1, 2)), np.full((1, 1), p_d)]])
        if base.c is not None:
            kf.c = np.vstack([base.c, np.zeros((1, 1))])
        return kf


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
    disturbance : DisturbanceModel, optional
        Offset-free estimation with a heater-gain disturbance: the heater delivers :math:`(1 + \kappa)` times
        the duty the network learnt, :math:`y_{k+1} = \eta(x_k, [(1 + \kappa) u^{heat}_k, u^{cool}_k])`, on
        the window's past heater inputs too (eq. (7) is built from the scaled inputs). It stands for what
        the network gets wrong about heat at a steady state (its steady gain, the unit's losses) and vanishes
        with the heater off, so it invents no heat where the network was trained without it. It is learnt
        from steady states only, where the network's dynamic errors (large around a step, and not a steady
        error) do not reach it: while the window is settled and the network expects it to stay so
        (:data:`SETTLED_SPAN_K`, :data:`SETTLED_STEP_K`) and the heater works (:data:`HEATER_MIN`). Then the
        gain :math:`\kappa^*` at which the network's steady state at the window's mean output and inputs is
        that output, :math:`\eta([\bar y; (1 + \kappa^*) \bar u^{heat}; \bar u^{cool}; \dots],
        [(1 + \kappa^*) \bar u^{heat}, \bar u^{cool}]) = \bar y` (Newton), moves the estimate,
        :math:`\hat\kappa \leftarrow \hat\kappa + (1 - p)(\kappa^* - \hat\kappa)`, with :math:`p` =
        :meth:`DisturbanceModel.pole`. It starts at 0, stays within :data:`KAPPA_RANGE`, and restarts at 0
        when the MPC's reference changes (:meth:`restart_disturbance`). ``step`` returns
        :math:`[x_k; \hat\kappa]` with the window's heater inputs scaled. The network's state keeps the
        measured outputs: an offset of the outputs would be nearly invisible to it (its window absorbs all
        but :math:`1 - \sum_i \partial \eta / \partial y_{k-i}` of an offset per step) and would move its
        operating point.

    Examples
    --------
    >>> est = HistoryEstimator(NNARX(N=2, hidden=3, seed=0))
    >>> est.step(40.0, np.zeros(2)).tolist()
    [40.0, 0.0, 0.0, 40.0, 0.0, 0.0]
    """

    def __init__(self, model: NNARX, *, disturbance: DisturbanceModel | None = None) -> None:
        if not isinstance(model, NNARX):
            raise ValueError(f"HistoryEstimator: model must be an NNARX, got {type(model).__name__}")
        self.model = model
        self.N = model.N
        self.disturbance = disturbance
        self._eta = model.to_casadi()["eta"]
        if disturbance is not None:
            self._filter = 1.0 - disturbance.pole(model.dt)
            ys, us = ca.SX.sym("y"), ca.SX.sym("u", 2)
            # h(y, u) = eta([y; u; ...; y; u], u) - y and dh/du_heat: the network's steady residual (eq. 7)
            h = self._eta(ca.repmat(ca.vertcat(ys, us), model.N, 1), us) - ys
            self._steady = ca.Function("steady_residual", [ys, us], [h, ca.jacobian(h, us)[0, 0]])
        self.reset()

    def reset(self) -> None:
        """Forget the record (it restarts at the next finite measurement)."""
        self._y: deque[float] | None = None
        self._u: deque[np.ndarray] | None = None
        self._kappa = 0.0
        self.event = ""
        self.fallback = Fallback.NONE
        self.info: dict[str, float] = {}

    def _state(self) -> np.ndarray:
        """Eq. (7) from the record; with a disturbance model the heater inputs shifted by the estimate."""
        assert self._y is not None and self._u is not None
        u = np.array(self._u)
        if self.disturbance is not None:
            u[:, 0] *= 1.0 + self._kappa  # the heater's effective duty (1 + kappa) u_heat
        return state_from_history(np.array(self._y), u)

    def restart_disturbance(self) -> np.ndarray | None:
        """Forget the heater-gain estimate (back to 0) and return the state of this tick with it,
        :math:`[x_k; 0]` (None before any measurement). The offset-free MPC calls it when its reference
        changes: the network's steady errors differ from one temperature to the next, so an estimate of the
        last operating point would scale the heater's full power on the way to the next."""
        self._kappa = 0.0
        if self._y is None or self._u is None:
            return None
        return np.append(self._state(), 0.0)

    def _learn_gain(self) -> None:
        """Move the heater-gain estimate toward the gain of a settled window's steady state (class notes)."""
        assert self._y is not None and self._u is not None
        y, u = np.array(self._y), np.array(self._u)
        u_bar = u.mean(axis=0)
        if y.max() - y.min() > SETTLED_SPAN_K or u_bar[0] < HEATER_MIN:
            return
        y_bar = float(y.mean())
        v = (1.0 + self._kappa) * u_bar[0]  # the effective duty; Newton on h(y_bar, [v, u_cool]) = 0
        for _ in range(4):
            h, dh = (float(a) for a in self._steady(y_bar, np.array([v, u_bar[1]])))
            if dh <= 0.0 or not math.isfinite(h):
                return  # the network does not heat here: nothing to learn
            v -= h / dh
        kappa_star = v / u_bar[0] - 1.0
        if math.isfinite(kappa_star):
            kappa = self._kappa + self._filter * (kappa_star - self._kappa)
            self._kappa = min(max(kappa, KAPPA_RANGE[0]), KAPPA_RANGE[1])

    def step(self, y: float, u_prev: Any) -> np.ndarray | None:
        """:math:`x_k` (and :math:`\\hat\\kappa_k` with a disturbance model) after the measurement ``y``
        [degC]; None before any finite measurement."""
        y = float(y)
        u_prev = np.asarray(u_prev, dtype=float).copy()
        events: list[str] = []
        flags = Fallback.NONE
        finite_y = math.isfinite(y)
        offset_free = self.disturbance is not None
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
                self._kappa = 0.0
                x = self._state()
        else:
            x_prev = self._state() if (offset_free or not finite_y) else None
            self._u.append(u_prev)
            steady = False
            if x_prev is not None:
                # the one-step prediction y_{k|k-1} = eta(x_{k-1}, u_{k-1}) (heater duty scaled by 1 + kappa)
                u_eff = u_prev * np.array([1.0 + self._kappa, 1.0]) if offset_free else u_prev
                y_pred = float(self._eta(x_prev, u_eff))
                steady = abs(y_pred - self._y[-1]) <= SETTLED_STEP_K
                if not finite_y:  # the prediction replaces the lost sample
                    y = y_pred
                    events[-1] += f"; replaced by the one-step prediction {y:.3f}"
            if not (math.isfinite(y) and math.isfinite(self._kappa)):
                flags |= Fallback.STATE_RESET
                self._y = self._u = None
                self._kappa = 0.0
                events.append("state_reset: record not finite; restarts at the next finite measurement")
            else:
                self._y.append(y)
                if offset_free and finite_y and steady:
                    self._learn_gain()
                x = self._state()
        if x is not None and offset_free:
            x = np.append(x, self._kappa)
            self.info = {"kappa_hat": self._kappa}
        else:
            self.info = {}
        self.event = "; ".join(events)
        self.fallback = flags
        return x
