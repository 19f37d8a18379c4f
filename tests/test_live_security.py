"""Security of the served unit (tcu_lib.live.security, tcu_lib.live.guard): every door but one is shut.

Negatives, each against the running server and each leaving the unit's commands as they were: an anonymous
session, a wrong password, no security (the stock client, and a client that skips its own endpoint check
and opens a session on the unencrypted channel with the right password, which asyncua alone would serve),
an untrusted client certificate, a viewer's write, a server certificate other than the pinned one. The
positive control: the operator with the trusted certificate writes.
"""

from __future__ import annotations

import asyncio
import dataclasses

import pytest
from asyncua import Client, ua

from tcu_lib.live.loopback import ServerThread, free_port, make_pki
from tcu_lib.live.opcua_unit import ClientSettings, OpcUaUnit
from tcu_lib.live.security import Account, Pki, TrustFolder, hash_password, make_certificate
from tcu_lib.live.server import ServerSettings
from tcu_lib.live.sim import Mode, SimSettings
from tcu_lib.live.unit import Command, Refused

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1

OPERATOR, VIEWER, PASSWORD = "operator", "viewer", "the right password"


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="module")
def served(pki):
    accounts = [Account(OPERATOR, "operator", hash_password(PASSWORD, iterations=1000)),
                Account(VIEWER, "viewer", hash_password(PASSWORD, iterations=1000))]
    with ServerThread(SimSettings(lockstep=True), accounts, ServerSettings(port=free_port(),
                                                                           pki=pki.folder)) \
            as thread:
        yield thread


@pytest.fixture
def unit_state(served):
    """A fresh unit; the test's negatives must leave its commands, heartbeat and mode as they are."""
    served.reset()
    u = served.server.unit
    yield u
    assert (u.commands, u.duties, u.heartbeat, u.mode, u.setpoint.t) == (
        {"heater_command": 0, "valve_command": 0}, {"heater_duty": 0.0,
                                                    "valve_duty": 0.0}, 0, Mode.STANDBY, 0.0)


def settings(served, ours, **kw):
    base = ClientSettings(served.endpoint, OPERATOR, PASSWORD, ours.folder, request_timeout_s=2.0)
    return dataclasses.replace(base, **kw)


def run(coro, timeout_s=30.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def connect_and_write(s: ClientSettings):
    unit = OpcUaUnit(s)
    await unit.connect()
    try:
        await unit.write(Command(1.0, 1.0, 7))
    finally:
        await unit.close()


def test_the_operator_with_a_trusted_certificate_writes(served, pki):
    served.reset()
    run(connect_and_write(settings(served, pki)))
    u = served.server.unit
    assert (u.commands, u.heartbeat, u.mode) == ({"heater_command": 1, "valve_command": 1}, 7, Mode.REMOTE)


def test_an_anonymous_session_is_refused(served, pki, unit_state):
    with pytest.raises(Refused, match="refused the session \\(BadIdentityTokenRejected\\)"):
        run(connect_and_write(settings(served, pki, user="", password="")))


def test_a_wrong_password_is_refused(served, pki, unit_state):
    with pytest.raises(Refused, match="BadUserAccessDenied.*user name or password is wrong"):
        run(connect_and_write(settings(served, pki, password="not the password")))
    with pytest.raises(Refused, match="BadUserAccessDenied"):
        run(connect_and_write(settings(served, pki, user="nobody")))


def test_a_viewer_reads_but_may_not_write(served, pki, unit_state):
    async def viewer(control):
        unit = OpcUaUnit(settings(served, pki, user=VIEWER, control=control))
        await unit.connect()  # a controlling client sets the actuation mode here
        try:
            reading = await unit.read()
            with pytest.raises(Refused, match="write setpoint: the unit answered BadUserAccessDenied"):
                await unit.write_setpoint(60.0)
        finally:
            await unit.close()
        return reading

    reading = run(viewer(control=False))
    assert reading.values["feed"].good and reading.values["operating_mode"].value == Mode.STANDBY
    with pytest.raises(Refused, match="write actuation_mode: the unit answered BadUserAccessDenied"):
        run(viewer(control=True))


def test_no_security_is_refused_even_with_the_right_password(served, pki, unit_state, monkeypatch):
    async def stock():
        client = Client(served.endpoint, timeout=2)
        client.set_user(OPERATOR)
        client.set_password(PASSWORD)
        await client.connect()

    with pytest.raises(ua.UaError, match="(?i)no matching endpoints|BadSecurityModeRejected"):
        run(stock())

    async def bypass():
        """A client that skips its own endpoint check: a session on the unencrypted channel."""
        client = Client(served.endpoint, timeout=2)
        await client.connect_socket()
        try:
            await client.send_hello()
            await client.open_secure_channel()
            assert (await client.get_endpoints())[0].SecurityMode == ua.MessageSecurityMode.SignAndEncrypt
            await client.create_session()
            await client.activate_session(OPERATOR, PASSWORD)
            names = await client.get_namespace_array()
            node = client.get_node(ua.NodeId("TCU/Actuation/HeaterCommand",
                                             names.index("urn:tcu-study:live")))
            await node.write_value(ua.DataValue(ua.Variant(True, ua.VariantType.Boolean)))
        finally:
            client.disconnect_socket()

    monkeypatch.setattr(Client, "find_endpoint", staticmethod(lambda endpoints, mode, uri: endpoints[0]))
    with pytest.raises(ua.UaStatusCodeError, match="BadSecurityModeRejected"):
        run(bypass())


def test_an_untrusted_client_certificate_is_refused(served, pki, unit_state, tmp_path):
    stranger = Pki(tmp_path / "stranger")
    stranger.ensure(server=False)  # a client certificate the unit has never seen
    stranger.trusted_servers.mkdir(parents=True, exist_ok=True)
    (stranger.trusted_servers / "unit.der").write_bytes(pki.server_cert.read_bytes())
    with pytest.raises(Refused, match="BadCertificateUntrusted.*copy .*cert.der into the unit's trusted"):
        run(connect_and_write(settings(served, pki, pki=stranger.folder)))
    assert stranger.client_cert.read_bytes() not in TrustFolder(pki.trusted_clients).trusted()


def test_a_server_other_than_the_pinned_one_is_refused(served, pki, unit_state, tmp_path):
    other = tmp_path / "other"
    make_certificate(other / "cert.der", other / "key.pem", "urn:tcu-study:live:server", server=True)
    with pytest.raises(Refused, match="presents the certificate .* not the trusted one .*other/cert.der"):
        run(connect_and_write(settings(served, pki, server_cert=other / "cert.der")))
