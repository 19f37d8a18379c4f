"""The served unit's address space: which nodes are EUROMAP 82.1's, which are ours, and their units.

The browse names of the standard's nodes follow OPC 40082-1 (EUROMAP 82.1, temperature control devices),
namespace :data:`TCD_NS`. Its NodeSet2 XML was not at hand (no network where this was written), so the
nodes were **built by hand** from the browse names, with simplified types: plain variables (an
``AnalogItemType`` with ``EngineeringUnits`` and ``EURange`` for temperatures) where the specification has
objects of its own types, an ``Int32`` with our values for ``OperatingMode`` and a ``String`` array for
``ActiveErrors``. A client that browses for the standard's names finds them; one that relies on the
specification's types does not.

The specification has no writable heater or valve output (a TCU controls its own temperature). Direct
actuation, the heartbeat and the interlock state are therefore ours, in the vendor namespace
:data:`VENDOR_NS`, and so is the simulation's clock. Every node's NodeId is a string in :data:`VENDOR_NS`
(the instance's namespace); the browse name carries the namespace of the standard or ours.

===============================================  ========  ======  =====  ====================================
browse path (under ``Objects/TCU``)              standard  type    unit   meaning (role of the node map)
===============================================  ========  ======  =====  ====================================
``DeviceZone/Temperature/ActualValue``           yes       Double  degC   controlled temperature (= feed)
``DeviceZone/Temperature/SetValue``              yes       Double  degC   operator's setpoint (``setpoint``)
``DeviceZone/TemperatureMainLine``               yes       Double  degC   feed temperature (``feed``)
``DeviceZone/TemperatureReturnLine``             yes       Double  degC   return temperature (``return``)
``Operation/OperatingMode``                      yes       Int32   \\-    0 standby, 1 remote, 2 safe (ours)
``ActiveErrors``                                 yes       String  \\-    active errors, "Name: text"
``Actuation/HeaterCommand``, ``ValveCommand``    ours      Bool    \\-    binary commands (``heater_command``)
``Actuation/HeaterDuty``, ``ValveDuty``          ours      Double  1      analog duties in [0, 1]
``Actuation/ActuationMode``                      ours      Int32   \\-    0 binary commands, 1 analog duties
``Actuation/HeaterOutput``, ``ValveOutput``      ours      Bool    \\-    what the actuators did last second
``Actuation/Heartbeat``                          ours      UInt32  \\-    the client's counter (``heartbeat``)
``Actuation/HeartbeatTimeout``                   ours      Double  s      the unit's watchdog limit
``Actuation/InterlockState``                     ours      Bool    \\-    heater cut by a temperature limit
``Actuation/MaxTemperature``                     ours      Double  degC   the interlock's limit
``Simulation/UnitTime``                          ours      Date    \\-    the unit's clock (``clock``)
``Simulation/Speed``, ``Lockstep``, ``Step``     ours      \\-     \\-    simulated time (:mod:`.server`)
===============================================  ========  ======  =====  ====================================

Engineering units are UNECE codes in ``EUInformation`` (namespace :data:`UNITS_NS`): ``CEL`` (degC),
``SEC`` (s), ``C62`` (one).
"""

from __future__ import annotations

from dataclasses import dataclass

#: The EUROMAP 82.1 (OPC 40082-1) namespace: the standard's browse names.
TCD_NS = "http://opcfoundation.org/UA/PlasticsRubber/TCD/"
#: Our namespace: the instance's NodeIds and the browse names of our nodes.
VENDOR_NS = "urn:tcu-study:live"
#: The namespace of UNECE unit codes in ``EUInformation`` (OPC 10000-8).
UNITS_NS = "http://www.opcfoundation.org/UA/units/un/cefact"
#: The root object of the unit under ``Objects``.
ROOT = "TCU"

#: Unit code -> (display name, description) of the engineering units used.
UNITS = {"CEL": ("°C", "degree Celsius"), "SEC": ("s", "second"), "C62": ("1", "one (a fraction)")}


def unit_id(code: str) -> int:
    """The ``UnitId`` of a UNECE code (OPC 10000-8: the code's characters as bytes of an integer).

    >>> unit_id("CEL")
    4408652
    """
    out = 0
    for ch in code:
        out = (out << 8) | ord(ch)
    return out


