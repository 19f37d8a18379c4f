"""Discrete PI controller with split-range output and anti-windup (paper Section III-A, eqs. 2-3).

The PI generates the closed-loop identification data and is the baseline of the experiments. Every
:attr:`PIController.period_s` (1 s in the study) the closed loop calls :meth:`PIController.step` with the
measured feed temperature ``y = T_feed`` (the PI's state is the measurement itself: its estimator is
:class:`MeasuredOutput`) and the reference ``r``; the controller returns the analog inputs
``(u_heat, u_cool)`` in ``[0, 1]``, which the delta modulator (eq. 1) turns into the binary actuator commands.

Units: ``e = r - y`` in K, ``Kp`` in 1/K, ``Ki`` in 1/(K step) (the sum of eq. 2 counts steps, not seconds),
``u_pi`` dimensionless (fraction of full heating or full cooling).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..events import Fallback


class MeasuredOutput:
    """The PI's "estimator": its state is the measurement itself, ``x = [y]`` (NaN passes through).

    Follows :class:`tcu_lib.protocols.Estimator`, so the closed loop treats every controller alike.

    >>> MeasuredOutput().step(50.0, np.zeros(2)).tolist()
    [50.0]
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Nothing to forget."""
        self.event = ""
        self.fallback = Fallback.NONE
        self.info: dict[str, float] = {}

    def step(self, y: float, u_prev: Any = None) -> np.ndarray:
        """``[y]``; a lost measurement is the PI's to handle (it holds its output)."""
        return np.array([float(y)])


