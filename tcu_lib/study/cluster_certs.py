"""Certificates for a Dask cluster across machines with TLS: ``python -m tcu_lib.study.cluster_certs DIR``.

``make scheduler`` and ``make worker`` (:mod:`tcu_lib.study.sweep`) start a Dask cluster of one's own. Over a
network that should not be plain TCP: anyone who reaches the scheduler's port could join as a worker (and
be sent the study's tasks) or connect as a client (and run code on every worker). With Dask's TLS
(:class:`distributed.security.Security`) every connection is encrypted and both ends must present a
certificate signed by the cluster's own certificate authority. One command makes the files::

    python -m tcu_lib.study.cluster_certs build/dask-certs

=================  ======================================================================================
file               what it is, where it goes
=================  ======================================================================================
``ca.pem``         the cluster's certificate authority (self-signed): copy it to every machine
``ca-key.pem``     its private key (mode 0600): keep it on this machine only; it signs new certificates
``node.pem``       the certificate every scheduler, worker and client presents, signed by the authority
``node-key.pem``   its private key (mode 0600): copy it, with ``node.pem``, to every machine of the cluster
=================  ======================================================================================

Then the scheduler, the workers and the sweep's client use the same folder (``$TCU_DASK_CERTS``, which
:func:`cluster_security` reads when the scheduler's address is ``tls://...``)::

    dask scheduler --protocol tls --tls-ca-file DIR/ca.pem --tls-cert DIR/node.pem --tls-key DIR/node-key.pem
    dask worker tls://HOST:8786 --tls-ca-file DIR/ca.pem --tls-cert DIR/node.pem --tls-key DIR/node-key.pem
    TCU_DASK_CERTS=DIR make sweep SCHEDULER=tls://HOST:8786

A worker without a certificate of this authority cannot join (``tests/test_cluster_certs.py``). Dask does
not check host names (a cluster is usually addressed by IP), so the certificate names no host. Keys are
ECDSA P-256, certificates valid for :data:`DAYS` days.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

#: Environment variable naming the certificate folder of a TLS cluster.
CERTS_ENV = "TCU_DASK_CERTS"
#: Days a certificate is valid.
DAYS = 365
#: File names in the folder.
CA_CERT, CA_KEY, NODE_CERT, NODE_KEY = "ca.pem", "ca-key.pem", "node.pem", "node-key.pem"


@dataclass(frozen=True)
class ClusterCerts:
    """The certificate files of a cluster in ``folder`` (module notes)."""

    folder: Path

    @property
    def ca(self) -> Path:
        return self.folder / CA_CERT

    @property
    def ca_key(self) -> Path:
        return self.folder / CA_KEY

    @property
    def cert(self) -> Path:
        return self.folder / NODE_CERT

    @property
    def key(self) -> Path:
        return self.folder / NODE_KEY

    def missing(self) -> list[str]:
        """The files a scheduler, worker or client needs that are not in the folder."""
        return [p.name for p in (self.ca, self.cert, self.key) if not p.is_file()]


def _write(path: Path, data: bytes, private: bool) -> None:
    """Write ``data`` atomically; a private key readable by its owner only."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o600 if private else 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_cluster_certs(folder: str | Path, *, days: int = DAYS, overwrite: bool = False,
                       name: str = "tcu-study dask cluster") -> ClusterCerts:
    """A certificate authority and the node certificate it signs, in ``folder`` (module notes).

    Parameters
    ----------
    folder : str or Path
        Where the four files go (created if missing).
    days : int
        Validity of both certificates [days], >= 1.
    overwrite : bool
        Replace existing files (every machine then needs the new ones); otherwise an existing file is an
        error.
    name : str
        Common name of the authority (the node certificate's is ``name + " node"``).

    Returns
    -------
    ClusterCerts
        The files.

    Raises
    ------
    ValueError
        ``folder`` is a file, a file exists already (without ``overwrite``), or ``days`` < 1.
    """
    if isinstance(days, bool) or not isinstance(days, int) or days < 1:
        raise ValueError(f"make_cluster_certs: days must be an integer >= 1, got {days!r}")
    out = ClusterCerts(Path(folder))
    if out.folder.exists() and not out.folder.is_dir():
        raise ValueError(f"{out.folder}: is a file; expected a folder for the cluster's certificates")
    existing = [p.name for p in (out.ca, out.ca_key, out.cert, out.key) if p.exists()]
    if existing and not overwrite:
        raise ValueError(f"{out.folder}: already holds {', '.join(existing)}; every machine of the cluster "
                         f"uses these; give --force to replace them")
    out.folder.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       key_cert_sign=True, crl_sign=True, encipher_only=False,
                                       decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    node_key = ec.generate_private_key(ec.SECP256R1())
    node = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{name} node")]))
            .issuer_name(ca_name).public_key(node_key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write(out.ca_key, _pem_key(ca_key), private=True)
    _write(out.key, _pem_key(node_key), private=True)
    _write(out.ca, ca.public_bytes(serialization.Encoding.PEM), private=False)
    _write(out.cert, node.public_bytes(serialization.Encoding.PEM), private=False)
    return out


def security(folder: str | Path) -> Any:
    """The :class:`distributed.security.Security` of the certificates in ``folder``: TLS required, the same
    node certificate for the scheduler, the workers and the client, each checked against ``ca.pem``.

    Raises
    ------
    ValueError
        A file is missing (the message names the folder and the files).
    """
    from distributed.security import Security

    certs = ClusterCerts(Path(folder))
    missing = certs.missing()
    if missing:
        raise ValueError(f"{certs.folder}: missing {', '.join(missing)}; expected the files of "
                         f"python -m tcu_lib.study.cluster_certs {certs.folder}")
    files = {"ca_file": str(certs.ca), "cert": str(certs.cert), "key": str(certs.key)}
    return Security(require_encryption=True, tls_ca_file=files["ca_file"],
                    **{f"tls_{role}_{part}": files[part] for role in ("scheduler", "worker", "client")
                       for part in ("cert", "key")})


def cluster_security(address: str) -> Any:
    """What :func:`tcu_lib.study.sweep.connect` passes to ``distributed.Client`` for a scheduler at
    ``address``: for ``tls://...`` the :func:`security` of the folder in ``$TCU_DASK_CERTS``, else None
    (plain TCP).

    Raises
    ------
    ValueError
        A ``tls://`` address without ``$TCU_DASK_CERTS``, or a folder without the files.
    """
    if not address.startswith("tls://"):
        return None
    folder = os.environ.get(CERTS_ENV)
    if not folder:
        raise ValueError(f"scheduler {address}: a TLS scheduler needs the cluster's certificates; set "
                         f"${CERTS_ENV} to their folder (python -m tcu_lib.study.cluster_certs DIR makes "
                         f"them)")
    return security(folder)


def main(argv: list[str] | None = None) -> int:
    """``python -m tcu_lib.study.cluster_certs DIR [--days N] [--force]``; the exit status."""
    ap = argparse.ArgumentParser(prog="python -m tcu_lib.study.cluster_certs",
                                 description="make the TLS certificates of a Dask cluster (module notes)")
    ap.add_argument("folder", help="where the certificates go, e.g. build/dask-certs")
    ap.add_argument("--days", type=int, default=DAYS, help="validity [days]")
    ap.add_argument("--force", action="store_true", help="replace existing certificates")
    args = ap.parse_args(argv)
    try:
        certs = make_cluster_certs(args.folder, days=args.days, overwrite=args.force)
    except ValueError as exc:
        print(f"{ap.prog}: {exc}", file=sys.stderr)
        return 2
    print(f"made {certs.ca}, {certs.cert} and {certs.key} (copy these three to every machine of the "
          f"cluster) and {certs.ca_key} (keep it here)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
