"""Zenoh connection settings shared by every ``unjam`` command, and an in-process router.

Every program adds the same flags with :func:`add_zenoh_args`::

    --mode {peer,client,router}   --connect ENDPOINT ...   --listen ENDPOINT ...
    --config FILE                 --cfg KEY:VALUE ...      --scout

``--cfg`` takes a Zenoh configuration path and a JSON5 value (``--cfg
'transport/unicast/max_links:2'``) and is applied last, so it wins. Multicast scouting is
off unless ``--scout`` is given (or ``--cfg scouting/multicast/enabled:true``): processes
find each other through the endpoints they are told about, a router on loopback by
default, so nothing is broadcast onto the host's network. Zenoh's shared-memory
transport is off unless a ``--config`` file is given or ``--cfg`` turns it on
(:data:`SHM_KEY`).
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, cast

import zenoh

from agent.errors import ConfigError
from agent.wire.admission import MAX_MESSAGE_BYTES
from agent.wire.keys import PREFIX

FLEET_ZENOH_RUNTIME = (
    "(app: (worker_threads: 1), tx: (handover: app), rx: (handover: app), "
    "acc: (handover: app), net: (handover: app))"
)
"""Zenoh's async runtime in every child process of a run, and of ``unjam agent``,
``sim-backend`` and ``record`` started on their own (unless ``$ZENOH_RUNTIME`` says
otherwise): one worker thread for everything. ``unjam router`` keeps Zenoh's default
threads, and the process of ``unjam run``, which holds the embedded router, takes
:data:`ROUTER_ZENOH_RUNTIME`. A fleet process handles a few hundred small messages a
second, and fewer threads waking each other cut its CPU time by about a sixth. (An
embedded router on this one thread, with 45 agents, took ~0.09 cores less than on
Zenoh's default threads, bench/RESULTS.md; but on one thread a router that waits for
room on a full link has nothing to make room meanwhile, which a hostile client's large
reliable puts turned into a blackout of the fleet.) Zenoh reads the variable when a
process opens its first session; later changes have no effect."""

ROUTER_ZENOH_RUNTIME = (
    "(app: (worker_threads: 2), tx: (handover: app), rx: (handover: app), "
    "acc: (handover: app), net: (handover: app))"
)
"""Zenoh's runtime in ``unjam run``'s own process, which holds the embedded router (unless
``$ZENOH_RUNTIME`` says otherwise; its children keep :data:`FLEET_ZENOH_RUNTIME`): two
worker threads, so that while one waits (for room on a full link, or in the
orchestrator's own Python callbacks) the other keeps forwarding. Measured with a hostile
client on the router in ``unjam bench hostile`` (bench/RESULTS.md)."""

FLEET_LINK_CFG: tuple[tuple[str, str], ...] = (
    ("transport/link/tx/batch_size", "8192"),
    ("transport/link/rx/buffer_size", "8192"),
)
"""Zenoh link settings of a run's agents (``--cfg``; a link takes the smaller batch of
its two ends). An agent receives a few hundred small messages a second, and Zenoh zeroes
a fresh receive buffer of the batch size for each read: 64 KiB by default, 8 KiB here
(bench/RESULTS.md). A larger message is fragmented and still arrives whole. The router,
the backend and the recorder keep the default: a link's queue holds a few batches, and
smaller batches would leave their busy links 8 times less room before the router has to
wait or drop. A router on one thread (:data:`FLEET_ZENOH_RUNTIME`) holds at most a link's
queue, two batches, of one reliable message toward it: a bigger one (measured: 16.3 KB
toward an agent passed, 20 KB stalled; toward a default link 60 KB passed, 100 KB
stalled) stops the router until Zenoh's ``wait_before_close`` (5 s). Nothing in a fleet
sends an agent more than a few hundred bytes, nor anything else more than a few KB."""

SHM_KEY = "transport/shared_memory/enabled"
"""Zenoh's shared-memory transport, off unless a ``--config`` file or ``--cfg`` turns it
on. unjam's payloads are a few hundred bytes copied into each put, so shared memory
carries nothing of theirs, and its background tasks wake the Zenoh thread of every
process about twenty times a second: an idle client made 164 system calls in 4 s with
it, 28 without. In two interleaved pairs at 50 agents, the agents' Zenoh threads took
7% less CPU without it and the router 7% less (bench/RESULTS.md)."""

MAX_LINK_MESSAGE_BYTES = 64 * 1024
"""[bytes] The largest message a link of an unjam process reassembles
(``transport/link/rx/max_message_size``; Zenoh's default is 1 GiB): a larger one is
dropped by Zenoh as it arrives, its fragments never held. Four times the largest
payload a fleet key carries (:data:`~agent.wire.admission.MAX_MESSAGE_BYTES`)."""

FAST_STREAM_EXPRS: tuple[str, ...] = ("unjam/*/state/**", "unjam/*/mocap/**", "unjam/*/cmd/**")
"""States, poses and commands: streams where a newer message replaces the one lost, so
Zenoh drops rather than waits for room (:func:`fleet_bounds_cfg`)."""


def fleet_bounds_cfg() -> tuple[tuple[str, str], ...]:
    """The Zenoh settings with which no publisher can stall the others, in every session
    of unjam (router, backend, recorder, agents; applied before ``--cfg``, which wins):

    - a link reassembles no message larger than :data:`MAX_LINK_MESSAGE_BYTES`;
    - a ``low_pass_filter`` drops, on arrival, every put on a fleet key larger than the
      largest fleet message (:data:`~agent.wire.admission.MAX_MESSAGE_BYTES`), before
      Zenoh routes it anywhere;
    - puts on the state, pose and command streams (:data:`FAST_STREAM_EXPRS`) are
      forwarded with congestion control ``DROP`` whatever their sender asked for: a
      reliable ``BLOCK`` put there, which a router on one thread would wait on for room
      that only the same thread makes (:data:`FLEET_ZENOH_RUNTIME`), is dropped instead
      when a link is full.

    Measured: six 1 MB ``BLOCK`` puts on a state key into ``unjam run``'s embedded router
    stopped every state for more than 25 s without these settings; with them the fleet
    kept its rate (``unjam bench hostile``, bench/RESULTS.md).
    """
    fleet = f"{PREFIX}/**"
    small = {"key_exprs": [fleet], "size_limit": MAX_MESSAGE_BYTES, "messages": ["put"],
             "flows": ["ingress"]}  # fmt: skip
    drop = {"key_exprs": list(FAST_STREAM_EXPRS), "messages": ["put"], "flows": ["ingress"],
            "overwrite": {"congestion_control": "drop"}}  # fmt: skip
    return (
        ("transport/link/rx/max_message_size", str(MAX_LINK_MESSAGE_BYTES)),
        ("low_pass_filter", json.dumps([small])),
        ("qos/network", json.dumps([drop])),
    )


RECONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
"""Zenoh's connect retry in every unjam session (``connect/retry``): a lost router is
tried again every 0.1 s at first, at most every 0.5 s, so a process is back within about
half a second of the router's return (Zenoh's default, 1 s growing to 4 s, took about 4
s after a 3 s outage)."""


def fleet_reconnect_cfg() -> tuple[tuple[str, str], ...]:
    """The connect retry of :data:`RECONNECT_RETRY`, as ``--cfg`` pairs."""
    return (("connect/retry", json.dumps(RECONNECT_RETRY)),)


Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")
LOOPBACK = "127.0.0.1"


_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
"""Endpoint protocols whose address is ``<host>:<port>``."""


def _endpoint(value: str, flag: str) -> str:
    proto, sep, address = value.partition("/")
    if not (sep and proto and address):
        raise ConfigError(field=flag, problem=f"{value!r} is not <protocol>/<address>")
    if proto in _IP_PROTOCOLS:  # a bad port would leave a peer waiting silently for ever
        host, colon, port = address.split("#")[0].split("?")[0].rpartition(":")
        if not (colon and host and port.isdecimal() and int(port) <= 65535):
            raise ConfigError(field=flag, problem=f"{value!r} is not {proto}/<host>:<port> "
                              "with a port from 0 to 65535")  # fmt: skip
    return value


def zenoh_problem(exc: BaseException) -> str:
    """A Zenoh error's message for a user: without the Rust source location it ends with
    (``... at /root/.cargo/.../lib.rs:62.``) and without a ``Str("...")`` wrapper."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc).strip())
    return re.sub(r'^Str\("(.*)"\)$', r"\1", text)


