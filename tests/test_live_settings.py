"""The live package without a network: the simulated unit's own safety, settings, node maps, users, files.

Every error path raises with a message that names the parameter or file and what was expected.
"""

from __future__ import annotations

import io
import math
import stat

import numpy as np
import pytest

from tcu_lib import paths
from tcu_lib.live import nodes
from tcu_lib.live.controllers import build, load_profile, pi_gains
from tcu_lib.live.nodemap import ROLES, SERVER_CLOCK, NodeMap, load_node_map, parse_node_map, simulator_map
from tcu_lib.live.opcua_unit import ClientSettings
from tcu_lib.live.relay import Relay
from tcu_lib.live.runtime import LiveRun, RunSettings
from tcu_lib.live.security import (
    Account,
    Pki,
    RoleRules,
    Users,
    check_password,
    hash_password,
    load_users,
    make_certificate,
)
from tcu_lib.live.server import ServerSettings
from tcu_lib.live.sim import Actuation, Mode, SimFault, SimSettings, SimUnit
from tcu_lib.loop.modulation import DeltaModulator
from tcu_lib.loop.pi import PIController
from tcu_lib.plant import TCUPlant

# ------------------------------------------------------------------------------------ the unit's safety


def test_no_heartbeat_no_output_and_the_watchdog_in_unit_time():
    u = SimUnit(SimSettings(seed=1, heartbeat_timeout_s=3.0))
    u.write_command("heater_command", 1)
    u.step(wall=0.0)
    assert u.mode == Mode.STANDBY and u.outputs == (0, 0)  # commands without a heartbeat do nothing
    u.write_heartbeat(1, wall=0.0)
    for _ in range(3):
        u.step(wall=0.0)
        assert u.mode == Mode.REMOTE and u.outputs == (1, 0)
    u.step(wall=0.0)  # 4 s without a change of the heartbeat > 3 s
    assert u.mode == Mode.SAFE and "HeartbeatTimeout" in u.errors
    u.write_heartbeat(1, wall=0.0)  # the same value is no heartbeat
    u.step(wall=0.0)
    assert u.mode == Mode.SAFE and u.outputs == (0, 0)
    u.write_heartbeat(2, wall=0.0)
    assert u.mode == Mode.REMOTE and u.errors == {}


def test_lockstep_watchdog_in_wall_time_and_the_safe_valve():
    u = SimUnit(SimSettings(lockstep=True, heartbeat_timeout_s=2.0, safe_valve=1))
    u.write_heartbeat(1, wall=10.0)
    u.watchdog(wall=11.9)
    assert u.mode == Mode.REMOTE
    u.watchdog(wall=12.1)  # a lockstep unit whose client went away: no step, but 2.1 s of wall time
    assert u.mode == Mode.SAFE and "valve open" in u.errors["HeartbeatTimeout"]
    u.step(wall=12.2)
    assert u.outputs == (0, 1)


def test_the_interlock_cuts_the_heater_whatever_the_command():
    u = SimUnit(SimSettings(T0=60.0, max_temperature=61.0, hysteresis_K=1.0, seed=2))
    u.write_heartbeat(1, wall=0.0)
    u.write_command("heater_command", 1)
    seen = []
    for k in range(400):
        u.write_heartbeat(k + 2, wall=0.0)
        u.step(wall=0.0)
        seen.append((u.sample("feed").value, u.interlock, u.outputs[0]))
    y = np.array([s[0] for s in seen])
    cut = np.array([s[1] for s in seen])
    heat = np.array([s[2] for s in seen])
    assert cut.any() and not cut.all()
    assert (heat[1:][cut[:-1]] == 0).all()  # never heated in a second that began interlocked
    assert y[:-1][cut[:-1] & ~cut[1:]].max() < 60.0 + 1e-9  # released only below 61 - 1
    assert y.max() < 62.5


def test_analog_duties_are_modulated_by_the_study_s_modulator():
    u = SimUnit(SimSettings(seed=4))
    u.write_heartbeat(1, wall=0.0)
    u.write_actuation(1)
    u.write_duty("heater_duty", 0.3)
    u.write_duty("valve_duty", 0.7)
    dm = DeltaModulator(("heat", "cool"))
    for k in range(20):
        u.write_heartbeat(k + 2, wall=0.0)
        u.step(wall=0.0)
        assert u.outputs == tuple(int(v) for v in dm.step((0.3, 0.7)))
    assert u.actuation == Actuation.ANALOG


