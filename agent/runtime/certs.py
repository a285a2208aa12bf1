"""A fleet's certificates: one CA, and a certificate and key for each process that joins.

``unjam certs init DIR --fleet NAME --robots N`` writes (keys 0600, nothing overwritten
without ``force``)::

    DIR/ca.pem  DIR/ca.key                 the fleet's CA (keep ca.key off the robots)
    DIR/router.pem  DIR/router.key         common name router.<fleet>
    DIR/backend.pem DIR/backend.key        the sim backend or the motion-capture bridge
    DIR/recorder.pem DIR/recorder.key      the recorder
    DIR/operator.pem DIR/operator.key      an operator (starts and stops runs)
    DIR/robot-<id>.pem DIR/robot-<id>.key  robot <id>, common name robot-<id>.<fleet>

Keys are ECDSA P-256 (PKCS#8 PEM), which Zenoh's TLS (rustls) takes; every leaf
certificate is for both TLS client and server use. The router's also names the hosts it
is reached at (``localhost``, ``127.0.0.1``, ``::1`` and any ``hosts`` given): a client
checks it against the address it connects to. :func:`load_identity` checks a process's
certificate before Zenoh sees it: present, issued by the fleet's CA, in its validity
period, for this process and fleet, and matching its key.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from agent.errors import ConfigError
from agent.wire import keys

ROLES = ("router", "backend", "recorder", "operator", "viewer")
"""The processes other than robots that hold a certificate, by file name (``viewer``:
``unjam view``, the live view)."""
DEFAULT_DAYS = 365
"""Validity of the certificates ``certs init`` and ``certs add`` make [days]."""
ROUTER_HOSTS = ("localhost", "127.0.0.1", "::1")
"""Hosts every router certificate names, so that processes on its host can reach it."""
FLAG = "--secure"

_ROBOT_RE = re.compile(r"robot-(0|[1-9][0-9]*)")


def robot_who(robot_id: int) -> str:
    """The file name (and common-name prefix) of robot ``robot_id``: ``robot-<id>``."""
    if isinstance(robot_id, bool) or not 0 <= robot_id <= keys.MAX_ROBOT_ID:
        raise ConfigError(field="--robot", problem=f"{robot_id!r} is not a robot id "
                          f"(0 to {keys.MAX_ROBOT_ID})")  # fmt: skip
    return f"robot-{robot_id}"


def check_who(who: str) -> str:
    """``who`` if it names a role or a robot (``robot-<id>``)."""
    if who in ROLES or _ROBOT_RE.fullmatch(who):
        return who
    raise ConfigError(field="--role", problem=f"{who!r} is not one of {', '.join(ROLES)} "
                      "or robot-<id>")  # fmt: skip


def common_name(who: str, fleet: str) -> str:
    """The certificate common name of ``who`` in ``fleet``: ``<who>.<fleet>``."""
    return f"{check_who(who)}.{keys.check_fleet(fleet)}"


def robot_of(who: str) -> int | None:
    """The robot id of ``robot-<id>``; ``None`` for a role."""
    match = _ROBOT_RE.fullmatch(who)
    return int(match.group(1)) if match else None


@dataclass(frozen=True, kw_only=True, slots=True)
class Identity:
    """A process's checked certificate: ``who`` it is in ``fleet`` (common name
    ``<who>.<fleet>``), its files, and when the certificate expires."""

    directory: Path
    who: str
    fleet: str
    not_after: dt.datetime

    @property
    def ca(self) -> Path:
        return self.directory / "ca.pem"

    @property
    def certificate(self) -> Path:
        return self.directory / f"{self.who}.pem"

    @property
    def key(self) -> Path:
        return self.directory / f"{self.who}.key"

    @property
    def common_name(self) -> str:
        return common_name(self.who, self.fleet)


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(path: Path, data: bytes, mode: int, force: bool) -> None:
    """Write ``data`` to ``path`` with permissions ``mode`` (set before any byte is
    written); a file already there is an error unless ``force``."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, mode)
    except FileExistsError:
        raise ConfigError(field="DIR", problem="exists (give --force to replace it)",
                          path=str(path)) from None  # fmt: skip
    except OSError as exc:
        raise ConfigError(field="DIR", problem=f"cannot write: {exc.strerror or exc}",
                          path=str(path)) from None  # fmt: skip
    with os.fdopen(fd, "wb") as f:
        os.fchmod(f.fileno(), mode)  # an existing file keeps its mode through O_TRUNC
        f.write(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())  # fmt: skip


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _validity(builder: x509.CertificateBuilder, days: int) -> x509.CertificateBuilder:
    if days < 1:
        raise ConfigError(field="--days", problem=f"{days} must be >= 1")
    start = _now() - dt.timedelta(minutes=5)  # hosts whose clocks lag a little
    return builder.not_valid_before(start).not_valid_after(start + dt.timedelta(days=days))


