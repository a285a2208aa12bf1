"""A hostile client of a fleet's router, for ``unjam bench hostile`` and the flood tests.

A plain zenoh-python client (it shares nothing with unjam's transport) that, until
stopped, sends:

- every ``1 / big_hz`` seconds one ``big_bytes`` put, reliable with congestion control
  ``BLOCK``, on a state-cell key the fleet subscribes to (cycling over ``cells``);
- ``junk_per_s`` small junk messages per second in total, cycling over every key kind
  of the fleet (``state``, ``cmd``, ``mocap``, ``event``, ``metrics``, ``run``): random
  bytes, a valid header followed by junk, a valid message truncated, each with
  congestion control ``DROP``.

``python -m sim_backend.fleet.hostile --connect tcp/127.0.0.1:PORT`` runs it as its own
process (what the benchmark does: a hostile client does not share the router's
process); SIGTERM or SIGINT stops it, and it prints what it sent as JSON. Without
``--credentials`` it is a stranger, whom a router that authenticates (``unjam run``'s
embedded router) refuses: it then tries again every :data:`RETRY_S` until stopped,
counting the refusals. With ``--credentials FILE`` of one robot it is that robot gone
bad: the router lets through only what it sends on that robot's keys.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import zenoh

from agent.runtime.credentials import credentials_cfg, read_credentials
from agent.runtime.zenoh_config import zenoh_problem
from agent.wire import keys
from agent.wire.messages import HEADER, MAGIC, MessageType, VelocityCommand

JUNK_BATCH_S = 0.01
"""[s] The junk is sent in bursts this far apart (``junk_per_s * JUNK_BATCH_S`` each)."""
RETRY_S = 0.1
"""[s] How soon a refused client tries to connect again."""


@dataclass(frozen=True, kw_only=True, slots=True)
class HostileLoad:
    """What the client sends: see the module docstring."""

    fleet: str = keys.DEFAULT_FLEET
    robot_ids: tuple[int, ...] = tuple(range(20))
    cells: tuple[keys.Cell, ...] = ((0, 0), (1, 0), (0, 1), (-1, 0), (0, -1), (-1, -1))
    big_bytes: int = 1_000_000
    big_hz: float = 1.0
    junk_per_s: float = 5_000.0
    seed: int = 0


@dataclass(slots=True)
class Sent:
    """What was sent: ``big`` large puts (and how long the longest ``put`` call took
    [s]), ``junk`` junk messages over ``keys`` keys; whether the client ever
    ``connected``, how often the router ``refused`` it, and its last refusal
    (``error``)."""

    keys: int = 0
    big: int = 0
    big_put_max_s: float = 0.0
    junk: int = 0
    connected: bool = False
    refused: int = 0
    error: str = ""


def junk_keys(load: HostileLoad) -> list[str]:
    """Every key kind of the fleet, for each robot and cell of ``load``."""
    fleet = load.fleet
    out = [keys.state_key(fleet, c, rid) for c in load.cells for rid in load.robot_ids]
    for rid in load.robot_ids:
        out += [keys.cmd_key(fleet, rid), keys.mocap_key(fleet, rid),
                keys.event_key(fleet, rid), keys.metrics_key(fleet, rid)]  # fmt: skip
    return [*out, keys.event_key(fleet, None), keys.run_key(fleet)]


def junk_payloads(rng: random.Random, count: int) -> list[bytes]:
    """``count`` payloads that are not unjam messages: random bytes, a valid header of
    each type with a random body, a valid command cut short."""
    valid = VelocityCommand(robot_id=1, stamp_ns=time.time_ns(), seq=1, vx=0.0, vy=0.0).encode()
    out: list[bytes] = []
    for k in range(count):
        size = rng.randrange(1, 160)
        body = rng.randbytes(size)
        if k % 3 == 0:
            out.append(body)
        elif k % 3 == 1:
            kind = int(rng.choice(list(MessageType)))
            out.append(HEADER.pack(MAGIC, 1, kind) + body)
        else:
            out.append(valid[: rng.randrange(1, len(valid))])
    return out


def run_hostile(session: zenoh.Session, load: HostileLoad, stop: threading.Event,
                sent: Sent | None = None) -> Sent:  # fmt: skip
    """Send ``load`` on ``session`` until ``stop`` is set (counted in ``sent``)."""
    sent = Sent(connected=True) if sent is None else sent
    rng = random.Random(load.seed)
    targets = junk_keys(load)
    sent.keys = len(targets)
    payloads = junk_payloads(rng, 512)
    big = bytes(load.big_bytes)
    state_keys = [keys.state_key(load.fleet, c, rid) for c in load.cells
                  for rid in load.robot_ids]  # fmt: skip

    def flood_big() -> None:
        k = 0
        while not stop.wait(1.0 / load.big_hz if k else 0.0):
            t0 = time.monotonic()
            session.put(state_keys[k % len(state_keys)], big,
                        congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
            sent.big_put_max_s = max(sent.big_put_max_s, time.monotonic() - t0)
            sent.big += 1
            k += 1

    threads = []
    if load.big_bytes > 0 and load.big_hz > 0:
        threads.append(threading.Thread(target=flood_big, name="hostile-big", daemon=True))
        threads[-1].start()
    per_batch = max(1, round(load.junk_per_s * JUNK_BATCH_S)) if load.junk_per_s > 0 else 0
    drop = zenoh.CongestionControl.DROP
    slot = time.monotonic()
    k = 0
    while per_batch and not stop.is_set():
        for _ in range(per_batch):
            session.put(targets[k % len(targets)], payloads[k % len(payloads)],
                        congestion_control=drop)  # fmt: skip
            k += 1
        sent.junk += per_batch
        slot += JUNK_BATCH_S
        if slot < time.monotonic() - 1.0:  # fell behind by a second: do not catch up
            slot = time.monotonic()
        stop.wait(max(0.0, slot - time.monotonic()))
    stop.wait()
    for thread in threads:
        thread.join(timeout=10.0)
    return sent


def client_config(connect: str, credentials: Path | None) -> zenoh.Config:
    """A plain client of the router at ``connect`` (Zenoh's defaults), with the user and
    password of ``credentials`` if given."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([connect]))
    config.insert_json5("scouting/multicast/enabled", "false")
    if credentials is not None:
        for key, value in credentials_cfg(read_credentials(credentials)):
            config.insert_json5(key, value)
    return config


def open_until_admitted(config: zenoh.Config, sent: Sent,
                        stop: threading.Event) -> zenoh.Session | None:  # fmt: skip
    """A session on ``config``, tried every :data:`RETRY_S` while refused; ``None`` if
    ``stop`` came first (``sent`` counts the refusals)."""
    while not stop.is_set():
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:
            sent.refused += 1
            sent.error = zenoh_problem(exc)
            stop.wait(RETRY_S)
            continue
        sent.connected = True
        return session
    return None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_backend.fleet.hostile",
                                     description=__doc__.split("\n\n")[0])  # fmt: skip
    parser.add_argument("--connect", required=True, help="the router, tcp/HOST:PORT")
    parser.add_argument("--credentials", type=Path, default=None, metavar="FILE",
                        help="join as the user of FILE (USER:PASSWORD), e.g. a robot's")
    parser.add_argument("--fleet", default=keys.DEFAULT_FLEET)
    parser.add_argument("--robots", type=int, default=20, help="robot ids 0..N-1")
    parser.add_argument("--only-robot", type=int, default=None, metavar="ID",
                        help="send on robot ID's keys only (and the fleet-wide ones), as a "
                        "robot gone bad would where its credentials let it")
    default = HostileLoad()
    parser.add_argument("--big-bytes", type=int, default=default.big_bytes)
    parser.add_argument("--big-hz", type=float, default=default.big_hz)
    parser.add_argument("--junk-per-s", type=float, default=default.junk_per_s)
    parser.add_argument("--out", help="write what was sent there as JSON (else to stdout)")
    args = parser.parse_args(argv)
    ids = tuple(range(args.robots)) if args.only_robot is None else (args.only_robot,)
    load = HostileLoad(fleet=args.fleet, robot_ids=ids,
                       big_bytes=args.big_bytes, big_hz=args.big_hz,
                       junk_per_s=args.junk_per_s)  # fmt: skip
    config = client_config(args.connect, args.credentials)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    sent = Sent()
    session = open_until_admitted(config, sent, stop)
    if session is not None:
        with session:
            run_hostile(session, load, stop, sent)
    text = json.dumps(asdict(sent))
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    else:
        print(text, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
