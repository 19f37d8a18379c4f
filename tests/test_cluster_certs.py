"""TLS for a Dask cluster of one's own (tcu_lib.study.cluster_certs) and the local cluster on loopback only.

A TLS scheduler on 127.0.0.1 (port 0: the system's choice) takes a worker with the cluster's certificate
(the positive control) and refuses one without a certificate and one whose certificate another authority
signed: neither appears among the scheduler's workers. Each scenario is bounded by a timeout and closes
everything it started. The local cluster of :func:`tcu_lib.study.sweep.connect` listens on 127.0.0.1 only,
its dashboard included (it listened on every interface before).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import ssl
import stat

import dask
import psutil
import pytest
from cryptography import x509

from tcu_lib.study import cluster_certs as cc
from tcu_lib.study.sweep import connect

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1


def run(coro, timeout_s: float):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return cc.make_cluster_certs(tmp_path_factory.mktemp("dask-certs"))


async def join(address: str, security) -> tuple[bool, str]:
    """Try to start a worker for the scheduler at ``address``: (joined, why not)."""
    from distributed import Worker

    worker = Worker(address, security=security, nthreads=1, dashboard=False, host="127.0.0.1",
                    dashboard_address="127.0.0.1:0")
    try:
        await asyncio.wait_for(worker.start(), 8)
        return True, ""
    except Exception as exc:  # the worker could not register: the reason, for the assertion message
        return False, f"{type(exc).__name__}: {exc}"
    finally:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(worker.close(timeout=2), 5)


async def handshake_without_certificate(address: str, ca: str) -> str:
    """Open TLS to the scheduler trusting its authority but presenting no certificate: how it ended."""
    host, port = address.removeprefix("tls://").rsplit(":", 1)
    ctx = ssl.create_default_context(cafile=ca)
    ctx.check_hostname = False
    try:
        reader, writer = await asyncio.wait_for(asyncio.open_connection(host, int(port), ssl=ctx), 5)
        try:
            data = await asyncio.wait_for(reader.read(1), 5)  # TLS 1.3: the refusal comes with the first read
        finally:
            writer.close()
        return f"read {data!r}"
    except (ssl.SSLError, ConnectionError) as exc:
        return f"{type(exc).__name__}: {exc}"


def test_a_worker_without_the_certificate_cannot_join_a_tls_scheduler(certs, tmp_path):
    from distributed import Scheduler
    from distributed.security import Security

    stranger = cc.security(cc.make_cluster_certs(tmp_path / "other-ca").folder)  # valid, another authority

    async def scenario():
        with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
            async with Scheduler(security=cc.security(certs.folder), protocol="tls", host="127.0.0.1", port=0,
                                 dashboard=False, dashboard_address="127.0.0.1:0") as s:
                assert s.address.startswith("tls://127.0.0.1:")
                assert listening(os.getpid()) == {"127.0.0.1"}  # its comm and its HTTP server
                plain = await join(s.address, Security())  # no certificate: not even a TLS worker
                other = await join(s.address, stranger)
                bare = await handshake_without_certificate(s.address, str(certs.ca))
                after_refusals = len(s.workers)
                ok = await join(s.address, cc.security(certs.folder))
                return plain, other, bare, after_refusals, ok

    plain, other, bare, after_refusals, ok = run(scenario(), 60)
    assert not plain[0] and not other[0] and after_refusals == 0, (plain, other)
    assert other[1].startswith("TimeoutError"), other  # the scheduler never completed its handshake
    assert "CERTIFICATE_REQUIRED" in bare or "certificate required" in bare, bare  # the scheduler said why
    assert ok == (True, "")  # the positive control: the cluster's certificate joins


def test_the_files_their_modes_and_the_chain(certs):
    ca = x509.load_pem_x509_certificate(certs.ca.read_bytes())
    node = x509.load_pem_x509_certificate(certs.cert.read_bytes())
    node.verify_directly_issued_by(ca)  # raises unless the authority signed it
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert not node.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for key in (certs.ca_key, certs.key):
        assert stat.S_IMODE(os.stat(key).st_mode) == 0o600
    assert certs.missing() == []


def test_the_command_and_its_errors(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "certs"
    assert cc.main([str(folder), "--days", "30"]) == 0
    assert "copy these three to every machine" in capsys.readouterr().out
    assert cc.main([str(folder)]) == 2  # never replaced by accident: every machine holds them
    assert "already holds ca.pem, ca-key.pem, node.pem, node-key.pem; " in capsys.readouterr().err
    old = folder.joinpath("node.pem").read_bytes()
    assert cc.main([str(folder), "--force"]) == 0 and folder.joinpath("node.pem").read_bytes() != old
    (tmp_path / "a-file").write_text("")
    with pytest.raises(ValueError, match="a-file: is a file; expected a folder"):
        cc.make_cluster_certs(tmp_path / "a-file")
    with pytest.raises(ValueError, match="days must be an integer >= 1, got 0"):
        cc.make_cluster_certs(tmp_path / "x", days=0)
    folder.joinpath("node-key.pem").unlink()
    with pytest.raises(ValueError, match="certs: missing node-key.pem; expected the files of python -m"):
        cc.security(folder)
    monkeypatch.delenv(cc.CERTS_ENV, raising=False)
    assert cc.cluster_security("tcp://10.0.0.1:8786") is None
    with pytest.raises(ValueError, match=r"tls://h:8786: a TLS scheduler needs .* set \$TCU_DASK_CERTS"):
        cc.cluster_security("tls://h:8786")
    monkeypatch.setenv(cc.CERTS_ENV, str(tmp_path / "other"))
    cc.make_cluster_certs(tmp_path / "other")
    assert cc.cluster_security("tls://h:8786").require_encryption


def listening(pid: int) -> set[str]:
    """The addresses the process ``pid`` and its children listen on."""
    out = set()
    procs = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
    for p in procs:
        with contextlib.suppress(psutil.Error):
            out |= {c.laddr.ip for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
    return out


def test_the_local_cluster_and_its_dashboard_listen_on_loopback_only():
    def expire(signum, frame):
        raise TimeoutError("the local cluster took over 90 s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(90)
    try:
        link, addresses = _local_cluster()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert link.startswith("http://127.0.0.1:")
    assert addresses == {"127.0.0.1"}, addresses  # scheduler, dashboard, nanny and worker


def _local_cluster():
    with connect(n_workers=1) as client:
        link = client.dashboard_link
        addresses = listening(os.getpid())
        assert client.submit(sum, [1, 2]).result(timeout=30) == 3
    return link, addresses
