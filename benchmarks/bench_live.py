"""The live runtime's speed (tcu_lib.live): OPC UA read and write latency, and the runtime's own overhead.

Run: ``.venv/bin/python benchmarks/bench_live.py`` (about 90 s; ``--quick``: 20 s, without the load case).
Prints the tables and records them (:mod:`tcu_lib.perf`, ``benchmarks/results/``; ``--no-record``: print
only). Everything on loopback, the served simulator on this machine:

* **read and write latency**: the runtime's read (feed, return, setpoint, mode, interlock and the unit's
  clock in one encrypted request) and write (heater, valve, heartbeat), ``--calls`` each, p50/p99/max;
  baseline in the same process: the same calls on :class:`SimLink`, the same unit through the same
  :class:`~tcu_lib.live.unit.Unit` protocol without OPC UA (what the protocol itself costs);
* **under load**: the same latencies while 20 viewers each read once per simulated second of a unit
  running 20 times faster than real time (400 reads per wall second) and the PI controls it, with the
  controlling client's missed ticks (the case ``tests/test_live_load.py`` leaves to this benchmark);
* **the runtime's own overhead** per modulator tick and per controller tick (wall time of a tick minus its
  calls to the unit and minus the controller tick itself): PI and NN-MPC on :class:`SimLink` for 600
  simulated seconds; baseline: one second of the offline closed loop (``run_closed_loop``: plant, monitor,
  modulator and controller), same seed and profile.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import math
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np

from tcu_lib import paths, perf
from tcu_lib.live.controllers import build, pi_gains
from tcu_lib.live.loopback import ServerProcess, ServerThread, free_port, make_pki
from tcu_lib.live.opcua_unit import ClientSettings, OpcUaUnit
from tcu_lib.live.runtime import LiveRun, RunSettings
from tcu_lib.live.security import Account, hash_password
from tcu_lib.live.server import ServerSettings
from tcu_lib.live.sim import SimSettings, SimUnit
from tcu_lib.live.unit import Command, Reading, Value
from tcu_lib.loop.references import Steps
from tcu_lib.study import experiments as ex

PASSWORD = "bench"
PROFILE = Steps((0.0, 240.0, 480.0), (50.0, 58.0, 46.0), 600.0)


class SimLink:
    """The simulated unit through the :class:`~tcu_lib.live.unit.Unit` protocol in this process, in lockstep
    (no network, no OPC UA): the baseline of the latencies, and the unit of the overhead runs."""

    name, actuation = "in-process", "binary"

    def __init__(self, settings: SimSettings) -> None:
        self.sim = SimUnit(settings)
        self.connected = False

    async def connect(self) -> None:
        self.connected = True

    async def read(self) -> Reading:
        u = self.sim
        values = {role: Value(s.value, s.status, s.status, u.t - s.t) for role in ("feed", "return",
                                                                                   "setpoint")
                  for s in [u.sample(role)]}
        values["operating_mode"] = Value(float(u.mode), "Good", "Good", 0.0)
        values["interlock"] = Value(float(u.interlocked), "Good", "Good", 0.0)
        values["step"] = Value(float(u.k), "Good", "Good", 0.0)
        return Reading(u.t, values)

    async def write(self, command: Command) -> None:
        u = self.sim
        u.write_command("heater_command", int(command.heater))
        u.write_command("valve_command", int(command.valve))
        u.write_heartbeat(command.heartbeat, time.monotonic())
        if command.step is not None:
            u.step(time.monotonic())

    async def safe(self, heartbeat: int, step: int | None = None) -> None:
        await self.write(Command(0.0, 0.0, heartbeat, step))

    async def close(self) -> None:
        self.connected = False


def percentiles(seconds) -> tuple[float, float, float]:
    ms = 1e3 * np.asarray(seconds)
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99)), float(ms.max())


async def latencies(unit, calls: int) -> dict[str, list[float]]:
    await unit.connect()
    out: dict[str, list[float]] = {"read": [], "write": []}
    for k in range(calls):
        t0 = time.perf_counter()
        await unit.read()
        out["read"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        await unit.write(Command(float(k % 2), 0.0, k + 1))
        out["write"].append(time.perf_counter() - t0)
    await unit.close()
    return out


async def viewers(settings, n, period_s, duration_s) -> list[float]:
    units = [OpcUaUnit(settings) for _ in range(n)]
    for u in units:
        await u.connect()
    times: list[float] = []
    end = time.monotonic() + duration_s

    async def poll(i, u):
        nxt = time.monotonic() + i * period_s / n
        while time.monotonic() < end:
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            t0 = time.perf_counter()
            await u.read()
            times.append(time.perf_counter() - t0)
            nxt += period_s

    await asyncio.gather(*(poll(i, u) for i, u in enumerate(units)))
    for u in units:
        await u.close()
    return times


def viewer_process(settings, n, period_s, duration_s, queue):
    queue.put(asyncio.run(viewers(settings, n, period_s, duration_s)))


def under_load(pki, speed: float, readers: int) -> tuple[list[float], LiveRun]:
    """Readers at 1 Hz of unit time against a free-running server process, the PI controlling it."""
    port = free_port()
    users = pki.folder / "users.toml"
    hashed = hash_password(PASSWORD, iterations=1000)
    users.write_text("".join(f'[users.{n}]\nrole = "{r}"\npassword = "{hashed}"\n'
                             for n, r in (("operator", "operator"), ("hmi", "viewer"))))
    proc = ServerProcess(["--speed", str(speed), "--T0", "50", "--users", str(users)], port, pki.folder,
                         "operator", PASSWORD)
    proc.cmd = [c for c in proc.cmd if c not in ("--user", "operator")]
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    wall = PROFILE.duration / speed
    with proc:
        hmi = ctx.Process(target=viewer_process, args=(
            ClientSettings(proc.endpoint, "hmi", PASSWORD, pki.folder, control=False), readers, 1.0 / speed,
            wall + 1.0, queue))
        hmi.start()
        time.sleep(1.0)
        controller, monitor = build("pi", paths.ROOT / "models", *pi_gains(paths.ROOT / "data"))
        live = LiveRun(OpcUaUnit(ClientSettings(proc.endpoint, "operator", PASSWORD, pki.folder)), controller,
                       PROFILE, RunSettings(speed=speed, progress_s=None), monitor=monitor, out=io.StringIO())
        asyncio.run(live.run())
        times = queue.get(timeout=120)
        hmi.join(30)
    return times, live


def overhead(name: str) -> tuple[LiveRun, float]:
    """The runtime on the in-process link, and one second of the offline loop [s] (same seed, profile)."""
    controller, monitor = build(name, paths.ROOT / "models", *pi_gains(paths.ROOT / "data"))
    live = LiveRun(SimLink(SimSettings(lockstep=True, seed=7, T0=PROFILE.levels[0])), controller, PROFILE,
                   RunSettings(lockstep=True, progress_s=None), monitor=monitor, out=io.StringIO())
    asyncio.run(live.run())
    controller, monitor = build(name, paths.ROOT / "models", *pi_gains(paths.ROOT / "data"))
    t0 = time.perf_counter()
    ex.run(controller, PROFILE, 7, monitor=monitor)
    return live, (time.perf_counter() - t0) / PROFILE.duration


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000, help="reads and writes timed")
    ap.add_argument("--quick", action="store_true", help="fewer calls, no load case (not recorded)")
    args = perf.add_arguments(ap).parse_args()
    calls = 300 if args.quick else args.calls
    title = "Live runtime over OPC UA: latency and the runtime's own overhead (tcu_lib.live)"
    rep = perf.Report("live", title, args, record=not args.quick)

    with tempfile.TemporaryDirectory() as tmp:
        pki = make_pki(Path(tmp) / "pki")
        accounts = [Account("operator", "operator", hash_password(PASSWORD, iterations=1000))]
        with ServerThread(SimSettings(lockstep=True), accounts, ServerSettings(port=free_port(),
                                                                               pki=pki.folder)) \
                as served:
            wire = asyncio.run(latencies(OpcUaUnit(ClientSettings(served.endpoint, "operator", PASSWORD,
                                                                  pki.folder)), calls))
        local = asyncio.run(latencies(SimLink(SimSettings()), calls))
        rows = [(f"{op}, {where}", calls, *percentiles(t))
                for where, res in (("OPC UA (encrypted, loopback)", wire), ("in-process SimLink (baseline)",
                                                                            local))
                for op, t in res.items()]
        if not args.quick:
            times, live = under_load(pki, 20.0, 20)
            io_s = [io_ for _, _, io_, _ in live.timings]
            rows.append(("read, 20 viewers at 400 reads/s", len(times), *percentiles(times)))
            rows.append(("read + write of a tick, controlling client, same load", len(io_s),
                         *percentiles(io_s)))
    rep.table("Latency of one call [ms]", ["call", "n", "p50", "p99", "max"], rows, ["", "d", ".3f", ".3f",
                                                                                     ".2f"])
    if not args.quick:
        rep.note(f"under load (speed 20, 20 viewers at 1 Hz of unit time): the controlling client missed "
                 f"{live.stats['missed']} of {live.stats['ticks']} ticks, tripped {live.stats['trips']} "
                 f"times")

    rows = []
    for name in ("pi", "nn-mpc"):
        live, offline_s = overhead(name)
        mod = [o for ctrl, o, _, _ in live.timings if not ctrl or name == "pi"]
        ctl = [o for ctrl, o, _, _ in live.timings if ctrl]
        control = [c for ctrl, _, _, c in live.timings if ctrl]
        rows.append((name, "modulator tick" if name != "pi" else "tick (the PI every second)",
                     len(mod), *percentiles(mod)[:2], 1e3 * offline_s))
        if name != "pi":
            rows.append((name, "controller tick", len(ctl), *percentiles(ctl)[:2], 1e3 * offline_s))
        rows.append((name, "the controller tick itself", len(control), *percentiles(control)[:2], math.nan))
    rep.table("The runtime's own overhead per tick [ms] (without the unit's calls and the controller); "
              "baseline: "
              "one second of the offline closed loop", ["controller", "tick", "n", "p50", "p99",
                                                        "offline [ms]"],
              rows, ["", "", "d", ".3f", ".3f", ".3f"])
    rep.finish()


if __name__ == "__main__":
    main()
