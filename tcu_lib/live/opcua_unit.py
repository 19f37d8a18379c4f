"""A unit over OPC UA: :class:`OpcUaUnit`, the :class:`~tcu_lib.live.unit.Unit` the runtime drives.

The link is always Basic256Sha256 with SignAndEncrypt, a user name and a password, the client's certificate
from ``PKI/client`` (made on first use) and the unit's certificate pinned: the runtime trusts only the
certificate in ``PKI/trusted-servers`` (or the one given), and a unit that presents another is refused.

Every second the runtime reads all roles of the node map it knows in one Read request (:data:`READ_ROLES`,
those the map has, plus the clock) and writes its commands, the heartbeat and the lockstep step in one Write
request, in that order. The age of a value is the unit's clock (the map's ``clock``, or the standard server
clock ``Server/ServerStatus/CurrentTime``) minus the value's source time stamp, both from the same read: no
clock of this machine enters, so the two machines' clocks need not agree. The data type of every node written
is read once when connecting, and values are written in it (a unit whose heater command is an Int32 works as
one whose command is a Boolean).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asyncua import Client, ua
from asyncua.crypto import security_policies, uacrypto
from cryptography import x509

from .nodemap import NodeMap, simulator_map
from .security import CLIENT_URI, Pki, cert_fingerprint
from .unit import Command, LinkLost, Reading, Refused, UnitError, Value

#: The roles read every second when the node map has them (``feed`` it must have); the read-back outputs
#: with analog actuation, the step in lockstep mode, the active errors only when the unit is in its safe
#: state.
READ_ROLES = ("feed", "return", "setpoint", "operating_mode", "interlock")
#: Roles read once when connecting, when the map has them.
INFO_ROLES = ("speed", "lockstep", "heartbeat_timeout", "max_temperature")
#: How the client actuates: binary commands it modulates itself, or analog duties the unit modulates.
ACTUATIONS = ("binary", "analog")
#: Status codes of a refused session that say what to do.
_HINTS = {
    "BadUserAccessDenied": "the user name or password is wrong, or the user may not do this",
    "BadIdentityTokenRejected": "the unit refuses this kind of login (it takes a user name and password)",
    "BadCertificateUntrusted": "the unit does not trust this client's certificate: copy {cert} into the "
                               "unit's trusted clients folder",
    "BadSecurityModeRejected": "the unit takes only encrypted sessions (Basic256Sha256, SignAndEncrypt)",
}
#: Session-level status codes that mean the link is gone (reconnect), not a refusal.
_LOST = ("BadSessionIdInvalid", "BadSessionClosed", "BadSecureChannelClosed", "BadSecureChannelIdInvalid",
         "BadConnectionClosed", "BadTimeout", "BadServerHalted", "BadCommunicationError")


@dataclass(frozen=True)
class ClientSettings:
    """How to reach the unit.

    Attributes
    ----------
    endpoint : str
        ``opc.tcp://HOST:PORT``.
    user, password : str
        The login (an operator of the unit). The password is not shown in the settings' repr.
    pki : Path
        The certificate folder (:class:`~tcu_lib.live.security.Pki`).
    server_cert : Path or None
        The unit's certificate to trust; None: the one in ``pki/trusted-servers``.
    node_map : NodeMap
        Roles -> NodeIds (:mod:`tcu_lib.live.nodemap`; the simulator's by default).
    request_timeout_s : float
        Wall seconds a request may take before the link counts as lost.
    actuation : str
        ``"binary"`` (write the modulated commands) or ``"analog"`` (write duties; the unit modulates).
    safe_valve : int
        Valve position of the safe state (0 closed, 1 open).
    lockstep : bool
        Write the step role after every command (a lockstep simulator).
    control : bool
        This client drives the unit: the roles it writes must be in the map, and it sets the unit's actuation
        mode when connecting. False for a client that only reads (a viewer) or writes the setpoint.
    """

    endpoint: str = "opc.tcp://127.0.0.1:4840"
    user: str = "operator"
    password: str = field(default="", repr=False)
    pki: Path = Path("build/live/pki")
    server_cert: Path | None = None
    node_map: NodeMap = field(default_factory=simulator_map)
    request_timeout_s: float = 2.0
    actuation: str = "binary"
    safe_valve: int = 0
    lockstep: bool = False
    control: bool = True

    def __post_init__(self) -> None:
        if not self.endpoint.startswith("opc.tcp://"):
            raise ValueError(f"ClientSettings: endpoint must be an opc.tcp:// URL, got {self.endpoint!r}")
        if not (math.isfinite(self.request_timeout_s) and self.request_timeout_s > 0):
            raise ValueError(f"ClientSettings: request_timeout_s must be > 0, got {self.request_timeout_s!r}")
        if self.actuation not in ACTUATIONS:
            raise ValueError(f"ClientSettings: actuation must be one of {ACTUATIONS}, got {self.actuation!r}")
        if self.safe_valve not in (0, 1):
            raise ValueError(f"ClientSettings: safe_valve must be 0 or 1, got {self.safe_valve!r}")
        m = self.node_map
        m.require(["feed"], "every client")
        if not self.control:
            return
        m.require(["heartbeat"], "a controlling client")
        if self.actuation == "binary":
            m.require(["heater_command", "valve_command"], "client-side modulation (actuation 'binary')")
        else:
            m.require(["heater_duty", "valve_duty"], "the unit's own modulation (actuation 'analog')")
        if self.lockstep:
            m.require(["step"], "a lockstep run")

    @property
    def write_roles(self) -> tuple[str, str]:
        """The heater and valve roles written every second."""
        return ("heater_command", "valve_command") if self.actuation == "binary" else ("heater_duty",
                                                                                      "valve_duty")


def _lost(exc: BaseException, where: str) -> UnitError:
    """The runtime's error for an asyncua failure: a refusal (the unit answered) or a lost link."""
    if isinstance(exc, ua.UaStatusCodeError):
        name = ua.StatusCode(exc.code).name
        if name in _LOST:
            return LinkLost(f"{where}: {name}")
        return Refused(f"{where}: the unit answered {name}")
    return LinkLost(f"{where}: {type(exc).__name__}: {exc}" if str(exc) else f"{where}: {type(exc).__name__}")


def _posix(t: Any) -> float:
    return t.timestamp() if t is not None else math.nan


def _status(code: ua.StatusCode | None) -> tuple[str, str]:
    if code is None:
        return "Good", "Good"
    status = "Good" if code.is_good() else "Uncertain" if code.is_uncertain() else "Bad"
    return status, code.name


class OpcUaUnit:
    """The unit behind an OPC UA endpoint (module notes).

    Parameters
    ----------
    settings : ClientSettings
        Endpoint, login, certificates, node map and how to actuate.
    """

    def __init__(self, settings: ClientSettings) -> None:
        self.settings = settings
        self.name = settings.endpoint
        self.actuation = settings.actuation
        self.info: dict[str, float] = {}
        self._client: Client | None = None
        self._ids: dict[str, ua.NodeId] = {}
        self._types: dict[str, ua.VariantType] = {}
        self._read: ua.ReadParameters | None = None
        self._read_roles: list[str] = []

    @property
    def connected(self) -> bool:
        return self._client is not None

    async def connect(self) -> None:
        """Open the encrypted session, resolve the node map, learn the written types, set the actuation."""
        s = self.settings
        pki = Pki(s.pki)
        cert, key = pki.ensure(server=False)
        server_cert = s.server_cert if s.server_cert is not None else pki.trusted_server_cert()
        await self._check_server(server_cert)
        client = Client(s.endpoint, timeout=s.request_timeout_s)
        client.application_uri = CLIENT_URI
        client.name = client.description = "TCU study live runtime"
        try:
            await client.set_security(security_policies.SecurityPolicyBasic256Sha256, str(cert), str(key),
                                      server_certificate=str(server_cert),
                                      mode=ua.MessageSecurityMode.SignAndEncrypt)
            client.set_user(s.user)
            client.set_password(s.password)
            await asyncio.wait_for(client.connect(), 3 * s.request_timeout_s)
        except Exception as exc:  # every way a connect fails: the runtime retries
            err = _lost(exc, f"connect to {s.endpoint}")
            if isinstance(exc, ua.UaStatusCodeError):
                name = ua.StatusCode(exc.code).name
                hint = _HINTS.get(name, "")
                err = Refused(f"connect to {s.endpoint}: the unit refused the session ({name})"
                              + (f": {hint.format(cert=cert)}" if hint else ""))
            elif "mismatch" in str(exc).lower():
                err = Refused(f"connect to {s.endpoint}: the unit's certificate is not the trusted one "
                              f"{server_cert}")
            await self._drop(client)
            raise err from None
        self._client = client
        try:
            await self._resolve()
        except UnitError:
            await self.close()
            raise
        except Exception as exc:
            await self.close()
            raise _lost(exc, f"connect to {s.endpoint}") from None

    async def _check_server(self, pinned: Path) -> None:
        """The unit's endpoint for Basic256Sha256 SignAndEncrypt must present the pinned certificate (asked
        on the unencrypted discovery channel, which carries nothing else)."""
        s = self.settings
        probe = Client(s.endpoint, timeout=s.request_timeout_s)
        try:
            endpoints = await asyncio.wait_for(probe.connect_and_get_server_endpoints(),
                                               3 * s.request_timeout_s)
        except Exception as exc:
            await self._drop(probe)
            raise _lost(exc, f"connect to {s.endpoint} (endpoints)") from None
        uri = security_policies.SecurityPolicyBasic256Sha256.URI
        found = [e for e in endpoints if e.SecurityPolicyUri == uri
                 and e.SecurityMode == ua.MessageSecurityMode.SignAndEncrypt]
        if not found:
            raise Refused(f"connect to {s.endpoint}: the unit offers no Basic256Sha256 SignAndEncrypt "
                          f"endpoint "
                          f"(it offers {sorted({e.SecurityPolicyUri for e in endpoints})})")
        presented = uacrypto.x509_from_der(found[0].ServerCertificate)
        trusted = x509.load_der_x509_certificate(Path(pinned).read_bytes())
        if presented != trusted:
            raise Refused(f"connect to {s.endpoint}: the unit presents the certificate "
                          f"{cert_fingerprint(presented)}"
                          f", not the trusted one {pinned} ({cert_fingerprint(trusted)})")

    async def _resolve(self) -> None:
        s, client = self.settings, self._client
        assert client is not None
        names = await client.get_namespace_array()
        ids: dict[str, ua.NodeId] = {}
        for role, text in [*s.node_map.nodes.items(), ("clock", s.node_map.clock())]:
            nid = ua.NodeId.from_string(text)
            uri = getattr(nid, "NamespaceUri", None)
            if uri:
                if uri not in names:
                    raise Refused(f"{s.node_map.source}: role {role!r}: the unit has no namespace {uri!r} "
                                  f"(it has {names})")
                nid = ua.NodeId(nid.Identifier, ua.Int16(names.index(uri)), nid.NodeIdType)
            ids[role] = nid
        self._ids = ids
        written = [*s.write_roles, "heartbeat", *(["step"] if s.lockstep else [])] if s.control else []
        written += [r for r in ("actuation_mode", "setpoint") if r in s.node_map]
        for role in written:
            try:
                self._types[role] = await client.get_node(ids[role]).read_data_type_as_variant_type()
            except ua.UaStatusCodeError as exc:
                raise Refused(f"{s.node_map.source}: role {role!r} ({s.node_map.nodes[role]}): the unit says "
                              f"{ua.StatusCode(exc.code).name}; expected a writable variable") from None
        extra = (["heater_output", "valve_output"] if s.actuation == "analog" else []) + (
            ["step"] if s.lockstep else [])
        self._read_roles = [r for r in (*READ_ROLES, *extra) if r in s.node_map] + ["clock"]
        params = ua.ReadParameters()
        for role in self._read_roles:
            rid = ua.ReadValueId()
            rid.NodeId, rid.AttributeId = ids[role], ua.AttributeIds.Value
            params.NodesToRead.append(rid)
        params.TimestampsToReturn = ua.TimestampsToReturn.Both
        self._read = params
        self.info = {}
        for role in INFO_ROLES:
            if role in s.node_map:
                dv = await client.get_node(ids[role]).read_data_value()
                if dv.StatusCode is not None and dv.StatusCode.is_good() and dv.Value is not None:
                    self.info[role] = float(dv.Value.Value)
        if s.lockstep and self.info.get("lockstep") != 1.0:
            raise Refused(f"connect to {s.endpoint}: a lockstep run needs a unit in lockstep mode (its "
                          f"'lockstep' role reads {self.info.get('lockstep')!r})")
        if s.control and "actuation_mode" in s.node_map:
            await self._write({"actuation_mode": 0 if s.actuation == "binary" else 1})

    async def read(self) -> Reading:
        client = self._require()
        assert self._read is not None
        try:
            results = await client.uaclient.read(self._read)
        except Exception as exc:
            raise _lost(exc, "read") from None
        raw = dict(zip(self._read_roles, results, strict=True))
        clock_dv = raw.pop("clock")
        if clock_dv.StatusCode is not None and not clock_dv.StatusCode.is_good():
            raise Refused(f"read: the unit's clock has status {clock_dv.StatusCode.name}")
        clock = _posix(clock_dv.Value.Value if clock_dv.Value is not None else None)
        values: dict[str, Value] = {}
        for role, dv in raw.items():
            status, code = _status(dv.StatusCode)
            v = dv.Value.Value if dv.Value is not None else None
            try:
                num = float(v) if v is not None else math.nan
            except (TypeError, ValueError):
                num = math.nan
            values[role] = Value(num, status, code, clock - _posix(dv.SourceTimestamp))
        errors: tuple[str, ...] = ()
        mode = values.get("operating_mode")
        if mode is not None and mode.value == 2 and "active_errors" in self._ids:  # the unit is safe: why?
            try:
                dv = await client.get_node(self._ids["active_errors"]).read_data_value()
                errors = tuple(str(e) for e in (dv.Value.Value or ())) if dv.Value is not None else ()
            except Exception as exc:
                raise _lost(exc, "read active_errors") from None
        return Reading(clock, values, errors)

    async def write(self, command: Command) -> None:
        heater, valve = self.settings.write_roles
        items: dict[str, float | int] = {heater: command.heater, valve: command.valve,
                                         "heartbeat": command.heartbeat % 2**32}
        if command.step is not None:
            items["step"] = command.step
        await self._write(items)

    async def write_setpoint(self, value: float) -> None:
        """Write the operator's setpoint [degC] (the ``setpoint`` role: ``Temperature/SetValue``)."""
        self.settings.node_map.require(["setpoint"], "writing the setpoint")
        await self._write({"setpoint": float(value)})

    async def safe(self, heartbeat: int, step: int | None = None) -> None:
        await self.write(Command(0.0, float(self.settings.safe_valve), heartbeat, step))

    async def _write(self, items: dict[str, float | int]) -> None:
        client = self._require()
        params = ua.WriteParameters()
        for role, v in items.items():
            vt = self._types[role]
            value: Any = bool(v) if vt == ua.VariantType.Boolean else (
                float(v) if vt in (ua.VariantType.Double, ua.VariantType.Float) else int(v))
            wv = ua.WriteValue()
            wv.NodeId, wv.AttributeId = self._ids[role], ua.AttributeIds.Value
            wv.Value = ua.DataValue(ua.Variant(value, vt))
            params.NodesToWrite.append(wv)
        try:
            results = await client.uaclient.write(params)
        except Exception as exc:
            raise _lost(exc, f"write {', '.join(items)}") from None
        bad = [f"{role}: {r.name}" for role, r in zip(items, results, strict=True) if not r.is_good()]
        if bad:
            raise Refused(f"write refused by the unit ({'; '.join(bad)})")

    def _require(self) -> Client:
        if self._client is None:
            raise LinkLost(f"{self.name}: not connected")
        return self._client

    async def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            await self._drop(client)

    @staticmethod
    async def _drop(client: Client) -> None:
        """Disconnect, or at least close the socket, without raising (the link may be gone already)."""
        try:
            await asyncio.wait_for(client.disconnect(), 1.0)
        except Exception:  # a dead link cannot be closed politely
            try:
                client.disconnect_socket()
            except Exception:  # noqa: S110 - nothing left to close
                pass
