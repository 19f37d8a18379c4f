"""The TCLab kit as a unit: :class:`TCLabUnit`, the second :class:`~tcu_lib.live.unit.Unit` of the runtime.

The TCLab (temperature control laboratory, an Arduino shield with two transistor heaters and two
thermistors, used in process-control courses) is driven through its own package, ``tclab`` (pinned in the
lock): ``tclab.TCLab`` talks to a kit on a serial port, ``tclab.TCLabModel`` is the package's emulator, a
plant this project did not write. Roles, as for the heater-only path of :mod:`tcu_lib.byo`:

==================  ==========================================================================
runtime role        TCLab
==================  ==========================================================================
``feed``            ``T1`` [degC], the thermistor beside heater 1 (read every second)
heater              heater 1, ``Q1`` in percent = 100 x the analog duty ``u_heat`` (the kit
                    modulates it itself: actuation ``"analog"``, no delta modulator)
valve               none: the kit has no cooler; a command to cool is refused (:class:`Refused`)
``return``          none (not read; the runtime and the monitor work without it)
``interlock``       ours, on the client: heater 1 is held at 0 while ``T1 >= max_temperature``
                    and released below ``max_temperature - hysteresis_K``
``heater_output``   ``Q1`` as the kit reports it, / 100 (the log's ``out_heat``)
==================  ==========================================================================

The kit has no source time stamps, status codes or heartbeat: a value is as old as the read (age 0), a
failed serial call is a lost link (the runtime reconnects), and the kit's safe state (heater 1 and 2 at 0)
is written by the runtime; nothing on the kit itself switches the heaters off if this process dies.

Time. The unit's clock is ``tclab``'s lab time (``tclab.labtime``). The emulator runs at ``speedup``
times the wall clock (``tclab.setup(connected=False, speedup=N)`` does the same; the clock is the package's
global one), or in **lockstep**: ``TCLabModel(synced=False)`` advanced by exactly one second when the
runtime writes the next step, so a run takes only the computing time and repeats bit for bit with the same
``seed`` (the emulator's sensor noise comes from Python's :mod:`random`, seeded when connecting).
"""

from __future__ import annotations

import contextlib
import io
import math
import random
from dataclasses import dataclass
from typing import Any

from ..checks import finite, integer, positive
from ..loop.monitor import MonitorLimits
from .unit import Command, LinkLost, Reading, Refused, Value

#: ``Q1`` of a full heater [%].
FULL_PERCENT = 100.0
#: The plausibility monitor's limits for the kit (:class:`~tcu_lib.loop.monitor.MonitorLimits`; the rest
#: are the study's): ``T1`` comes in A/D steps of 0.3223 K (``tclab.TCLabModel.quantize``), and in a hold
#: the kit needs some 30-50 % of heater 1 while ``T1`` stays within a step or two, so a reading must move
#: only when the heater ran at 90 % or more over the window (from cold, 60 s at full power raise ``T1`` by
#: several kelvin: the emulator's sensor lags its heater by 140 s).
TCLAB_MONITOR_LIMITS = MonitorLimits(quant_K=0.3223, stuck_duty=0.9)


@dataclass(frozen=True)
class TCLabSettings:
    """Which kit and its limits.

    Attributes
    ----------
    emulator : bool
        ``tclab.TCLabModel`` (the package's emulator) instead of a kit on a serial port.
    port : str
        Serial port of the kit ("" : the first Arduino ``tclab`` finds).
    speedup : float
        Emulator only: lab seconds per wall second (a kit runs in real time, 1).
    lockstep : bool
        Emulator only: advance one second per step the runtime writes (module notes).
    seed : int
        Emulator only: seed of its sensor noise (Python's :mod:`random`).
    max_temperature : float
        ``T1`` at which heater 1 is held off [degC] (module notes).
    hysteresis_K : float
        The interlock releases below ``max_temperature - hysteresis_K`` [K].
    """

    emulator: bool = False
    port: str = ""
    speedup: float = 1.0
    lockstep: bool = False
    seed: int = 0
    max_temperature: float = 70.0
    hysteresis_K: float = 2.0

    def __post_init__(self) -> None:
        positive(self.speedup, "TCLabSettings: speedup")
        if not self.emulator and (self.speedup != 1.0 or self.lockstep):
            raise ValueError(f"TCLabSettings: a kit runs in real time; speedup {self.speedup!r} and lockstep "
                             f"{self.lockstep!r} need the emulator (emulator=True, --tclab-emulator)")
        integer(self.seed, "TCLabSettings: seed")
        finite(self.max_temperature, "TCLabSettings: max_temperature")
        positive(self.hysteresis_K, "TCLabSettings: hysteresis_K", allow_zero=True)


def _quiet(make: Any, *args: Any, **kw: Any) -> Any:
    """Call ``make`` without the lines ``tclab`` prints to stdout."""
    with contextlib.redirect_stdout(io.StringIO()):
        return make(*args, **kw)


