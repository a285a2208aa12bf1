"""``unjam router``: a Zenoh router run from Python (no separate binary needed).

Fleet processes on several hosts connect to it as clients (``--mode client --connect
tcp/<router-host>:7447``). A router keeps the link count linear in the number of
processes, where a full peer mesh grows with N^2. Multicast scouting stays off unless
``--scout`` is given.
"""

from __future__ import annotations

import zenoh

from agent.errors import ConfigError

from .shutdown import ShutdownSignal
from .zenoh_config import ZenohSettings, loopback_endpoint, zenoh_problem

DEFAULT_PORT = 7447


def router_settings_of(settings: ZenohSettings, port: int = DEFAULT_PORT) -> ZenohSettings:
    """``settings`` in router mode, listening on ``tcp/127.0.0.1:<port>`` if on nothing else."""
    listen = settings.listen or (loopback_endpoint(port),)
    return ZenohSettings(mode="router", connect=settings.connect, listen=listen,
                         config_file=settings.config_file, cfg=settings.cfg,
                         scout=settings.scout)  # fmt: skip


def run_router(settings: ZenohSettings) -> int:
    """Run a router with ``settings`` until SIGINT/SIGTERM, then close it."""
    with ShutdownSignal() as stop:
        try:
            session: zenoh.Session = zenoh.open(settings.to_config())
        except zenoh.ZError as exc:  # a port in use, an address not of this host
            raise ConfigError(field="--listen/--connect/--port",
                              problem=f"no router: {zenoh_problem(exc)}") from None  # fmt: skip
        try:
            while not stop.wait(0.5):
                pass
        finally:
            session.close()  # type: ignore[no-untyped-call]
    return 0


__all__ = ["DEFAULT_PORT", "router_settings_of", "run_router"]
