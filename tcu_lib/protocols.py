"""The three parts of the closed loop, as :class:`typing.Protocol` s: plant, estimator, controller.

The loop of :func:`tcu_lib.loop.simulate.run_closed_loop` reads, at every controller tick::

    x = estimator.step(y, u_prev)     # state estimate from the measurement (and the input kept last tick)
    u = controller.step(x, r)         # analog inputs (u_heat, u_cool) in [0, 1]^2
    y = plant.step(*modulator.step(u))   # every second: delta modulation (eq. 1) and 1 s of physics

with the real-time budget, the computation delay and injected faults around it. Implementations:

==============  ========================================  ===========================================
part            implementation                             state it works with
==============  ========================================  ===========================================
plant           :class:`tcu_lib.plant.TCUPlant`           (hidden) temperatures of the unit
estimator       :class:`~tcu_lib.loop.pi.MeasuredOutput`   the measurement itself, ``[y]`` (PI)
                :class:`~tcu_lib.control.KalmanEstimator`  :math:`\\hat x_{k|k}` of eq. (4)
                :class:`~tcu_lib.control.HistoryEstimator` the NNARX window of eq. (7)
controller      :class:`~tcu_lib.loop.pi.PIController`     eqs. (2)-(3), every second
                :class:`~tcu_lib.control.MPC`              eqs. (14)-(18), every 6 s
==============  ========================================  ===========================================
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from .events import Fallback


@runtime_checkable
class Plant(Protocol):
    """A unit with two binary actuators, stepped every ``dt`` seconds."""

    dt: float

    @property
    def measurement(self) -> tuple[float, float]:
        """``(T_feed, T_return)`` measured now [degC]."""
        ...

    @property
    def truth(self) -> dict[str, float]:
        """Hidden quantities logged beside the measurements (may be empty for a real unit)."""
        ...

    def step(self, ud_heat: int, ud_cool: int) -> tuple[float, float]:
        """Apply the binary commands for one period; return the measurement at its end."""
        ...


@runtime_checkable
class Estimator(Protocol):
    """Turns each measurement into the state a controller works with."""

    event: str  #: "" or what the last step did out of the ordinary, in words
    fallback: Fallback  #: the same as flags
    info: dict[str, float]  #: scalars logged per tick (e.g. the Kalman estimate)

    def reset(self) -> None:
        """Forget everything (a fresh estimator)."""
        ...

    def step(self, y: float, u_prev: np.ndarray) -> np.ndarray | None:
        """State at this tick from the measurement ``y`` and the input ``u_prev`` the loop kept over the
        previous period; None while no usable state exists (no finite measurement yet)."""
        ...


@runtime_checkable
class Controller(Protocol):
    """Computes the analog inputs from a state and a reference every ``period_s`` seconds."""

    period_s: float
    event: str
    fallback: Fallback
    info: dict[str, float]

    def reset(self) -> None:
        """Forget the controller's memory (integral, warm start, plan)."""
        ...

    def step(self, x: Any, r: float) -> tuple[float, float]:
        """``(u_heat, u_cool)`` in [0, 1]^2 for state ``x`` (None: no state yet) and reference ``r``."""
        ...

    def applied(self, u: Any) -> None:
        """The loop reports the input it kept this tick (the previous one after a discarded step)."""
        ...

    def make_estimator(self) -> Estimator:
        """A fresh estimator of the state this controller works with."""
        ...
