"""Running a chaos plan: a fleet on test hosts, its faults on schedule, and what it did.

Start-up, in order, each step waiting (with a generous deadline) for the one before:

1. the reaper (:mod:`sim_backend.chaos.reaper`), before anything it would remove exists;
2. the hosts (:class:`~sim_backend.chaos.netns.Hosts`): a hub and ``topology.hosts``
   agent hosts;
3. with Toxiproxy faults in the plan, its server in the hub and one proxy per host;
4. the hub's router (``unjam router``, every address of the hub, TCP and, with
   ``transport = "udp"``, UDP), then this process's own Zenoh session, a client of it
   over the ``ctl`` link, which follows the run (:class:`FleetMonitor`);
5. the recorder and the sim backend in the hub, clients of its router on its loopback;
6. with ``routers = "mesh"``, each agent host's router (on its loopback, connected to the
   hub's router, or to its proxy); then every agent, a client of its host's router (or,
   with ``routers = "clients"``, of the hub's).

The run starts (``RunInfo``, ``RUN_STARTED``) once every agent is alive; faults begin
and end on schedule from then, each announced on the bus (``FAULT_STARTED``,
``FAULT_ENDED``; the recorder logs them and ``unjam report`` draws their windows). It
ends when every faults is over and every robot not removed by the plan has done its
task by the ground truth, or when the duration ends, or on SIGINT/SIGTERM, or when a
process that no fault touched died. Then every fault still on is undone, the agents,
the hosts' routers, the backend, the recorder, the hub's router and the proxy are
stopped in that order, and the reaper removes what is left (everything, after a
SIGKILL of this process).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.errors import ConfigError, HostError
from agent.runtime import recorder
from agent.runtime.process_support import PARENT_ENV, wait_until
from agent.runtime.shutdown import ShutdownSignal
from agent.runtime.zenoh_config import (
    FLEET_LINK_CFG,
    FLEET_ZENOH_RUNTIME,
    ROUTER_ZENOH_RUNTIME,
    ZenohSettings,
    open_session,
)
from agent.wire import keys
from agent.wire.messages import NO_ROBOT, Event, EventKind, RunInfo
from sim_backend import backend_process
from sim_backend.fleet.monitor import FleetMonitor

from . import netns
from .faults import Fleet, Nemesis, clock_files, fleet_env
from .netns import Host, Hosts
from .plan import Plan
from .procs import HostProcess
from .reaper import Reaper
from .report import Cell, cell_of
from .toxiproxy import API_PORT, ToxiproxyApi, server_binary

log = logging.getLogger(__name__)

ROUTER_PORT = 7447
"""Every router's port (each host has its own port space)."""
PROXY_PORT = 17000
"""Host K's proxy listens on the hub's ``PROXY_PORT + K``."""
READY_TIMEOUT_S = 90.0
"""Deadline for each start-up step on a loaded machine [s]."""
STOP_GRACE_S = 5.0
EVENT_WAIT_S = 10.0
"""How long the end of a restart of the hub's router waits for the agents to be heard
again before it is announced [s]."""
LAST_WORDS_S = 1.0
_RUN_COUNTER = [0]


@dataclass(frozen=True, kw_only=True, slots=True)
class ChaosOptions:
    """How a plan runs: where its log goes, the agents' and the backend's rates."""

    out_dir: Path = Path("runs")
    rate_hz: float = 20.0
    mocap_hz: float = 50.0
    fleet: str = keys.DEFAULT_FLEET
    python: str = sys.executable
    progress: bool = False
    tag: str | None = None
    """The run's tag, which names its namespaces (default: :func:`new_tag`)."""


@dataclass(kw_only=True, slots=True)
class _Run:
    plan: Plan
    options: ChaosOptions
    tag: str
    log_dir: Path
    mcap: Path
    hosts: Hosts | None = None
    fleet: Fleet | None = None
    nemesis: Nemesis | None = None
    proxy: HostProcess | None = None
    fault_times_ns: list[tuple[int, int | None]] = field(default_factory=list)
    """Each fault's (begin, end) wall-clock time [ns] (end ``None``: not ended)."""


def new_tag() -> str:
    """A run tag unique on this machine for as long as this process lives."""
    _RUN_COUNTER[0] += 1
    return f"{netns.NS_PREFIX}{os.getpid()}-{_RUN_COUNTER[0]}"