def test_faults_of_the_published_values():
    faults = [SimFault("freeze", 3, 6, "feed"), SimFault("stuck", 3, 6, "return"), SimFault("bad", 4, 5,
                                                                                            "feed"),
              SimFault("reject_writes", 7, 8)]
    u = SimUnit(SimSettings(seed=5), faults)
    plant = TCUPlant(u.params, seed=5)  # the same unit, in standby: heater and valve off
    held = None
    for k in range(1, 9):
        u.step(wall=0.0)
        plant.step(0, 0)
        feed, ret = u.sample("feed"), u.sample("return")
        if k == 3:
            held = plant.measurement
        if 3 <= k < 6:
            assert (feed.value, feed.t) == (held[0], 3.0)  # value and time stamp held: a stale value
            assert (ret.value, ret.t) == (held[1], float(k))  # value held, time stamp fresh: a stuck sensor
            assert feed.status == ("Bad" if k == 4 else "Good")
        else:
            assert (feed.value, ret.value) == plant.measurement and feed.t == ret.t == k
        if k == 7:
            with pytest.raises(PermissionError, match="refuses writes"):
                u.write_heartbeat(1, wall=0.0)
    u.write_heartbeat(1, wall=0.0)  # the fault is over


def test_unit_writes_are_checked():
    u = SimUnit(SimSettings())
    with pytest.raises(ValueError, match="heater_command: expected 0 or 1"):
        u.write_command("heater_command", 2)
    with pytest.raises(ValueError, match="role must be one of"):
        u.write_command("pump", 1)
    with pytest.raises(ValueError, match=r"valve_duty: expected a duty in \[0, 1\], got 1.5"):
        u.write_duty("valve_duty", 1.5)
    with pytest.raises(ValueError, match="actuation_mode: expected 0 .* or 1"):
        u.write_actuation(3)
    with pytest.raises(ValueError, match=r"setpoint: expected a temperature in \[-30, 90\] degC"):
        u.write_setpoint(95.0)
    with pytest.raises(ValueError, match="heartbeat: expected an integer"):
        u.write_heartbeat(1.5, wall=0.0)


@pytest.mark.parametrize("kw, match", [
    ({"variant": "steam"}, "variant must be one of"), ({"speed": 0}, "speed: expected a number > 0"),
    ({"heartbeat_timeout_s": 1.0}, "heartbeat_timeout_s must exceed 1 s"), ({"safe_valve": 2}, "safe_valve"),
    ({"seed": -1}, "seed: expected an integer >= 0"), ({"T0": math.nan}, "T0: expected a finite number")])
def test_sim_settings_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        SimSettings(**kw)


@pytest.mark.parametrize("args, match", [
    (("melt", 1), "kind must be one of"), (("freeze", 5, 5), "end must be a time after start"),
    (("bad", 1, 2, "valve"), "role must be one of")])
def test_sim_faults_are_checked(args, match):
    with pytest.raises(ValueError, match=match):
        SimFault(*args)


def test_server_settings_are_checked():
    assert ServerSettings().endpoint == "opc.tcp://127.0.0.1:4840"  # loopback by default
    with pytest.raises(ValueError, match="port must be an integer in 1..65535"):
        ServerSettings(port=0)
    with pytest.raises(ValueError, match="host must not be empty"):
        ServerSettings(host="")


# ------------------------------------------------------------------------------------------ node maps


def test_the_simulator_map_covers_the_address_space():
    m = simulator_map()
    assert set(m.nodes) == {n.role for n in nodes.NODES} and set(m.nodes) <= set(ROLES)
    assert m["feed"] == "nsu=urn:tcu-study:live;s=TCU/DeviceZone/TemperatureMainLine"
    assert m.clock() == nodes.BY_ROLE["clock"].nodeid
    assert NodeMap({"feed": "ns=2;i=5"}).clock() == SERVER_CLOCK
    standard = {"/".join(n.path) for n in nodes.NODES if n.standard}
    assert standard == {"DeviceZone/Temperature/ActualValue", "DeviceZone/Temperature/SetValue",
                        "DeviceZone/TemperatureMainLine", "DeviceZone/TemperatureReturnLine",
                        "Operation/OperatingMode", "ActiveErrors"}
    assert nodes.unit_id("SEC") == (ord("S") << 16) | (ord("E") << 8) | ord("C")
    assert nodes.table().count("\n| `") == len(nodes.NODES)


