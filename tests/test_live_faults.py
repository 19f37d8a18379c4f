"""Faults over the wire: each is detected within a stated number of ticks and ends in the safe state.

Scenarios on the served simulator (lockstep unless the fault is about time), with the study's PI and
monitor. "Detected at t" is read from the runtime's own event (``live: t=T s: ...``); ticks are seconds of
unit time. Stated detection times:

==============================================  =============================  ==========================
fault                                            detected                       ends
==============================================  =============================  ==========================
frozen value, old time stamp (feed, from 60 s)   at 63 s: age 3 s > 2 ticks     safe; resumes cold after
Bad / Uncertain status (return, from 60 s)       at 60 s: the same tick         the fault (3 good ticks)
rejected writes (from 60 s)                      at 60 s: the same tick         the unit's own watchdog
connection dropped between read and write        at 60 s: the same tick         reconnect, resume cold
server slower than the client's timeout          at 60 s: the same tick         reconnect, resume cold
server killed, restarted on the same port        at 60 s: the same tick         reconnect, resume cold
heartbeat stops                                  the unit: after its timeout    the unit safe by itself
controller tick past the budget (3 s)            3 ticks after it started       safe, resume cold
both sensors stuck (the monitor)                 after the monitor's 60 s       safe
==============================================  =============================  ==========================

Every server is stopped (a subprocess killed if need be) and every scenario bounded by a timeout.
"""

from __future__ import annotations

import asyncio
import io
import re
import time

import pytest

from tcu_lib import paths
from tcu_lib.events import Fallback
from tcu_lib.live.controllers import build, pi_gains
from tcu_lib.live.loopback import ServerProcess, ServerThread, free_port, make_pki
from tcu_lib.live.opcua_unit import ClientSettings, OpcUaUnit
from tcu_lib.live.relay import Relay
from tcu_lib.live.runtime import LiveRun, RunSettings
from tcu_lib.live.security import Account, hash_password
from tcu_lib.live.server import ServerSettings
from tcu_lib.live.sim import Mode, SimFault, SimSettings
from tcu_lib.live.unit import Command
from tcu_lib.loop.pi import PIController
from tcu_lib.loop.references import Steps

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1

USER, PASSWORD = "operator", "a test password"
PROFILE = Steps((0.0, 30.0), (50.0, 56.0), 100000.0)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


def accounts():
    return [Account(USER, "operator", hash_password(PASSWORD, iterations=1000))]


@pytest.fixture(scope="module")
def served(pki):
    """One server for the module (its address space takes seconds to build); each test resets its unit."""
    with ServerThread(SimSettings(lockstep=True), accounts(), ServerSettings(port=free_port(),
                                                                             pki=pki.folder)) \
            as thread:
        yield thread


class Scripted(OpcUaUnit):
    """The OPC UA unit with test actions before its n-th read or write (``{("read", n): action}``)."""

    def __init__(self, settings, actions=None):
        super().__init__(settings)
        self.actions = dict(actions or {})
        self.count = {"read": 0, "write": 0}

    async def _act(self, what):
        self.count[what] += 1
        action = self.actions.pop((what, self.count[what]), None)
        if action is not None:
            result = action()
            if asyncio.iscoroutine(result):
                await result

    async def read(self):
        await self._act("read")
        return await super().read()

    async def write(self, command):
        await self._act("write")
        return await super().write(command)


def client(endpoint, pki, lockstep=True, timeout=1.0):
    return ClientSettings(endpoint, USER, PASSWORD, pki.folder, lockstep=lockstep, request_timeout_s=timeout)


def live_run(unit, duration, lockstep=True, controller=None, speed=1.0, reference=PROFILE):
    pi, monitor = build("pi", paths.ROOT / "models", *pi_gains(paths.ROOT / "data"))
    settings = RunSettings(lockstep=lockstep, speed=speed, duration_s=duration, progress_s=None,
                           reconnect_s=0.2)
    return LiveRun(unit, controller or pi, reference, settings, monitor=monitor, out=io.StringIO())


def live_events(log):
    """[(t, text)] of the runtime's events, in order."""
    text = "; ".join(e for e in log.event if e)
    return [(int(t), msg) for t, msg in re.findall(r"live: t=(\d+) s: ([^;]*)", text)]


def first(log, pattern):
    """The run time of the first live event that matches ``pattern``."""
    for t, msg in live_events(log):
        if re.search(pattern, msg):
            return t
    raise AssertionError(f"no live event matches {pattern!r}: {live_events(log)}")


def safe(sim_unit):
    return sim_unit.commands == {"heater_command": 0, "valve_command": 0}


