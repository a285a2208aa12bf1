"""CPU a Zenoh client spends per received message: single messages against bursts.

    python bench/zenoh_bursts.py [--pairs 2] [--burst 4] [--rate 150] [--seconds 8]
                                 [--udp] [--json]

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


def _publisher(endpoint: str, index: int, rate: float, burst: int, seconds: float) -> None:
    with zenoh.open(_config("client", "connect/endpoints", endpoint)) as session:
        publisher = session.declare_publisher(f"bursts/{index % 5}/{index // 5}/{index}")
        payload = bytes(RobotState.SIZE)
        t = time.monotonic()
        end = t + seconds
        while t < end:
            for _ in range(burst):
                publisher.put(payload)
            t += burst / rate
            time.sleep(max(0.0, t - time.monotonic()))
        publisher.undeclare()  # type: ignore[no-untyped-call]


def _subscriber(endpoint: str, warmup: float, seconds: float) -> None:
    with zenoh.open(_config("client", "connect/endpoints", endpoint)) as session:
        subs = [session.declare_subscriber(f"bursts/{i % 5}/{i // 5}/*",
                                           zenoh.handlers.RingChannel(64))
                for i in range(CELLS)]  # fmt: skip

        def drain() -> int:
            n = 0
            for sub in subs:
                while (sample := sub.try_recv()) is not None:
                    sample.payload.to_bytes()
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


def run_arm(protocol: str, burst: int, rate: float, seconds: float) -> dict[str, Any]:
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
                                    str(span)], env=env) for i in range(PUBLISHERS)]  # fmt: skip
        sub = subprocess.run([*me, "sub", endpoint, str(warmup), str(seconds)], env=env,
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
    result.update(protocol=protocol, burst=burst, rate_per_publisher=rate,
                  publishers=PUBLISHERS, seconds=seconds)  # fmt: skip
    return result


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--role":
        role, args = sys.argv[2], sys.argv[3:]
        if role == "router":
            _router(args[0], float(args[1]))
        elif role == "pub":
            _publisher(args[0], int(args[1]), float(args[2]), int(args[3]), float(args[4]))
        else:
            _subscriber(args[0], float(args[1]), float(args[2]))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=2, help="alternating single/burst pairs")
    parser.add_argument("--burst", type=int, default=4, help="puts back to back in a burst")
    parser.add_argument("--rate", type=float, default=150.0,
                        help="messages a second from each publisher")
    parser.add_argument("--seconds", type=float, default=8.0, help="measured time per run")
    parser.add_argument("--udp", action="store_true", help="also over UDP links")
    parser.add_argument("--json", action="store_true", help="print one JSON list of runs")
    args = parser.parse_args()
    protocols = ["tcp", "udp"] if args.udp else ["tcp"]
    runs = []
    for _ in range(args.pairs):
        for protocol in protocols:
            for burst in (1, args.burst):
                run = run_arm(protocol, burst, args.rate, args.seconds)
                runs.append(run)
                if not args.json:
                    print(f"{protocol} burst {burst}: {run['zenoh_cpu_us_per_message']:.1f} us "
                          f"of Zenoh-thread CPU per message ({run['messages']} messages)",
                          flush=True)  # fmt: skip
    if args.json:
        print(json.dumps(runs))


if __name__ == "__main__":
    main()