@pytest.mark.parametrize("text, match", [
    ("[roles]\nfeed = 3\n", "role 'feed': expected a NodeId string"),
    ("[roles]\nfeed = 'x=1;s=T'\n", "role 'feed': namespace part 'x=1' is neither"),
    ("[roles]\nfeed = 'ns=2;q=T'\n", "role 'feed': identifier 'q=T' must start with one of"),
    ("[roles]\nfeed = 'i=twelve'\n", "role 'feed': numeric identifier 'i=twelve' is not a whole number"),
    ("[roles]\npump = 'i=1'\n", "unknown role 'pump'; expected one of feed"),
    ("[nodes]\nfeed = 'i=1'\n", r"unknown top-level key\(s\) \['nodes'\]"),
    ("title = 'x'\n", r"unknown top-level key"),
    ("", r"no \[roles\] table"),
    ("[roles\n", "not valid TOML")])
def test_bad_node_maps_are_refused(text, match):
    with pytest.raises(ValueError, match=f"my.toml: {match}"):
        parse_node_map(text, "my.toml")


def test_node_map_files_and_required_roles(tmp_path):
    with pytest.raises(ValueError, match="nope.toml: node map file does not exist"):
        load_node_map(tmp_path / "nope.toml")
    path = tmp_path / "unit.toml"
    path.write_text("[roles]\nfeed = 'nsu=urn:v;s=Feed'\nheartbeat = 'nsu=urn:v;s=Hb'\n")
    m = load_node_map(path)
    with pytest.raises(ValueError,
                       match=r"unit.toml: client-side modulation .* needs the role\(s\) heater_command"):
        ClientSettings(node_map=m)
    assert ClientSettings(node_map=m, control=False).node_map is m
    with pytest.raises(ValueError, match="unit.toml: this run needs the role.*setpoint"):
        m["setpoint"]


# ------------------------------------------------------------------------------------------ security


def test_passwords_users_and_roles(tmp_path):
    h = hash_password("pw", iterations=1000)
    assert check_password("pw", h) and not check_password("pW", h)
    with pytest.raises(ValueError, match="password must not be empty"):
        hash_password("")
    users = Users([Account("op", "operator", h), Account("hmi", "viewer", h)])
    assert users.get_user(None, "op", "pw").name == "op" and users.get_user(None, "op", "pw").name == "op"
    assert users.get_user(None, "op", "wrong") is None and users.get_user(None, "nobody", "pw") is None
    assert users.get_user(None, "op", None) is None
    rules = RoleRules(users)
    from asyncua import ua
    write = ua.NodeId(ua.Int32(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary))
    read = ua.NodeId(ua.Int32(ua.ObjectIds.ReadRequest_Encoding_DefaultBinary))
    add = ua.NodeId(ua.Int32(ua.ObjectIds.AddNodesRequest_Encoding_DefaultBinary))
    op, hmi = users.get_user(None, "op", "pw"), users.get_user(None, "hmi", "pw")
    assert rules.check_validity(op, write, None) and rules.check_validity(hmi, read, None)
    assert not rules.check_validity(hmi, write, None) and not rules.check_validity(op, add, None)
    with pytest.raises(ValueError, match="at least one account"):
        Users([])
    with pytest.raises(ValueError, match="role must be one of"):
        Account("x", "admin", h)
    with pytest.raises(ValueError, match="password must be a hash 'pbkdf2_sha256"):
        Account("x", "viewer", "plain text")


@pytest.mark.parametrize("text, match", [
    ("[users.op]\nrole = 'operator'\n", "user 'op': expected exactly the keys role and password"),
    ("x = 1\n", r"no \[users.NAME\] table"), ("[users\n", "not valid TOML"),
    ("[users.op]\nrole = 'root'\npassword = 'pbkdf2_sha256$1$00$00'\n", "Account 'op': role must be one of")])
def test_bad_users_files_are_refused(tmp_path, text, match):
    path = tmp_path / "users.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=f"users.toml: {match}"):
        load_users(path)


def test_certificates_and_trust(tmp_path):
    pki = Pki(tmp_path / "pki")
    with pytest.raises(ValueError, match="expected exactly one trusted server certificate .* found 0"):
        pki.trusted_server_cert()
    cert, key = pki.ensure(server=True)
    assert stat.S_IMODE(key.stat().st_mode) == 0o600  # the private key: the owner's only
    assert pki.ensure(server=True) == (cert, key) and cert.read_bytes() == cert.read_bytes()
    make_certificate(pki.trusted_servers / "a.der", tmp_path / "a.pem", "urn:a", server=True)
    make_certificate(pki.trusted_servers / "b.der", tmp_path / "b.pem", "urn:b", server=True)
    with pytest.raises(ValueError, match="found 2"):
        pki.trusted_server_cert()


