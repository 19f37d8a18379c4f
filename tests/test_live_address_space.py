"""The served address space over the wire (tcu_lib.live.nodes, tcu_lib.live.server) and a vendor's node map.

* Browsing from ``Objects`` by browse names finds every node of :data:`tcu_lib.live.nodes.NODES` under the
  namespace it claims (EUROMAP 82.1's for the standard's, ours for the rest), with its data type, its
  ``EngineeringUnits`` (UNECE code, OPC 10000-8) and ``EURange``, and every value carries a status code and
  source and server time stamps.
* A unit whose names differ needs a map, not code: a run with a map in the index form (``ns=N;s=...``) and
  only the roles a run needs gives the same loop as the simulator's own map, bit for bit; a map that names a
  node the unit does not have is refused when connecting, naming the file and the role.
"""

from __future__ import annotations

import asyncio
import dataclasses
import io

import numpy as np
import pytest
from asyncua import ua

from tcu_lib import paths
from tcu_lib.live import nodes as N
from tcu_lib.live.controllers import build, pi_gains
from tcu_lib.live.loopback import ServerThread, free_port, make_pki
from tcu_lib.live.nodemap import parse_node_map
from tcu_lib.live.opcua_unit import ClientSettings, OpcUaUnit
from tcu_lib.live.runtime import LiveRun, RunSettings
from tcu_lib.live.security import Account, hash_password
from tcu_lib.live.server import ServerSettings
from tcu_lib.live.sim import SimSettings
from tcu_lib.live.unit import Refused
from tcu_lib.loop.references import Steps

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1

USER, PASSWORD = "operator", "an address space password"
_TYPES = {"double": ua.VariantType.Double, "bool": ua.VariantType.Boolean, "int32": ua.VariantType.Int32,
          "uint32": ua.VariantType.UInt32, "datetime": ua.VariantType.DateTime,
          "strings": ua.VariantType.String}


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="module")
def served(pki):
    accounts = [Account(USER, "operator", hash_password(PASSWORD, iterations=1000))]
    with ServerThread(SimSettings(lockstep=True), accounts, ServerSettings(port=free_port(),
                                                                           pki=pki.folder)) \
            as thread:
        yield thread


def settings(served, pki, **kw):
    return dataclasses.replace(ClientSettings(served.endpoint, USER, PASSWORD, pki.folder), **kw)


def run(coro, timeout_s=60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_browse_names_types_units_and_time_stamps(served, pki):
    async def browse():
        unit = OpcUaUnit(settings(served, pki, control=False))
        await unit.connect()
        client = unit._client
        try:
            names = await client.get_namespace_array()
            tcd, ours = names.index(N.TCD_NS), names.index(N.VENDOR_NS)
            found = {}
            for spec in N.NODES:
                path = [f"{ours}:{N.ROOT}", *(f"{tcd if spec.standard else ours}:{p}" for p in spec.path)]
                node = await client.nodes.objects.get_child(path)
                props = {}
                for name in ("EngineeringUnits", "EURange"):
                    try:
                        props[name] = await (await node.get_child(f"0:{name}")).read_value()
                    except ua.UaStatusCodeError:
                        pass
                found[spec.path] = (node.nodeid, await node.read_data_type_as_variant_type(),
                                    await node.read_data_value(), props)
            return ours, found
        finally:
            await unit.close()

    ours, found = run(browse())
    assert len(found) == len(N.NODES) == 21
    for spec in N.NODES:
        nodeid, vtype, dv, props = found[spec.path]
        assert nodeid == ua.NodeId(spec.identifier, ours)
        assert vtype == _TYPES[spec.kind]
        assert dv.StatusCode.is_good() and dv.SourceTimestamp is not None and dv.ServerTimestamp is not None
        if spec.unit is None:
            assert "EngineeringUnits" not in props
        else:
            eu = props["EngineeringUnits"]
            assert (eu.NamespaceUri, eu.UnitId, eu.DisplayName.Text) == (N.UNITS_NS, N.unit_id(spec.unit),
                                                                          N.UNITS[spec.unit][0])
        if spec.range is None:
            assert "EURange" not in props
        else:
            assert (props["EURange"].Low, props["EURange"].High) == spec.range
    assert found[("DeviceZone", "TemperatureMainLine")][3]["EngineeringUnits"].UnitId == 4408652  # "CEL"


#: The roles a lockstep run with client-side modulation needs (no setpoint, mode, interlock, ...).
NEEDED = ("feed", "return", "heater_command", "valve_command", "heartbeat", "step", "lockstep", "clock")


async def loop_with(served, pki, node_map=None):
    await asyncio.to_thread(served.reset, SimSettings(lockstep=True, seed=11, T0=50.0))
    kw = {"lockstep": True} if node_map is None else {"lockstep": True, "node_map": node_map}
    controller, monitor = build("pi", paths.ROOT / "models", *pi_gains(paths.ROOT / "data"))
    live = LiveRun(OpcUaUnit(settings(served, pki, **kw)), controller, Steps((0.0, 40.0), (50.0, 55.0),
                                                                             120.0),
                   RunSettings(lockstep=True, progress_s=None), monitor=monitor, out=io.StringIO())
    return await live.run()


def test_a_vendor_map_in_index_form_runs_the_same_loop(served, pki, tmp_path):
    async def index_of_ours():
        unit = OpcUaUnit(settings(served, pki, control=False))
        await unit.connect()
        try:
            return (await unit._client.get_namespace_array()).index(N.VENDOR_NS)
        finally:
            await unit.close()

    ns = run(index_of_ours())
    text = "[roles]\n" + "".join(f'{r} = "ns={ns};s={N.BY_ROLE[r].identifier}"\n' for r in NEEDED)
    vendor = parse_node_map(text, "vendor.toml")
    ours = run(loop_with(served, pki))
    theirs = run(loop_with(served, pki, vendor))
    for col in ("t", "r", "T_feed", "T_return", "u_heat", "ud_heat", "ud_cool", "age_s"):
        np.testing.assert_array_equal(theirs[col].to_numpy(), ours[col].to_numpy())
    assert theirs.ud_heat.sum() > 0  # the PI heated
    # the read-back roles the vendor map leaves out are simply not logged
    assert {"unit_mode", "unit_interlock"} <= set(ours.columns) and not {"unit_mode", "unit_interlock"} & set(
        theirs.columns)


def test_a_map_naming_a_node_the_unit_lacks_is_refused(served, pki):
    text = "[roles]\n" + "".join(f'{r} = "{N.BY_ROLE[r].nodeid}"\n' for r in NEEDED if r != "heater_command")
    text += 'heater_command = "nsu=urn:tcu-study:live;s=TCU/Actuation/NoSuchHeater"\n'
    bad = parse_node_map(text, "vendor.toml")
    with pytest.raises(Refused, match="vendor.toml: role 'heater_command' .*NoSuchHeater.*: the unit says "
                                      "BadNodeIdUnknown; expected a writable variable"):
        run(loop_with(served, pki, bad))
