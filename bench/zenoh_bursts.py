"""CPU a Zenoh client spends per received message: single messages against bursts.

    python bench/zenoh_bursts.py [--pairs 2] [--burst 4] [--rate 150] [--seconds 8]
                                 [--udp] [--keys] [--json]

Why the agents of one host cycle in phases (``first_slot`` in
``agent/runtime/agent_process.py``). Each run has four processes besides this one:

- a router on the fleet's one-thread runtime, as ``unjam run`` embeds it;
- four publishers, each putting ``--rate`` messages a second of a ``RobotState``'s size
  on a key of its own;
- one subscriber with 30 cell subscriptions on ring channels, drained every 50 ms, as an
  agent's loop drains them.

The subscriber measures the CPU time of its Zenoh thread (``/proc/self/task/*/schedstat``,
every thread but the main one) over ``--seconds``. It prints that time per message
received. The arms alternate, single messages and then bursts of ``--burst`` puts back
to back at the same mean rate; with ``--udp``, both arms also run over UDP links.

With ``--keys`` the arms compare two key layouts instead, both in bursts of ``--burst``
over TCP (why state keys name no robot: ``agent/wire/keys.py``):

- ``wildcard``: each publisher puts on a key of its own inside a cell
  (``bursts/<cx>/<cy>/<i>``) and the subscriber's cells are wildcards
  (``bursts/<cx>/<cy>/*``), the layout of the state keys before unjam 0.2.0;
- ``exact``: the publishers of a cell share its key (``bursts/<cx>/<cy>``) and the
  subscriber subscribes to each cell's exact key;
- ``declared``: the keys and subscriptions of ``wildcard``, the subscriber declaring each
  concrete key it receives (``Session.declare_keyexpr``) as the agents' transport does
  (:class:`~agent.runtime.zenoh_transport.ZenohTransport`), so that the router sends the
  next samples under the declared key's id.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from agent.runtime.zenoh_config import FLEET_ZENOH_RUNTIME, free_tcp_port  # noqa: E402
from agent.wire.messages import RobotState  # noqa: E402

PUBLISHERS = 4
CELLS = 30


def _config(mode: str, key: str, endpoint: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5(key, json.dumps([endpoint]))
    return config


def _zenoh_thread_ns() -> int:
    """CPU time [ns] of this process's threads other than the main one."""
    total = 0
    main = str(threading.main_thread().native_id)
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        if task.name != main:
            total += int((task / "schedstat").read_text().split()[0])
    return total


def _router(endpoint: str, seconds: float) -> None:
    with zenoh.open(_config("router", "listen/endpoints", endpoint)):
        time.sleep(seconds)


def _cell(i: int) -> str:
    return f"bursts/{i % 5}/{i // 5}"


def _publisher(endpoint: str, index: int, rate: float, burst: int, seconds: float,
               layout: str) -> None:  # fmt: skip
    with zenoh.open(_config("client", "connect/endpoints", endpoint)) as session:
        key = _cell(index) if layout == "exact" else f"{_cell(index)}/{index}"
        publisher = session.declare_publisher(key)
        payload = bytes(RobotState.SIZE)
        t = time.monotonic()
        end = t + seconds
        while t < end:
            for _ in range(burst):
                publisher.put(payload)
            t += burst / rate
            time.sleep(max(0.0, t - time.monotonic()))
        publisher.undeclare()  # type: ignore[no-untyped-call]