def run_plan(plan: Plan, options: ChaosOptions | None = None,
             stop: threading.Event | None = None) -> Cell:  # fmt: skip
    """Run ``plan`` on test hosts (see the module docstring); its report cell.

    :class:`~agent.errors.HostError` (before anything starts) without root, ``ip`` or
    ``nft``; ``stop`` ends the run early (SIGINT/SIGTERM set it from the main thread).
    """
    options = options or ChaosOptions()
    netns.require_root()
    if plan.clock_hosts:
        from .faults import libfaketime

        libfaketime()  # missing: said before anything starts
    binary = server_binary() if plan.uses_proxy else None
    os.environ.setdefault("ZENOH_RUNTIME", ROUTER_ZENOH_RUNTIME)
    name = f"{plan.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    out = options.out_dir
    try:
        out.mkdir(parents=True, exist_ok=True)
        for k in range(2, 1000):
            if not ((out / f"{name}.mcap").exists() or (out / f"{name}-logs").exists()):
                break
            name = f"{plan.name}-{time.strftime('%Y%m%d-%H%M%S')}-{k}"
        log_dir = out / f"{name}-logs"
        log_dir.mkdir()
    except OSError as exc:
        raise ConfigError(field="--out", problem=f"cannot make the run's directory: "
                          f"{exc.strerror or exc}", path=str(exc.filename or out)) from None
    run = _Run(plan=plan, options=options, tag=options.tag or new_tag(), log_dir=log_dir,
               mcap=out / f"{name}.mcap")  # fmt: skip
    signals = ShutdownSignal(event=stop)
    if threading.current_thread() is threading.main_thread():
        signals.install()
    try:
        return _run(run, binary, signals.event)
    finally:
        signals.restore()


def _client(*endpoints: str, cfg: tuple[tuple[str, str], ...] = ()) -> list[str]:
    return ZenohSettings.client_of(*endpoints, cfg=cfg).to_args()


def _run(run: _Run, proxy_binary: Path | None, stop: threading.Event) -> Cell:
    plan, options, log_dir = run.plan, run.options, run.log_dir
    reaper = Reaper(run.tag, log_dir / "reaper.log", options.python)
    started = time.monotonic()
    reason = "interrupted"
    startup_s = 0.0
    codes: dict[str, int | None] = {}
    monitor: FleetMonitor | None = None
    transport: Any = None
    info: RunInfo | None = None
    try:
        try:
            run.hosts = hosts = Hosts.create(run.tag, plan.topology.hosts)
            base_env = {PARENT_ENV: str(os.getpid()), netns.TAG_ENV: run.tag,
                        "ZENOH_RUNTIME": FLEET_ZENOH_RUNTIME}  # fmt: skip
            router_env = dict(base_env, ZENOH_RUNTIME=ROUTER_ZENOH_RUNTIME)
            api = _start_proxy(run, proxy_binary, base_env) if proxy_binary else None
            clocks = clock_files(plan, log_dir)
            fleet = run.fleet = _make_fleet(run, base_env, router_env, clocks)
            run.nemesis = Nemesis(plan=plan, hosts=hosts, fleet=fleet, proxy=api,
                                  clock_files=clocks)  # fmt: skip
            fleet.hub_router.start()
            from agent.runtime.zenoh_transport import ZenohTransport

            hub_tcp = f"tcp/{hosts.hub.address}:{ROUTER_PORT}"
            transport = ZenohTransport(_open_monitor_session(hub_tcp, fleet.hub_router, stop))
            ids = [r.id for r in plan.scenario.robots]
            monitor = FleetMonitor(transport, options.fleet, ids, follow_states=False,
                                   scenario=plan.scenario)  # fmt: skip
            _start_services(run, monitor, transport, stop)
            for proc in fleet.host_routers.values():
                proc.start()
            for proc in fleet.agents.values():
                proc.start()
            every = set(ids)
            everything = [fleet.hub_router, fleet.recorder, fleet.backend,
                          *fleet.host_routers.values(), *fleet.agents.values()]
            if not wait_until(lambda: every <= monitor.alive, READY_TIMEOUT_S, stop,
                          also=everything):  # fmt: skip
                dead = [p.name for p in everything if not p.alive()]
                raise _Abort(f"not every agent came up (exited: {', '.join(dead) or 'none'}; "
                             f"see {log_dir})")
            startup_s = time.monotonic() - started
            info = RunInfo(stamp_ns=time.time_ns(), run_id=run.mcap.stem,
                           scenario=plan.scenario.name, n_robots=len(ids),
                           shaping=plan.scenario.shaping, seed=plan.scenario.seed,
                           params_json=json.dumps({
                               "method": plan.scenario.method, "rate_hz": options.rate_hz,
                               "mocap_hz": options.mocap_hz, "plan": plan.name,
                               "hosts": plan.topology.hosts, "routers": plan.topology.routers,
                               "transport": plan.topology.transport,
                               "faults": [f.label() for f in plan.faults],
                               "source": str(plan.scenario_path)}))  # fmt: skip
            transport.publish(keys.run_key(options.fleet), info.encode())
            _event(transport, options.fleet, EventKind.RUN_STARTED, info.run_id)
            reason = _follow(run, monitor, transport, stop)
            _event(transport, options.fleet, EventKind.RUN_ENDED, reason)
        except _Abort as exc:
            reason = "interrupted" if stop.is_set() else f"failed: {exc}"
        except HostError as exc:
            reason = f"failed: {exc}"
        finally:
            _undo_faults(run, transport)
            codes = _stop_all(run, monitor)
            if monitor is not None:
                monitor.close()
            if transport is not None:
                transport.close()
    finally:
        removed = reaper.finish()
    leftovers = (netns.leftover_processes(run.tag), netns.leftover_namespaces(run.tag))
    if removed.get("processes"):
        log.warning("the reaper killed %d processes left behind", removed["processes"])
    return cell_of(run.plan, mcap=run.mcap, stats=log_dir / "recorder-stats.json",
                   reason=reason, startup_s=startup_s, start_ns=None if info is None else
                   info.stamp_ns, fault_times_ns=run.fault_times_ns,
                   removed=run.nemesis.removed if run.nemesis else set(),
                   leftovers=leftovers, exit_codes=codes)  # fmt: skip


