"""What the runtime needs of a unit, whatever the transport: the :class:`Unit` protocol.

The runtime (:mod:`tcu_lib.live.runtime`) drives a unit through five calls, so that another transport (the
TCLab kit over its serial link, a vendor's protocol) is a second implementation of :class:`Unit` and nothing
else changes::

    await unit.connect()                 # open the link (and say how it actuates)
    reading = await unit.read()          # every second: measurements with status and age, the unit's state
    await unit.write(Command(...))       # every second: heater and valve, heartbeat (and the lockstep step)
    await unit.safe(heartbeat, step)     # heater off, valve in its safe position, heartbeat kept alive
    await unit.close()

A call that fails raises :class:`UnitError`: :class:`LinkLost` when the link is gone or timed out (the
runtime reconnects), :class:`Refused` when the unit answered but refused (a Bad status on a write).
:class:`~tcu_lib.live.opcua_unit.OpcUaUnit` is the OPC UA implementation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

#: Status classes of a value (OPC UA's: the top two bits of the status code).
STATUSES = ("Good", "Uncertain", "Bad")
#: The unit's ``operating_mode`` in its own safe state (:class:`tcu_lib.live.sim.Mode`).
SAFE_MODE = 2


class UnitError(Exception):
    """A call to the unit failed."""


class LinkLost(UnitError):
    """The link to the unit is gone or did not answer in time; reconnect."""


class Refused(UnitError):
    """The unit answered and refused (a Bad status), e.g. a write it does not accept."""


@dataclass(frozen=True)
class Value:
    """One value read from the unit.

    Attributes
    ----------
    value : float
        The value (a Boolean as 0.0 or 1.0; NaN when the unit sent none).
    status : str
        Its status class, one of :data:`STATUSES`.
    code : str
        The unit's name of the status (e.g. ``"BadSensorFailure"``).
    age_s : float
        The unit's clock minus the value's source time stamp [s of unit time] (NaN without a time stamp).
    """

    value: float
    status: str
    code: str
    age_s: float

    @property
    def good(self) -> bool:
        """Status Good and a finite value."""
        return self.status == "Good" and math.isfinite(self.value)


@dataclass(frozen=True)
class Reading:
    """One read of the unit.

    Attributes
    ----------
    clock : float
        The unit's clock at the read [s, POSIX time of the unit; a served simulator's runs at its speed].
    values : mapping of str to Value
        Role -> value for every role read (``feed``, ``return``, ``setpoint``, ``operating_mode``, ...).
    errors : tuple of str
        The unit's active errors (empty if it reports none).
    """

    clock: float
    values: Mapping[str, Value]
    errors: tuple[str, ...] = ()

    def get(self, role: str) -> Value | None:
        """The value of ``role`` or None if it was not read."""
        return self.values.get(role)

    def problems(self, measured: tuple[str, ...], commanded: tuple[str, ...], stale_s: float) -> list[str]:
        """Why this reading cannot be used for control, in words (empty: it can): a role of ``measured``
        (``return`` may be missing: not every unit has one) or ``commanded`` not read or not Good, a
        ``measured`` value older than ``stale_s`` [s of unit time], the unit in its own safe state."""
        out = []
        for role in (*measured, *commanded):
            v = self.get(role)
            if v is None:
                if role != "return":
                    out.append(f"{role}: not read")
            elif not v.good:
                out.append(f"{role}: status {v.code}" + ("" if math.isfinite(v.value) else " (no value)"))
            elif role in measured and not v.age_s <= stale_s:
                out.append(f"stale {role}: its source time stamp is {v.age_s:.1f} s old (limit "
                           f"{stale_s:g} s)")
        mode = self.get("operating_mode")
        if mode is not None and mode.value == SAFE_MODE:
            out.append(f"the unit is in its safe state ({'; '.join(self.errors) or 'no error reported'})")
        return out


@dataclass(frozen=True)
class Command:
    """What to write in one second.

    Attributes
    ----------
    heater, valve : float
        Binary commands (0 or 1) when the client modulates, analog duties in [0, 1] when the unit does.
    heartbeat : int
        The heartbeat counter (changes every second while the client is alive).
    step : int or None
        The next step of a lockstep simulator, written last; None otherwise.
    """

    heater: float
    valve: float
    heartbeat: int
    step: int | None = None


@runtime_checkable
class Unit(Protocol):
    """A unit the runtime can drive (module notes)."""

    #: Where the unit is, for messages (e.g. the endpoint URL).
    name: str
    #: ``"binary"``: :class:`Command` carries the modulated commands; ``"analog"``: duties the unit modulates.
    actuation: str

    @property
    def connected(self) -> bool:
        """Whether the link is open."""
        ...

    async def connect(self) -> None:
        """Open the link; :class:`UnitError` (with the reason) if it cannot be opened."""
        ...

    async def read(self) -> Reading:
        """Read the measurements and the unit's state."""
        ...

    async def write(self, command: Command) -> None:
        """Write the commands, the heartbeat and (lockstep) the step, in this order."""
        ...

    async def safe(self, heartbeat: int, step: int | None = None) -> None:
        """Write the safe state: heater off, valve in its safe position; the heartbeat (and step) as given."""
        ...

    async def close(self) -> None:
        """Close the link (no error if it is already closed)."""
        ...
