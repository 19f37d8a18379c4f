"""Security of the live link: certificates, explicit trust, users and what each role may do.

asyncua's defaults are open (every security policy including none, any user, any certificate). The served
unit (:mod:`tcu_lib.live.server`) closes them:

* **One endpoint**: Basic256Sha256 with SignAndEncrypt. A client on another policy or without security
  gets no session (:func:`secure_channel_only` also refuses every request but discovery on a channel
  that is not encrypted: asyncua would otherwise serve a session on its always-present "None" channel).
* **Users with passwords**: user-name tokens only (anonymous is refused). A user is an ``operator`` (reads
  and writes) or a ``viewer`` (reads only, :class:`RoleRules`). Passwords are kept as PBKDF2-SHA256 hashes
  (:func:`hash_password`) in a users file (:func:`load_users`, TOML) or given once on the command line.
* **Certificates**, self-signed and generated on first start into a folder (:class:`Pki`): the server's in
  ``PKI/server``, the runtime's in ``PKI/client``. Trust is explicit both ways: the server accepts only the
  client certificates in ``PKI/trusted-clients`` (:class:`TrustFolder`), the runtime only the server
  certificate in ``PKI/trusted-servers``. ``python -m tcu_lib.live certs`` makes both and trusts each in
  the other's folder (on one machine); across machines, copy each ``cert.der`` into the other side's folder.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import hmac
import ipaddress
import os
import secrets
import shutil
import socket
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

from asyncua import ua
from asyncua.common.utils import ServiceError
from asyncua.crypto import cert_gen
from asyncua.crypto.permission_rules import USER_TYPES, SimpleRoleRuleset, User, UserRole
from asyncua.server.user_managers import UserManager
from cryptography import x509
from cryptography.hazmat.primitives import hashes
from cryptography.x509.oid import ExtendedKeyUsageOID

#: Application URIs of the served unit and of the runtime (in their certificates).
SERVER_URI = "urn:tcu-study:live:server"
CLIENT_URI = "urn:tcu-study:live:client"
#: The roles of a user.
USER_ROLES = ("operator", "viewer")
#: PBKDF2 iterations of a new password hash.
ITERATIONS = 200_000
#: Days a generated certificate is valid.
CERT_DAYS = 365

_WRITE_TYPES = {ua.NodeId(ua.Int32(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary)),
                ua.NodeId(ua.Int32(ua.ObjectIds.CallRequest_Encoding_DefaultBinary))}


# ------------------------------------------------------------------------------------------ certificates
def fingerprint(der: bytes) -> str:
    """SHA-256 fingerprint of a DER certificate, as hex pairs joined by ``:`` (what ``openssl`` prints)."""
    return ":".join(f"{b:02X}" for b in hashlib.sha256(der).digest())


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, readable by the owner only (a private key)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def make_certificate(cert: Path, key: Path, app_uri: str, server: bool) -> None:
    """A new RSA-2048 key and a self-signed certificate for ``app_uri`` (valid :data:`CERT_DAYS` days, for
    127.0.0.1, localhost and this host's name), written to ``cert`` (DER) and ``key`` (PEM, mode 0600)."""
    pk = cert_gen.generate_private_key()
    host = socket.gethostname()
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(app_uri), x509.DNSName(host),
                                     x509.DNSName("localhost"),
                                     x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    use = [ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]
    c = cert_gen.generate_self_signed_app_certificate(pk, app_uri, {}, names, extended=use, days=CERT_DAYS)
    _write_private(key, cert_gen.dump_private_key_as_pem(pk))
    _write_private(cert, c.public_bytes(encoding=cert_gen.Encoding.DER))
    os.chmod(cert, 0o644)


@dataclass(frozen=True)
class Pki:
    """The folder of certificates and trust (module notes).

    Attributes
    ----------
    folder : Path
        ``server/``, ``client/``, ``trusted-clients/`` and ``trusted-servers/`` live in it.
    """

    folder: Path

    @property
    def server_cert(self) -> Path:
        return self.folder / "server" / "cert.der"

    @property
    def server_key(self) -> Path:
        return self.folder / "server" / "key.pem"

    @property
    def client_cert(self) -> Path:
        return self.folder / "client" / "cert.der"

    @property
    def client_key(self) -> Path:
        return self.folder / "client" / "key.pem"

    @property
    def trusted_clients(self) -> Path:
        return self.folder / "trusted-clients"

    @property
    def trusted_servers(self) -> Path:
        return self.folder / "trusted-servers"

    def ensure(self, server: bool) -> tuple[Path, Path]:
        """The server's (``server``) or the client's certificate and key, generated if missing: (cert, key).
        The trust folders are created empty."""
        cert, key = (self.server_cert, self.server_key) if server else (self.client_cert, self.client_key)
        if not (cert.is_file() and key.is_file()):
            make_certificate(cert, key, SERVER_URI if server else CLIENT_URI, server)
        self.trusted_clients.mkdir(parents=True, exist_ok=True)
        self.trusted_servers.mkdir(parents=True, exist_ok=True)
        return cert, key

    def trusted_server_cert(self) -> Path:
        """The one server certificate the client trusts (``trusted-servers/*.der``); ``ValueError`` if
        there is none or more than one (then name it explicitly)."""
        found = sorted(self.trusted_servers.glob("*.der")) if self.trusted_servers.is_dir() else []
        if len(found) != 1:
            raise ValueError(f"{self.trusted_servers}: expected exactly one trusted server certificate "
                             f"(*.der), "
                             f"found {len(found)}; copy the unit's certificate there (python -m tcu_lib.live "
                             f"certs does it for the served simulator) or give --server-cert")
        return found[0]


def trust(cert: Path, folder: Path) -> Path:
    """Copy the certificate ``cert`` into the trust ``folder`` (named by its fingerprint); the copy's path."""
    der = Path(cert).read_bytes()
    folder.mkdir(parents=True, exist_ok=True)
    dest = folder / (fingerprint(der).replace(":", "")[:16].lower() + ".der")
    shutil.copyfile(cert, dest)
    return dest


class TrustFolder:
    """The server's certificate check: a client certificate must be valid now and lie in ``folder``
    (compared byte for byte, so a self-signed certificate is trusted only by being put there; read on every
    check, so a certificate added while the server runs counts at once).

    Parameters
    ----------
    folder : Path
        The trusted client certificates (``*.der`` or ``*.pem``).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    def trusted(self) -> set[bytes]:
        """The DER bytes of every certificate in the folder."""
        out: set[bytes] = set()
        for p in sorted(self.folder.glob("*")) if self.folder.is_dir() else []:
            if p.suffix.lower() == ".der":
                out.add(p.read_bytes())
            elif p.suffix.lower() == ".pem":
                out.add(x509.load_pem_x509_certificate(p.read_bytes()).public_bytes(cert_gen.Encoding.DER))
        return out

    async def __call__(self, cert: x509.Certificate, app_description: ua.ApplicationDescription) -> None:
        now = dt.datetime.now(dt.UTC)
        if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
            raise ServiceError(ua.StatusCodes.BadCertificateTimeInvalid)
        if cert.public_bytes(cert_gen.Encoding.DER) not in self.trusted():
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)


def cert_fingerprint(cert: x509.Certificate) -> str:
    """:func:`fingerprint` of a loaded certificate."""
    return ":".join(f"{b:02X}" for b in cert.fingerprint(hashes.SHA256()))


# ----------------------------------------------------------------------------------------------- users
def hash_password(password: str, iterations: int = ITERATIONS, salt: bytes | None = None) -> str:
    """``pbkdf2_sha256$ITERATIONS$SALT$HASH`` (hex) of ``password``, for a users file.

    >>> h = hash_password("secret", iterations=1000, salt=bytes(16))
    >>> h.split("$")[:3], check_password("secret", h), check_password("Secret", h)
    (['pbkdf2_sha256', '1000', '00000000000000000000000000000000'], True, False)
    """
    if not password:
        raise ValueError("hash_password: the password must not be empty")
    salt = secrets.token_bytes(16) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha256", password.encode("utf-8"), salt, iterations)
    return f"pbkdf2_sha256${iterations}${salt.hex()}${digest.hex()}"


def check_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches the hash ``stored`` (:func:`hash_password`), in constant time."""
    scheme, iterations, salt, digest = stored.split("$")
    got = hashlib.pbkdf2_hmac("sha256", password.encode("utf-8"), bytes.fromhex(salt), int(iterations))
    return scheme == "pbkdf2_sha256" and hmac.compare_digest(got.hex(), digest)


@dataclass(frozen=True)
class Account:
    """A user: ``name``, ``role`` (:data:`USER_ROLES`) and the password's hash (:func:`hash_password`)."""

    name: str
    role: str
    password_hash: str

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("Account: the user name must not be empty")
        if self.role not in USER_ROLES:
            raise ValueError(f"Account {self.name!r}: role must be one of {USER_ROLES}, got {self.role!r}")
        parts = self.password_hash.split("$")
        if len(parts) != 4 or parts[0] != "pbkdf2_sha256" or not parts[1].isdigit():
            raise ValueError(f"Account {self.name!r}: password must be a hash "
                             f"'pbkdf2_sha256$ITERATIONS$SALT$HASH' (python -m tcu_lib.live hash-password "
                             f"makes one), got {self.password_hash[:20]!r}...")


def load_users(path: str | Path) -> tuple[Account, ...]:
    """The accounts of a users file (TOML)::

        [users.operator]
        role = "operator"
        password = "pbkdf2_sha256$200000$...$..."

    ``ValueError`` naming the file and the user on any problem.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: users file does not exist; expected a TOML file with [users.NAME] tables")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{p}: not valid TOML ({exc})") from None
    users = doc.get("users")
    if not isinstance(users, dict) or not users:
        raise ValueError(f"{p}: no [users.NAME] table; expected at least one user with role and password")
    out = []
    for name, entry in users.items():
        if not isinstance(entry, dict) or set(entry) != {"role", "password"}:
            raise ValueError(f"{p}: user {name!r}: expected exactly the keys role and password, got "
                             f"{sorted(entry) if isinstance(entry, dict) else entry!r}")
        try:
            out.append(Account(name, entry["role"], entry["password"]))
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from None
    return tuple(out)


class Users(UserManager):
    """asyncua's user manager for the accounts: a user-name token with the right password gets a session as
    that user (role ``User``, never ``Admin``); anything else is refused. A verified password is remembered
    as its SHA-256 for the life of the server, so a reconnect does not pay for PBKDF2 again.

    Parameters
    ----------
    accounts : sequence of Account
        The users.
    """

    def __init__(self, accounts: tuple[Account, ...] | list[Account]) -> None:
        if not accounts:
            raise ValueError("Users: at least one account is needed (writes need an authenticated session)")
        self.accounts = {a.name: a for a in accounts}
        self._verified: dict[str, bytes] = {}

    def role(self, name: str | None) -> str | None:
        """The role of user ``name`` (None for an unknown name)."""
        a = self.accounts.get(name or "")
        return a.role if a else None

    def get_user(self, iserver, username=None, password=None, certificate=None) -> User | None:
        account = self.accounts.get(username or "")
        if account is None or not password:
            return None
        quick = hashlib.sha256(password.encode("utf-8")).digest()
        known = self._verified.get(account.name)
        if known is not None:
            ok = hmac.compare_digest(known, quick)
        else:
            ok = check_password(password, account.password_hash)
            if ok:
                self._verified[account.name] = quick
        return User(role=UserRole.User, name=account.name) if ok else None


class RoleRules(SimpleRoleRuleset):
    """Which requests a user may send: an ``operator`` every ordinary one (read, write, browse,
    subscribe), a ``viewer`` all of them but writes and method calls; nobody may change the address space.

    Parameters
    ----------
    users : Users
        The accounts (their roles).
    """

    def __init__(self, users: Users) -> None:
        super().__init__()
        self.users = users
        self._allowed = {ua.NodeId(ua.Int32(t)) for t in USER_TYPES}

    def check_validity(self, user, action_type_id, body) -> bool:
        role = self.users.role(getattr(user, "name", None))
        if role is None or action_type_id not in self._allowed:
            return False
        return role == "operator" or action_type_id not in _WRITE_TYPES
