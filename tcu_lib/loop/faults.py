"""Fault injection for the closed-loop simulator: sensor, actuator, disturbance, solver and reference faults.

A :class:`Fault` is active over ``[start_s, end_s)``. :func:`tcu_lib.loop.simulate.run_closed_loop` applies
the active faults every second and logs ``fault:<kind> begins`` / ``fault:<kind> ends`` in the ``event``
column, so every fault and every fallback it causes is visible in the log.

Kinds (``value`` is the magnitude where one applies; the default in brackets):

=========================  ===========================================================================
``sensor_dropout``         the feed and return sensors read NaN (the controller sees NaN)
``sensor_stuck``           the sensors repeat the reading they had when the fault began
``sensor_spike``           the feed sensor reads ``value`` K too high [+20 K]
``cooling_water_step``     the cooling-water supply is ``value`` K warmer [+10 K]
``heater_degraded``        the heater delivers ``value`` of its rated power [0.5]
``valve_stuck_closed``     the cooling valve stays closed whatever the command
``solver_timeout``         every controller call is treated as exceeding the real-time budget
``solver_failure``         every solve raises: the MPC's own fallback runs (its last plan, then the safe
                           input); the PI, which has no solver, fails the call and the loop keeps its
                           previous input
``reference_unreachable``  the reference jumps to ``value`` degC [150], beyond what the unit can hold
=========================  ===========================================================================

Faults are deterministic given their times: with the plant's seed they fix a run bit for bit. The
measurement faults change what the controller sees and what the log records in ``T_feed``/``T_return``
(as a real data logger would); the truth columns (``T_feed_true``) show what the process really did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Fault kinds and their default magnitude (None: the kind has none).
KINDS: dict[str, float | None] = {
    "sensor_dropout": None,
    "sensor_stuck": None,
    "sensor_spike": 20.0,
    "cooling_water_step": 10.0,
    "heater_degraded": 0.5,
    "valve_stuck_closed": None,
    "solver_timeout": None,
    "solver_failure": None,
    "reference_unreachable": 150.0,
}


@dataclass(frozen=True)
class Fault:
    """One fault, active for ``start_s <= t < end_s`` [s].

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    start_s, end_s : int
        Active interval [s]; ``end_s > start_s >= 0``.
    value : float, optional
        Magnitude (see the module table); the kind's default when omitted.
    """

    kind: str
    start_s: int
    end_s: int
    value: float | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"Fault: unknown kind {self.kind!r}; expected one of {sorted(KINDS)}")
        ints = (int, np.integer)
        if not (isinstance(self.start_s, ints) and isinstance(self.end_s, ints) and 0 <= self.start_s
                < self.end_s):
            raise ValueError(f"Fault {self.kind}: need integers 0 <= start_s < end_s, got {self.start_s}, "
                             f"{self.end_s}")
        if self.value is None:
            object.__setattr__(self, "value", KINDS[self.kind])
        elif KINDS[self.kind] is None:
            raise ValueError(f"Fault {self.kind}: this kind takes no value, got {self.value!r}")
        elif not math.isfinite(self.value):
            raise ValueError(f"Fault {self.kind}: value must be finite, got {self.value!r}")
        if self.kind == "heater_degraded" and not 0.0 <= self.magnitude <= 1.0:
            raise ValueError(f"Fault heater_degraded: value is a power fraction in [0, 1], got {self.value}")

    @property
    def magnitude(self) -> float:
        """The fault's ``value`` as a float (for the kinds that take one)."""
        if self.value is None:
            raise ValueError(f"Fault {self.kind}: this kind has no magnitude")
        return float(self.value)

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


class FaultInjector:
    """Applies a list of faults to the plant, the measurement, the reference and the controller outcome."""

    def __init__(self, faults=()):
        self.faults = tuple(faults)
        for f in self.faults:
            if not isinstance(f, Fault):
                raise ValueError(f"faults must be Fault objects, got {type(f).__name__}")
        self._stuck: dict[int, tuple[float, float]] = {}
        self._of_kind = {kind: tuple(f for f in self.faults if f.kind == kind) for kind in KINDS}

    def transitions(self, t: int) -> list[str]:
        """Events for faults that begin or end at ``t``."""
        if not self.faults:
            return []
        out = [f"fault:{f.kind} begins" for f in self.faults if f.start_s == t]
        out += [f"fault:{f.kind} ends" for f in self.faults if f.end_s == t]
        return out

    def _active(self, t: float, kind: str) -> list[Fault]:
        return [f for f in self._of_kind[kind] if f.active(t)]

    def configure_plant(self, plant, t: float) -> None:
        """Set the plant's fault attributes for the second starting at ``t``."""
        plant_kinds = ("cooling_water_step", "heater_degraded", "valve_stuck_closed")
        if not hasattr(plant, "T_cw_offset"):
            if any(f.kind in plant_kinds for f in self.faults):
                raise ValueError(f"faults: {type(plant).__name__} has no fault hooks (T_cw_offset, "
                                 "heater_factor, valve_stuck_closed) for the plant faults requested")
            return
        if not self.faults:  # what the lines below set when no fault is active
            plant.T_cw_offset, plant.heater_factor, plant.valve_stuck_closed = 0, 1.0, False
            return
        plant.T_cw_offset = sum(f.magnitude for f in self._active(t, "cooling_water_step"))
        plant.heater_factor = min([f.magnitude for f in self._active(t, "heater_degraded")] + [1.0])
        plant.valve_stuck_closed = bool(self._active(t, "valve_stuck_closed"))

    def measurement(self, t: float, y: tuple[float, float]) -> tuple[float, float]:
        """What the sensors read at ``t`` given the plant's measurement ``y``."""
        y_feed, y_ret = y
        if not self.faults:
            return y_feed, y_ret
        for i, f in enumerate(self.faults):
            if f.kind == "sensor_stuck":
                if f.active(t):
                    y_feed, y_ret = self._stuck.setdefault(i, (y_feed, y_ret))
                else:
                    self._stuck.pop(i, None)
        for f in self._active(t, "sensor_spike"):
            y_feed += f.magnitude
        if self._active(t, "sensor_dropout"):
            y_feed, y_ret = math.nan, math.nan
        return y_feed, y_ret

    def reference(self, t: float, r: float) -> float:
        """The reference the controller sees at ``t`` (an unreachable one during that fault)."""
        if not self.faults:
            return r
        faults = self._active(t, "reference_unreachable")
        return faults[-1].magnitude if faults else r

    def solver_outcome(self, t: float) -> str | None:
        """``"failure"``, ``"timeout"`` or None for a controller call at ``t``."""
        if not self.faults:
            return None
        if self._active(t, "solver_failure"):
            return "failure"
        if self._active(t, "solver_timeout"):
            return "timeout"
        return None
