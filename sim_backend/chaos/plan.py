"""Chaos plans: a scenario, the hosts it runs on, and the faults (nemeses) to inject.

A plan is a TOML file; every problem fails at load time with
:class:`~agent.errors.ConfigError` naming the file and the field (``faults[2].end_s``),
as scenario files do, and unknown keys are errors too::

    name = "partition-host"       # optional (default: the file's stem)
    description = "..."           # optional
    scenario = "circle20"         # shipped name, or a path relative to this file
    robots = 20                   # optional: only the first N robots
    duration_s = 150              # optional: give up after this long (default: the
                                  # scenario's steps*dt plus the faults' span)

    [topology]
    hosts = 4                     # agent hosts; robots are placed in contiguous blocks
    routers = "mesh"              # each agent host its own router meshed to the hub's,
                                  # or "clients": the agents are clients of the hub's
    transport = "tcp"             # host-hub links over "tcp" or "udp"

    [[faults]]
    kind = "partition"            # see FAULT_KINDS
    start_s = 10.0                # from the run's start (every agent alive) [s]
    end_s = 20.0                  # when it is healed / undone [s]
    target = "host:1"             # or a list; see below
    other = ["hub", "host:2"]     # partition only: the other side (default: all others)

Faults and their fields:

- ``loss``: ``loss`` (share of packets dropped each way, nftables in the target's
  namespace); targets ``host:K``, ``hub`` (every host's link, at the hub) or ``all``;
- ``latency`` (``delay_ms``, ``jitter_ms``), ``bandwidth`` (``kbit_s`` for the link, or
  ``kbit_s_per_robot`` times the robots on the host) and ``reset`` (every TCP
  connection of the link reset, and new ones too, until the end): Toxiproxy on each
  host's TCP link to the hub; targets ``host:K`` or ``all``;
- ``partition``: the target hosts (``host:K``, ``hub``) cut from ``other``, then healed;
- ``pause`` (SIGSTOP, SIGCONT at the end), ``kill`` (SIGKILL for good: no ``end_s``),
  ``restart`` (SIGKILL, started again at the end): targets ``robot:N`` (its agent),
  ``host:K`` (its agents), ``all`` (every agent), ``backend``, ``router:hub``,
  ``router:K`` (host K's router, ``routers = "mesh"``), and ``recorder`` for ``pause``
  only (a recorder killed would end the run's log);
- ``clock``: ``offset_ms`` added to the clocks of every process on ``host:K``
  (libfaketime), from ``start_s`` to ``end_s``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from agent.errors import ConfigError
from agent.scenario import Scenario, load_scenario, resolve

FAULT_KINDS = ("loss", "latency", "bandwidth", "reset", "partition", "pause", "kill",
               "restart", "clock")  # fmt: skip
PROXY_KINDS = frozenset({"latency", "bandwidth", "reset"})
"""Faults injected through Toxiproxy (TCP links only)."""
PROCESS_KINDS = frozenset({"pause", "kill", "restart"})
ROUTER_MODES = ("mesh", "clients")
TRANSPORTS = ("tcp", "udp")
SERVICES = ("backend", "recorder")

_FIELDS: dict[str, frozenset[str]] = {
    "loss": frozenset({"loss"}),
    "latency": frozenset({"delay_ms", "jitter_ms"}),
    "bandwidth": frozenset({"kbit_s", "kbit_s_per_robot"}),
    "reset": frozenset(),
    "partition": frozenset({"other"}),
    "pause": frozenset(),
    "kill": frozenset(),
    "restart": frozenset(),
    "clock": frozenset({"offset_ms"}),
}
_COMMON = frozenset({"kind", "start_s", "end_s", "target"})


@dataclass(frozen=True, kw_only=True, slots=True)
class Topology:
    """The hosts a plan runs on (see the module docstring)."""

    hosts: int = 2
    routers: Literal["mesh", "clients"] = "mesh"
    transport: Literal["tcp", "udp"] = "tcp"

    def __post_init__(self) -> None:
        if not 1 <= self.hosts <= 200:
            raise ConfigError(field="topology.hosts", problem=f"{self.hosts} is not in 1..200")
        if self.routers not in ROUTER_MODES:
            raise ConfigError(field="topology.routers",
                              problem=f"{self.routers!r} is not one of {ROUTER_MODES}")
        if self.transport not in TRANSPORTS:
            raise ConfigError(field="topology.transport",
                              problem=f"{self.transport!r} is not one of {TRANSPORTS}")

    def placement(self, robot_ids: list[int]) -> dict[int, int]:
        """Robot id -> its agent host (1..hosts), in contiguous blocks as even as can be."""
        n = len(robot_ids)
        return {rid: 1 + (k * self.hosts) // n for k, rid in enumerate(robot_ids)}


@dataclass(frozen=True, kw_only=True, slots=True)
class Fault:
    """One nemesis: ``kind`` on ``target`` from ``start_s`` to ``end_s`` [s from the run's
    start]; the fields of its kind (module docstring), the others at their defaults."""

    kind: str
    start_s: float
    end_s: float | None
    target: tuple[str, ...]
    loss: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    kbit_s: float | None = None
    kbit_s_per_robot: float | None = None
    offset_ms: float = 0.0
    other: tuple[str, ...] = ()

    @property
    def until_s(self) -> float:
        """When the fault is over (a ``kill`` is over once done)."""
        return self.start_s if self.end_s is None else self.end_s

    def label(self) -> str:
        """``kind target [figures] start-end s``, for tables and the log's events."""
        what = ""
        if self.kind == "loss":
            what = f" {self.loss:.0%}"
        elif self.kind == "clock":
            what = f" {self.offset_ms:+g} ms"
        elif self.kind == "latency":
            what = f" {self.delay_ms:g}±{self.jitter_ms:g} ms"
        elif self.kind == "bandwidth":
            what = (f" {self.kbit_s:g} kbit/s" if self.kbit_s is not None
                    else f" {self.kbit_s_per_robot:g} kbit/s/robot")
        side = f" | {','.join(self.other)}" if self.other else ""
        span = f"@{self.start_s:g}s" if self.end_s is None else f"@{self.start_s:g}-{self.end_s:g}s"
        return f"{self.kind} {','.join(self.target)}{side}{what} {span}"