class _Abort(Exception):
    """A start-up step failed; the run stops cleanly and says which."""


def _event(transport: Any, fleet: str, kind: EventKind, detail: str, *,
           robot: int | None = None, value: float = 0.0) -> None:  # fmt: skip
    event = Event(robot_id=NO_ROBOT if robot is None else robot, stamp_ns=time.time_ns(),
                  kind=kind, value=value, detail=detail)  # fmt: skip
    transport.publish(keys.event_key(fleet, robot), event.encode())


def _start_proxy(run: _Run, binary: Path, env: dict[str, str]) -> ToxiproxyApi:
    assert run.hosts is not None
    hub = run.hosts.hub
    run.proxy = HostProcess("toxiproxy", hub, [str(binary), "-host", "0.0.0.0", "-port",
                                               str(API_PORT)], run.log_dir, env)  # fmt: skip
    run.proxy.start()
    api = ToxiproxyApi(hub.address)
    api.wait_ready(READY_TIMEOUT_S, alive=run.proxy.alive)
    for host in run.hosts.agents:
        k = int(host.name[1:])
        api.proxy(host.name, f"{hub.address}:{PROXY_PORT + k}", f"127.0.0.1:{ROUTER_PORT}")
    return api


def _hub_endpoint(run: _Run, host: Host) -> str:
    """Where ``host`` reaches the hub's router: its proxy, or the router itself."""
    assert run.hosts is not None
    hub = run.hosts.hub.address
    if run.proxy is not None:
        return f"tcp/{hub}:{PROXY_PORT + int(host.name[1:])}"
    return f"{run.plan.topology.transport}/{hub}:{ROUTER_PORT}"


