"""Test hosts on one machine: Linux network namespaces joined by veth pairs.

Layout of one run, tagged ``unjam-<pid>-<n>`` (unique per process and run)::

    root namespace                 <tag>-hub                        <tag>-h<k>
    ctl veth  10.231.S.254 ----+   bridge br0  10.231.S.1   +---- eth0  10.231.S.<k+1>
    (the orchestrator's        +-- ctl                      |
     Zenoh session)                h<k> ---------------------+     (one veth per host)

Every agent host is on the hub's bridge, and the root namespace joins it through one
more veth (``ctl``), so the orchestrator in the root namespace reaches the hub's router
and the fault-injection proxy's API. A /24 of ``10.231.0.0/16`` not yet on any link of
the root namespace is taken under a lock, so runs side by side get their own. Nothing
leaves the machine: the root namespace routes only that /24 to the ``ctl`` veth.

Faults on the network are nftables tables of their own in a host's namespace
(:meth:`Hosts.add_table`), removed whole when the fault ends. Removing a namespace
removes its links and tables; :meth:`Hosts.remove` does that for every namespace of the
run, after its processes are killed (:func:`reap`). All of it needs root.
"""

from __future__ import annotations

import fcntl
import ipaddress
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import psutil

from agent.errors import HostError

NETWORK = ipaddress.IPv4Network("10.231.0.0/16")
"""Where each run takes its /24 of host addresses."""
LOCK_PATH = "/run/lock/unjam-hosts.lock"
TAG_ENV = "UNJAM_HOSTS_TAG"
"""Environment variable naming the run that started a process: how :func:`reap` and
:func:`leftover_processes` find every process of a run, in a namespace or not."""
NS_PREFIX = "unjam-"
COMMAND_TIMEOUT_S = 30.0
"""Deadline for one ``ip`` or ``nft`` command [s] (a loaded machine)."""


def require_root(what: str = "unjam chaos") -> None:
    """:class:`HostError` in one line unless this process is root and has ``ip`` and ``nft``."""
    if os.geteuid() != 0:
        raise HostError(command=what, problem="needs root (it makes network namespaces, veth "
                        "links and nftables rules); run it as root")  # fmt: skip
    for tool, package in (("ip", "iproute2"), ("nft", "nftables")):
        if shutil.which(tool) is None:
            raise HostError(command=what, problem=f"needs {tool!r}: apt-get install {package}")


def run(argv: Sequence[str], *, stdin: str | None = None, check: bool = True) -> str:
    """Run ``argv`` (an ``ip`` or ``nft`` command), its stdout; :class:`HostError` with its
    stderr when it fails and ``check``."""
    try:
        done = subprocess.run(list(argv), input=stdin, capture_output=True, text=True,
                              timeout=COMMAND_TIMEOUT_S, check=False)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise HostError(command=" ".join(argv), problem=str(exc)) from None
    if check and done.returncode != 0:
        raise HostError(command=" ".join(argv), problem=done.stderr.strip() or
                        f"exit status {done.returncode}")  # fmt: skip
    return done.stdout