def loopback_endpoint(port: int, host: str = LOOPBACK, protocol: str = "tcp") -> str:
    """``<protocol>/<host>:<port>`` (``tcp`` or, in secure mode, ``tls``)."""
    return f"{protocol}/{host}:{port}"


@dataclass(frozen=True, kw_only=True, slots=True)
class ZenohSettings:
    """How a process joins the fleet's Zenoh network (validated when built).

    ``mode`` ``None`` leaves Zenoh's default (peer); ``connect`` and ``listen`` endpoints
    (``tcp/127.0.0.1:7447``); ``config_file`` a Zenoh JSON5 configuration file, applied
    first; ``cfg`` ``(path, json5 value)`` overrides, applied last; ``scout`` enables
    multicast scouting.
    """

    mode: Mode | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    cfg: tuple[tuple[str, str], ...] = ()
    scout: bool = False

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise ConfigError(field="--mode", problem=f"{self.mode!r} is not one of {MODES}")
        for value in self.connect:
            _endpoint(value, "--connect")
        for value in self.listen:
            _endpoint(value, "--listen")
        for pair in self.cfg:
            if len(pair) != 2 or not pair[0]:
                raise ConfigError(field="--cfg", problem=f"{pair!r} is not (KEY, VALUE)")

    def to_config(self) -> zenoh.Config:
        """The Zenoh configuration; :class:`ConfigError` naming the flag if Zenoh rejects it."""
        if self.config_file is not None:
            try:
                config = zenoh.Config.from_file(self.config_file)
            except zenoh.ZError as exc:
                raise ConfigError(
                    field="--config", problem=zenoh_problem(exc), path=self.config_file
                ) from None
        else:
            config = zenoh.Config()
        scouting = "true" if self.scout else "false"
        settings: list[tuple[str, str, str]] = [("--scout", "scouting/multicast/enabled", scouting)]
        if self.config_file is None:
            settings.append(("shared memory off (no --config)", SHM_KEY, "false"))
            settings += [("fleet message bounds and reconnection (no --config)", key, value)
                         for key, value in (*fleet_bounds_cfg(), *fleet_reconnect_cfg())]
        if self.mode is not None:
            settings.append(("--mode", "mode", json.dumps(self.mode)))
        if self.connect:
            settings.append(("--connect", "connect/endpoints", json.dumps(list(self.connect))))
        if self.listen:
            settings.append(("--listen", "listen/endpoints", json.dumps(list(self.listen))))
        settings += [(f"--cfg {key}", key, value) for key, value in self.cfg]
        for flag, key, value in settings:
            try:
                config.insert_json5(key, value)
            except zenoh.ZError as exc:
                raise ConfigError(field=flag, problem=f"{key}={value}: {zenoh_problem(exc)}"
                                  ) from None
        return config

    def to_args(self) -> list[str]:
        """The command-line flags that rebuild these settings (for child processes)."""
        args: list[str] = []
        if self.mode is not None:
            args += ["--mode", self.mode]
        for value in self.connect:
            args += ["--connect", value]
        for value in self.listen:
            args += ["--listen", value]
        if self.config_file is not None:
            args += ["--config", self.config_file]
        for key, value in self.cfg:
            args += ["--cfg", f"{key}:{value}"]
        if self.scout:
            args.append("--scout")
        return args

    @classmethod
    def client_of(cls, *endpoints: str,
                  cfg: tuple[tuple[str, str], ...] = ()) -> ZenohSettings:  # fmt: skip
        """A client of the router(s) at ``endpoints``, with ``cfg`` overrides."""
        return cls(mode="client", connect=tuple(endpoints), cfg=cfg)


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """Add the standard Zenoh connection flags to ``parser``."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", choices=MODES, help="Zenoh session mode")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to listen on (repeatable)")
    group.add_argument("--config", dest="zenoh_config", metavar="FILE",
                       help="Zenoh JSON5 configuration file")
    group.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                       help="Zenoh configuration override, VALUE in JSON5 (repeatable)")
    group.add_argument("--scout", action="store_true",
                       help="enable multicast scouting (off by default)")  # fmt: skip


def _split_cfg(values: Sequence[str]) -> tuple[tuple[str, str], ...]:
    pairs = []
    for item in values:
        key, sep, value = item.partition(":")
        if not (sep and key):
            raise ConfigError(field="--cfg", problem=f"{item!r} is not KEY:VALUE")
        pairs.append((key, value))
    return tuple(pairs)


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """The :class:`ZenohSettings` of flags added by :func:`add_zenoh_args`."""
    return ZenohSettings(
        mode=cast(Mode | None, args.mode),
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=args.zenoh_config,
        cfg=_split_cfg(args.cfg),
        scout=bool(args.scout),
    )


def zenoh_config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The Zenoh configuration of flags added by :func:`add_zenoh_args`."""
    return settings_from_args(args).to_config()