def _make_fleet(run: _Run, env: dict[str, str], router_env: dict[str, str],
                files: dict[int, Path]) -> Fleet:  # fmt: skip
    plan, options, log_dir = run.plan, run.options, run.log_dir
    assert run.hosts is not None
    hub = run.hosts.hub
    runtime = [options.python, "-m", "agent.runtime.cli"]
    world = [options.python, "-m", "sim_backend.fleet.cli"]
    fleet_arg = ["--fleet", options.fleet]
    path = str(plan.scenario_path)
    robots = ["--robots", str(len(plan.scenario.robots))]
    listen = ["--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"]
    if plan.topology.transport == "udp":
        listen += ["--listen", f"udp/0.0.0.0:{ROUTER_PORT}"]
    local = f"tcp/127.0.0.1:{ROUTER_PORT}"
    hub_router = HostProcess("router-hub", hub, [*runtime, "router", *listen, *fleet_arg],
                             log_dir, router_env)  # fmt: skip
    rec = HostProcess("recorder", hub, [
        *runtime, "record", "--out", str(run.mcap.resolve()), "--scenario", path, *robots,
        "--stats-out", str((log_dir / "recorder-stats.json").resolve()), *fleet_arg,
        *_client(local)], log_dir, env)  # fmt: skip
    backend = HostProcess("sim-backend", hub, [
        *world, "sim-backend", "--scenario", path, "--mocap-hz", f"{options.mocap_hz:g}",
        *robots, *fleet_arg, *_client(local)], log_dir, env)  # fmt: skip
    placement = plan.topology.placement([r.id for r in plan.scenario.robots])
    routers: dict[int, HostProcess] = {}
    mesh = plan.topology.routers == "mesh"
    for host in run.hosts.agents:
        k = int(host.name[1:])
        if mesh:
            routers[k] = HostProcess(f"router-h{k}", host, [
                *runtime, "router", "--listen", local, "--connect", _hub_endpoint(run, host),
                *fleet_arg], log_dir, fleet_env(router_env, files.get(k)))  # fmt: skip
    agents: dict[int, HostProcess] = {}
    for r in plan.scenario.robots:
        k = placement[r.id]
        host = run.hosts.agents[k - 1]
        endpoint = local if mesh else _hub_endpoint(run, host)
        agents[r.id] = HostProcess(f"agent-{r.id}", host, [
            *runtime, "agent", "--id", str(r.id), "--scenario", path, *robots,
            "--rate", f"{options.rate_hz:g}", "--method", plan.scenario.method,
            "--seed", str(r.id), "--stats-out", str((log_dir / f"agent-{r.id}-stats.json")
                                                    .resolve()),
            *fleet_arg, *_client(endpoint, cfg=FLEET_LINK_CFG)], log_dir,
            fleet_env(env, files.get(k)))  # fmt: skip
    return Fleet(agents=agents, placement=placement, backend=backend, recorder=rec,
                 hub_router=hub_router, host_routers=routers)  # fmt: skip


def _open_monitor_session(endpoint: str, router: HostProcess, stop: threading.Event) -> Any:
    import zenoh

    config = ZenohSettings.client_of(endpoint).to_config()
    end = time.monotonic() + READY_TIMEOUT_S
    while not stop.is_set():
        try:
            return open_session(config, timeout_s=1.0)
        except zenoh.ZError as exc:
            if not router.alive():
                raise _Abort(f"the hub's router exited (see {router.log_path})") from None
            if time.monotonic() > end:
                raise _Abort(f"no session with the hub's router at {endpoint}: {exc}") from None
    raise _Abort("interrupted")


def _start_services(run: _Run, monitor: FleetMonitor, transport: Any,
                    stop: threading.Event) -> None:  # fmt: skip
    fleet = run.fleet
    assert fleet is not None
    fleet.recorder.start()
    run_key = keys.run_key(run.options.fleet)
    if not wait_until(lambda: recorder.READY_DETAIL in monitor.ready or transport.matched(run_key),
                  READY_TIMEOUT_S, stop, also=[fleet.hub_router, fleet.recorder]):
        raise _Abort(f"the recorder did not start (see {fleet.recorder.log_path})")
    fleet.backend.start()
    if not wait_until(lambda: backend_process.READY_DETAIL in monitor.ready, READY_TIMEOUT_S, stop,
                  also=[fleet.hub_router, fleet.backend]):  # fmt: skip
        raise _Abort(f"the sim backend did not start (see {fleet.backend.log_path})")


def _duration_s(plan: Plan) -> float:
    if plan.duration_s is not None:
        return plan.duration_s
    world = plan.scenario.world
    return world.steps * world.dt + plan.faults_end_s