def run(coro, timeout_s=60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def scenario(served, pki, faults=(), actions=None, duration=120, relay=False, timeout=1.0, sim_kw=None,
                   during=None, controller=None, reference=PROFILE):
    await asyncio.to_thread(served.reset, SimSettings(lockstep=True, seed=3, T0=50.0, **(sim_kw or {})),
                            faults)
    server = served.server
    link = Relay(server.settings.port) if relay else None
    if link is not None:
        await link.start()
    try:
        unit = Scripted(client(link.endpoint if link else server.endpoint, pki, timeout=timeout),
                        actions(link, server) if callable(actions) else actions)
        live = live_run(unit, duration, controller=controller, reference=reference)
        side = asyncio.create_task(during(live, server, link)) if during else None
        log = await live.run()
        if side is not None:
            await side
    finally:
        if link is not None:
            await link.stop()
    return log, live, server.unit


def resumed(log, after):
    """The run resumed control after ``after``: a 'control resumes' event and unsafe rows later."""
    t = first(log, "control resumes")
    assert t > after
    later = log[log.t > t]
    assert (later.live_safe == 0).all() and (later.fallback & int(Fallback.SAFE_INPUT) == 0).all()
    return t


def test_a_frozen_value_with_an_old_time_stamp_is_stale_after_two_ticks(served, pki):
    log, live, unit = run(scenario(served, pki, [SimFault("freeze", 60, 90, "feed")]))
    assert first(log, "stale feed") == 63  # ages 1 and 2 are within two ticks, 3 is not
    assert not ((log.t >= 63) & (log.t < 90)).any()  # no row from a stale reading
    assert log.set_index("t").loc[[62.0], "age_s"].tolist() == [2.0]
    safe_rows = log[(log.t >= 90) & (log.t < 92)]
    assert (safe_rows.live_safe == 1).all() and (safe_rows.u_heat == 0).all()
    assert (safe_rows.ud_cool == 0).all()
    assert resumed(log, 90) == 92 and live.stats["trips"] == 1
    assert safe(unit)


@pytest.mark.parametrize("status", ["bad", "uncertain"])
def test_a_bad_or_uncertain_status_trips_in_the_same_tick(served, pki, status):
    log, live, unit = run(scenario(served, pki, [SimFault(status, 60, 80, "return")]))
    code = "BadSensorFailure" if status == "bad" else "UncertainLastUsableValue"
    assert first(log, f"return: status {code}") == 60
    assert not ((log.t >= 60) & (log.t < 80)).any()
    assert resumed(log, 80) == 82
    assert safe(unit)


def test_a_rejected_write_trips_at_once_and_the_unit_goes_safe_by_itself(served, pki):
    async def stop_when_safe(live, server, link):
        while server.unit.mode != Mode.SAFE:
            await asyncio.sleep(0.02)
        live.stop()

    t0 = time.monotonic()
    log, live, unit = run(scenario(served, pki, [SimFault("reject_writes", 60)], duration=1000,
                                   during=stop_when_safe,
                                   sim_kw={"heartbeat_timeout_s": 1.5}))
    assert first(log,
                 "refused: write heater_command, valve_command, heartbeat, step: .*BadUserAccessDenied") \
        == 60
    assert first(log, "the safe state was refused too") == 60
    assert sum("refused too" in e for _, e in live_events(log)) == 1  # said once, not every retry
    assert unit.mode == Mode.SAFE and "HeartbeatTimeout" in unit.errors and unit.k == 60
    assert time.monotonic() - t0 < 30 and live.stats["trips"] == 1


def test_a_connection_dropped_between_read_and_write(served, pki):
    log, live, unit = run(scenario(served, pki, actions=lambda link, server: {("write", 61): link.drop},
                                   relay=True))
    assert first(log, "link lost: write") == 60  # the 61st write is the tick at 60 s
    assert first(log, "reconnected") == 60 and live.stats["reconnects"] == 1
    assert (log.set_index("t").loc[[60.0, 61.0], "live_safe"] == 1).all()  # the unit did not step at 60 s
    assert resumed(log, 60) == 62
    assert safe(unit)


def test_a_server_slower_than_the_client_timeout(served, pki):
    async def speed_up(live, server, link):
        while live.stats["trips"] == 0:
            await asyncio.sleep(0.01)
        await asyncio.sleep(1.0)
        link.slow(0.0)

    log, live, unit = run(scenario(served, pki, actions=lambda link, server: {("read",
                                                                               61): lambda: link.slow(1.0)},
                                   relay=True, timeout=0.3, during=speed_up))
    assert first(log, "link lost: read: TimeoutError") == 60
    assert live.stats["reconnects"] >= 1
    assert resumed(log, 60) >= 62
    assert safe(unit)


def test_a_server_killed_and_restarted_on_the_same_port(pki):
    port = free_port()
    proc = ServerProcess(["--lockstep", "--T0", "50", "--seed", "3"], port, pki.folder, USER, PASSWORD)

    def kill_and_restart():
        proc.kill()
        return asyncio.to_thread(proc.start)

    async def scenario_():
        unit = Scripted(client(proc.endpoint, pki, timeout=1.0), {("read", 61): kill_and_restart})
        live = live_run(unit, 100)
        log = await live.run()
        check = OpcUaUnit(client(proc.endpoint, pki, lockstep=False))
        await check.connect()  # the restarted unit: what the run left it with
        reading = await check.read()
        await check.close()
        return log, live, reading

    try:
        proc.start()
        log, live, reading = run(scenario_(), 120)
    finally:
        proc.stop()
    assert first(log, "link lost: read") == 60
    assert first(log, "reconnected") == 60 and live.stats["reconnects"] == 1
    assert resumed(log, 60) == 62 and log.t.max() == 99
    assert reading.values["operating_mode"].value == Mode.REMOTE
    assert proc.proc is not None and proc.proc.returncode is not None  # no process left


def test_a_heartbeat_that_stops_puts_the_unit_in_its_safe_state(served, pki):
    speed, timeout = 20.0, 2.0

    async def scenario_():
        await asyncio.to_thread(served.reset, SimSettings(speed=speed, heartbeat_timeout_s=timeout, T0=50.0))
        server = served.server
        unit = OpcUaUnit(client(server.endpoint, pki, lockstep=False))
        await unit.connect()
        await unit.write(Command(1.0, 0.0, 1))
        t_last = server.unit.t  # the heartbeat stops here (the unit's clock moves in steps of <= 1 s)
        await asyncio.sleep(1.0 / speed)
        on = (await unit.read()).values["operating_mode"].value, server.unit.outputs
        while server.unit.mode != Mode.SAFE:
            await asyncio.sleep(0.01)
        quiet = server.unit.t - t_last
        reading = await unit.read()
        errors = reading.errors
        await asyncio.sleep(2.0 / speed)
        outputs = server.unit.outputs
        await unit.write(Command(0.0, 0.0, 2))  # the heartbeat again: back to remote, the error cleared
        back = server.unit.mode, dict(server.unit.errors)
        await unit.close()
        return on, quiet, reading, errors, outputs, back

    on, quiet, reading, errors, outputs, back = run(scenario_(), 30)
    assert on == (Mode.REMOTE, (1, 0))
    assert timeout - 1.0 < quiet <= timeout + 2.0  # the watchdog: every step and every 0.05 wall s
    assert reading.values["operating_mode"].value == Mode.SAFE
    assert any(e.startswith("HeartbeatTimeout: no change of the client heartbeat") for e in errors)
    assert outputs == (0, 0)  # heater off, valve closed: the unit on its own
    assert back == (Mode.REMOTE, {})


class SlowPI(PIController):
    """The PI every 6 s, sleeping ``seconds`` of wall time per step (a controller past its budget)."""

    def __init__(self, seconds, **kw):
        super().__init__(**kw)
        self.period_s, self.seconds = 6, seconds

    def step(self, x, r):
        time.sleep(self.seconds)
        return super().step(x, r)


def test_a_controller_tick_past_its_deadline(served, pki):
    speed = 20.0

    async def scenario_():
        await asyncio.to_thread(served.reset, SimSettings(speed=speed, T0=50.0))
        unit = OpcUaUnit(client(served.endpoint, pki, lockstep=False))
        live = live_run(unit, 16, lockstep=False, speed=speed, controller=SlowPI(0.5, Kp=0.4, Ki=0.002))
        log = await live.run()
        return log, live, served.server.unit

    log, live, unit = run(scenario_(), 30)
    assert first(log,
                 r"deadline: the controller tick of t=0 s has not returned after 3 s \(budget 3 s\)") == 3
    assert (log[log.t >= 3].live_safe == 1).any()
    assert safe(unit)


def test_stuck_sensors_are_implausible_and_trip(served, pki):
    faults = [SimFault("stuck", 100, role="feed"), SimFault("stuck", 100, role="return")]
    log, live, unit = run(scenario(served, pki, faults, duration=200, reference=Steps((0.0,), (85.0,), 1e5)))
    t = first(log, "monitor: no plausible sensor")
    assert 159 <= t <= 161  # MonitorLimits.stuck_window_s = 60 s of readings within 0.1 K at full heat
    after = log[log.t >= t]
    assert (after.live_safe == 1).all() and (after.u_heat == 0).all()
    assert (after.fallback & int(Fallback.IMPLAUSIBLE_MEASUREMENT) > 0).all() and (after.age_s == 0).all()
    assert safe(unit)
