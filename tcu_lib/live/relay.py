"""A TCP relay between a client and a unit that breaks the link on purpose (network faults for tests).

:class:`Relay` listens on a loopback port and forwards every connection to the unit's port. While it runs
one can :meth:`~Relay.drop` every open connection (a cable pulled in the middle of a cycle: both sides see
the connection reset) or set :attr:`~Relay.delay_s`, which holds every answer of the unit that long (a
slow network or an overloaded unit, beyond a client's timeout).
"""

from __future__ import annotations

import asyncio
import contextlib

from ..checks import positive


class Relay:
    """Forward ``127.0.0.1:port`` to ``127.0.0.1:target`` (module notes).

    Parameters
    ----------
    target : int
        The unit's port.
    port : int
        The relay's own port (0: any free one; :attr:`port` tells which after :meth:`start`).
    """

    def __init__(self, target: int, port: int = 0) -> None:
        self.target = target
        self.port = port
        self.delay_s = 0.0
        #: Connections accepted so far.
        self.accepted = 0
        self._server: asyncio.AbstractServer | None = None
        self._writers: set[asyncio.StreamWriter] = set()

    @property
    def endpoint(self) -> str:
        """The relay's endpoint URL (the unit's, seen through the relay)."""
        return f"opc.tcp://127.0.0.1:{self.port}"

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", self.port)
        self.port = self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        self.drop()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None

    async def __aenter__(self) -> Relay:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def drop(self) -> int:
        """Reset every open connection now; how many there were."""
        n = 0
        for w in list(self._writers):
            transport = w.transport
            if hasattr(transport, "abort"):
                transport.abort()
            n += 1
        self._writers.clear()
        return n // 2

    def slow(self, delay_s: float) -> None:
        """Hold every answer of the unit ``delay_s`` seconds (0: no delay)."""
        self.delay_s = positive(delay_s, "Relay.slow: delay_s", allow_zero=True)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.accepted += 1
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target)
        except OSError:
            writer.close()
            return
        self._writers |= {writer, up_writer}
        await asyncio.gather(self._pipe(reader, up_writer, False), self._pipe(up_reader, writer, True),
                             return_exceptions=True)
        for w in (writer, up_writer):
            self._writers.discard(w)
            with contextlib.suppress(Exception):
                w.close()

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, answers: bool) -> None:
        try:
            while data := await reader.read(65536):
                if answers and self.delay_s > 0:
                    await asyncio.sleep(self.delay_s)
                writer.write(data)
                await writer.drain()
        finally:
            with contextlib.suppress(Exception):
                writer.close()
