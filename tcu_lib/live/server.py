"""The simulated TCU as an OPC UA server: ``python -m tcu_lib.live serve-sim``.

:class:`SimServer` puts a :class:`~tcu_lib.live.sim.SimUnit` on an asyncua server with the address space of
:mod:`tcu_lib.live.nodes` and the security of :mod:`tcu_lib.live.security`, listening on loopback
(127.0.0.1) unless told otherwise. Every value is served with its status code and its source time stamp;
the time stamps are the unit's clock: ``epoch + t`` with ``epoch`` the wall time of the server's start
(UTC, whole seconds) and ``t`` the unit time in seconds.

Two ways to run the clock (:class:`~tcu_lib.live.sim.SimSettings`):

* **free-running** (``speed``): the server steps the plant every ``1/speed`` wall seconds with the commands it
  holds then, whether or not a client wrote; the unit's clock is ``speed`` times the wall clock. This is a
  unit as a client meets it, but which second a command acts in depends on when it arrives, so two runs are
  not the same bit for bit (the machine's load moves the arrival).
* **lockstep**: the plant steps only when the client writes the next step number into ``Simulation/Step``
  (after its commands, in the same write request); the clock is the step count. Every step then sees
  exactly the commands the client computed for it, whatever the load, so a run over OPC UA is the offline
  closed loop bit for bit (:mod:`tests.test_live_equivalence`). Writing ``Step`` is refused in
  free-running mode.

Safety runs in the server whatever the client does (:mod:`tcu_lib.live.sim`): the heartbeat watchdog, checked
at every step and every ``0.05`` wall seconds, and the maximum temperature interlock. A write that breaks a
rule (a value out of range, a wrong type, the step after next, a write while a ``reject_writes`` fault acts)
is refused with a Bad status (``BadOutOfRange``, ``BadTypeMismatch``, ``BadInvalidArgument``,
``BadUserAccessDenied``), and the unit keeps what it had.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from asyncua import Server, ua
from asyncua.common.utils import ServiceError

from . import nodes as N
from .guard import secure_channel_only
from .security import SERVER_URI, Account, Pki, RoleRules, TrustFolder, Users
from .sim import SimFault, SimSettings, SimUnit

_log = logging.getLogger(__name__)

_VARIANT = {"double": ua.VariantType.Double, "bool": ua.VariantType.Boolean, "int32": ua.VariantType.Int32,
            "uint32": ua.VariantType.UInt32, "datetime": ua.VariantType.DateTime,
            "strings": ua.VariantType.String}
_DATATYPE = {"double": ua.ObjectIds.Double, "bool": ua.ObjectIds.Boolean, "int32": ua.ObjectIds.Int32,
             "uint32": ua.ObjectIds.UInt32, "datetime": ua.ObjectIds.DateTime, "strings": ua.ObjectIds.String}
_STATUS = {"Good": ua.StatusCodes.Good, "Uncertain": ua.StatusCodes.UncertainLastUsableValue,
           "Bad": ua.StatusCodes.BadSensorFailure}
#: Wall seconds between two runs of the watchdog task.
WATCHDOG_PERIOD_S = 0.05


def _nid(identifier: str | int, ns: int = 0) -> ua.NodeId:
    """A NodeId (asyncua annotates its arguments with its own int and str subclasses)."""
    return ua.NodeId(cast(Any, identifier), cast(Any, ns))


@dataclass(frozen=True)
class ServerSettings:
    """Where and how the server listens.

    Attributes
    ----------
    host : str
        Address to listen on; loopback by default. Anything else exposes the unit to the network.
    port : int
        TCP port (0 is not allowed: asyncua needs the number for its endpoint URL).
    pki : Path
        The certificate folder (:class:`~tcu_lib.live.security.Pki`): the server's certificate is made in
        ``pki/server`` on first start; clients are trusted from ``pki/trusted-clients``.
    """

    host: str = "127.0.0.1"
    port: int = 4840
    pki: Path = Path("build/live/pki")

    def __post_init__(self) -> None:
        if not (isinstance(self.port, int) and 0 < self.port < 65536):
            raise ValueError(f"ServerSettings: port must be an integer in 1..65535, got {self.port!r}")
        if not self.host:
            raise ValueError("ServerSettings: host must not be empty (127.0.0.1: loopback only)")

    @property
    def endpoint(self) -> str:
        """The endpoint URL, ``opc.tcp://HOST:PORT``."""
        return f"opc.tcp://{self.host}:{self.port}"


