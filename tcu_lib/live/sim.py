"""The simulated TCU behind the OPC UA server: the study's plant with the safety a real unit has.

:class:`SimUnit` is the served unit without the protocol (:mod:`tcu_lib.live.server` puts it on OPC UA): a
:class:`~tcu_lib.plant.TCUPlant` stepped one simulated second at a time with the commands the client last
wrote, and around it what a unit enforces by itself, whatever a client writes:

* **No heartbeat, no output.** Until the first change of the client's heartbeat counter the unit is in
  ``STANDBY`` (heater off, valve in its safe position). While the heartbeat changes, the unit is ``REMOTE``:
  its outputs follow the commands. When it has not changed for longer than ``heartbeat_timeout_s`` of unit
  time, the unit goes ``SAFE`` by itself (heater off, valve ``safe_valve``) and raises ``HeartbeatTimeout``
  in its active errors; a changing heartbeat brings it back to ``REMOTE`` and clears the entry.
* **Maximum temperature interlock.** While the feed reading is at or above ``max_temperature`` the heater
  is cut (released below ``max_temperature - hysteresis_K``), with the entry ``MaxTemperatureInterlock``.
  The plant's own safety thermostat on the tank (:class:`~tcu_lib.plant.TCUPlant`, B7) acts as well; the
  interlock state reports either.
* **Actuation modes.** ``BINARY``: the client writes the binary heater and valve commands every second
  (it runs the delta modulator of eq. 1). ``ANALOG``: the client writes analog duties in [0, 1] and the unit
  modulates them itself, with the study's :class:`~tcu_lib.loop.modulation.DeltaModulator` (reset whenever
  the unit enters ``REMOTE``).

Time. The unit's clock counts simulated seconds from the start (``t``); a sample taken at step ``k`` has the
time stamp ``k``. In free-running mode (:mod:`tcu_lib.live.server`) the clock runs at ``speed`` times the
wall clock and the server steps the plant on it; in lockstep mode the clock stands still until the client
asks for the next step (:meth:`SimUnit.step`), so a run is the same bit for bit whatever the machine's load.

Injected faults (:class:`SimFault`, unit time ``[start, end)``): ``freeze`` (a role's value and its source
time stamp stop changing: a stale value, as from a data logger that stopped), ``stuck`` (the value stops
changing but keeps fresh time stamps: a stuck sensor, for the plausibility monitor to find), ``bad`` and
``uncertain`` (the role's status code) and ``reject_writes`` (every write is refused). Network faults (a
dropped connection, a slow answer) are :class:`tcu_lib.live.relay.Relay`'s.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ..checks import finite, integer, positive
from ..loop.modulation import DeltaModulator
from ..plant import VARIANTS, TCUPlant

#: Kinds of :class:`SimFault`.
FAULT_KINDS = ("freeze", "stuck", "bad", "uncertain", "reject_writes")
#: Roles a ``freeze``, ``bad`` or ``uncertain`` fault may act on (the published measurements).
FAULT_ROLES = ("feed", "return", "setpoint")


class Mode(enum.IntEnum):
    """The unit's operating mode (the served ``Operation/OperatingMode``; the values are ours)."""

    #: No client heartbeat yet: outputs off.
    STANDBY = 0
    #: A client's heartbeat is alive: the outputs follow its commands.
    REMOTE = 1
    #: The heartbeat stopped: outputs in the safe state until it changes again.
    SAFE = 2


class Actuation(enum.IntEnum):
    """How the client actuates (the served ``ActuationMode``, a node of ours)."""

    #: Binary heater and valve commands, modulated by the client.
    BINARY = 0
    #: Analog duties in [0, 1], modulated by the unit (eq. 1).
    ANALOG = 1