def _make_ca(fleet: str, days: int) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name(f"unjam fleet {fleet} CA")
    usage = x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                          content_commitment=False, key_encipherment=False,
                          data_encipherment=False, key_agreement=False, encipher_only=False,
                          decipher_only=False)  # fmt: skip
    builder = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
               .public_key(key.public_key()).serial_number(x509.random_serial_number())
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(usage, critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                              critical=False))  # fmt: skip
    return key, _validity(builder, days).sign(key, hashes.SHA256())


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _make_leaf(cn: str, hosts: Sequence[str], ca_key: ec.EllipticCurvePrivateKey,
               ca: x509.Certificate, days: int) -> tuple[ec.EllipticCurvePrivateKey,
                                                         x509.Certificate]:  # fmt: skip
    key = ec.generate_private_key(ec.SECP256R1())
    names = [_san(h) for h in dict.fromkeys([cn, *hosts])]
    usage = x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH,
                                   ExtendedKeyUsageOID.SERVER_AUTH])  # fmt: skip
    builder = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca.subject)
               .public_key(key.public_key()).serial_number(x509.random_serial_number())
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(usage, critical=False)
               .add_extension(x509.SubjectAlternativeName(names), critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                   ca_key.public_key()), critical=False))  # fmt: skip
    return key, _validity(builder, days).sign(ca_key, hashes.SHA256())