class SimServer:
    """The served simulator (module notes).

    Parameters
    ----------
    sim : SimSettings
        The simulated unit.
    accounts : sequence of tcu_lib.live.security.Account
        Who may connect (operators write, viewers read).
    settings : ServerSettings
        Address, port and certificate folder.
    faults : sequence of tcu_lib.live.sim.SimFault
        Faults of the unit to inject.

    Examples
    --------
    Inside an event loop::

        server = SimServer(SimSettings(speed=60), [Account("op", "operator", hash_password("pw"))])
        await server.start()
        ...
        await server.stop()
    """

    def __init__(self, sim: SimSettings, accounts: tuple[Account, ...] | list[Account],
                 settings: ServerSettings = ServerSettings(),
                 faults: tuple[SimFault, ...] | list[SimFault] = ()) -> None:
        self.settings = settings
        self.users = Users(accounts)
        self._server: Server | None = None
        self._tasks: list[asyncio.Task] = []
        self._new_unit(sim, faults)

    def _new_unit(self, sim: SimSettings, faults: tuple[SimFault, ...] | list[SimFault]) -> None:
        self.sim = sim
        self.unit = SimUnit(sim, faults)
        self.epoch = dt.datetime.now(dt.UTC).replace(microsecond=0)
        self._wall0 = time.monotonic()

    @property
    def endpoint(self) -> str:
        return self.settings.endpoint

    # ------------------------------------------------------------------------------------------ clock
    def _now(self) -> float:
        """Bring the unit's clock up to date (free-running: wall clock times speed) and return it [s]."""
        if not self.sim.lockstep:
            self.unit.advance_clock((time.monotonic() - self._wall0) * self.sim.speed)
        return self.unit.t

    def stamp(self, t: float) -> dt.datetime:
        """The time stamp of unit time ``t`` [s]."""
        return self.epoch + dt.timedelta(seconds=t)

    # ------------------------------------------------------------------------------------- start, stop
    async def start(self) -> None:
        """Build the address space, close asyncua's open defaults and start listening and stepping."""
        pki = Pki(self.settings.pki)
        cert, key = pki.ensure(server=True)
        server = Server(user_manager=self.users)
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name("TCU study: simulated temperature control unit")
        await server.set_application_uri(SERVER_URI)
        server.allow_remote_admin(False)
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt],
                                   permission_ruleset=RoleRules(self.users))
        server.set_identity_tokens([ua.UserNameIdentityToken])
        server.set_certificate_validator(TrustFolder(pki.trusted_clients))
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        await self._build(server)
        secure_channel_only(server)
        await server.start()
        self._server = server
        self._start_clock()

    def _start_clock(self) -> None:
        self._wall0 = time.monotonic()
        if not self.sim.lockstep:
            self._tasks.append(asyncio.create_task(self._free_run()))
        self._tasks.append(asyncio.create_task(self._watchdog()))

    async def _stop_clock(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            try:
                await task
            except asyncio.CancelledError:
                pass
        self._tasks = []

    async def reset(self, sim: SimSettings | None = None, faults: tuple[SimFault, ...] | list[SimFault] = ()):
        """A fresh simulated unit (``sim``, or the same settings again) behind the running server: the state
        of a server restart without rebuilding the address space (which takes seconds). Sessions stay open;
        the new unit starts in ``STANDBY`` at unit time 0 with a new epoch."""
        await self._stop_clock()
        self._new_unit(self.sim if sim is None else sim, faults)
        if self._server is not None:
            self._start_clock()

    async def stop(self) -> None:
        """Stop stepping and listening (the unit's state is lost: a restarted server is a fresh unit)."""
        await self._stop_clock()
        if self._server is not None:
            await self._server.stop()
            self._server = None

    async def __aenter__(self) -> SimServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.stop()

    async def serve_forever(self) -> None:
        """Run until cancelled (the CLI cancels on Ctrl-C or SIGTERM)."""
        await asyncio.Event().wait()

    # ---------------------------------------------------------------------------------------- stepping
    async def _free_run(self) -> None:
        period = 1.0 / self.sim.speed
        while True:
            due = self._wall0 + (self.unit.k + 1) * period
            delay = due - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            self._now()
            self.unit.step(time.monotonic())

    async def _watchdog(self) -> None:
        while True:
            await asyncio.sleep(WATCHDOG_PERIOD_S)
            self._now()
            self.unit.watchdog(time.monotonic())

    # ---------------------------------------------------------------------------------- address space
    async def _build(self, server: Server) -> None:
        vendor = await server.register_namespace(N.VENDOR_NS)
        tcd = await server.register_namespace(N.TCD_NS)
        root = await server.nodes.objects.add_object(_nid(N.ROOT, vendor), ua.QualifiedName(N.ROOT, vendor))
        parents: dict[tuple[str, ...], Any] = {(): root}
        for path, standard in N.folders():
            ns = tcd if standard else vendor
            ident = "/".join((N.ROOT, *path))
            parents[path] = await parents[path[:-1]].add_object(_nid(ident, vendor),
                                                                ua.QualifiedName(path[-1], ns))
        self._nodeids: dict[str, ua.NodeId] = {}
        for spec in N.NODES:
            ns = tcd if spec.standard else vendor
            nodeid = _nid(spec.identifier, vendor)
            await self._add_variable(server, parents[spec.path[:-1]].nodeid, nodeid,
                                     ua.QualifiedName(spec.path[-1], ns), spec, vendor)
            read = self._reader(spec)
            server.set_attribute_value_callback(nodeid, self._callback(read))
            if spec.writable:
                server.set_attribute_value_setter(nodeid, self._setter(spec))
            if spec.role is not None:
                self._nodeids[spec.role] = nodeid

    async def _add_variable(self, server: Server, parent: ua.NodeId, nodeid: ua.NodeId,
                            qname: ua.QualifiedName,
                            spec: N.NodeSpec, vendor: int) -> None:
        analog = spec.kind == "double" and spec.unit is not None
        item = ua.AddNodesItem()
        item.RequestedNewNodeId = nodeid
        item.BrowseName = qname
        item.NodeClass = ua.NodeClass.Variable
        item.ParentNodeId = parent
        item.ReferenceTypeId = _nid(ua.ObjectIds.HasComponent)
        item.TypeDefinition = _nid(ua.ObjectIds.AnalogItemType if analog
                                   else ua.ObjectIds.BaseDataVariableType)
        attrs = ua.VariableAttributes()
        attrs.DisplayName = ua.LocalizedText(qname.Name)
        attrs.Description = ua.LocalizedText(f"{'EUROMAP 82.1' if spec.standard else N.VENDOR_NS}: "
                                              f"{'/'.join(spec.path)}")
        attrs.DataType = _nid(_DATATYPE[spec.kind])
        initial = {"double": 0.0, "bool": False, "int32": 0, "uint32": 0, "datetime": self.epoch,
                   "strings": []}
        attrs.Value = ua.Variant(initial[spec.kind], _VARIANT[spec.kind])
        attrs.ValueRank = ua.ValueRank.OneDimension if spec.kind == "strings" else ua.ValueRank.Scalar
        access = ua.AccessLevel.CurrentRead.mask | (ua.AccessLevel.CurrentWrite.mask if spec.writable else 0)
        attrs.AccessLevel = attrs.UserAccessLevel = access
        attrs.WriteMask = attrs.UserWriteMask = 0
        item.NodeAttributes = attrs
        (result,) = await server.iserver.isession.add_nodes([item])
        result.StatusCode.check()
        node = server.get_node(nodeid)
        if spec.unit is not None:
            name, description = N.UNITS[spec.unit]
            eu = ua.EUInformation(NamespaceUri=N.UNITS_NS, UnitId=N.unit_id(spec.unit),
                                  DisplayName=ua.LocalizedText(name),
                                  Description=ua.LocalizedText(description))
            await node.add_property(_nid(f"{spec.identifier}/EngineeringUnits", vendor),
                                    ua.QualifiedName("EngineeringUnits", 0), eu)
        if spec.range is not None:
            await node.add_property(_nid(f"{spec.identifier}/EURange", vendor),
                                    ua.QualifiedName("EURange", 0), ua.Range(*spec.range))

    # ---------------------------------------------------------------------------------- reads, writes
    def _value(self, spec: N.NodeSpec, value: Any, status: str = "Good",
               t: float | None = None) -> ua.DataValue:
        now = self._now()
        return ua.DataValue(ua.Variant(value, _VARIANT[spec.kind]), ua.StatusCode(cast(Any, _STATUS[status])),
                            SourceTimestamp=cast(Any, self.stamp(now if t is None else t)),
                            ServerTimestamp=cast(Any, self.stamp(now)))

    @staticmethod
    def _callback(read: Callable[[], ua.DataValue]) -> Callable[[ua.NodeId, ua.AttributeIds], ua.DataValue]:
        return lambda nodeid, attr: read()

    def _reader(self, spec: N.NodeSpec) -> Callable[[], ua.DataValue]:
        role = spec.role

        def read() -> ua.DataValue:
            u = self.unit
            if role in ("feed", "return", "setpoint", "actual"):
                s = u.sample("feed" if role == "actual" else role)
                return self._value(spec, s.value, s.status, s.t)
            values: dict[str, Callable[[], Any]] = {
                "operating_mode": lambda: int(u.mode), "active_errors": lambda: [
                    f"{k}: {v}" for k, v in sorted(u.errors.items())],
                "heater_command": lambda: bool(u.commands["heater_command"]),
                "valve_command": lambda: bool(u.commands["valve_command"]),
                "heater_duty": lambda: u.duties["heater_duty"], "valve_duty": lambda: u.duties["valve_duty"],
                "actuation_mode": lambda: int(u.actuation), "heater_output": lambda: bool(u.outputs[0]),
                "valve_output": lambda: bool(u.outputs[1]), "heartbeat": lambda: u.heartbeat,
                "heartbeat_timeout": lambda: float(self.sim.heartbeat_timeout_s),
                "interlock": lambda: bool(u.interlocked), "max_temperature": lambda: float(u.max_temperature),
                "clock": lambda: self.stamp(self._now()), "speed": lambda: float(self.sim.speed),
                "lockstep": lambda: bool(self.sim.lockstep), "step": lambda: u.k}
            return self._value(spec, values[str(role)]())

        return read

    def _setter(self, spec: N.NodeSpec) -> Callable[[Any, ua.AttributeIds, ua.DataValue], None]:
        role = str(spec.role)

        def write(node: Any, attr: ua.AttributeIds, dv: ua.DataValue) -> None:
            u = self.unit
            variant = dv.Value
            if variant is None or variant.VariantType != _VARIANT[spec.kind]:
                raise ServiceError(ua.StatusCodes.BadTypeMismatch)
            value = variant.Value
            self._now()
            try:
                if role == "heartbeat":
                    u.write_heartbeat(int(value), time.monotonic())
                elif role in ("heater_command", "valve_command"):
                    u.write_command(role, int(bool(value)))
                elif role in ("heater_duty", "valve_duty"):
                    u.write_duty(role, float(value))
                elif role == "actuation_mode":
                    u.write_actuation(int(value))
                elif role == "setpoint":
                    u.write_setpoint(float(value))
                elif role == "step":
                    self._step_to(int(value))
            except PermissionError:
                raise ServiceError(ua.StatusCodes.BadUserAccessDenied) from None
            except ValueError as exc:
                _log.warning("write of %s refused: %s", role, exc)
                code = ua.StatusCodes.BadInvalidArgument if role == "step" else ua.StatusCodes.BadOutOfRange
                raise ServiceError(code) from None

        return write

    def _step_to(self, k: int) -> None:
        if not self.sim.lockstep:
            raise ValueError("step: the server runs free (not in lockstep mode); its clock steps by itself")
        if k != self.unit.k + 1:
            raise ValueError(f"step: expected the next step {self.unit.k + 1}, got {k}")
        self.unit.check_writable()
        self.unit.step(time.monotonic())
