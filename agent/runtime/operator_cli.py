"""``unjam stop`` and ``unjam resume``: an operator holds robots, or the whole fleet, at
rest and lets them go again (a thin parser over :func:`agent.runtime.hold.send_hold`)."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from .cli import add_fleet_args, non_negative_int, setup_logging


def register(commands: Any, bench: Any) -> None:
    """Add ``stop`` and ``resume`` to ``commands`` (no benchmark)."""
    for name, stop in (("stop", True), ("resume", False)):
        what = ("command zero and hold, and the sim backend (or hardware bridge) brakes "
                "them, until `unjam resume`" if stop else "move again after `unjam stop`")
        parser = commands.add_parser(
            name, help=f"an operator's {name} of one robot or the whole fleet",
            description=f"The robots addressed (every robot without --robot) {what}. The "
            "message goes to the fleet's router (default: tcp/127.0.0.1:7447, "
            "tls/127.0.0.1:7447 with --secure, which uses the operator's certificate) and "
            "is an event in the recorder's log.",
        )
        parser.add_argument("--robot", type=non_negative_int, default=None, metavar="ID",
                            help="only this robot")
        add_fleet_args(parser)
        parser.set_defaults(func=_hold, stop=stop)


def _hold(args: argparse.Namespace) -> int:
    from .hold import send_hold
    from .process_support import open_transport
    from .security import settings_for
    from .zenoh_config import loopback_endpoint

    setup_logging(args)
    if not args.connect and args.mode is None:  # the router of a site's hub or a local run
        args.mode = "client"
        args.connect = [loopback_endpoint(7447, protocol="tls" if args.secure else "tcp")]
    settings = settings_for(args, "operator")
    transport = open_transport(settings, timeout_s=10.0)
    assert transport is not None  # no stop request to give up on
    try:
        event = send_hold(transport, args.fleet, args.robot, args.stop)
    finally:
        transport.close()  # waits until the router has what was sent reliably
    whom = "every robot" if args.robot is None else f"robot {args.robot}"
    logging.getLogger("unjam").info("%s: %s of fleet %r", event.kind.name, whom, args.fleet)
    print(f"{'stopped' if args.stop else 'resumed'} {whom} of fleet {args.fleet!r}")
    return 0


__all__ = ["register"]