@dataclass(frozen=True)
class SimFault:
    """A fault of the served unit over unit time ``[start, end)`` [s].

    Attributes
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    start, end : float
        When it acts [s of unit time]; ``end`` may be ``inf``.
    role : str
        For every kind but ``reject_writes``: the measurement it acts on (:data:`FAULT_ROLES`).
    """

    kind: str
    start: float
    end: float = math.inf
    role: str = "feed"

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"SimFault: kind must be one of {FAULT_KINDS}, got {self.kind!r}")
        start = finite(self.start, "SimFault: start")
        if not (isinstance(self.end, int | float) and self.end > start):
            raise ValueError(f"SimFault: end must be a time after start {start!r} (or inf), got {self.end!r}")
        if self.kind != "reject_writes" and self.role not in FAULT_ROLES:
            raise ValueError(f"SimFault: role must be one of {FAULT_ROLES} for a {self.kind!r} fault, got "
                             f"{self.role!r}")

    def active(self, t: float) -> bool:
        """Whether the fault acts at unit time ``t``."""
        return self.start <= t < self.end


@dataclass(frozen=True)
class SimSettings:
    """The served simulator's settings.

    Attributes
    ----------
    variant : str
        Plant variant, a name of :data:`tcu_lib.plant.VARIANTS`.
    seed : int
        Seed of the plant (:class:`~tcu_lib.plant.TCUPlant`): the same seed, the same unit bit for bit.
    T0 : float or None
        Initial temperature of the unit [degC]; None: the variant's ``T0``.
    speed : float
        Simulated seconds per wall second in free-running mode (1: real time).
    lockstep : bool
        Step only when the client asks (module notes); ``speed`` is then unused.
    heartbeat_timeout_s : float
        Unit time without a change of the client's heartbeat after which the unit goes ``SAFE`` [s], more
        than 1 s. In lockstep mode the same number of wall seconds also trips it (a client that went away).
    max_temperature : float or None
        Feed reading at which the heater is interlocked [degC]; None: the variant's ``T_max``.
    hysteresis_K : float or None
        The interlock releases below ``max_temperature - hysteresis_K`` [K]; None: the variant's ``T_hyst``.
    safe_valve : int
        Valve position of the safe state (0 closed, 1 open).
    """

    variant: str = "water"
    seed: int = 0
    T0: float | None = None
    speed: float = 1.0
    lockstep: bool = False
    heartbeat_timeout_s: float = 5.0
    max_temperature: float | None = None
    hysteresis_K: float | None = None
    safe_valve: int = 0

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"SimSettings: variant must be one of {sorted(VARIANTS)}, got {self.variant!r}")
        integer(self.seed, "SimSettings: seed")
        if self.T0 is not None:
            finite(self.T0, "SimSettings: T0")
        positive(self.speed, "SimSettings: speed")
        if not finite(self.heartbeat_timeout_s, "SimSettings: heartbeat_timeout_s") > 1.0:
            raise ValueError(f"SimSettings: heartbeat_timeout_s must exceed 1 s (the client writes its "
                             f"heartbeat "
                             f"once a second), got {self.heartbeat_timeout_s!r}")
        if self.max_temperature is not None:
            finite(self.max_temperature, "SimSettings: max_temperature")
        if self.hysteresis_K is not None:
            positive(self.hysteresis_K, "SimSettings: hysteresis_K", allow_zero=True)
        if self.safe_valve not in (0, 1):
            raise ValueError(f"SimSettings: safe_valve must be 0 or 1, got {self.safe_valve!r}")


@dataclass(frozen=True)
class Sample:
    """A published value: ``value``, its status (``"Good"``, ``"Bad"``, ``"Uncertain"``) and its source time
    stamp ``t`` [s of unit time]."""

    value: float
    status: str
    t: float