# -------------------------------------------------------------------------------- runtime and friends


@pytest.mark.parametrize("kw, match", [
    ({"speed": -1}, "speed: expected a number > 0"), ({"duration_s": 0},
                                                      "duration_s: expected an integer >= 1"),
    ({"delay_s": -1}, "delay_s: expected an integer >= 0"), ({"budget_s": 0},
                                                             "budget_s: expected a number > 0"),
    ({"stale_ticks": 0}, "stale_ticks"), ({"recover_ticks": 0}, "recover_ticks"),
    ({"missed_ticks": 0}, "missed_ticks"), ({"safe_valve": 3}, "safe_valve must be 0 or 1"),
    ({"phase": 0.9}, r"phase must lie in \[0.05, 0.8\]"), ({"reconnect_s": 0}, "reconnect_s"),
    ({"progress_s": 0}, "progress_s")])
def test_run_settings_are_checked(kw, match):
    with pytest.raises(ValueError, match=f"RunSettings: {match}"):
        RunSettings(**kw)


@pytest.mark.parametrize("kw, match", [
    ({"endpoint": "http://x"}, "endpoint must be an opc.tcp:// URL"),
    ({"request_timeout_s": 0}, "request_timeout_s must be > 0"), ({"actuation": "pwm"},
                                                                  "actuation must be one"),
    ({"safe_valve": 2}, "safe_valve must be 0 or 1")])
def test_client_settings_are_checked(kw, match):
    with pytest.raises(ValueError, match=f"ClientSettings: {match}"):
        ClientSettings(**kw)


def test_client_settings_hide_the_password_and_need_the_step_in_lockstep():
    assert "secret" not in repr(ClientSettings(password="secret"))
    with pytest.raises(ValueError, match=r"a lockstep run needs the role\(s\) step"):
        ClientSettings(lockstep=True, node_map=NodeMap({k: v for k, v in simulator_map().nodes.items()
                                                         if k != "step"}, "m.toml"))


class _Unit:
    name, actuation, connected = "u", "binary", False


def test_live_run_checks_the_controller_period_and_delay():
    pi = PIController(Kp=0.4, Ki=0.002)
    pi.period_s = 1.5
    with pytest.raises(ValueError,
                       match="controller.period_s must be a whole number of seconds >= 1, got 1.5"):
        LiveRun(_Unit(), pi, None, out=io.StringIO())
    pi.period_s = 6
    with pytest.raises(ValueError, match="delay_s must be below the controller period 6 s, got 6"):
        LiveRun(_Unit(), pi, None, RunSettings(delay_s=6), out=io.StringIO())
    with pytest.raises(ValueError, match="no row to write"):
        LiveRun(_Unit(), PIController(Kp=0.4, Ki=0.002), None, out=io.StringIO()).save("x.csv")


def test_profiles_gains_and_controllers(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("t,r\n0,50\n60,55\n120,55\n")
    prof = load_profile(p)
    assert (prof.times, prof.levels, prof.duration) == ((0.0, 60.0), (50.0, 55.0), 120.0)
    for text, match in [("t\n0\n1\n", r"column\(s\) \['r'\] missing"), ("t,r\n0,50\n", "at least two rows"),
                        ("t,r\n0,50\n60,x\n", "data row 2, column r: expected a finite number"),
                        ("t,r\n0,50\n60,55\n", "data row 2, column r: the last row closes the profile"),
                        ("t,r\n5,50\n60,50\n", "column t: Steps: times must be finite, start at 0")]:
        p.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_profile(p)
    assert pi_gains(paths.ROOT / "data") == (0.4, 0.002)
    with pytest.raises(ValueError, match="manifest.json: not found; the PI's gains come from"):
        pi_gains(tmp_path)
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(ValueError, match="manifest.json: no readable PI gains Kp, Ki"):
        pi_gains(tmp_path)
    with pytest.raises(FileNotFoundError, match="linear_deployed.json not found: run notebook 02"):
        build("pi", tmp_path, 0.4, 0.002)
    controller, monitor = build("linear-mpc", paths.ROOT / "models", 0.4, 0.002)
    assert controller.period_s == 6 and monitor.predictor is not None


def test_relay_delay_is_checked():
    with pytest.raises(ValueError, match="Relay.slow: delay_s: expected a number >= 0"):
        Relay(1).slow(-1.0)
