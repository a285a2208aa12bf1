"""Injecting a plan's faults (nemeses) into a running fleet on test hosts, and undoing them.

:class:`Nemesis` turns each :class:`~sim_backend.chaos.plan.Fault` into what it does on
the hosts when it starts (:meth:`Nemesis.begin`) and ends (:meth:`Nemesis.end`):

- ``loss``: an nftables table ``fault<i>`` in the target's namespace dropping each
  packet of its link to the hub with probability ``loss``, each way (``numgen random``);
  over UDP links that is message loss, over TCP the kernel retransmits, so it becomes
  delay and, when long, a broken link;
- ``partition``: a table in each namespace of both sides dropping every packet to or
  from the other side's addresses (the orchestrator's own link to the hub stays up);
- ``latency``, ``bandwidth``, ``reset``: a Toxiproxy toxic on the target host's proxy
  (:mod:`sim_backend.chaos.toxiproxy`);
- ``pause``: SIGSTOP, then SIGCONT; ``kill``: SIGKILL for good; ``restart``: SIGKILL, then
  the same command started again;
- ``clock``: the offset written to the libfaketime timestamp file that every process of
  the target host reads (:data:`FAKETIME_CACHE_S`), then ``+0`` again.
"""

from __future__ import annotations

import glob
import signal
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from agent.errors import HostError

from .netns import Host, Hosts
from .plan import Fault, Plan
from .procs import HostProcess
from .toxiproxy import ToxiproxyApi

FAKETIME_CACHE_S = 1
"""How often a process under libfaketime reads its offset file again [s]."""


def libfaketime() -> str:
    """The path of Debian's libfaketime (``apt-get install faketime``); :class:`HostError`
    without it."""
    found = sorted(glob.glob("/usr/lib/*/faketime/libfaketime.so.1")
                   + glob.glob("/usr/lib/faketime/libfaketime.so.1"))  # fmt: skip
    if not found:
        raise HostError(command="clock fault", problem="libfaketime is missing: apt-get "
                        "install faketime")  # fmt: skip
    return found[0]


def faketime_env(offset_file: Path) -> dict[str, str]:
    """The environment under which a process's clocks run ``offset_file``'s offset ahead.

    Its monotonic clock moves with the wall clock: libfaketime 0.9.10 with
    ``FAKETIME_DONT_FAKE_MONOTONIC=1`` makes every ``time.sleep`` of Python fail with
    EINVAL (its absolute monotonic deadline is rewritten). A constant offset of the
    monotonic clock is invisible to a process, which only takes its differences; the
    steps as a fault begins and ends are felt once each, as by a process whose host's
    clock is stepped."""
    return {"LD_PRELOAD": libfaketime(), "FAKETIME_TIMESTAMP_FILE": str(offset_file),
            "FAKETIME_CACHE_DURATION": str(FAKETIME_CACHE_S)}  # fmt: skip


def write_offset(path: Path, offset_ms: float) -> None:
    path.write_text(f"{offset_ms / 1e3:+.3f}\n", encoding="ascii")


@dataclass(slots=True)
class Fleet:
    """The run's processes by role (what process faults target)."""

    agents: dict[int, HostProcess]
    placement: Mapping[int, int]
    """Robot id -> its agent host (1..)."""
    backend: HostProcess
    recorder: HostProcess
    hub_router: HostProcess
    host_routers: dict[int, HostProcess] = field(default_factory=dict)

    def targets(self, target: str) -> list[HostProcess]:
        head, _, tail = target.partition(":")
        if head == "robot":
            return [self.agents[int(tail)]]
        if head == "host":
            return [p for rid, p in self.agents.items() if self.placement[rid] == int(tail)]
        if target == "all":
            return list(self.agents.values())
        if target == "backend":
            return [self.backend]
        if target == "recorder":
            return [self.recorder]
        if target == "router:hub":
            return [self.hub_router]
        return [self.host_routers[int(tail)]]


def _host_numbers(target: str, hosts: int) -> list[int]:
    return list(range(1, hosts + 1)) if target == "all" else [int(target.split(":")[1])]


