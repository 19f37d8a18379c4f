"""The served simulator on this machine: free ports, a certificate folder, a server in a subprocess.

For tests, demos and the live notebook, everything on loopback (127.0.0.1) with ports the system picks:

* :func:`free_port`: a TCP port nobody listens on (asked from the system, then released);
* :func:`make_pki`: a certificate folder with the server's and the client's certificates, each trusted by
  the other (what ``python -m tcu_lib.live certs`` does);
* :class:`ServerThread`: a :class:`~tcu_lib.live.server.SimServer` in a thread with its own event loop, so
  that its clock runs whatever the caller's loop does, and so that one server (whose address space takes
  seconds to build) serves run after run: :meth:`ServerThread.reset` gives it a fresh unit;
* :class:`ServerProcess`: ``python -m tcu_lib.live serve-sim`` in a subprocess, started and stopped within
  a time limit, killed if it does not stop (a context manager never leaves it running).

A server in the caller's own event loop is :class:`~tcu_lib.live.server.SimServer` used as an async context
manager.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import Any

from .security import Account, Pki, trust
from .server import ServerSettings, SimServer
from .sim import SimFault, SimSettings


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (the system's choice; free when this returns)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_pki(folder: str | Path) -> Pki:
    """The certificates of server and client in ``folder``, each trusted by the other."""
    pki = Pki(Path(folder))
    pki.ensure(server=True)
    pki.ensure(server=False)
    trust(pki.client_cert, pki.trusted_clients)
    trust(pki.server_cert, pki.trusted_servers)
    return pki


class ServerThread:
    """A :class:`~tcu_lib.live.server.SimServer` in a thread of its own (module notes).

    Parameters
    ----------
    sim : SimSettings
        The first unit.
    accounts : sequence of Account
        Who may connect.
    settings : ServerSettings
        Address, port, certificate folder.
    timeout_s : float
        Wall seconds a call into the server's thread may take.

    Attributes
    ----------
    server : SimServer
        The server (read its ``unit`` from the caller's thread: attribute reads are safe).
    """

    def __init__(self, sim: SimSettings, accounts: list[Account], settings: ServerSettings,
                 timeout_s: float = 60.0) -> None:
        self.server = SimServer(sim, accounts, settings)
        self.timeout_s = timeout_s
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="sim-server", daemon=True)

    @property
    def endpoint(self) -> str:
        return self.server.endpoint

    def call(self, coro: Coroutine[Any, Any, Any]) -> Any:
        """Run ``coro`` in the server's loop and return its result (within ``timeout_s``)."""
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(self.timeout_s)

    def start(self) -> ServerThread:
        self._thread.start()
        self.call(self.server.start())
        return self

    def reset(self, sim: SimSettings | None = None, faults: tuple[SimFault,
                                                                  ...] | list[SimFault] = ()) -> None:
        """A fresh unit behind the running server (:meth:`SimServer.reset`)."""
        self.call(self.server.reset(sim, faults))

    def stop(self) -> None:
        """Stop the server, its loop and its thread."""
        if self._thread.is_alive():
            try:
                self.call(self.server.stop())
            finally:
                self._loop.call_soon_threadsafe(self._loop.stop)
                self._thread.join(self.timeout_s)
        self._loop.close()

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ServerProcess:
    """``python -m tcu_lib.live serve-sim ARGS --port PORT --pki PKI --user USER`` in a subprocess.

    Parameters
    ----------
    args : list of str
        Further arguments of ``serve-sim`` (``--lockstep``, ``--speed 60``, ``--fault ...``).
    port : int
        The port.
    pki : Path
        The certificate folder.
    user, password : str
        The operator's login (the password goes through the environment, not the command line).
    start_timeout_s : float
        Wall seconds to wait for the server to say it serves.
    """

    def __init__(self, args: list[str], port: int, pki: Path, user: str, password: str,
                 start_timeout_s: float = 60.0) -> None:
        self.cmd = [sys.executable, "-m", "tcu_lib.live", "serve-sim", *args, "--port", str(port), "--pki",
                    str(pki), "--user", user]
        self.env = {**os.environ, "TCU_LIVE_PASSWORD": password}
        self.port = port
        self.start_timeout_s = start_timeout_s
        self.proc: subprocess.Popen[bytes] | None = None
        self.output: list[str] = []

    @property
    def endpoint(self) -> str:
        return f"opc.tcp://127.0.0.1:{self.port}"

    def start(self) -> ServerProcess:
        """Start and wait until it serves (``RuntimeError`` with its output if it does not in time)."""
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=self.env)
        deadline = time.monotonic() + self.start_timeout_s
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        os.set_blocking(fd, False)
        buf = ""
        while time.monotonic() < deadline:
            try:
                buf += os.read(fd, 65536).decode("utf-8", "replace")
            except BlockingIOError:
                pass
            if "serving opc.tcp://" in buf:
                self.output.append(buf)
                return self
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        self.output.append(buf)
        self.kill()
        raise RuntimeError(f"serve-sim did not start within {self.start_timeout_s:g} s: "
                           f"{' '.join(self.cmd)}\n"
                           f"{buf}")

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM, wait ``timeout_s``, then SIGKILL; the exit status."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        self._drain()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL now (a crashed unit), and reap it."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10.0)
        self._drain()

    def _drain(self) -> None:
        if self.proc is not None and self.proc.stdout is not None and not self.proc.stdout.closed:
            try:
                self.output.append((self.proc.stdout.read() or b"").decode("utf-8", "replace"))
            except (OSError, ValueError):
                pass
            self.proc.stdout.close()

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
