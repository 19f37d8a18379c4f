"""The command line (python -m tcu_lib.live): Ctrl-C and SIGTERM leave the unit safe and the log complete;
argument and file errors exit with status 2 and say what was wrong."""

from __future__ import annotations

import asyncio
import io
import os
import signal
import subprocess
import sys
import time

import pytest

from tcu_lib import paths
from tcu_lib.data.logs import load_log
from tcu_lib.live.__main__ import PASSWORD_ENV, main, parse_fault
from tcu_lib.live.loopback import ServerThread, free_port, make_pki
from tcu_lib.live.nodemap import parse_node_map, simulator_map
from tcu_lib.live.opcua_unit import ClientSettings, OpcUaUnit
from tcu_lib.live.security import Account, check_password, hash_password, load_users
from tcu_lib.live.server import ServerSettings
from tcu_lib.live.sim import Mode, SimFault, SimSettings

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1

USER, PASSWORD = "operator", "a cli password"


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


def start_run(served, pki, log, *args):
    cmd = [sys.executable, "-m", "tcu_lib.live", "run", "--endpoint", served.endpoint, "--controller", "pi",
           "--models", str(paths.ROOT / "models"), "--data", str(paths.ROOT / "data"), "--pki",
           str(pki.folder),
           "--user", USER, "--log", str(log), "--progress", "0.2", *args]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, PASSWORD_ENV: PASSWORD})


def interrupt_after_progress(proc, sig, timeout_s=60.0):
    """Wait for the run's first progress line, then send ``sig``; (exit status, stderr)."""
    deadline = time.monotonic() + timeout_s
    lines = []
    try:
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            lines.append(line)
            if line.startswith("live t=") or not line:
                break
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    return proc.returncode, "".join(lines) + err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_an_interrupted_run_leaves_the_unit_safe_and_the_log_complete(served, pki, tmp_path, sig):
    if sig == signal.SIGINT:  # lockstep, a profile from a file
        served.reset(SimSettings(lockstep=True, T0=50.0))
        profile = tmp_path / "profile.csv"
        profile.write_text("t,r\n0,50\n100,56\n100000,56\n")
        args = ["--lockstep", "--reference", str(profile)]
    else:  # free-running at speed 20, following the operator's setpoint
        served.reset(SimSettings(speed=20.0, T0=50.0))

        async def operator():
            unit = OpcUaUnit(ClientSettings(served.endpoint, USER, PASSWORD, pki.folder, control=False))
            await unit.connect()
            await unit.write_setpoint(55.0)
            await unit.close()

        asyncio.run(asyncio.wait_for(operator(), 30))
        args = ["--speed", "20", "--reference", "unit"]
    log_path = tmp_path / "live" / "run.csv"
    code, err = interrupt_after_progress(start_run(served, pki, log_path, *args), sig)
    assert code == 0, err
    assert f"log: {log_path}" in err
    log = load_log(log_path, period_s=None)  # complete: it reads back and passes the schema's checks
    assert len(log) >= 5 and log.t.is_monotonic_increasing
    unit = served.server.unit
    # the safe commands written; a free-running unit then goes safe by itself as the heartbeat stopped
    assert unit.commands == {"heater_command": 0, "valve_command": 0} and unit.mode in (Mode.REMOTE,
                                                                                        Mode.SAFE)
    if sig == signal.SIGTERM:
        assert (log.r == 55.0).all()  # --reference unit follows SetValue
    assert not list(log_path.parent.glob(".run.csv.*"))  # no temporary file left


def test_a_unit_that_refuses_the_login_exits_1(served, pki, tmp_path, capsys):
    served.reset(SimSettings(lockstep=True))
    code = main(["run", "--endpoint", served.endpoint, "--models", str(paths.ROOT / "models"), "--data",
                 str(paths.ROOT / "data"), "--pki", str(pki.folder), "--user", USER, "--password", "wrong",
                 "--lockstep", "--log", str(tmp_path / "run.csv")])
    assert code == 1 and "refused the session (BadUserAccessDenied)" in capsys.readouterr().err
    assert not (tmp_path / "run.csv").exists()


def test_errors_exit_2_and_say_what_was_wrong(capsys, tmp_path, monkeypatch):
    monkeypatch.delenv(PASSWORD_ENV, raising=False)
    with pytest.raises(SystemExit) as exc:
        main(["serve-sim"])
    assert exc.value.code == 2 and "give --user (and a password) or --users FILE" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--reference", "unit"])
    assert "give the password with --password or in $TCU_LIVE_PASSWORD" in capsys.readouterr().err
    monkeypatch.setenv(PASSWORD_ENV, "x")
    assert main(["run", "--reference", str(tmp_path / "missing.csv")]) == 2
    assert "missing.csv: reference profile does not exist" in capsys.readouterr().err
    assert main(["run", "--controller", "mpc", "--models", str(paths.ROOT / "models")]) == 2
    assert "controller: expected one of pi, linear-mpc, linear-mle, nn-mpc, prbs, got 'mpc'" in \
        capsys.readouterr().err
    (tmp_path / "map.toml").write_text("[roles]\nfeed = 'nsu=urn:x;s=T'\n")
    assert main(["run", "--node-map", str(tmp_path / "map.toml")]) == 2
    assert "map.toml: a controlling client needs the role(s) heartbeat" in capsys.readouterr().err
    assert main(["serve-sim", "--user", "u", "--fault", "melt:10"]) == 2
    assert "--fault 'melt:10': expected KIND:START[:END][:ROLE]" in capsys.readouterr().err
    assert main(["serve-sim", "--users", str(tmp_path / "nobody.toml")]) == 2
    assert "nobody.toml: users file does not exist" in capsys.readouterr().err


def test_parse_fault():
    assert parse_fault("bad:30:60:return") == SimFault("bad", 30.0, 60.0, "return")
    assert parse_fault("reject_writes:5") == SimFault("reject_writes", 5.0)
    with pytest.raises(ValueError, match="START and END must be numbers"):
        parse_fault("freeze:soon")
    with pytest.raises(ValueError, match="role must be one of"):
        parse_fault("freeze:1:2:valve")


def test_node_map_and_hash_password_commands(capsys, monkeypatch, tmp_path):
    assert main(["node-map"]) == 0
    printed = parse_node_map(capsys.readouterr().out, "<printed>")
    assert dict(printed.nodes) == dict(simulator_map().nodes)
    monkeypatch.setattr(sys, "stdin", io.StringIO("s3cret\n"))
    assert main(["hash-password", "--name", "hmi", "--role", "viewer"]) == 0
    users = tmp_path / "users.toml"
    users.write_text(capsys.readouterr().out)
    (account,) = load_users(users)
    assert (account.name, account.role) == ("hmi", "viewer") and check_password("s3cret",
                                                                                account.password_hash)
    assert main(["certs", "--pki", str(tmp_path / "pki")]) == 0
    assert len(list((tmp_path / "pki" / "trusted-clients").glob("*.der"))) == 1
    assert len(list((tmp_path / "pki" / "trusted-servers").glob("*.der"))) == 1