def free_tcp_port(host: str = LOOPBACK) -> int:
    """A TCP port on ``host`` that was free a moment ago (bind port 0, read it, release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def router_settings(port: int, host: str = LOOPBACK) -> ZenohSettings:
    """A router listening on ``tcp/<host>:<port>``, scouting off."""
    return ZenohSettings(mode="router", listen=(loopback_endpoint(port, host),))


def open_router(port: int, host: str = LOOPBACK) -> zenoh.Session:
    """A Zenoh router running inside this process; close the session to stop it."""
    return zenoh.open(router_settings(port, host).to_config())


def open_session(config: zenoh.Config, *, timeout_s: float = 0.0,
                 retry_s: float = 0.2) -> zenoh.Session:  # fmt: skip
    """``zenoh.open(config)``, retried for up to ``timeout_s`` (a router may still be starting).

    Raises :class:`zenoh.ZError` if it cannot connect in time.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() + retry_s > deadline:
                raise
            time.sleep(retry_s)


__all__ = [
    "FAST_STREAM_EXPRS",
    "FLEET_LINK_CFG",
    "FLEET_ZENOH_RUNTIME",
    "LOOPBACK",
    "MAX_LINK_MESSAGE_BYTES",
    "MODES",
    "RECONNECT_RETRY",
    "ROUTER_ZENOH_RUNTIME",
    "SHM_KEY",
    "Mode",
    "ZenohSettings",
    "add_zenoh_args",
    "fleet_bounds_cfg",
    "fleet_reconnect_cfg",
    "free_tcp_port",
    "loopback_endpoint",
    "open_router",
    "open_session",
    "router_settings",
    "settings_from_args",
    "zenoh_config_from_args",
    "zenoh_problem",
]