def _follow(run: _Run, monitor: FleetMonitor, transport: Any, stop: threading.Event) -> str:
    """Faults on schedule until the run's end; why it ended."""
    plan, nemesis, fleet = run.plan, run.nemesis, run.fleet
    assert nemesis is not None and fleet is not None
    t0 = time.monotonic()
    schedule = sorted([(f.start_s, 0, i) for i, f in enumerate(plan.faults)]
                      + [(f.end_s, 1, i) for i, f in enumerate(plan.faults)
                         if f.end_s is not None])  # fmt: skip
    run.fault_times_ns = [(0, None) for _ in plan.faults]
    ids = [r.id for r in plan.scenario.robots]
    duration = _duration_s(plan)
    everyone = [fleet.hub_router, fleet.recorder, fleet.backend, *fleet.host_routers.values()]
    last_print = t0
    while True:
        now = time.monotonic() - t0
        while schedule and schedule[0][0] <= now:
            _, ends, i = schedule.pop(0)
            _fault_step(run, transport, monitor, i, ends=bool(ends))
        over = not schedule
        done = monitor.done()
        if over and all(d for rid, d in zip(ids, done, strict=True) if rid not in nemesis.removed):
            return "completed"
        if now >= duration:
            return "duration"
        if stop.is_set():
            return "interrupted"
        dead = [p.name for p in everyone if not p.alive() and p.name not in nemesis.down]
        if dead:
            return f"failed: {', '.join(dead)} exited"
        if run.options.progress and now - (last_print - t0) >= 5.0:
            last_print = time.monotonic()
            at = sum(done)
            print(f"t={now:5.1f}s  at goal {at}/{len(ids)}  alive {len(monitor.alive)}",
                  file=sys.stderr, flush=True)
        stop.wait(0.05)


def _fault_step(run: _Run, transport: Any, monitor: FleetMonitor, i: int, *,
                ends: bool) -> None:  # fmt: skip
    """Begin (``ends`` false) or end fault ``i``, announced on the bus: the start before
    it begins, the end once it is over (a kill, which has no end, is over at once). The
    end of a restart of the hub's router waits (up to :data:`EVENT_WAIT_S`) until this
    session hears the agents again through it, so that the end reaches the log too."""
    nemesis, fault, fleet = run.nemesis, run.plan.faults[i], run.options.fleet
    assert nemesis is not None
    robot = nemesis.robot_of(fault)
    if ends:
        nemesis.end(i, fault)
        if "router:hub" in fault.target:
            moving = {rid for rid, p in run.fleet.agents.items() if p.name not in nemesis.down
                      } if run.fleet else set()  # fmt: skip
            wait_until(lambda: moving <= monitor.alive, EVENT_WAIT_S, threading.Event())
        run.fault_times_ns[i] = (run.fault_times_ns[i][0], time.time_ns())
        _event(transport, fleet, EventKind.FAULT_ENDED, fault.label(), robot=robot, value=i)
        log.info("fault %d ended: %s", i, fault.label())
        return
    _event(transport, fleet, EventKind.FAULT_STARTED, fault.label(), robot=robot, value=i)
    begin = time.time_ns()
    nemesis.begin(i, fault)
    run.fault_times_ns[i] = (begin, begin if fault.end_s is None else None)
    log.info("fault %d began: %s", i, fault.label())


def _undo_faults(run: _Run, transport: Any) -> None:
    """Undo every fault that began and did not end (a pause is continued, a cut healed)."""
    nemesis = run.nemesis
    if nemesis is None:
        return
    for i, (begin, end) in enumerate(run.fault_times_ns):
        fault = run.plan.faults[i]
        if begin and end is None and fault.kind != "restart":
            try:
                nemesis.end(i, fault)
            except HostError as exc:  # the reaper removes the hosts in any case
                log.warning("fault %d not undone: %s", i, exc)
            run.fault_times_ns[i] = (begin, time.time_ns())
            if transport is not None:
                _event(transport, run.options.fleet, EventKind.FAULT_ENDED, fault.label(),
                       robot=nemesis.robot_of(fault), value=i)  # fmt: skip


def _stop_all(run: _Run, monitor: FleetMonitor | None) -> dict[str, int | None]:
    """Agents first, then (once their last words are in) the hosts' routers, the backend,
    the recorder, the hub's router and the proxy."""
    codes: dict[str, int | None] = {}
    fleet = run.fleet
    if fleet is None:
        return codes

    def stop_group(procs: list[HostProcess]) -> None:
        for p in procs:
            p.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for p in procs:
            codes[p.name] = p.wait_or_kill(deadline)

    agents = list(fleet.agents.values())
    stop_group(agents)
    if monitor is not None:
        running = {rid for rid, p in fleet.agents.items() if codes.get(p.name) == 0}
        wait_until(lambda: monitor.said_goodbye(running), LAST_WORDS_S, threading.Event())
    stop_group(list(fleet.host_routers.values()))
    stop_group([fleet.backend])
    stop_group([fleet.recorder])
    stop_group([fleet.hub_router])
    if run.proxy is not None:
        stop_group([run.proxy])
    return codes


__all__ = ["ChaosOptions", "new_tag", "run_plan"]
