r"""Plausibility monitor: does the measurement agree with what the unit can do and with what was just done?

A deployed controller does not trust its feed sensor blindly. :class:`PlausibilityMonitor` runs every second
between the sensors and the controller (:func:`tcu_lib.loop.simulate.run_closed_loop`), the same for every
controller, and checks the readings against four kinds of knowledge:

==================  =====================================================================================
check               alarm when
==================  =====================================================================================
``stuck``           a sensor's reading has not changed by more than one quantization step over
                    ``stuck_window_s`` while the actuators worked (mean analog duty ``u_heat + u_cool``
                    over the window at least ``stuck_duty``): at that duty the unit moves several kelvin
``rate``            a reading changes faster than ``max_rate_K_s`` (a spike, a loose contact)
``gap``             the feed and return sensors disagree: :math:`|T^{feed} - T^{ret} - \bar d|` above
                    ``max_gap_K``, with :math:`\bar d` the feed-return difference averaged while healthy
``model``           the feed reading departs from the one-step prediction of a linear model of the unit
                    (eq. 4 with a steady Kalman gain, every model period): a two-sided CUSUM of the
                    innovations with allowance ``cusum_drift_K`` exceeds ``cusum_limit_K``
==================  =====================================================================================

Safe reaction (documented, the same for every controller):

* The feed sensor is *implausible* while a ``stuck`` or ``rate`` alarm of it is latched. Then the controller
  reads the return sensor plus the last healthy feed-return difference, if the return sensor is plausible;
  if it is not (both stuck, as when a data logger freezes), the loop skips the controller and applies the
  safe input, heater and cooler off (``safe`` in :class:`MonitorStep`), flagged
  :attr:`~tcu_lib.events.Fallback.IMPLAUSIBLE_MEASUREMENT` and :attr:`~tcu_lib.events.Fallback.SAFE_INPUT`.
* A ``gap`` or ``model`` alarm alone does not say which part is wrong (a sensor, the heater, the cooler):
  it raises the event for the operator and changes nothing.

The model check assumes the unit runs where eq. (4) was identified. Driven far outside that range, e.g.
cooled down to a few kelvin above the cooling water, where the cooler's power fades while eq. (4) keeps a
constant cooling gain, the readings depart from the prediction without any fault, and the check says so.

Alarms latch: ``stuck`` clears when the reading moves again by more than a quantization step, ``rate`` and
``gap`` when the two sensors have agreed for ``clear_s``, ``model`` when the CUSUM has stayed below its limit
for ``clear_s``. Every alarm that begins or clears is an event (``monitor: ...``), and the log's ``alarm``
column lists the active ones each second.

The default limits come from the simulated unit's physics and the largest values over the fault-free runs
of the study (Table 1's profile with every controller on five plant seeds, and the fault study's scenarios
without their fault), with a margin of two or more; notebook 05 checks that no fault-free run of the seed
study raises an alarm. :class:`MonitorLimits` says where each number comes from.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..checks import integer, positive


@dataclass(frozen=True)
class MonitorLimits:
    """The monitor's thresholds, with their reasons.

    Attributes
    ----------
    quant_K : float
        Reading resolution [K]: TCU interfaces report 0.1 K (:attr:`tcu_lib.plant.TCUParams.quant`).
    stuck_window_s : int
        Window of the stuck check [s].
    stuck_duty : float
        Mean analog duty over the window above which the reading must move. At half power the water unit
        heats by about 2 K per minute and cools faster; over the fault-free runs of the study the smallest
        range of a 60 s window at this duty was 2.5 K, 25 quantization steps.
    max_rate_K_s : float
        Fastest plausible change of a reading [K/s]. The largest one-second change over the fault-free runs
        of the study (full-power ramps, sensor noise and quantization) was 0.7 K; 2 K/s leaves a factor of
        three, and a loose contact or a spike of several kelvin still stands out.
    max_gap_K : float
        Largest plausible departure of the feed-return difference from its healthy running mean [K]. On a
        ramp the return lags the feed by the circuit's transit time: the largest departure over the
        fault-free runs was 6.4 K (20 K steps at full power); 12 K leaves about a factor of two.
    offset_tau_s : float
        Time constant of the healthy feed-return difference's running mean [s].
    clear_s : int
        How long a cleared condition must hold before the alarm clears [s].
    cusum_drift_K, cusum_limit_K : float
        Allowance and limit of the model check's CUSUM [K per model step, K]. The innovations of eq. (4)
        reach 2 K on ramps (the cooling gain depends on the temperature); the allowance of 0.5 K lets the
        CUSUM forget such errors. The limit leaves a margin of about two over the largest CUSUM of the
        fault-free runs of notebook 05's seed study with the deployed model (its dynamics and its filter's
        gain), in whole kelvin. Notebook 05 prints the largest :attr:`PlausibilityMonitor.peak_cusum` of its
        runs, writes it to its results (the README's monitor block quotes both) and fails when the limit is
        less than 1.5 times it.
    """

    quant_K: float = 0.1
    stuck_window_s: int = 60
    stuck_duty: float = 0.5
    max_rate_K_s: float = 2.0
    max_gap_K: float = 12.0
    offset_tau_s: float = 300.0
    clear_s: int = 30
    cusum_drift_K: float = 0.5
    cusum_limit_K: float = 10.0

    def __post_init__(self):
        for name in ("quant_K", "stuck_duty", "max_rate_K_s", "max_gap_K", "offset_tau_s", "cusum_drift_K",
                     "cusum_limit_K"):
            positive(getattr(self, name), f"MonitorLimits: {name}")
        for name in ("stuck_window_s", "clear_s"):
            integer(getattr(self, name), f"MonitorLimits: {name}", minimum=1)


@dataclass
class LinearPredictor:
    r"""One-step predictor of the feed temperature from eq. (4) with a steady gain, for the model check:

    .. math:: \hat x_{k|k-1} = A\hat x_{k-1|k-2} + B u_{k-1} + c + L e_{k-1}, \qquad
              e_k = y_k - C\hat x_{k|k-1}

    ``A``, ``B``, ``C``, ``L`` and the affine term ``c`` (the heat-loss term's :math:`[\ell T_{loss}, 0]'`;
    zero, the default, for the paper's eq. 4) from a :class:`~tcu_lib.models.linear.LinearModel` and its
    steady predictor gain (:func:`tcu_lib.study.experiments.make_monitor` builds it); ``period_s`` the model
    period. A non-finite reading gives no innovation and no correction (the prediction coasts).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    L: np.ndarray
    period_s: int
    c: np.ndarray = field(default_factory=lambda: np.zeros(2))
    x: np.ndarray | None = field(default=None, init=False)
    e: float = field(default=math.nan, init=False)

    def reset(self) -> None:
        self.x, self.e = None, math.nan

    def innovation(self, y: float, u_prev: np.ndarray) -> float:
        """:math:`e_k` of the reading ``y``, ``u_prev`` the mean analog input over the past period (NaN
        before the first finite reading and for a non-finite one)."""
        if self.x is None:
            if math.isfinite(y):
                self.x, self.e = np.array([y, y], dtype=float), 0.0
            return math.nan
        correction = self.L[:, 0] * self.e if math.isfinite(self.e) else 0.0
        # x_{k|k-1} = A x_{k-1|k-2} + B u_{k-1} + c + L e_{k-1}
        self.x = self.A @ self.x + self.B @ np.asarray(u_prev, dtype=float) + self.c + correction
        # e_k = y_k - C x_{k|k-1}
        self.e = y - float((self.C @ self.x)[0]) if math.isfinite(y) else math.nan
        return self.e


@dataclass(frozen=True)
class MonitorStep:
    """What the monitor says about one second.

    Attributes
    ----------
    y : float
        The feed temperature the controller should read [degC] (the sensor's, or the substitute).
    substituted : bool
        ``y`` is the return sensor plus the healthy feed-return difference.
    safe : bool
        Skip the controller and apply the safe input (no plausible sensor left).
    alarms : tuple of str
        Active alarms, e.g. ``("feed_stuck", "return_stuck")``.
    events : list of str
        Alarms that began or cleared this second, and reactions that changed, in words.
    """

    y: float
    substituted: bool
    safe: bool
    alarms: tuple[str, ...]
    events: list[str]


class PlausibilityMonitor:
    """The checks of the module docstring for one closed loop (one instance per run; :meth:`reset`).

    Parameters
    ----------
    limits : MonitorLimits
        Thresholds.
    predictor : LinearPredictor, optional
        Enables the ``model`` check.
    """

    def __init__(self, limits: MonitorLimits | None = None, predictor: LinearPredictor | None = None):
        self.limits = limits or MonitorLimits()
        self.predictor = predictor
        self.reset()

    def reset(self) -> None:
        lim = self.limits
        self.alarms: dict[str, str] = {}  # name -> reason
        self._hist: dict[str, deque[float]] = {s: deque(maxlen=lim.stuck_window_s)
                                               for s in ("feed", "return")}
        self._duty: deque[float] = deque(maxlen=lim.stuck_window_s)
        self._last = {"feed": (math.nan, math.nan), "return": (math.nan, math.nan)}  # (t, y) last finite
        self._stuck_at: dict[str, float] = {}
        self._ok_since: dict[str, float] = {}
        self._offset = math.nan
        # the running mean of the last stuck_window_s + 1 seconds: a substitute uses the oldest, from before
        # the sensor could have failed unnoticed
        self._offsets: deque[float] = deque(maxlen=lim.stuck_window_s + 1)
        self._sub_offset = math.nan
        self._cusum = [0.0, 0.0]
        self._peak = 0.0  # the largest CUSUM since the reset
        self._u_window: list[np.ndarray] = []
        self._substitute = False
        self._safe = False
        if self.predictor is not None:
            self.predictor.reset()

    # ------------------------------------------------------------------------------------------ the checks
    def _raise(self, name: str, reason: str, events: list[str]) -> None:
        if name not in self.alarms:
            events.append(f"monitor: {name} ({reason})")
        self.alarms[name] = reason
        self._ok_since.pop(name, None)

    def _clear_when(self, name: str, ok: bool, t: float, events: list[str]) -> None:
        """Clear alarm ``name`` once ``ok`` has held for ``clear_s`` seconds."""
        if name not in self.alarms:
            return
        if not ok:
            self._ok_since.pop(name, None)
            return
        since = self._ok_since.setdefault(name, t)
        if t - since >= self.limits.clear_s:
            del self.alarms[name]
            self._ok_since.pop(name, None)
            events.append(f"monitor: {name} cleared")

    def _sensor(self, s: str, t: float, y: float, duty_ok: bool, events: list[str]) -> None:
        lim = self.limits
        if not math.isfinite(y):
            return
        t_last, y_last = self._last[s]
        if math.isfinite(y_last) and abs(y - y_last) > lim.max_rate_K_s * (t - t_last):
            self._raise(f"{s}_rate", f"{y_last:.2f} -> {y:.2f} degC in {t - t_last:g} s", events)
        self._last[s] = (t, y)
        h = self._hist[s]
        h.append(y)
        name = f"{s}_stuck"
        if name in self.alarms:
            if abs(y - self._stuck_at[s]) > lim.quant_K + 1e-9:  # the reading moves again
                del self.alarms[name]
                events.append(f"monitor: {name} cleared")
        elif duty_ok and len(h) == lim.stuck_window_s and max(h) - min(h) <= lim.quant_K + 1e-9:
            self._stuck_at[s] = y
            self._raise(name, f"no change beyond {lim.quant_K:g} K in {lim.stuck_window_s} s at mean duty "
                        f"{np.mean(self._duty):.2f}", events)

    def step(self, t: float, y_feed: float, y_ret: float, u: tuple[float, float]) -> MonitorStep:
        """Check the readings at ``t`` [s]; ``u`` the analog input that acted over the past second."""
        lim = self.limits
        events: list[str] = []
        self._duty.append(float(u[0]) + float(u[1]))
        duty_ok = len(self._duty) == lim.stuck_window_s and float(np.mean(self._duty)) >= lim.stuck_duty
        self._sensor("feed", t, y_feed, duty_ok, events)
        self._sensor("return", t, y_ret, duty_ok, events)
        both = math.isfinite(y_feed) and math.isfinite(y_ret)
        gap_ok = True
        if both and math.isfinite(self._offset):
            dev = y_feed - y_ret - self._offset
            gap_ok = abs(dev) <= lim.max_gap_K
            if not gap_ok:
                self._raise("gap", f"feed - return departs {dev:+.2f} K from its mean {self._offset:.2f} K",
                            events)
        self._clear_when("gap", gap_ok, t, events)
        for s in ("feed", "return"):
            self._clear_when(f"{s}_rate", gap_ok and both, t, events)
        feed_bad = any(a in self.alarms for a in ("feed_stuck", "feed_rate"))
        ret_bad = any(a in self.alarms for a in ("return_stuck", "return_rate")) or not math.isfinite(y_ret)
        if both and not self.alarms:  # the healthy feed-return difference, a running mean
            d = y_feed - y_ret
            self._offset = d if not math.isfinite(self._offset) else (
                self._offset + (d - self._offset) / lim.offset_tau_s)
            self._offsets.append(self._offset)
        if feed_bad and not self._substitute and self._offsets:
            self._sub_offset = self._offsets[0]
        substitute = feed_bad and not ret_bad and math.isfinite(self._sub_offset)
        safe = feed_bad and not substitute
        y = (y_ret + self._sub_offset) if substitute else y_feed
        if substitute != self._substitute:
            events.append(f"monitor: controllers read the return sensor + the healthy feed-return difference "
                          f"{self._sub_offset:+.2f} K" if substitute else
                          "monitor: controllers read the feed sensor")
        if safe != self._safe:
            events.append("monitor: no plausible sensor; safe input (heater and cooler off)" if safe
                          else "monitor: a plausible sensor again; control resumes")
        self._substitute, self._safe = substitute, safe
        self._model_check(t, math.nan if safe else y, u, events)
        return MonitorStep(y=y, substituted=substitute, safe=safe, alarms=tuple(sorted(self.alarms)),
                           events=events)

    def _model_check(self, t: float, y: float, u: tuple[float, float], events: list[str]) -> None:
        p = self.predictor
        if p is None:
            return
        self._u_window.append(np.asarray(u, dtype=float))
        if int(t) % p.period_s != 0:
            return
        # the model's input of the past period: the mean analog input over it (as in the identification data)
        u_mean = np.mean(self._u_window, axis=0) if len(self._u_window) else np.zeros(2)
        self._u_window = []
        e = p.innovation(y, u_mean)
        lim = self.limits
        if math.isfinite(e):
            # two-sided CUSUM: S+ = max(0, S+ + e - k), S- = max(0, S- - e - k)
            self._cusum = [max(0.0, self._cusum[0] + e - lim.cusum_drift_K),
                           max(0.0, self._cusum[1] - e - lim.cusum_drift_K)]
        high = max(self._cusum)
        self._peak = max(self._peak, high)
        if high > lim.cusum_limit_K:
            side = "above" if self._cusum[0] >= self._cusum[1] else "below"
            self._raise("model", f"CUSUM of the innovations {high:.1f} K > {lim.cusum_limit_K:g} K (readings "
                        f"{side} the prediction)", events)
            self._cusum = [0.0, 0.0]
        self._clear_when("model", high <= lim.cusum_limit_K, t, events)

    @property
    def cusum(self) -> float:
        """The model check's current CUSUM [K] (0 without a predictor)."""
        return max(self._cusum)

    @property
    def peak_cusum(self) -> float:
        """The largest CUSUM of the model check since the last :meth:`reset` [K]: on a fault-free run, how
        close the run came to a false alarm (``cusum_limit_K``)."""
        return self._peak
