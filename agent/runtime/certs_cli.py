"""``unjam certs init | add | router-config``: a fleet's certificates and the
configuration of a secure router (thin parsers over :mod:`.certs` and :mod:`.security`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from agent.errors import ConfigError


def _robots(text: str) -> int:
    if not text.isdecimal():
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= 0")
    return int(text)


def register(commands: Any, bench: Any) -> None:
    """Add ``certs`` to ``commands`` (no benchmark)."""
    certs = commands.add_parser(
        "certs", help="a fleet's certificates for secure mode (mutual TLS)",
        description="Make and extend a fleet's CA and certificates, and write a secure "
        "router's Zenoh configuration. Every process of a secure fleet takes --secure DIR.",
    )
    sub = certs.add_subparsers(dest="certs_command", required=True, metavar="ACTION")
    init = sub.add_parser(
        "init", help="a new fleet CA and certificates for every role and robot",
        description="Write DIR/ca.pem and DIR/ca.key, and DIR/<who>.pem + DIR/<who>.key for "
        "router, backend, recorder, operator and robot-0 ... robot-<N-1> (common names "
        "<who>.<fleet>). Keys are written 0600; an existing file is an error unless --force.",
    )
    init.add_argument("directory", metavar="DIR", type=Path)
    init.add_argument("--fleet", required=True, help="fleet name (the --fleet of every process)")
    init.add_argument("--robots", type=_robots, required=True, help="robots 0 to N-1")
    _issue_args(init)
    init.set_defaults(func=_init)

    add = sub.add_parser(
        "add", help="one more certificate, from the fleet CA in DIR",
        description="Write DIR/robot-<ID>.pem + .key (or DIR/<role>.pem + .key) signed by "
        "DIR/ca.key. A secure router reads the robots' certificates when it starts.",
    )
    add.add_argument("directory", metavar="DIR", type=Path)
    who = add.add_mutually_exclusive_group(required=True)
    who.add_argument("--robot", type=_robots, metavar="ID", help="a robot's certificate")
    who.add_argument("--role", choices=("router", "backend", "recorder", "operator", "viewer"),
                     help="a role's certificate")  # fmt: skip
    _issue_args(add)
    add.set_defaults(func=_add)

    config = sub.add_parser(
        "router-config", help="the JSON5 configuration of a secure standalone zenohd",
        description="Print (or write with --out) a zenohd configuration that does what "
        "`unjam router --secure DIR` does: TLS only, client certificates of the fleet CA "
        "required, access control by certificate common name for the robots with a "
        "certificate in DIR, default deny.",
    )
    config.add_argument("directory", metavar="DIR", type=Path)
    config.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="tls/HOST:PORT to listen on (repeatable; default: "
                        "tls/127.0.0.1:7447)")
    config.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="tls/HOST:PORT of another router of the fleet (repeatable)")
    config.add_argument("--out", type=Path, default=None, metavar="FILE.json5",
                        help="write here instead of stdout")  # fmt: skip
    config.set_defaults(func=_router_config)


def _issue_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                        help="another name or address the router is reached at (its "
                        "certificate always names localhost, 127.0.0.1 and ::1; repeatable)")
    parser.add_argument("--days", type=int, default=365, help="validity [days]")
    parser.add_argument("--force", action="store_true", help="replace existing files")


def _said(written: list[Path]) -> int:
    for path in written:
        print(path)
    return 0


def _init(args: argparse.Namespace) -> int:
    from .certs import init_fleet

    return _said(init_fleet(args.directory, args.fleet, args.robots, hosts=args.host,
                            days=args.days, force=args.force))  # fmt: skip


def _add(args: argparse.Namespace) -> int:
    from .certs import add_identity, robot_who

    who = robot_who(args.robot) if args.robot is not None else args.role
    if args.host and who != "router":
        raise ConfigError(field="--host", problem="only a router's certificate names hosts")
    return _said(add_identity(args.directory, who, hosts=args.host, days=args.days,
                              force=args.force))  # fmt: skip


def _router_config(args: argparse.Namespace) -> int:
    from .security import router_config
    from .zenoh_config import ZenohSettings

    settings = ZenohSettings(mode="router", listen=tuple(args.listen) or ("tls/127.0.0.1:7447",),
                             connect=tuple(args.connect))  # fmt: skip
    text = json.dumps(router_config(settings, args.directory), indent=2) + "\n"
    if args.out is None:
        sys.stdout.write(text)
        return 0
    try:
        args.out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError(field="--out", problem=f"cannot write: {exc.strerror or exc}",
                          path=str(args.out)) from None  # fmt: skip
    return 0


__all__ = ["register"]