class PIController:
    r"""Discrete PI controller of eq. (2), projected and split into heat/cool by eq. (3).

    .. math::

        e_k &= r_k - y_k, \qquad y_k = T^{\mathrm{feed}}_k \\
        u^{\mathrm{pi}}_k &= K_p e_k + K_i \sum_{i=0}^{k} e_i \qquad \text{(eq. 2)} \\
        u^{\mathrm{heat}}_k &= \min(\max(u^{\mathrm{pi}}_k, 0), 1), \quad
        u^{\mathrm{cool}}_k = \min(\max(-u^{\mathrm{pi}}_k, 0), 1) \qquad \text{(eq. 3)}

    Parameters
    ----------
    Kp : float
        Proportional gain [1/K], finite and >= 0. Required: the gains are tuned on the plant.
    Ki : float
        Integral gain per step [1/(K step)], finite and >= 0. The sum of eq. (2) adds one error per call, so
        the integral action per second is ``Ki / dt``; changing ``dt`` without rescaling ``Ki`` changes it.
    dt : float, default 1.0
        Call period [s] (the paper's Delta t = 1 s); stored as :attr:`period_s`. Finite and > 0.
    cooler : bool, default True
        The unit has a cooler. Without one (a heater-only unit) eq. (3) projects onto ``[0, 1]``: the output
        never asks for cooling, and the anti-windup rule treats 0 as the lower bound.

    Attributes
    ----------
    Kp, Ki : float
        The gains.
    integral : float
        The running sum :math:`S_k = \sum_i e_i` of eq. (2) [K step], with the anti-windup rule below.
    period_s : float
        How often the closed loop must call :meth:`step` [s].
    event : str
        ``""`` normally; ``"pi:saturated"`` when the output of the last step lies outside ``[-1, 1]`` (an
        actuator is at its bound); ``"pi:nonfinite_measurement"`` when ``r`` or ``y`` was NaN or infinite.
    fallback : Fallback
        LOST_MEASUREMENT (``y`` not finite) or BAD_REFERENCE (``r`` not finite) when the output was held.
    info : dict of str to float
        Scalars the closed-loop simulator logs per step: ``"pi_integral"`` (:attr:`integral` after the
        step) and ``"u_pi"`` (the value of eq. 2 before the projection of eq. 3). Always finite.

    Notes
    -----
    **Anti-windup (conditional integration, "clamping").** The paper states that the sum of eq. (2) is not
    updated while the actuators are saturated. At step :math:`k` the candidate output
    :math:`\hat u_k = K_p e_k + K_i (S_{k-1} + e_k)` is computed and the new error is added,
    :math:`S_k = S_{k-1} + e_k`, if

    * :math:`|\hat u_k| \le 1` (the output is not saturated), **or**
    * :math:`e_k \hat u_k < 0` (saturated, but the error drives the output back into ``[-1, 1]``);

    otherwise :math:`S_k = S_{k-1}` (frozen) and the output is :math:`K_p e_k + K_i S_{k-1}`. The second
    clause departs from a literal "freeze whenever saturated": with a literal freeze, an integral that holds
    the output at a bound could not shrink when the error changes sign (overshoot), so it would only be
    released through the proportional term. With the clause the sum still never grows in the direction of
    the saturation (so it cannot wind up) but unwinds as soon as the error reverses. This is the usual
    clamping rule of industrial PI blocks.

    **Non-finite measurement.** If ``r`` or ``y`` is NaN or infinite the loop must not crash (a sensor
    drop-out in a long run): the previous output is held, the integral is left unchanged and
    :attr:`event` is ``"pi:nonfinite_measurement"``. Before the first finite step the held output is
    ``(0, 0)`` (both actuators off).

    Examples
    --------
    >>> pi = PIController(Kp=0.1, Ki=0.01)
    >>> pi.step(45.0, 50.0)  # y = 45 degC, r = 50 degC: e = 5 K, u_pi = 0.1*5 + 0.01*5 = 0.55
    (0.55, 0.0)
    """

    def __init__(self, Kp: float, Ki: float, dt: float = 1.0, cooler: bool = True) -> None:
        self.Kp = _check_gain("Kp", Kp)
        self.Ki = _check_gain("Ki", Ki)
        if not isinstance(cooler, bool):
            raise ValueError(f"PIController: cooler must be True or False, got {cooler!r}")
        self.cooler = cooler
        #: Lower bound of the projection of eq. (3): -1 (full cooling), or 0 without a cooler.
        self._low = -1.0 if cooler else 0.0
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"PIController: dt must be a finite period > 0 s, got {dt!r}")
        self.period_s = dt
        self.reset()

    def reset(self) -> None:
        """Clear the integral and the held output (both actuators off)."""
        self.integral = 0.0
        self._integral_before = 0.0  # the sum before the last step (restored by applied())
        self._u_pi = 0.0
        self._u = (0.0, 0.0)
        self.event = ""
        self.fallback = Fallback.NONE
        self.info = {"pi_integral": 0.0, "u_pi": 0.0}

    def make_estimator(self) -> MeasuredOutput:
        """The PI works on the measurement itself (:class:`MeasuredOutput`)."""
        return MeasuredOutput()

    def step(self, x: Any, r: float) -> tuple[float, float]:
        """Advance one period: error, anti-windup sum (eq. 2), projection and split (eq. 3).

        Parameters
        ----------
        x : float or array_like of one float
            Measured feed temperature y_k = T_feed [degC] (``[y]`` from :class:`MeasuredOutput`).
        r : float
            Reference temperature r_k [degC].

        Returns
        -------
        (u_heat, u_cool) : tuple of float
            Analog inputs in ``[0, 1]``; at most one of them is nonzero.
        """
        y_arr = np.asarray(x, dtype=float).reshape(-1)
        if y_arr.shape != (1,):
            raise ValueError(f"PIController.step: x must be the measured y (one number), got shape "
                             f"{np.shape(x)}")
        r, y = float(r), float(y_arr[0])
        if not (math.isfinite(r) and math.isfinite(y)):
            self.event = "pi:nonfinite_measurement"
            self.fallback = (Fallback.NONE if math.isfinite(y) else Fallback.LOST_MEASUREMENT) | (
                Fallback.NONE if math.isfinite(r) else Fallback.BAD_REFERENCE)
            self.info = {"pi_integral": self.integral, "u_pi": self._u_pi}
            self._integral_before = self.integral
            return self._u

        # e_k = r_k - y_k
        e = r - y
        self._integral_before = self.integral  # restored by applied() if this output is not applied
        # candidate of eq. (2) with the new error included: u = Kp e_k + Ki (S_{k-1} + e_k)
        u_candidate = self.Kp * e + self.Ki * (self.integral + e)
        # anti-windup (class Notes): integrate unless saturated with the error pushing further out
        if self._low <= u_candidate <= 1.0 or (u_candidate > 1.0 and e < 0.0) or (
                u_candidate < self._low and e > 0.0):
            self.integral += e
            u_pi = u_candidate
        else:
            # frozen sum: u = Kp e_k + Ki S_{k-1}
            u_pi = self.Kp * e + self.Ki * self.integral

        # eq. (3): project to [-1, 1] ([0, 1] without a cooler); positive part heats, negative part cools
        u_heat = min(max(u_pi, 0.0), 1.0)
        u_cool = min(max(-u_pi, 0.0), 1.0) if self.cooler else 0.0

        self._u_pi = u_pi
        self._u = (u_heat, u_cool)
        self.event = "pi:saturated" if not self._low <= u_pi <= 1.0 else ""
        self.fallback = Fallback.NONE
        self.info = {"pi_integral": self.integral, "u_pi": u_pi}
        return self._u

    def applied(self, u) -> None:
        """The closed loop reports the input it keeps (tcu_lib.simulate protocol).

        If the loop discarded this step's output (a real-time budget overrun, or an injected solver fault),
        the error of this step is taken out of the sum again: like the anti-windup rule, the sum is not
        updated while the controller's output does not reach the actuators, so it cannot wind up.
        """
        if tuple(float(v) for v in u) != tuple(self._u):
            self.integral = self._integral_before

    def __repr__(self) -> str:
        return (f"PIController(Kp={self.Kp!r}, Ki={self.Ki!r}, dt={self.period_s!r}"
                + ("" if self.cooler else ", cooler=False") + ")")


def _check_gain(name: str, value: float) -> float:
    """Return ``value`` as float if finite and >= 0, else raise ValueError naming the gain."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"PIController: {name} must be a finite number >= 0, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"PIController: {name} must be a finite number >= 0, got {value!r}")
    return v
