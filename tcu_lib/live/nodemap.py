"""The node map: which NodeId of a unit plays which role for the runtime (a TOML file).

A real unit names its nodes as its vendor chose; the runtime (:mod:`tcu_lib.live.runtime`) only knows
*roles*. A node map is a TOML file with one table ``[roles]`` that maps each role to a NodeId in the
standard string form, preferably with the namespace URI (``nsu=URI;s=Name``, ``nsu=URI;i=42``), since
namespace indexes (``ns=2;s=Name``) can change from one server start to the next::

    # my unit
    [roles]
    feed = "nsu=urn:vendor:tcu;s=Zone1.SupplyTemp"
    heater_command = "nsu=urn:vendor:tcu;s=Zone1.HeatOut"
    ...

:data:`ROLES` lists the roles and what they mean; which ones a run needs depends on its settings
(:meth:`NodeMap.require`). The simulator's map (:func:`simulator_map`, ``python -m tcu_lib.live node-map``
prints it) is the default. The data type of every node written is read from the unit when connecting, so a
map needs no types. An error names the file, the role and what was expected.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .nodes import BY_ROLE, VENDOR_NS

#: Every role of a node map -> what the node is.
ROLES: dict[str, str] = {
    "feed": "feed (main line) temperature [degC], read every second",
    "return": "return line temperature [degC], read every second",
    "setpoint": "the operator's setpoint [degC] (for --reference unit)",
    "actual": "the controlled temperature [degC] (not used by the runtime)",
    "heater_command": "binary heater command, written every second (client-side modulation)",
    "valve_command": "binary cooling-valve command, written every second (client-side modulation)",
    "heater_duty": "analog heater duty in [0, 1] (the unit modulates)",
    "valve_duty": "analog valve duty in [0, 1] (the unit modulates)",
    "actuation_mode": "0 binary commands, 1 analog duties (written once when connecting)",
    "heater_output": "what the heater did over the last second (read back)",
    "valve_output": "what the valve did over the last second (read back)",
    "heartbeat": "the client's heartbeat counter, written every second",
    "heartbeat_timeout": "the unit's heartbeat limit [s] (read once)",
    "interlock": "heater cut by a temperature limit (Boolean)",
    "max_temperature": "the interlock's limit [degC] (read once)",
    "operating_mode": "the unit's operating mode (2: safe state)",
    "active_errors": "the unit's active errors (text)",
    "clock": "the unit's clock (a DateTime): the age of a value is clock - its source time stamp",
    "speed": "simulated seconds per wall second of a served simulator (read once)",
    "lockstep": "a served simulator steps only when asked (read once)",
    "step": "write the next step number to advance a lockstep simulator",
}
#: The clock of a unit whose map names none: the standard's ``Server/ServerStatus/CurrentTime``.
SERVER_CLOCK = "i=2258"
_ID_KINDS = ("i=", "s=", "g=", "b=")


def _check_nodeid(text: object, role: str, source: str) -> str:
    """``text`` if it is a NodeId string (``nsu=URI;s=..``, ``ns=N;i=..``, ``i=..``, ...), else ValueError."""
    expected = ("expected a NodeId string such as 'nsu=urn:vendor:tcu;s=Zone1.Temp', 'ns=2;i=1001' or "
                "'i=2258'")
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"{source}: role {role!r}: {expected}, got {text!r}")
    parts = text.strip().split(";", 1)
    ident = parts[-1]
    if len(parts) == 2:
        prefix = parts[0]
        ok_prefix = (prefix.startswith("nsu=") and len(prefix) > 4) or (
            prefix.startswith("ns=") and prefix[3:].isdigit())
        if not ok_prefix:
            raise ValueError(f"{source}: role {role!r}: namespace part {prefix!r} is neither 'nsu=URI' nor "
                             f"'ns=INDEX'; {expected}")
    if not ident.startswith(_ID_KINDS) or len(ident) <= 2:
        raise ValueError(f"{source}: role {role!r}: identifier {ident!r} must start with one of "
                         f"{', '.join(_ID_KINDS)} and not be empty; {expected}")
    if ident.startswith("i=") and not ident[2:].isdigit():
        raise ValueError(f"{source}: role {role!r}: numeric identifier {ident!r} is not a whole number; "
                         f"{expected}")
    return text.strip()


@dataclass(frozen=True)
class NodeMap:
    """Roles -> NodeId strings, with the file they came from (for messages).

    Attributes
    ----------
    nodes : mapping of str to str
        Role -> NodeId string (:data:`ROLES` are the allowed roles).
    source : str
        The file, or ``"<simulator map>"``.
    """

    nodes: Mapping[str, str]
    source: str = "<node map>"

    def __post_init__(self) -> None:
        for role, text in self.nodes.items():
            if role not in ROLES:
                raise ValueError(f"{self.source}: unknown role {role!r}; expected one of {', '.join(ROLES)}")
            _check_nodeid(text, role, self.source)

    def __contains__(self, role: object) -> bool:
        return role in self.nodes

    def __getitem__(self, role: str) -> str:
        self.require([role], "this run")
        return self.nodes[role]

    def require(self, roles: Iterable[str], why: str) -> None:
        """``ValueError`` naming the file and every missing role unless the map has all of ``roles``."""
        missing = [r for r in roles if r not in self.nodes]
        if missing:
            listed = "; ".join(f"{r} ({ROLES[r]})" for r in missing)
            raise ValueError(f"{self.source}: {why} needs the role(s) {listed}; add them to the [roles] "
                             f"table")

    def clock(self) -> str:
        """The clock's NodeId: the map's ``clock``, else the standard server clock (:data:`SERVER_CLOCK`)."""
        return self.nodes.get("clock", SERVER_CLOCK)


def parse_node_map(text: str, source: str = "<node map>") -> NodeMap:
    """A node map from TOML text (module notes); ``ValueError`` naming ``source`` on any problem."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML ({exc}); expected a [roles] table of role = \"NodeId\"") \
            from None
    extra = sorted(set(doc) - {"roles"})
    if extra:
        raise ValueError(f"{source}: unknown top-level key(s) {extra}; expected only a [roles] table")
    roles = doc.get("roles")
    if not isinstance(roles, dict):
        raise ValueError(f"{source}: no [roles] table; expected [roles] with lines role = \"NodeId\"")
    return NodeMap(dict(roles), source)


def load_node_map(path: str | Path | None) -> NodeMap:
    """The node map of ``path`` (a TOML file), or the simulator's for None."""
    if path is None:
        return simulator_map()
    p = Path(path)
    if not p.is_file():
        what = "is a folder" if p.exists() else "does not exist"
        raise ValueError(f"{p}: node map file {what}; expected a TOML file with a [roles] table "
                         f"(python -m tcu_lib.live node-map prints an example)")
    return parse_node_map(p.read_text(encoding="utf-8"), str(p))


def simulator_map_text() -> str:
    """The served simulator's node map as TOML (every role of :data:`ROLES` it serves)."""
    lines = ["# Node map of the served TCU simulator (python -m tcu_lib.live serve-sim).",
             f"# NodeIds in our namespace {VENDOR_NS}; docs/live.md says which nodes are EUROMAP 82.1's.",
             "[roles]"]
    for role, meaning in ROLES.items():
        if role in BY_ROLE:
            lines.append(f"{role} = \"{BY_ROLE[role].nodeid}\"  # {meaning}")
    return "\n".join(lines) + "\n"


def simulator_map() -> NodeMap:
    """The served simulator's node map (the default)."""
    return parse_node_map(simulator_map_text(), "<simulator map>")