class SimUnit:
    """The simulated unit with its own safety (module notes).

    Parameters
    ----------
    settings : SimSettings
        Plant, timing and safety settings.
    faults : sequence of SimFault
        Faults to inject.

    Attributes
    ----------
    t : float
        The unit's clock [s]: the time of the last step (the free-running server moves it between steps).
    k : int
        Steps taken.
    mode : Mode
        Operating mode.
    errors : dict of str to str
        Active errors: name -> what happened.
    """

    def __init__(self, settings: SimSettings, faults: tuple[SimFault, ...] | list[SimFault] = ()) -> None:
        self.settings = settings
        params = VARIANTS[settings.variant]
        self.params = params
        self.plant = TCUPlant(params, seed=settings.seed, T0=settings.T0)
        self.faults = tuple(faults)
        self.max_temperature = params.T_max if settings.max_temperature is None else settings.max_temperature
        self.hysteresis_K = params.T_hyst if settings.hysteresis_K is None else settings.hysteresis_K
        self.k = 0
        self.t = 0.0
        self.mode = Mode.STANDBY
        self.actuation = Actuation.BINARY
        self.errors: dict[str, str] = {}
        self.commands = {"heater_command": 0, "valve_command": 0}
        self.duties = {"heater_duty": 0.0, "valve_duty": 0.0}
        self.setpoint = Sample(float(self.plant.measurement[0]), "Good", 0.0)
        self.heartbeat = 0
        self._hb_t = 0.0  # unit time of the last heartbeat change
        self._hb_wall = 0.0  # wall time (monotonic, the caller's) of the last heartbeat change
        self.interlock = False
        self.outputs = (0, settings.safe_valve)  # what the heater and valve did over the last second
        self.modulator = DeltaModulator(("heat", "cool"))
        self._frozen: dict[str, Sample] = {}  # role -> the sample a 'freeze' or 'stuck' fault holds
        self._published = self._fresh_samples()
        self._update_interlock()

    # ------------------------------------------------------------------------------------ client writes
    def check_writable(self) -> None:
        """``PermissionError`` while a ``reject_writes`` fault acts (the server refuses the write)."""
        if any(f.kind == "reject_writes" and f.active(self.t) for f in self.faults):
            raise PermissionError("the unit refuses writes (injected fault 'reject_writes')")

    def write_heartbeat(self, value: int, wall: float) -> None:
        """The client's heartbeat counter (an int); a change at ``wall`` [s, monotonic] keeps the unit
        alive."""
        self.check_writable()
        v = integer(value, "heartbeat")
        if v != self.heartbeat:
            self.heartbeat, self._hb_t, self._hb_wall = v, self.t, wall
            if self.mode != Mode.REMOTE:
                self.mode = Mode.REMOTE
                self.errors.pop("HeartbeatTimeout", None)
                self.modulator.reset()

    def write_command(self, role: str, value: int | bool) -> None:
        """A binary command: ``role`` ``"heater_command"`` or ``"valve_command"``, ``value`` 0/1 or a bool."""
        self.check_writable()
        if role not in self.commands:
            raise ValueError(f"write_command: role must be one of {tuple(self.commands)}, got {role!r}")
        if value not in (0, 1):
            raise ValueError(f"{role}: expected 0 or 1 (a Boolean), got {value!r}")
        self.commands[role] = int(value)

    def write_duty(self, role: str, value: float) -> None:
        """An analog duty: ``role`` ``"heater_duty"`` or ``"valve_duty"``, ``value`` in [0, 1]."""
        self.check_writable()
        if role not in self.duties:
            raise ValueError(f"write_duty: role must be one of {tuple(self.duties)}, got {role!r}")
        v = finite(value, role)
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{role}: expected a duty in [0, 1], got {value!r}")
        self.duties[role] = v

    def write_actuation(self, value: int) -> None:
        """The actuation mode (:class:`Actuation`, 0 or 1); a change resets the unit's modulator."""
        self.check_writable()
        if value not in (0, 1):
            raise ValueError(f"actuation_mode: expected 0 (binary commands) or 1 (analog duties), got "
                             f"{value!r}")
        if Actuation(value) != self.actuation:
            self.actuation = Actuation(value)
            self.modulator.reset()

    def write_setpoint(self, value: float) -> None:
        """The operator's setpoint [degC] (the served ``Temperature/SetValue``)."""
        self.check_writable()
        v = finite(value, "setpoint")
        if not -30.0 <= v <= self.max_temperature:
            raise ValueError(f"setpoint: expected a temperature in [-30, {self.max_temperature:g}] degC, got "
                             f"{value!r}")
        self.setpoint = Sample(v, "Good", self.t)

    # ------------------------------------------------------------------------------------------- stepping
    def watchdog(self, wall: float) -> None:
        """Trip to ``SAFE`` when the heartbeat has not changed for ``heartbeat_timeout_s`` of unit time (and,
        in lockstep mode, of wall time ``wall`` [s, the clock of :meth:`write_heartbeat`])."""
        if self.mode != Mode.REMOTE:
            return
        limit = self.settings.heartbeat_timeout_s
        quiet_unit = self.t - self._hb_t
        quiet_wall = wall - self._hb_wall
        if quiet_unit > limit or (self.settings.lockstep and quiet_wall > limit):
            self.mode = Mode.SAFE
            quiet = quiet_unit if quiet_unit > limit else quiet_wall
            self.errors["HeartbeatTimeout"] = (f"no change of the client heartbeat for {quiet:.1f} s (limit "
                                               f"{limit:g} s): heater off, valve {self._valve_word()}")

    def step(self, wall: float) -> None:
        """One second of the unit: outputs from the commands and the safety, the plant, the new samples."""
        self.watchdog(wall)
        if self.mode == Mode.REMOTE:
            if self.actuation == Actuation.ANALOG:
                ud = self.modulator.step((self.duties["heater_duty"], self.duties["valve_duty"])).tolist()
                heat, cool = int(ud[0]), int(ud[1])
            else:
                heat, cool = self.commands["heater_command"], self.commands["valve_command"]
        else:
            heat, cool = 0, self.settings.safe_valve
        if self.interlock:
            heat = 0
        self.outputs = (heat, cool)
        self.plant.step(heat, cool)
        self.k += 1
        self.t = float(self.k)
        self._update_interlock()
        self._published = self._fresh_samples()
        for role in FAULT_ROLES:  # a freeze that begins now holds this step's sample
            self.sample(role)
        self.watchdog(wall)

    def advance_clock(self, t: float) -> None:
        """Move the clock between steps (free-running mode: the wall clock times ``speed``)."""
        self.t = max(self.t, float(t))

    def _update_interlock(self) -> None:
        y = float(self.plant.measurement[0])
        if self.interlock and y < self.max_temperature - self.hysteresis_K:
            self.interlock = False
        elif not self.interlock and y >= self.max_temperature:
            self.interlock = True
        if self.interlock:
            release = self.max_temperature - self.hysteresis_K
            self.errors["MaxTemperatureInterlock"] = (f"feed {y:.1f} degC reached the limit "
                                                      f"{self.max_temperature:g} degC: heater cut until "
                                                      f"below {release:g} degC")
        else:
            self.errors.pop("MaxTemperatureInterlock", None)

    @property
    def interlocked(self) -> bool:
        """The heater is cut by a temperature limit: this unit's interlock or the plant's thermostat (B7)."""
        return self.interlock or self.plant.truth["interlock"] > 0.0

    def _valve_word(self) -> str:
        return "open" if self.settings.safe_valve else "closed"

    # ------------------------------------------------------------------------------------------ samples
    def _fresh_samples(self) -> dict[str, Sample]:
        y_feed, y_ret = self.plant.measurement
        return {"feed": Sample(float(y_feed), "Good", self.t), "return": Sample(float(y_ret), "Good", self.t)}

    def sample(self, role: str) -> Sample:
        """The published value of ``role`` (``"feed"``, ``"return"``, ``"setpoint"``) with the faults."""
        s = self.setpoint if role == "setpoint" else self._published[role]
        held = False
        for f in self.faults:
            if f.role != role or not f.active(self.t):
                continue
            if f.kind in ("freeze", "stuck"):
                held = True
                first = self._frozen.setdefault(role, s)
                s = first if f.kind == "freeze" else Sample(first.value, first.status, s.t)
            elif f.kind in ("bad", "uncertain"):
                s = Sample(s.value, f.kind.capitalize(), s.t)
        if not held:
            self._frozen.pop(role, None)
        return s