@dataclass(frozen=True, kw_only=True, slots=True)
class Plan:
    """A validated chaos plan; ``scenario`` loaded (its first ``robots``)."""

    name: str
    description: str
    scenario: Scenario
    scenario_path: Path
    topology: Topology
    faults: tuple[Fault, ...]
    duration_s: float | None = None
    source: str = ""
    robots: int | None = None

    @property
    def uses_proxy(self) -> bool:
        return any(f.kind in PROXY_KINDS for f in self.faults)

    @property
    def clock_hosts(self) -> frozenset[int]:
        """Agent hosts whose processes run under libfaketime."""
        return frozenset(int(t.split(":")[1]) for f in self.faults if f.kind == "clock"
                         for t in f.target)  # fmt: skip

    @property
    def faults_end_s(self) -> float:
        return max((f.until_s for f in self.faults), default=0.0)


def _number(value: Any, name: str, *, low: float = 0.0, high: float = math.inf,
            integer: bool = False) -> float:  # fmt: skip
    if isinstance(value, bool) or not isinstance(value, int | float) or (
            integer and not isinstance(value, int)):  # fmt: skip
        what = "an integer" if integer else "a number"
        raise ConfigError(field=name, problem=f"{value!r} is not {what}")
    if not (math.isfinite(value) and low <= value <= high):
        raise ConfigError(field=name, problem=f"{value!r} is not in [{low:g}, {high:g}]")
    return float(value)


