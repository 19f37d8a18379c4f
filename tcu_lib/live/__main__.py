"""Command line of the live runtime: ``python -m tcu_lib.live {serve-sim,run,certs,node-map,hash-password}``.

::

    python -m tcu_lib.live certs --pki build/live/pki          # both certificates, each trusted by the other
    TCU_LIVE_PASSWORD=... python -m tcu_lib.live serve-sim --variant water --speed 60 --user operator
    TCU_LIVE_PASSWORD=... python -m tcu_lib.live run --endpoint opc.tcp://127.0.0.1:4840 \\
        --controller nn-mpc --models models/ --reference profile.csv --speed 60 --log build/live/run.csv
    python -m tcu_lib.live run --tclab-emulator --speed 60 --controller prbs --duration 2400 \\
        --log build/live/tclab_prbs.csv                           # an identification experiment on TCLabModel
    python -m tcu_lib.live run --tclab --controller pi --kp 0.08 --ki 0.0006 --reference profile.csv

A password is read from ``--password`` or, better (a command line is visible to every user of the machine),
from the environment variable ``TCU_LIVE_PASSWORD``. Errors in the arguments or the files exit with status 2
and a message naming what was wrong; a unit that cannot be reached or refuses the session exits with 1.
``--tclab`` and ``--tclab-emulator`` drive the TCLab kit or its emulator (:mod:`tcu_lib.live.tclab_unit`)
with the same runtime, controllers and monitor; they need no password (no network).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import getpass
import math
import os
import signal
import sys
from pathlib import Path

from .nodemap import load_node_map, simulator_map_text
from .security import USER_ROLES, Account, Pki, hash_password, load_users, trust
from .sim import FAULT_KINDS, SimFault, SimSettings

#: Environment variable holding the password.
PASSWORD_ENV = "TCU_LIVE_PASSWORD"


def _password(args: argparse.Namespace, parser: argparse.ArgumentParser) -> str:
    pw = args.password if args.password is not None else os.environ.get(PASSWORD_ENV, "")
    if not pw:
        parser.error(f"give the password with --password or in ${PASSWORD_ENV} (writes need an "
                     f"authenticated session)")
    return pw


def parse_fault(text: str) -> SimFault:
    """A fault of ``--fault KIND:START[:END][:ROLE]`` (unit seconds), e.g. ``freeze:60:inf:feed``,
    ``bad:30:60:return``, ``reject_writes:120``.

    >>> parse_fault("freeze:60::return")
    SimFault(kind='freeze', start=60.0, end=inf, role='return')
    """
    parts = text.split(":")
    if not 2 <= len(parts) <= 4 or parts[0] not in FAULT_KINDS:
        raise ValueError(f"--fault {text!r}: expected KIND:START[:END][:ROLE] with KIND one of "
                         f"{', '.join(FAULT_KINDS)}")
    try:
        start = float(parts[1])
        end = float(parts[2]) if len(parts) > 2 and parts[2] else float("inf")
    except ValueError:
        raise ValueError(f"--fault {text!r}: START and END must be numbers of unit seconds") from None
    return SimFault(parts[0], start, end, role=parts[3] if len(parts) > 3 and parts[3] else "feed")


async def _serve(args: argparse.Namespace, accounts: list[Account]) -> None:
    from .server import ServerSettings, SimServer

    sim = SimSettings(variant=args.variant, seed=args.seed, T0=args.T0, speed=args.speed,
                      lockstep=args.lockstep, heartbeat_timeout_s=args.heartbeat_timeout,
                      max_temperature=args.max_temperature, safe_valve=args.safe_valve)
    server = SimServer(sim, accounts, ServerSettings(args.host, args.port, Path(args.pki)),
                       [parse_fault(f) for f in args.fault])
    await server.start()
    # the standard address space is some 10^5 objects that live as long as the server: frozen, the garbage
    # collector no longer walks them (a full collection would stall every client for tens of milliseconds)
    gc.freeze()
    mode = "lockstep" if args.lockstep else f"speed {args.speed:g}"
    print(f"serving {server.endpoint} ({args.variant}, seed {args.seed}, {mode}); certificate "
          f"{Pki(Path(args.pki)).server_cert}", flush=True)
    task = asyncio.current_task()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, task.cancel)  # type: ignore[union-attr]
    try:
        await server.serve_forever()
    except asyncio.CancelledError:
        pass
    finally:
        await server.stop()
        print("server stopped", flush=True)


def _reference(args: argparse.Namespace, parser: argparse.ArgumentParser):
    """The reference of ``run``: a profile, None (follow the unit's setpoint) or, for a PRBS without a
    profile, none at all (NaN: the log has no reference, as an open-loop experiment)."""
    from .controllers import load_profile

    if args.reference != "unit":
        return load_profile(args.reference)
    if args.controller == "prbs":
        if args.duration is None:
            parser.error("run --controller prbs: give --duration SECONDS (or a --reference profile)")
        return _no_reference
    if args.tclab or args.tclab_emulator:
        parser.error("run --tclab: the kit has no setpoint of its own; give --reference profile.csv")
    return None


def _no_reference(t: float) -> float:
    return math.nan


def _unit(args: argparse.Namespace, password: str):
    """The unit of ``run``: the TCLab kit, its emulator, or a unit over OPC UA."""
    if args.tclab or args.tclab_emulator:
        from .tclab_unit import TCLabSettings, TCLabUnit

        return TCLabUnit(TCLabSettings(emulator=args.tclab_emulator, port=args.tclab_port or "",
                                       speedup=args.speed, lockstep=args.lockstep, seed=args.tclab_seed,
                                       max_temperature=args.max_temperature))
    from .opcua_unit import ClientSettings, OpcUaUnit

    return OpcUaUnit(ClientSettings(endpoint=args.endpoint, user=args.user, password=password,
                                    pki=Path(args.pki),
                                    server_cert=Path(args.server_cert) if args.server_cert else None,
                                    node_map=load_node_map(args.node_map), request_timeout_s=args.timeout,
                                    actuation=args.actuation, safe_valve=args.safe_valve,
                                    lockstep=args.lockstep))


async def _run(args: argparse.Namespace, password: str, parser: argparse.ArgumentParser) -> int:
    from .controllers import PRBS, build, pi_gains
    from .runtime import LiveRun, RunSettings
    from .tclab_unit import TCLAB_MONITOR_LIMITS
    from .unit import UnitError

    tclab = args.tclab or args.tclab_emulator
    if args.kp is not None and args.ki is not None:
        Kp, Ki = args.kp, args.ki
    elif tclab and args.controller == "pi":
        parser.error("run --tclab --controller pi: give --kp and --ki (the data set's gains are the "
                     "simulated TCU's; docs/live.md has gains for the kit)")
    else:
        Kp, Ki = pi_gains(args.data) if args.controller == "pi" else (0.0, 0.0)
    reference = _reference(args, parser)
    models = args.models if args.models is not None else (None if tclab else "models")
    prbs = PRBS(args.prbs_low, args.prbs_high, args.prbs_hold, args.prbs_seed)
    controller, monitor = build(args.controller, models, Kp, Ki, cooler=not tclab, prbs=prbs,
                                limits=TCLAB_MONITOR_LIMITS if tclab else None)
    unit = _unit(args, password)
    settings = RunSettings(speed=args.speed, lockstep=args.lockstep, duration_s=args.duration,
                           delay_s=args.delay, budget_s=args.budget,
                           safe_valve=0 if tclab else args.safe_valve,
                           progress_s=None if args.quiet else args.progress)
    live = LiveRun(unit, controller, reference, settings, monitor=monitor)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, live.stop)
    try:
        await live.run()
    except UnitError as exc:
        print(f"run: {exc}", file=sys.stderr)
        return 1
    finally:
        if live.rows:
            path = live.save(args.log)
            print(f"log: {path} ({len(live.rows)} rows; trips {live.stats['trips']}, reconnects "
                  f"{live.stats['reconnects']}, missed ticks {live.stats['missed']})", file=sys.stderr)
    return 0


async def _setpoint(args: argparse.Namespace, password: str) -> int:
    from .opcua_unit import ClientSettings, OpcUaUnit
    from .unit import UnitError

    unit = OpcUaUnit(ClientSettings(endpoint=args.endpoint, user=args.user, password=password,
                                    pki=Path(args.pki), node_map=load_node_map(args.node_map),
                                    server_cert=Path(args.server_cert) if args.server_cert else None,
                                    control=False))
    try:
        await unit.connect()
        await unit.write_setpoint(args.value)
    except UnitError as exc:
        print(f"setpoint: {exc}", file=sys.stderr)
        return 1
    finally:
        await unit.close()
    print(f"setpoint {args.value:g} degC written to {args.endpoint}")
    return 0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m tcu_lib.live", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve-sim", help="serve the simulated TCU over OPC UA (loopback by default)")
    s.add_argument("--variant", default="water", help="plant variant (water, oil, long_circuit, heater_only)")
    s.add_argument("--seed", type=int, default=0, help="plant seed")
    s.add_argument("--T0", type=float, default=None, help="initial temperature [degC] (the variant's)")
    s.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    s.add_argument("--lockstep", action="store_true", help="step only when the client asks (bit-equal runs)")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (loopback by default)")
    s.add_argument("--port", type=int, default=4840)
    s.add_argument("--pki", "--cert-dir", default="build/live/pki", help="certificate folder")
    s.add_argument("--user", help="the operator's user name (with --password or $TCU_LIVE_PASSWORD)")
    s.add_argument("--password", help=f"the operator's password (better: ${PASSWORD_ENV})")
    s.add_argument("--users", help="a users file (TOML) instead of --user")
    s.add_argument("--heartbeat-timeout", type=float, default=5.0, help="unit seconds without a heartbeat "
                   "before the unit goes safe")
    s.add_argument("--max-temperature", type=float, default=None, help="heater interlock [degC]")
    s.add_argument("--safe-valve", type=int, choices=(0, 1), default=0, help="valve in the safe state")
    s.add_argument("--fault", action="append", default=[], help="inject KIND:START[:END][:ROLE]")

    r = sub.add_parser("run", help="run a controller of the study on a unit")
    r.add_argument("--endpoint", default="opc.tcp://127.0.0.1:4840")
    r.add_argument("--controller", default="pi", help="pi, linear-mpc, linear-mle, nn-mpc or prbs (an "
                   "identification experiment)")
    r.add_argument("--models", default=None, help="folder of linear*.json and nnarx.json (default models/; "
                   "with --tclab none: the PI and the PRBS run without the monitor's model check)")
    r.add_argument("--data", default="data", help="data set whose manifest holds the PI gains")
    r.add_argument("--kp", type=float, default=None)
    r.add_argument("--ki", type=float, default=None)
    r.add_argument("--reference", default="unit", help="a profile CSV (t, r) or 'unit' (follow SetValue)")
    r.add_argument("--log", default="build/live/run.csv", help="the log (study schema), written at the end")
    r.add_argument("--duration", type=int, default=None, help="seconds (default: the profile's, or forever)")
    r.add_argument("--speed", "--speedup", type=float, default=1.0,
                   help="unit seconds per wall second (a served simulator's, the TCLab emulator's speedup)")
    r.add_argument("--lockstep", action="store_true", help="step a lockstep simulator")
    r.add_argument("--user", default="operator")
    r.add_argument("--password", help=f"better: ${PASSWORD_ENV}")
    r.add_argument("--pki", "--cert-dir", default="build/live/pki", help="certificate folder")
    r.add_argument("--server-cert", default=None,
                   help="the unit's certificate (default: PKI/trusted-servers)")
    r.add_argument("--node-map", default=None, help="node map TOML (default: the simulator's)")
    r.add_argument("--timeout", type=float, default=2.0, help="request timeout [wall s]")
    r.add_argument("--actuation", choices=("binary", "analog"), default="binary",
                   help="binary: modulate here; analog: write duties, the unit modulates")
    r.add_argument("--safe-valve", type=int, choices=(0, 1), default=0)
    r.add_argument("--delay", type=int, default=None, help="computation delay [s]")
    r.add_argument("--budget", type=float, default=3.0, help="real-time budget of a controller tick [s]")
    r.add_argument("--progress", type=float, default=10.0, help="wall seconds between progress lines")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.add_argument("--prbs-low", type=float, default=0.0, help="PRBS: low heater duty in [0, 1]")
    r.add_argument("--prbs-high", type=float, default=1.0, help="PRBS: high heater duty in [0, 1]")
    r.add_argument("--prbs-hold", type=int, default=30, help="PRBS: seconds between possible switches")
    r.add_argument("--prbs-seed", type=int, default=0, help="PRBS: seed of the sequence")
    k = r.add_mutually_exclusive_group()
    k.add_argument("--tclab", action="store_true", help="drive a TCLab kit (heater 1, T1; no cooler)")
    k.add_argument("--tclab-emulator", action="store_true", help="drive tclab's emulator TCLabModel (at "
                   "--speed, or --lockstep)")
    r.add_argument("--tclab-port", default=None, help="serial port of the kit (default: the first Arduino)")
    r.add_argument("--tclab-seed", type=int, default=0, help="seed of the emulator's sensor noise")
    r.add_argument("--max-temperature", type=float, default=70.0, help="TCLab: heater 1 held off at this T1 "
                   "[degC]")

    p = sub.add_parser("setpoint", help="write the operator's setpoint (Temperature/SetValue) of a unit")
    p.add_argument("value", type=float, help="degC")
    p.add_argument("--endpoint", default="opc.tcp://127.0.0.1:4840")
    p.add_argument("--user", default="operator")
    p.add_argument("--password", help=f"better: ${PASSWORD_ENV}")
    p.add_argument("--pki", "--cert-dir", default="build/live/pki", help="certificate folder")
    p.add_argument("--server-cert", default=None)
    p.add_argument("--node-map", default=None)

    c = sub.add_parser("certs", help="make the server's and the client's certificates and trust each other's")
    c.add_argument("--pki", "--cert-dir", default="build/live/pki")
    sub.add_parser("node-map", help="print the simulator's node map (TOML), a start for your unit's")
    h = sub.add_parser("hash-password", help="print a users-file line for a password read from stdin")
    h.add_argument("--name", default="operator")
    h.add_argument("--role", choices=USER_ROLES, default="operator")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run the command line; the exit status."""
    ap = _parser()
    args = ap.parse_args(argv)
    try:
        if args.command == "serve-sim":
            if args.users:
                accounts = list(load_users(args.users))
            elif args.user:
                accounts = [Account(args.user, "operator", hash_password(_password(args, ap)))]
            else:
                ap.error("serve-sim: give --user (and a password) or --users FILE: writes need an "
                         "authenticated session")
            asyncio.run(_serve(args, accounts))
            return 0
        if args.command == "run":
            tclab = args.tclab or args.tclab_emulator
            return asyncio.run(_run(args, "" if tclab else _password(args, ap), ap))
        if args.command == "setpoint":
            return asyncio.run(_setpoint(args, _password(args, ap)))
        if args.command == "certs":
            pki = Pki(Path(args.pki))
            pki.ensure(server=True)
            pki.ensure(server=False)
            print(f"trusted by the server: {trust(pki.client_cert, pki.trusted_clients)}")
            print(f"trusted by the client: {trust(pki.server_cert, pki.trusted_servers)}")
            return 0
        if args.command == "node-map":
            print(simulator_map_text(), end="")
            return 0
        pw = getpass.getpass("password: ") if sys.stdin.isatty() else sys.stdin.readline().rstrip("\n")
        print(f"[users.{args.name}]\nrole = \"{args.role}\"\npassword = \"{hash_password(pw)}\"")
        return 0
    except ValueError as exc:
        print(f"{ap.prog} {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
