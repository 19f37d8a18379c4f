"""No session on a channel that is not encrypted: closing a door asyncua leaves open.

asyncua's server offers only the endpoints it is told to (here one: Basic256Sha256, SignAndEncrypt), but every
connection starts on a "None" secure channel (no signature, no encryption) so that clients can ask for the
endpoints, and asyncua then also serves sessions on it: measured with asyncua 2.1.0, a client that skips its
own endpoint check opens a None channel, creates and activates a session with a valid user name and password
(sent in plain text) and writes. :func:`secure_channel_only` refuses every request on a channel that is not
SignAndEncrypt except the discovery services (``GetEndpoints``, ``FindServers``), with
``BadSecurityModeRejected``; ``tests/test_live_security.py`` checks it against that very client.

It works by subclassing asyncua's per-connection ``UaProcessor`` (the module global that
``asyncua.server.binary_server_asyncio`` instantiates for each connection) and acts only on the servers
passed to it, so other asyncua servers in the same process keep their behaviour.
"""

from __future__ import annotations

from typing import Any

from asyncua import Server, ua
from asyncua.common.utils import ServiceError
from asyncua.server import binary_server_asyncio
from asyncua.server.uaprocessor import UaProcessor

#: Requests a channel without encryption may carry (discovery).
DISCOVERY = frozenset(ua.NodeId(ua.Int32(i)) for i in (
    ua.ObjectIds.GetEndpointsRequest_Encoding_DefaultBinary,
    ua.ObjectIds.FindServersRequest_Encoding_DefaultBinary,
    ua.ObjectIds.FindServersOnNetworkRequest_Encoding_DefaultBinary))
_FLAG = "_tcu_live_secure_channel_only"


class GuardedProcessor(UaProcessor):
    """asyncua's ``UaProcessor`` that refuses every non-discovery request on a channel that is not
    SignAndEncrypt, for servers marked by :func:`secure_channel_only`."""

    async def _process_message(self, typeid: Any, requesthdr: Any, seqhdr: Any, body: Any) -> Any:
        policy = self._connection.security_policy
        if (getattr(self.iserver, _FLAG, False) and typeid not in DISCOVERY
                and policy.Mode != ua.MessageSecurityMode.SignAndEncrypt):
            raise ServiceError(ua.StatusCodes.BadSecurityModeRejected)
        return await super()._process_message(typeid, requesthdr, seqhdr, body)


def secure_channel_only(server: Server) -> None:
    """Refuse sessions and every request but discovery on unencrypted channels of ``server`` (module notes).
    Takes effect for every connection made after the call."""
    setattr(server.iserver, _FLAG, True)
    binary_server_asyncio.UaProcessor = GuardedProcessor  # type: ignore[misc]