@dataclass(slots=True)
class Nemesis:
    """Begins and ends the faults of ``plan`` on ``hosts`` and ``fleet``."""

    plan: Plan
    hosts: Hosts
    fleet: Fleet
    proxy: ToxiproxyApi | None = None
    clock_files: dict[int, Path] = field(default_factory=dict)
    removed: set[int] = field(default_factory=set)
    """Robots whose agents a ``kill`` fault ended for good."""
    down: set[str] = field(default_factory=set)
    """Processes (by name) killed by a fault and not (yet) started again."""

    def _sides(self, fault: Fault) -> tuple[list[Host], list[Host]]:
        def host(t: str) -> Host:
            return self.hosts.hub if t == "hub" else self.hosts.agents[int(t.split(":")[1]) - 1]

        a = [host(t) for t in fault.target]
        b = ([host(t) for t in fault.other] if fault.other
             else [h for h in self.hosts.all if h not in a])  # fmt: skip
        return a, b

    def _loss_tables(self, i: int, fault: Fault) -> None:
        p = round(fault.loss * 1_000_000)
        rnd = f"numgen random mod 1000000 < {p} drop"
        n = self.plan.topology.hosts
        for t in fault.target:
            if t == "hub":
                addrs = "{ " + ", ".join(h.address for h in self.hosts.agents) + " }"
                self.hosts.add_table(self.hosts.hub, f"fault{i}", [f"ip saddr {addrs} {rnd}"],
                                     [f"ip daddr {addrs} {rnd}"])  # fmt: skip
                continue
            for k in _host_numbers(t, n):
                self.hosts.add_table(self.hosts.agents[k - 1], f"fault{i}",
                                     [f'iifname "eth0" {rnd}'], [f'oifname "eth0" {rnd}'])

    def _network_hosts(self, fault: Fault) -> list[Host]:
        if fault.kind == "partition":
            a, b = self._sides(fault)
            return [*a, *b]
        out: list[Host] = []
        for t in fault.target:
            if t == "hub":
                out.append(self.hosts.hub)
            else:
                n = self.plan.topology.hosts
                out += [self.hosts.agents[k - 1] for k in _host_numbers(t, n)]
        return out

    def _proxies(self, fault: Fault) -> list[int]:
        return [k for t in fault.target for k in _host_numbers(t, self.plan.topology.hosts)]

    def begin(self, i: int, fault: Fault) -> None:
        """Start fault ``i`` (its number in the plan)."""
        kind = fault.kind
        if kind == "loss":
            self._loss_tables(i, fault)
        elif kind == "partition":
            a, b = self._sides(fault)
            for near, far in ((a, b), (b, a)):
                addrs = "{ " + ", ".join(h.address for h in far) + " }"
                for h in near:
                    self.hosts.add_table(h, f"fault{i}", [f"ip saddr {addrs} drop"],
                                         [f"ip daddr {addrs} drop"])  # fmt: skip
        elif kind in ("latency", "bandwidth", "reset"):
            assert self.proxy is not None
            for k in self._proxies(fault):
                self.proxy.add_toxic(f"h{k}", f"fault{i}", *self._toxic(fault, k))
        elif kind == "clock":
            for k in self._proxies(fault):
                write_offset(self.clock_files[k], fault.offset_ms)
        else:
            sig = signal.SIGSTOP if kind == "pause" else signal.SIGKILL
            hit = [proc for t in fault.target for proc in self.fleet.targets(t)]
            for proc in hit:
                proc.send(sig)
                if sig == signal.SIGKILL:
                    self.down.add(proc.name)
            if kind == "kill":
                self.removed.update(rid for rid, p in self.fleet.agents.items() if p in hit)

    def _toxic(self, fault: Fault, k: int) -> tuple[str, dict[str, int]]:
        if fault.kind == "latency":
            return "latency", {"latency": round(fault.delay_ms), "jitter": round(fault.jitter_ms)}
        if fault.kind == "reset":
            return "reset_peer", {"timeout": 0}
        robots = sum(1 for h in self.fleet.placement.values() if h == k)
        kbit = fault.kbit_s if fault.kbit_s is not None else (fault.kbit_s_per_robot or 0) * robots
        return "bandwidth", {"rate": max(1, round(kbit / 8))}  # [KB/s]

    def end(self, i: int, fault: Fault) -> None:
        """Heal or undo fault ``i`` (a ``kill`` has nothing to undo)."""
        kind = fault.kind
        if kind in ("loss", "partition"):
            for h in self._network_hosts(fault):
                self.hosts.delete_table(h, f"fault{i}")
        elif kind in ("latency", "bandwidth", "reset"):
            assert self.proxy is not None
            for k in self._proxies(fault):
                self.proxy.remove_toxic(f"h{k}", f"fault{i}")
        elif kind == "clock":
            for k in self._proxies(fault):
                write_offset(self.clock_files[k], 0.0)
        elif kind == "pause":
            for t in fault.target:
                for proc in self.fleet.targets(t):
                    proc.send(signal.SIGCONT)
        elif kind == "restart":
            for t in fault.target:
                for proc in self.fleet.targets(t):
                    proc.start()
                    self.down.discard(proc.name)

    def robot_of(self, fault: Fault) -> int | None:
        """The one robot ``fault`` targets, if it targets one."""
        if len(fault.target) == 1 and fault.target[0].startswith("robot:"):
            return int(fault.target[0].split(":")[1])
        return None


def clock_files(plan: Plan, log_dir: Path) -> dict[int, Path]:
    """An offset file (``+0`` for now) for each agent host with a clock fault."""
    files = {k: log_dir / f"clock-h{k}.txt" for k in sorted(plan.clock_hosts)}
    for path in files.values():
        write_offset(path, 0.0)
    return files


def fleet_env(base: Mapping[str, str], clock_file: Path | None) -> dict[str, str]:
    return dict(base, **faketime_env(clock_file)) if clock_file is not None else dict(base)


__all__ = ["Fleet", "Nemesis", "clock_files", "faketime_env", "fleet_env", "libfaketime"]