def _unknown(table: Mapping[str, Any], allowed: frozenset[str], where: str) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise ConfigError(field=f"{where}{extra[0]}" if where else extra[0],
                          problem=f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _targets(value: Any, name: str) -> tuple[str, ...]:
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items or not all(isinstance(t, str) for t in items):
        raise ConfigError(field=name, problem=f"{value!r} is not a target or a list of them")
    return tuple(items)


def _check_target(kind: str, target: str, name: str, topology: Topology,
                  robot_ids: set[int]) -> None:  # fmt: skip
    head, _, tail = target.partition(":")
    hosts = f"1..{topology.hosts}"

    def host_number() -> None:
        if not (tail.isdecimal() and 1 <= int(tail) <= topology.hosts):
            raise ConfigError(field=name, problem=f"{target!r}: no such host (hosts {hosts})")

    allowed: tuple[str, ...]
    if kind in PROCESS_KINDS:
        allowed = ("robot:N", "host:K", "all", "backend", "recorder", "router:hub", "router:K")
        if head == "robot" and tail.lstrip("-").isdecimal():
            if int(tail) not in robot_ids:
                raise ConfigError(field=name, problem=f"{target!r}: no such robot in the run")
            return
        if head in ("host",):
            return host_number()
        if target == "recorder" and kind != "pause":
            raise ConfigError(field=name, problem="the recorder can only be paused: killed, "
                              "the run's log would end there (or be split in two)")
        if target in ("all", *SERVICES, "router:hub"):
            return
        if head == "router":
            if topology.routers != "mesh":
                raise ConfigError(field=name, problem=f"{target!r}: agent hosts have no router "
                                  "of their own unless topology.routers = \"mesh\"")  # fmt: skip
            return host_number()
    elif kind == "clock":
        allowed = ("host:K",)
        if head == "host":
            return host_number()
    elif kind == "partition":
        allowed = ("host:K", "hub")
        if target == "hub":
            return
        if head == "host":
            return host_number()
    else:
        allowed = ("host:K", "all") if kind in PROXY_KINDS else ("host:K", "hub", "all")
        if target in allowed:
            return
        if head == "host":
            return host_number()
    raise ConfigError(field=name, problem=f"{target!r} is not a target of {kind!r} "
                      f"(one of {', '.join(allowed)})")  # fmt: skip


def _fault(raw: Any, where: str, topology: Topology, robot_ids: set[int]) -> Fault:
    if not isinstance(raw, dict):
        raise ConfigError(field=where, problem="is not a table")
    kind = raw.get("kind")
    if kind not in FAULT_KINDS:
        raise ConfigError(field=f"{where}.kind",
                          problem=f"{kind!r} is not one of {', '.join(FAULT_KINDS)}")
    _unknown(raw, _COMMON | _FIELDS[kind], f"{where}.")
    for key in ("start_s", "target"):
        if key not in raw:
            raise ConfigError(field=f"{where}.{key}", problem="is required")
    start = _number(raw["start_s"], f"{where}.start_s")
    end: float | None = None
    if kind == "kill":
        if "end_s" in raw:
            raise ConfigError(field=f"{where}.end_s", problem="a kill is for good: give no end_s "
                              "(kind = \"restart\" starts it again)")  # fmt: skip
    else:
        if "end_s" not in raw:
            raise ConfigError(field=f"{where}.end_s", problem="is required")
        end = _number(raw["end_s"], f"{where}.end_s")
        if not end > start:
            raise ConfigError(field=f"{where}.end_s", problem=f"{end:g} is not after start_s "
                              f"{start:g}")  # fmt: skip
    targets = _targets(raw["target"], f"{where}.target")
    for t in targets:
        _check_target(kind, t, f"{where}.target", topology, robot_ids)
    values: dict[str, Any] = {}
    if kind == "loss":
        values["loss"] = _number(raw.get("loss"), f"{where}.loss", high=1.0)
    elif kind == "latency":
        values["delay_ms"] = _number(raw.get("delay_ms"), f"{where}.delay_ms", high=60_000)
        values["jitter_ms"] = _number(raw.get("jitter_ms", 0.0), f"{where}.jitter_ms",
                                      high=60_000)  # fmt: skip
    elif kind == "bandwidth":
        given = [k for k in ("kbit_s", "kbit_s_per_robot") if k in raw]
        if len(given) != 1:
            raise ConfigError(field=f"{where}.kbit_s", problem="give exactly one of kbit_s "
                              "and kbit_s_per_robot")  # fmt: skip
        values[given[0]] = _number(raw[given[0]], f"{where}.{given[0]}", low=8.0)
    elif kind == "clock":
        values["offset_ms"] = _number(raw.get("offset_ms"), f"{where}.offset_ms",
                                      low=-3_600_000, high=3_600_000)  # fmt: skip
    elif kind == "partition":
        other = _targets(raw["other"], f"{where}.other") if "other" in raw else ()
        for t in other:
            _check_target(kind, t, f"{where}.other", topology, robot_ids)
        if set(other) & set(targets):
            raise ConfigError(field=f"{where}.other", problem="a host is on both sides")
        values["other"] = other
    return Fault(kind=kind, start_s=start, end_s=end, target=targets, **values)


def parse_plan(data: Mapping[str, Any], *, path: Path, robots: int | None = None) -> Plan:
    """The plan of TOML ``data`` read from ``path``; ``robots`` overrides its ``robots``."""
    from agent.runtime.process_support import first_robots

    allowed = frozenset({"name", "description", "scenario", "robots", "duration_s",
                         "topology", "faults"})  # fmt: skip
    _unknown(data, allowed, "")
    if not isinstance(data.get("scenario"), str):
        raise ConfigError(field="scenario", problem="is required: a shipped name or a path")
    name = data.get("name", path.stem)
    description = data.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise ConfigError(field=key, problem=f"{value!r} is not a string")
    given = data["scenario"]
    local = (path.parent / given)
    scenario_path = local if local.suffix == ".toml" and local.exists() else resolve(given)
    count = robots if robots is not None else data.get("robots")
    if count is not None:
        count = int(_number(count, "robots", low=1, integer=True))
    scenario = first_robots(load_scenario(scenario_path), count)
    topo_raw = data.get("topology", {})
    if not isinstance(topo_raw, dict):
        raise ConfigError(field="topology", problem="is not a table")
    _unknown(topo_raw, frozenset({"hosts", "routers", "transport"}), "topology.")
    hosts = int(_number(topo_raw.get("hosts", 2), "topology.hosts", low=1, integer=True))
    topology = Topology(hosts=hosts, routers=topo_raw.get("routers", "mesh"),
                        transport=topo_raw.get("transport", "tcp"))  # fmt: skip
    if topology.hosts > len(scenario.robots):
        raise ConfigError(field="topology.hosts", problem=f"{hosts} hosts for "
                          f"{len(scenario.robots)} robots: each host needs one")  # fmt: skip
    faults_raw = data.get("faults", [])
    if not isinstance(faults_raw, list):
        raise ConfigError(field="faults", problem="is not an array of tables ([[faults]])")
    ids = {r.id for r in scenario.robots}
    faults = tuple(_fault(f, f"faults[{k}]", topology, ids) for k, f in enumerate(faults_raw))
    for k, f in enumerate(faults):
        if f.kind in PROXY_KINDS and topology.transport != "tcp":
            raise ConfigError(field=f"faults[{k}].kind", problem=f"{f.kind!r} goes through "
                              "Toxiproxy, on TCP links only (topology.transport = \"tcp\")")
    duration = data.get("duration_s")
    if duration is not None:
        duration = _number(duration, "duration_s", low=1.0)
    return Plan(name=name, description=description, scenario=scenario,
                scenario_path=scenario_path, topology=topology, faults=faults,
                duration_s=duration, source=str(path), robots=count)  # fmt: skip


def load_plan(path: str | Path, *, robots: int | None = None) -> Plan:
    """The plan in TOML file ``path`` (a shipped plan's name also works); every problem a
    :class:`ConfigError` naming the file and field."""
    file = resolve_plan(path)
    try:
        with open(file, "rb") as f:
            data = tomllib.load(f)
    except OSError as exc:
        raise ConfigError(field="plan", problem=f"cannot read: {exc.strerror or exc}",
                          path=str(file)) from None  # fmt: skip
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(field="plan", problem=f"not valid TOML: {exc}", path=str(file)) from None
    try:
        return parse_plan(data, path=file, robots=robots)
    except ConfigError as exc:
        if exc.path is not None:  # the scenario's own error, naming its file
            raise
        raise exc.in_file(str(file)) from None


PLANS_DIR = Path(__file__).with_name("plans")


def shipped_plans() -> list[Path]:
    """The shipped matrix's plans, by name."""
    return sorted(PLANS_DIR.glob("*.toml"))


def resolve_plan(name: str | Path) -> Path:
    """A plan file: ``name`` as a path if it exists, else the shipped plan of that name."""
    path = Path(name)
    if path.exists() or (path.suffix == ".toml" and path.parent != Path()):
        return path
    shipped = PLANS_DIR / f"{path.name.removesuffix('.toml')}.toml"
    return shipped if shipped.exists() else path


__all__ = ["FAULT_KINDS", "PROCESS_KINDS", "PROXY_KINDS", "Fault", "Plan", "Topology",
           "load_plan", "parse_plan", "resolve_plan", "shipped_plans"]  # fmt: skip