@dataclass(frozen=True)
class NodeSpec:
    """One variable of the served unit.

    Attributes
    ----------
    path : tuple of str
        Browse path under ``Objects/TCU``; each name is the standard's when ``standard`` (for the
        folders as well) and ours otherwise.
    kind : str
        ``"double"``, ``"bool"``, ``"int32"``, ``"uint32"``, ``"datetime"`` or ``"strings"``.
    writable : bool
        Whether an operator may write it (a client in the ``viewer`` role never may).
    unit : str or None
        UNECE code of its engineering unit (:data:`UNITS`); None for none.
    range : (float, float) or None
        ``EURange`` of an analog value.
    role : str or None
        Its role in the simulator's node map (:mod:`tcu_lib.live.nodemap`).
    standard : bool
        A node of EUROMAP 82.1 (browse names in :data:`TCD_NS`) or ours (:data:`VENDOR_NS`).
    """

    path: tuple[str, ...]
    kind: str
    writable: bool
    unit: str | None
    range: tuple[float, float] | None
    role: str | None
    standard: bool

    @property
    def identifier(self) -> str:
        """The string identifier of its NodeId in :data:`VENDOR_NS`, e.g. ``"TCU/ActiveErrors"``."""
        return "/".join((ROOT, *self.path))

    @property
    def nodeid(self) -> str:
        """Its NodeId as an expanded string with the namespace URI (the node map's form)."""
        return f"nsu={VENDOR_NS};s={self.identifier}"


def _std(path: str, kind: str, writable: bool, unit: str | None, rng, role: str | None) -> NodeSpec:
    return NodeSpec(tuple(path.split("/")), kind, writable, unit, rng, role, True)


def _ours(path: str, kind: str, writable: bool, unit: str | None, rng, role: str | None) -> NodeSpec:
    return NodeSpec(tuple(path.split("/")), kind, writable, unit, rng, role, False)


_T = (-30.0, 200.0)  # EURange of the temperatures [degC]: the range the study's logs accept
#: Every variable of the served unit, in the order of the module table.
NODES: tuple[NodeSpec, ...] = (
    _std("DeviceZone/Temperature/ActualValue", "double", False, "CEL", _T, "actual"),
    _std("DeviceZone/Temperature/SetValue", "double", True, "CEL", _T, "setpoint"),
    _std("DeviceZone/TemperatureMainLine", "double", False, "CEL", _T, "feed"),
    _std("DeviceZone/TemperatureReturnLine", "double", False, "CEL", _T, "return"),
    _std("Operation/OperatingMode", "int32", False, None, None, "operating_mode"),
    _std("ActiveErrors", "strings", False, None, None, "active_errors"),
    _ours("Actuation/HeaterCommand", "bool", True, None, None, "heater_command"),
    _ours("Actuation/ValveCommand", "bool", True, None, None, "valve_command"),
    _ours("Actuation/HeaterDuty", "double", True, "C62", (0.0, 1.0), "heater_duty"),
    _ours("Actuation/ValveDuty", "double", True, "C62", (0.0, 1.0), "valve_duty"),
    _ours("Actuation/ActuationMode", "int32", True, None, None, "actuation_mode"),
    _ours("Actuation/HeaterOutput", "bool", False, None, None, "heater_output"),
    _ours("Actuation/ValveOutput", "bool", False, None, None, "valve_output"),
    _ours("Actuation/Heartbeat", "uint32", True, None, None, "heartbeat"),
    _ours("Actuation/HeartbeatTimeout", "double", False, "SEC", None, "heartbeat_timeout"),
    _ours("Actuation/InterlockState", "bool", False, None, None, "interlock"),
    _ours("Actuation/MaxTemperature", "double", False, "CEL", _T, "max_temperature"),
    _ours("Simulation/UnitTime", "datetime", False, None, None, "clock"),
    _ours("Simulation/Speed", "double", False, None, None, "speed"),
    _ours("Simulation/Lockstep", "bool", False, None, None, "lockstep"),
    _ours("Simulation/Step", "uint32", True, None, None, "step"),
)
#: The nodes by their role.
BY_ROLE = {n.role: n for n in NODES if n.role is not None}


def folders() -> list[tuple[tuple[str, ...], bool]]:
    """The objects between ``TCU`` and the variables: (path, standard), parents first."""
    out: list[tuple[tuple[str, ...], bool]] = []
    for n in NODES:
        for i in range(1, len(n.path)):
            p = n.path[:i]
            if all(q != p for q, _ in out):
                out.append((p, n.standard))
    return out


def table() -> str:
    """The address space as a Markdown table (for docs/live.md): path, standard or ours, type, unit, role."""
    lines = ["| browse path under `Objects/TCU` | namespace | type | unit | writable | node map role |",
             "|---|---|---|---|---|---|"]
    for n in NODES:
        unit = UNITS[n.unit][0] if n.unit else ""
        lines.append(f"| `{'/'.join(n.path)}` | {'EUROMAP 82.1' if n.standard else 'ours'} | {n.kind} | "
                     f"{unit} | {'yes' if n.writable else 'no'} | `{n.role}` |")
    return "\n".join(lines) + "\n"