@dataclass(frozen=True, slots=True)
class Host:
    """One test host: ``name`` (``hub``, ``h1`` ...), its namespace and its address on the
    fleet's bridge."""

    name: str
    netns: str
    address: str

    def exec(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside this host's namespace (``ip netns exec`` execs it: the process
        started is the program itself, and signals reach it)."""
        return ["ip", "netns", "exec", self.netns, *argv]


def namespaces(prefix: str = NS_PREFIX) -> list[str]:
    """The network namespaces whose name starts with ``prefix``."""
    names = [line.split()[0] for line in run(["ip", "netns", "list"], check=False).splitlines()
             if line.strip()]  # fmt: skip
    return [n for n in names if n.startswith(prefix)]


@contextmanager
def _locked() -> Iterator[None]:
    os.makedirs(os.path.dirname(LOCK_PATH), exist_ok=True)
    with open(LOCK_PATH, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _ctl_name(tag: str) -> str:
    """The root namespace's end of run ``tag``'s ``ctl`` veth (at most 15 characters)."""
    return f"uj{tag.removeprefix(NS_PREFIX).replace('-', 'n')}"[:15]


def _free_subnet() -> ipaddress.IPv4Network:
    used = set()
    for match in re.finditer(r"inet (\d+\.\d+\.\d+\.\d+)/", run(["ip", "-4", "-o", "addr"])):
        address = ipaddress.IPv4Address(match.group(1))
        if address in NETWORK:
            used.add(ipaddress.IPv4Network(f"{address}/24", strict=False))
    for subnet in NETWORK.subnets(new_prefix=24):
        if subnet not in used:
            return subnet
    raise HostError(command="ip addr", problem=f"every /24 of {NETWORK} is in use")


@dataclass(frozen=True, slots=True)
class Hosts:
    """A hub and ``len(agents)`` agent hosts (see the module docstring); made by
    :meth:`create`, removed by :meth:`remove` (or by :func:`reap` from another process)."""

    tag: str
    hub: Host
    agents: tuple[Host, ...]
    ctl_link: str
    ctl_address: str

    @property
    def all(self) -> tuple[Host, ...]:
        return (self.hub, *self.agents)

    def host(self, name: str) -> Host:
        for h in self.all:
            if h.name == name:
                return h
        raise KeyError(name)

    @classmethod
    def create(cls, tag: str, count: int) -> Hosts:
        """Make the hub and ``count`` agent hosts of run ``tag``; on any failure what was
        made is removed and :class:`HostError` raised."""
        hub_ns = f"{tag}-hub"
        ctl = _ctl_name(tag)
        with _locked():
            subnet = _free_subnet()
            base = subnet.network_address
            hosts = cls(tag=tag, hub=Host("hub", hub_ns, str(base + 1)),
                        agents=tuple(Host(f"h{k}", f"{tag}-h{k}", str(base + 1 + k))
                                     for k in range(1, count + 1)),
                        ctl_link=ctl, ctl_address=str(base + 254))  # fmt: skip
            try:
                hosts._make(subnet.prefixlen)
            except BaseException:
                hosts.remove()
                raise
        return hosts

    def _make(self, prefix: int) -> None:
        hub = self.hub
        for h in self.all:
            run(["ip", "netns", "add", h.netns])
            run(h.exec(["ip", "link", "set", "lo", "up"]))
        run(hub.exec(["ip", "link", "add", "br0", "type", "bridge"]))
        run(hub.exec(["ip", "addr", "add", f"{hub.address}/{prefix}", "dev", "br0"]))
        run(hub.exec(["ip", "link", "set", "br0", "up"]))
        for h in self.agents:
            run(["ip", "link", "add", "name", "eth0", "netns", h.netns, "type", "veth", "peer",
                 "name", h.name, "netns", hub.netns])  # fmt: skip
            run(hub.exec(["ip", "link", "set", h.name, "master", "br0", "up"]))
            run(h.exec(["ip", "addr", "add", f"{h.address}/{prefix}", "dev", "eth0"]))
            run(h.exec(["ip", "link", "set", "eth0", "up"]))
        run(["ip", "link", "add", "name", self.ctl_link, "type", "veth", "peer", "name", "ctl",
             "netns", hub.netns])  # fmt: skip
        run(hub.exec(["ip", "link", "set", "ctl", "master", "br0", "up"]))
        run(["ip", "addr", "add", f"{self.ctl_address}/{prefix}", "dev", self.ctl_link])
        run(["ip", "link", "set", self.ctl_link, "up"])

    def add_table(self, host: Host, table: str, rules_in: Sequence[str],
                  rules_out: Sequence[str]) -> None:  # fmt: skip
        """An nftables table ``table`` in ``host``'s namespace whose input and output
        chains hold ``rules_in`` and ``rules_out`` (nft rule syntax)."""
        body = "\n".join([
            f"table inet {table} {{",
            "  chain input { type filter hook input priority 0; policy accept;",
            *[f"    {r}" for r in rules_in], "  }",
            "  chain output { type filter hook output priority 0; policy accept;",
            *[f"    {r}" for r in rules_out], "  }",
            "}", ""])  # fmt: skip
        run(host.exec(["nft", "-f", "-"]), stdin=body)

    def delete_table(self, host: Host, table: str) -> None:
        run(host.exec(["nft", "delete", "table", "inet", table]), check=False)

    def remove(self) -> None:
        """Kill every process in the run's namespaces and remove them (and the ``ctl``
        link, which goes with the hub's)."""
        reap(self.tag)


def _kill_all(pids: set[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def processes_of(tag: str) -> set[int]:
    """Processes of run ``tag``: those in its namespaces and those whose environment
    names it (:data:`TAG_ENV`), but never this one."""
    pids: set[int] = set()
    for ns in namespaces(f"{tag}-"):
        pids.update(int(p) for p in run(["ip", "netns", "pids", ns], check=False).split()
                    if p.isdigit())  # fmt: skip
    for proc in psutil.process_iter():
        try:
            if proc.environ().get(TAG_ENV) == tag:
                pids.add(proc.pid)
        except (psutil.Error, OSError):
            continue
    pids.discard(os.getpid())
    return pids


def _alive(pid: int) -> bool:
    try:
        return bool(psutil.Process(pid).status() != psutil.STATUS_ZOMBIE)
    except psutil.Error:
        return False


def reap(tag: str, timeout_s: float = 10.0) -> tuple[int, int]:
    """Kill every process of run ``tag`` (SIGKILL; a stopped one dies too), wait until
    they are gone, then delete its namespaces: (processes killed, namespaces removed)."""
    pids = processes_of(tag)
    _kill_all(pids)
    end = time.monotonic() + timeout_s
    while any(_alive(p) for p in pids) and time.monotonic() < end:
        time.sleep(0.05)
    removed = 0
    for ns in namespaces(f"{tag}-"):
        run(["ip", "netns", "delete", ns], check=False)
        removed += 1
    # the ctl link went with the hub's namespace, if that was made
    run(["ip", "link", "delete", _ctl_name(tag)], check=False)
    return len(pids), removed


def leftover_processes(tag: str) -> int:
    """How many processes of run ``tag`` still live (zombies not counted)."""
    return sum(1 for p in processes_of(tag) if _alive(p))


def leftover_namespaces(tag: str) -> int:
    return len(namespaces(f"{tag}-"))


__all__ = ["TAG_ENV", "Host", "Hosts", "leftover_namespaces", "leftover_processes",
           "namespaces", "processes_of", "reap", "require_root", "run"]  # fmt: skip
