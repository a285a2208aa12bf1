"""Credentials of a run: Zenoh's user-password authentication on ``unjam run``'s embedded
router, so that only the run's own processes join it, each under its own name.

``unjam run`` (without ``--connect`` or ``--secure``) makes a fresh random password for
every process it starts (:class:`RunCredentials`): one file per process, one line
``<user>:<password>``, and the router's dictionary of them all, each file 0600 in a
directory 0700 of its own under the system's temporary directory, removed when the run
ends. A user is the process's certificate common name in secure mode
(``robot-3.<fleet>``, ``backend.<fleet>``, :func:`~agent.runtime.certs.common_name`),
and the router applies the same grants by user name as by certificate
(:func:`agent.runtime.security.access_control`), default deny. A session without a
user of the dictionary, or with a wrong password, is refused when it connects, so a
stranger's junk never reaches a subscriber; a run's process may publish on its own keys
only.

A process started by hand against such a router is given its file with
``--credentials FILE`` (:func:`credentials_cfg`); without one it fails in one line
(:func:`refusal_hint`). Zenoh hashes the password with the router's nonce on the wire.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from agent.errors import ConfigError
from agent.wire import keys

from .certs import common_name

USRPWD = "transport/auth/usrpwd"
"""Zenoh's user-password authentication settings."""
FLAG = "--credentials"
DICTIONARY = "dictionary.txt"
"""The router's dictionary in a :class:`RunCredentials` directory."""
_MAX_FILE_BYTES = 4096


@dataclass(frozen=True, slots=True)
class Credentials:
    """One process's ``user`` and ``password`` (never shown in its ``repr``)."""

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        for name, value in (("user", self.user), ("password", self.password)):
            if not value or any(c.isspace() for c in value):
                raise ConfigError(field=FLAG, problem=f"the {name} is empty or has spaces")
        if ":" in self.user:
            raise ConfigError(field=FLAG, problem="the user has a ':'")

    def line(self) -> str:
        """``<user>:<password>``, the line of its file and of a router's dictionary."""
        return f"{self.user}:{self.password}"


def read_credentials(path: str | Path) -> Credentials:
    """The credentials in ``path`` (one line ``<user>:<password>``); :class:`ConfigError`
    naming the file if it is missing, unreadable or not that."""
    try:
        with open(path, "rb") as f:
            data = f.read(_MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(field=FLAG, problem=f"cannot read it: {exc.strerror or exc}",
                          path=str(path)) from None  # fmt: skip
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = ""
    lines = [line for line in text.splitlines() if line.strip()]
    user, sep, password = lines[0].strip().partition(":") if len(lines) == 1 else ("", "", "")
    if len(data) > _MAX_FILE_BYTES or not (sep and user and password):
        raise ConfigError(field=FLAG, problem="is not one line <user>:<password>",
                          path=str(path))  # fmt: skip
    try:
        return Credentials(user, password)
    except ConfigError as exc:
        raise exc.in_file(str(path)) from None


def credentials_cfg(credentials: Credentials) -> tuple[tuple[str, str], ...]:
    """Zenoh ``--cfg`` pairs that authenticate a session as ``credentials``."""
    return ((f"{USRPWD}/user", json.dumps(credentials.user)),
            (f"{USRPWD}/password", json.dumps(credentials.password)))  # fmt: skip


def dictionary_cfg(dictionary: Path) -> tuple[tuple[str, str], ...]:
    """Zenoh ``--cfg`` pairs with which a router admits only the users of ``dictionary``."""
    return ((f"{USRPWD}/dictionary_file", json.dumps(str(dictionary.resolve()))),)


def has_credentials(cfg: Iterable[tuple[str, str]]) -> bool:
    """Whether ``cfg`` pairs authenticate the session (:func:`credentials_cfg`)."""
    return any(key.startswith(USRPWD) for key, _ in cfg)


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


class RunCredentials:
    """Fresh credentials for ``who`` (``backend``, ``robot-3``, ...) of ``fleet``, in a
    private temporary directory until :meth:`remove` (or the end of a ``with`` block)."""

    def __init__(self, fleet: str, who: Iterable[str]) -> None:
        keys.check_fleet(fleet)
        self.fleet = fleet
        self.directory = Path(tempfile.mkdtemp(prefix="unjam-credentials-"))  # mode 0700
        self._files: dict[str, Path] = {}
        try:
            lines = []
            for name in dict.fromkeys(who):
                credentials = Credentials(common_name(name, fleet), secrets.token_hex(24))
                path = self.directory / name
                _write_private(path, credentials.line() + "\n")
                self._files[name] = path
                lines.append(credentials.line())
            _write_private(self.directory / DICTIONARY, "\n".join(lines) + "\n")
        except BaseException:
            self.remove()
            raise

    @property
    def dictionary(self) -> Path:
        """The router's dictionary (every user and password)."""
        return self.directory / DICTIONARY

    def file(self, who: str) -> Path:
        """The credentials file of ``who``."""
        try:
            return self._files[who]
        except KeyError:
            raise ConfigError(field=FLAG, problem=f"the run has no credentials for {who!r}"
                              ) from None

    def remove(self) -> None:
        """Delete the directory and everything in it."""
        shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self) -> RunCredentials:
        return self

    def __exit__(self, *exc: object) -> None:
        self.remove()


def _accepts_tcp(endpoint: str, timeout_s: float = 0.5) -> bool:
    proto, _, address = endpoint.partition("/")
    host, _, port = address.split("#")[0].split("?")[0].rpartition(":")
    if proto != "tcp" or not port.isdecimal():
        return False
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def refusal_hint(connect: Iterable[str], cfg: Iterable[tuple[str, str]]) -> str | None:
    """Why a session could not open, if a router of ``connect`` takes TCP connections (so
    it is up and refused the session): the credentials it needs; ``None`` otherwise."""
    reachable = [e for e in connect if _accepts_tcp(e)]
    if not reachable:
        return None
    if has_credentials(cfg):
        return (f"the router at {reachable[0]} refused this session: its credentials "
                f"({FLAG}) are not the router's")  # fmt: skip
    return (f"the router at {reachable[0]} refused this session: it authenticates (unjam "
            f"run's embedded router does); give this process its {FLAG} FILE")  # fmt: skip


__all__ = [
    "DICTIONARY",
    "FLAG",
    "USRPWD",
    "Credentials",
    "RunCredentials",
    "credentials_cfg",
    "dictionary_cfg",
    "has_credentials",
    "read_credentials",
    "refusal_hint",
]
