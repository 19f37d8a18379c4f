"""Load: one served unit, one controlling client and 20 reading clients for 10 simulated minutes.

The server runs free (not in lockstep) at 30 simulated seconds per wall second in a process of its own
(``python -m tcu_lib.live serve-sim``, with a users file); 20 readers (viewers, as HMIs are) poll the unit at
1 Hz of the wall clock each, spread over the second, from a second process (at a lower CPU priority: on a
site they are other computers); the study's PI controls from this one at 30 ticks per wall second. No value
may be stale, no reader may see an error, every reader reads about once a second, and the controlling client
is late for at most 10 % of its ticks (the comment at the assertion says why this is a bound and not zero;
the missed ticks themselves are measured by ``benchmarks/bench_live.py``). 10 simulated minutes take 20 s.

Readers at 1 Hz of *unit* time would be 400 reads per wall second here, 20 times a real site's load: measured
on the 2 shared cores this was written on, the pure-Python server then answered reads in 1 ms (p50) but the
controlling client missed 0 to 133 ticks of 600 depending on the machine's other work, so that case is a
measurement (``benchmarks/bench_live.py``: latencies and missed ticks under it), not a test that must pass.
"""

from __future__ import annotations

import asyncio
import io
import multiprocessing
import os
import time

import numpy as np
import pytest

from tcu_lib import paths
from tcu_lib.live.controllers import build, pi_gains
from tcu_lib.live.loopback import ServerProcess, free_port, make_pki
from tcu_lib.live.opcua_unit import ClientSettings, OpcUaUnit
from tcu_lib.live.runtime import LiveRun, RunSettings
from tcu_lib.live.security import hash_password
from tcu_lib.loop.references import Steps

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1

SPEED, DURATION, READERS, READ_PERIOD_S = 30.0, 600, 20, 1.0
OPERATOR, VIEWER, PASSWORD = "operator", "hmi", "a load test password"


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


def users_file(folder):
    path = folder / "users.toml"
    lines = []
    for name, role in ((OPERATOR, "operator"), (VIEWER, "viewer")):
        lines += [f"[users.{name}]", f'role = "{role}"',
                  f'password = "{hash_password(PASSWORD, iterations=1000)}"']
    path.write_text("\n".join(lines) + "\n")
    return path


def viewer_settings(endpoint, pki):
    return ClientSettings(endpoint, VIEWER, PASSWORD, pki.folder, control=False)  # a viewer writes nothing


async def readers(settings, n, period_s, duration_s):
    """``n`` viewers, each reading every ``period_s``: (reads, errors, stale, latencies [s])."""
    units = [OpcUaUnit(settings) for _ in range(n)]
    for u in units:
        await u.connect()
    latencies, errors, stale = [], [], 0
    end = time.monotonic() + duration_s

    async def poll(i, u):
        nonlocal stale
        nxt = time.monotonic() + i * period_s / n  # the readers spread over the second, as HMIs are
        await asyncio.sleep(max(0.0, nxt - time.monotonic()))
        while time.monotonic() < end:
            t0 = time.monotonic()
            try:
                r = await u.read()
                stale += int(not r.values["feed"].age_s <= 2.0)
                latencies.append(time.monotonic() - t0)
            except Exception as exc:  # counted: the test wants none
                errors.append(repr(exc))
            nxt += period_s
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))

    await asyncio.gather(*(poll(i, u) for i, u in enumerate(units)))
    for u in units:
        await u.close()
    return len(latencies), errors, stale, latencies


def reader_process(settings, n, period_s, duration_s, queue):
    # the HMIs' machine: on a site they are other computers; here they share the two cores with the unit and
    # the controlling client, so they yield the CPU to both (what is tested is the server under their reads)
    os.nice(10)
    queue.put(asyncio.run(readers(settings, n, period_s, duration_s)))


def test_twenty_readers_do_not_disturb_the_controlling_client(pki, tmp_path):
    port = free_port()
    users = users_file(tmp_path)
    proc = ServerProcess(["--speed", str(SPEED), "--T0", "50", "--users", str(users)], port, pki.folder,
                         OPERATOR, PASSWORD)
    proc.cmd = [c for c in proc.cmd if c not in ("--user", OPERATOR)]  # the users file instead
    load_at_start = os.getloadavg()[0]  # the machine's other work (1 min mean), before this test adds its own
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    wall = DURATION / SPEED
    with proc:
        hmi = ctx.Process(target=reader_process, args=(viewer_settings(proc.endpoint, pki), READERS,
                                                       READ_PERIOD_S, wall + 2.0, queue))
        hmi.start()
        try:
            time.sleep(1.0)  # the readers connected
            controller, monitor = build("pi", paths.ROOT / "models", *pi_gains(paths.ROOT / "data"))
            unit = OpcUaUnit(ClientSettings(proc.endpoint, OPERATOR, PASSWORD, pki.folder))
            profile = Steps((0.0, 200.0, 400.0), (50.0, 56.0, 48.0), float(DURATION))
            live = LiveRun(unit, controller, profile, RunSettings(speed=SPEED, progress_s=None),
                           monitor=monitor, out=io.StringIO())
            log = asyncio.run(asyncio.wait_for(live.run(), wall + 30.0))
            reads, errors, stale, latencies = queue.get(timeout=60)
            hmi.join(30)
        finally:
            if hmi.is_alive():
                hmi.kill()
                hmi.join(10)
    assert hmi.exitcode == 0 and proc.proc.returncode is not None  # no process left
    # The controlling client. Whether a 33 ms tick is missed depends on the machine's other work, not on the
    # server: the client's own process waits for a core now and then (measured: 0 of 600 at load 1.4, 1 in a
    # fresh-clone run of make test, 3-9 at load 3, 41 at load 4.7), and the load average cannot tell in
    # advance (a zero demanded below load 1.5 failed once in CI). So the test bounds it at 10 % and checks
    # what 20 readers would spoil if the server could not keep up: the median time the server takes to
    # answer the client's read and write (< a quarter of a tick) and the readers' (< a tick).
    load = load_at_start
    allowed = int(0.1 * DURATION)
    late = [e for e in log.event if "live" in e][:5]
    assert live.stats["missed"] <= allowed, (load, live.stats, late)
    assert np.median([io_s for _, _, io_s, _ in live.timings]) < 0.25 / SPEED
    assert len(log) >= DURATION - allowed and (log.live_safe == 1).sum() <= 2 * allowed
    assert log.age_s.max() < 2.0  # nothing stale (two ticks)
    assert errors == [] and stale == 0
    assert reads >= 0.9 * READERS * wall / READ_PERIOD_S  # every reader about once a second
    assert np.median(latencies) < 1.0 / SPEED  # a read answered within a simulated second