def _subscriber(endpoint: str, warmup: float, seconds: float, layout: str) -> None:
    with zenoh.open(_config("client", "connect/endpoints", endpoint)) as session:
        suffix = "" if layout == "exact" else "/*"
        subs = [session.declare_subscriber(_cell(i) + suffix, zenoh.handlers.RingChannel(64))
                for i in range(CELLS)]
        declared: dict[str, zenoh.KeyExpr] = {}

        def drain() -> int:
            n = 0
            for sub in subs:
                while (sample := sub.try_recv()) is not None:
                    sample.payload.to_bytes()
                    if layout == "declared":
                        key = str(sample.key_expr)
                        if key not in declared:
                            declared[key] = session.declare_keyexpr(key)
                    n += 1
            return n

        t = time.monotonic() + warmup
        while time.monotonic() < t:
            drain()
            time.sleep(0.05)
        cpu0, n, t0 = _zenoh_thread_ns(), 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            n += drain()
            time.sleep(0.05)
        cpu = _zenoh_thread_ns() - cpu0
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
    print(json.dumps({"messages": n, "zenoh_cpu_us_per_message": cpu / 1e3 / max(n, 1)}))


def run_arm(protocol: str, burst: int, rate: float, seconds: float,
            layout: str = "wildcard") -> dict[str, Any]:  # fmt: skip
    """One run: the router, the publishers and the subscriber as separate processes."""
    endpoint = f"{protocol}/127.0.0.1:{free_tcp_port()}"
    warmup = 2.0
    me = [sys.executable, __file__, "--role"]
    env = dict(os.environ, ZENOH_RUNTIME=FLEET_ZENOH_RUNTIME)
    span = warmup + seconds + 3.0
    procs = [subprocess.Popen([*me, "router", endpoint, str(span + 2.0)], env=env)]
    try:
        time.sleep(1.0)  # the router listens before its clients connect
        procs += [subprocess.Popen([*me, "pub", endpoint, str(i), str(rate), str(burst),
                                    str(span), layout], env=env)
                  for i in range(PUBLISHERS)]  # fmt: skip
        sub = subprocess.run([*me, "sub", endpoint, str(warmup), str(seconds), layout], env=env,
                             capture_output=True, text=True, timeout=span + 60,
                             check=True)  # fmt: skip
        result: dict[str, Any] = json.loads(sub.stdout.strip().splitlines()[-1])
    finally:
        for proc in procs:
            try:
                proc.wait(timeout=span + 10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    result.update(protocol=protocol, burst=burst, layout=layout, rate_per_publisher=rate,
                  publishers=PUBLISHERS, seconds=seconds)  # fmt: skip
    return result


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--role":
        role, rest = sys.argv[2], sys.argv[3:]
        if role == "router":
            _router(rest[0], float(rest[1]))
        elif role == "pub":
            _publisher(rest[0], int(rest[1]), float(rest[2]), int(rest[3]), float(rest[4]),
                       rest[5])  # fmt: skip
        else:
            _subscriber(rest[0], float(rest[1]), float(rest[2]), rest[3])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=2, help="alternating single/burst pairs")
    parser.add_argument("--burst", type=int, default=4, help="puts back to back in a burst")
    parser.add_argument("--rate", type=float, default=150.0,
                        help="messages a second from each publisher")
    parser.add_argument("--seconds", type=float, default=8.0, help="measured time per run")
    parser.add_argument("--udp", action="store_true", help="also over UDP links")
    parser.add_argument("--keys", action="store_true",
                        help="compare key layouts (wildcard, exact, declared) instead, "
                        "in bursts")
    parser.add_argument("--json", action="store_true", help="print one JSON list of runs")
    args = parser.parse_args()
    protocols = ["tcp", "udp"] if args.udp else ["tcp"]
    arms = [(p, burst, "wildcard") for p in protocols for burst in (1, args.burst)]
    if args.keys:
        arms = [("tcp", args.burst, layout) for layout in ("wildcard", "exact", "declared")]
    runs = []
    for _ in range(args.pairs):
        for protocol, burst, layout in arms:
            run = run_arm(protocol, burst, args.rate, args.seconds, layout)
            runs.append(run)
            if not args.json:
                print(f"{protocol} burst {burst} {layout}: "
                      f"{run['zenoh_cpu_us_per_message']:.1f} us of Zenoh-thread CPU per "
                      f"message ({run['messages']} messages)", flush=True)  # fmt: skip
    if args.json:
        print(json.dumps(runs))


if __name__ == "__main__":
    main()