def _read_ca(directory: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    ca = _read_cert(directory / "ca.pem", "DIR")
    path = directory / "ca.key"
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except OSError as exc:
        raise ConfigError(field="DIR", problem=f"the fleet CA's key cannot be read: "
                          f"{exc.strerror or exc}", path=str(path)) from None  # fmt: skip
    except ValueError as exc:
        raise ConfigError(field="DIR", problem=f"not a PEM private key: {exc}",
                          path=str(path)) from None  # fmt: skip
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise ConfigError(field="DIR", problem="not an ECDSA key", path=str(path))
    if key.public_key() != ca.public_key():
        raise ConfigError(field="DIR", problem="does not belong to ca.pem", path=str(path))
    return key, ca


def fleet_of_ca(directory: Path) -> str:
    """The fleet name a CA made by :func:`init_fleet` is for."""
    cn = _cn(_read_cert(directory / "ca.pem", "DIR"))
    match = re.fullmatch(r"unjam fleet (\S+) CA", cn)
    if match is None:
        raise ConfigError(field="DIR", problem=f"CA {cn!r} was not made by unjam certs init",
                          path=str(directory / "ca.pem"))  # fmt: skip
    return match.group(1)


def _issue(directory: Path, who: str, fleet: str, ca_key: ec.EllipticCurvePrivateKey,
           ca: x509.Certificate, *, hosts: Sequence[str], days: int,
           force: bool) -> list[Path]:  # fmt: skip
    cn = common_name(who, fleet)
    leaf_hosts = [*ROUTER_HOSTS, *hosts] if who == "router" else list(hosts)
    key, cert = _make_leaf(cn, leaf_hosts, ca_key, ca, days)
    cert_path, key_path = directory / f"{who}.pem", directory / f"{who}.key"
    _write(key_path, _key_pem(key), 0o600, force)
    _write(cert_path, _cert_pem(cert), 0o644, force)
    return [cert_path, key_path]


def init_fleet(directory: Path, fleet: str, robots: int | Iterable[int], *,
               hosts: Sequence[str] = (), days: int = DEFAULT_DAYS,
               force: bool = False) -> list[Path]:  # fmt: skip
    """Make the fleet CA and the certificates of every role and of robots ``0..robots-1``
    (or of the ids ``robots``) in ``directory``; the files written. ``hosts``: more names
    or addresses the router is reached at."""
    keys.check_fleet(fleet)
    if isinstance(robots, int):
        if robots < 0:
            raise ConfigError(field="--robots", problem=f"{robots} must be >= 0")
        robots = range(robots)
    everyone = [*ROLES, *map(robot_who, sorted(set(robots)))]
    if not force:  # refuse before writing anything
        names = ["ca.pem", "ca.key", *[f"{w}.{e}" for w in everyone for e in ("pem", "key")]]
        for name in names:
            if (directory / name).exists():
                raise ConfigError(field="DIR", problem="exists (give --force to replace it)",
                                  path=str(directory / name))  # fmt: skip
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(field="DIR", problem=f"cannot make it: {exc.strerror or exc}",
                          path=str(directory)) from None  # fmt: skip
    ca_key, ca = _make_ca(fleet, days)
    written = [directory / "ca.pem", directory / "ca.key"]
    _write(written[1], _key_pem(ca_key), 0o600, force)
    _write(written[0], _cert_pem(ca), 0o644, force)
    for who in everyone:
        written += _issue(directory, who, fleet, ca_key, ca,
                          hosts=hosts if who == "router" else (), days=days, force=force)
    return written


def add_identity(directory: Path, who: str, *, hosts: Sequence[str] = (),
                 days: int = DEFAULT_DAYS, force: bool = False) -> list[Path]:  # fmt: skip
    """Issue ``who``'s certificate with the CA in ``directory``; the files written."""
    check_who(who)
    ca_key, ca = _read_ca(directory)
    return _issue(directory, who, fleet_of_ca(directory), ca_key, ca, hosts=hosts, days=days,
                  force=force)  # fmt: skip


def fleet_robots(directory: Path) -> list[int]:
    """The robots that have a certificate in ``directory``, sorted."""
    found = (robot_of(p.stem) for p in directory.glob("robot-*.pem"))
    return sorted(rid for rid in found if rid is not None)


def _read_cert(path: Path, field: str) -> x509.Certificate:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(field=field, problem="no such certificate", path=str(path)) from None
    except OSError as exc:
        raise ConfigError(field=field, problem=f"cannot read: {exc.strerror or exc}",
                          path=str(path)) from None  # fmt: skip
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError:
        raise ConfigError(field=field, problem="not a PEM certificate", path=str(path)) from None


def _cn(cert: x509.Certificate) -> str:
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def load_identity(directory: str | Path, who: str, fleet: str | None = None, *,
                  now: dt.datetime | None = None) -> Identity:  # fmt: skip
    """``who``'s certificate in ``directory``, checked; :class:`ConfigError` in one line
    naming the file if it is missing, unreadable, not issued by ``ca.pem``, expired or
    not yet valid, for another process or fleet, or not matching its key. ``fleet``
    ``None`` takes the certificate's."""
    base = Path(directory)
    check_who(who)
    if not base.is_dir():
        raise ConfigError(field=FLAG, problem="no such directory", path=str(base))
    ca = _read_cert(base / "ca.pem", FLAG)
    cert_path = base / f"{who}.pem"
    cert = _read_cert(cert_path, FLAG)
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise ConfigError(field=FLAG, problem=f"not issued by the fleet's CA {base / 'ca.pem'}"
                          " (a certificate of another fleet?)", path=str(cert_path)) from None
    at = now or _now()
    if at > cert.not_valid_after_utc:
        raise ConfigError(field=FLAG, problem=f"expired on "
                          f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC",
                          path=str(cert_path))  # fmt: skip
    if at < cert.not_valid_before_utc:
        raise ConfigError(field=FLAG, problem=f"not valid before "
                          f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (is this host's "
                          "clock right?)", path=str(cert_path))  # fmt: skip
    cn = _cn(cert)
    prefix, dot, cert_fleet = cn.partition(".")
    if prefix != who or not dot:
        raise ConfigError(field=FLAG, problem=f"its common name {cn!r} is not {who}.<fleet>",
                          path=str(cert_path))  # fmt: skip
    if fleet is not None and cert_fleet != fleet:
        raise ConfigError(field=FLAG, problem=f"it is for fleet {cert_fleet!r}, not {fleet!r} "
                          "(--fleet)", path=str(cert_path))  # fmt: skip
    key_path = base / f"{who}.key"
    try:
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except FileNotFoundError:
        raise ConfigError(field=FLAG, problem="no such key", path=str(key_path)) from None
    except OSError as exc:
        raise ConfigError(field=FLAG, problem=f"cannot read: {exc.strerror or exc}",
                          path=str(key_path)) from None  # fmt: skip
    except (ValueError, TypeError):
        raise ConfigError(field=FLAG, problem="not an unencrypted PEM private key",
                          path=str(key_path)) from None  # fmt: skip
    if key.public_key() != cert.public_key():
        raise ConfigError(field=FLAG, problem=f"does not belong to {cert_path.name}",
                          path=str(key_path))  # fmt: skip
    return Identity(directory=base, who=who, fleet=cert_fleet,
                    not_after=cert.not_valid_after_utc)  # fmt: skip


__all__ = [
    "DEFAULT_DAYS",
    "ROLES",
    "ROUTER_HOSTS",
    "Identity",
    "add_identity",
    "check_who",
    "common_name",
    "fleet_of_ca",
    "fleet_robots",
    "init_fleet",
    "load_identity",
    "robot_of",
    "robot_who",
]