class TCLabUnit:
    """The TCLab kit or its emulator behind the :class:`~tcu_lib.live.unit.Unit` protocol (module notes).

    Parameters
    ----------
    settings : TCLabSettings
        Which kit, its clock and its temperature limit.

    Attributes
    ----------
    lab : tclab.TCLab or tclab.TCLabModel or None
        The ``tclab`` object while connected (the emulator's object lives on across a reconnect: it is the
        plant).
    k : int
        Lockstep: seconds the emulator has advanced.
    """

    actuation = "analog"

    def __init__(self, settings: TCLabSettings = TCLabSettings()) -> None:
        self.settings = settings
        s = settings
        self.name = (f"TCLabModel (tclab emulator, {'lockstep' if s.lockstep else f'speedup {s.speedup:g}'})"
                     if s.emulator else f"TCLab kit on {s.port or 'the first serial port with an Arduino'}")
        self.lab: Any = None
        self._model: Any = None  # the emulator (kept across reconnects)
        self._open = False
        self.k = 0
        self.interlock = False

    @property
    def connected(self) -> bool:
        return self._open

    async def connect(self) -> None:
        """Open the kit (or make the emulator on first connect); :class:`LinkLost` if there is none."""
        import tclab  # type: ignore[import-untyped]

        s = self.settings
        if s.emulator:
            if self._model is None:
                random.seed(s.seed)
                if not s.lockstep:
                    tclab.labtime.set_rate(s.speedup)
                    tclab.labtime.start()
                self._model = _quiet(tclab.TCLabModel, synced=not s.lockstep)
                self.k = 0
            self.lab = self._model
        else:
            try:
                self.lab = _quiet(tclab.TCLab, port=s.port)
            except Exception as exc:  # no kit, a busy port, old firmware: tclab raises RuntimeError mostly
                raise LinkLost(f"connect to {self.name}: {type(exc).__name__}: {exc}") from None
        self._open = True

    def _clock(self) -> float:
        import tclab

        return float(self.k) if self.settings.lockstep else float(tclab.labtime.time())

    async def read(self) -> Reading:
        lab = self._require()
        try:
            t1 = float(lab.T1)
            q1 = float(lab.Q1())
        except Exception as exc:  # a serial error or a garbled answer
            raise LinkLost(f"read {self.name}: {type(exc).__name__}: {exc}") from None
        s = self.settings
        if self.interlock and t1 < s.max_temperature - s.hysteresis_K:
            self.interlock = False
        elif not self.interlock and t1 >= s.max_temperature:
            self.interlock = True
            self._set_heater(0.0)
        values = {"feed": Value(t1, "Good" if math.isfinite(t1) else "Bad", "Good", 0.0),
                  "heater_output": Value(q1 / FULL_PERCENT, "Good", "Good", 0.0),
                  "interlock": Value(float(self.interlock), "Good", "Good", 0.0)}
        if s.lockstep:
            values["step"] = Value(float(self.k), "Good", "Good", 0.0)
        return Reading(self._clock(), values)

    async def write(self, command: Command) -> None:
        """Heater 1 at ``100 * command.heater`` percent (0 while interlocked); a cooling command is refused;
        in lockstep the emulator then advances to ``command.step``."""
        lab = self._require()
        heater = finite(command.heater, "TCLabUnit.write: heater")
        if not 0.0 <= heater <= 1.0:
            raise Refused(f"write {self.name}: heater duty must lie in [0, 1], got {heater!r}")
        if command.valve != 0.0:
            raise Refused(f"write {self.name}: the kit has no cooler; got a valve command {command.valve!r} "
                          f"(build the controller heater-only, and the safe valve closed)")
        step = command.step if self.settings.lockstep else None
        if step is not None and step != self.k + 1:
            raise Refused(f"write {self.name}: expected the next step {self.k + 1}, got {step}")
        self._set_heater(0.0 if self.interlock else heater)
        if step is not None:
            lab.update(t=float(step))
            self.k = step

    def _set_heater(self, duty: float) -> None:
        try:
            self.lab.Q1(FULL_PERCENT * duty)
        except Exception as exc:
            raise LinkLost(f"write {self.name}: {type(exc).__name__}: {exc}") from None

    async def safe(self, heartbeat: int, step: int | None = None) -> None:
        """Heater 1 and 2 off (lockstep: and the step, as the runtime asks)."""
        lab = self._require()
        self._set_heater(0.0)
        try:
            lab.Q2(0.0)
        except Exception as exc:
            raise LinkLost(f"safe {self.name}: {type(exc).__name__}: {exc}") from None
        if self.settings.lockstep and step is not None and step == self.k + 1:
            lab.update(t=float(step))
            self.k = step

    async def close(self) -> None:
        """Heaters off; a kit's serial port closed (no error if that fails: the link may be gone)."""
        if not self._open:
            return
        self._open = False
        lab, self.lab = self.lab, None
        with contextlib.suppress(Exception):
            if self.settings.emulator:
                lab.Q1(0.0)
                lab.Q2(0.0)
            else:
                _quiet(lab.close)

    def _require(self) -> Any:
        if not self._open or self.lab is None:
            raise LinkLost(f"{self.name}: not connected")
        return self.lab

