"""``unjam run [SCENARIO]``: a whole fleet as separate processes on this machine.

Process layout (everything a client of one embedded router on loopback)::

    orchestrator (this process: embedded Zenoh router, monitored on its own session)
      +-- unjam record       -> <out>/<scenario>-<time>.mcap
      +-- unjam view         (with --live: Foxglove WebSocket on HOST:PORT)
      +-- unjam sim-backend  (wheels + motion capture)
      +-- unjam agent --id 0 ... --id N-1   (one control loop each)

The embedded router admits only these processes: each is given a file of credentials
made for the run (``--credentials``, :mod:`agent.runtime.credentials`), and the router
lets each publish only on its own keys (:func:`agent.runtime.security.access_control`
by user name); in secure mode certificates do that instead.

Start-up goes in that order, each step waiting (with a generous deadline) until the
previous one is listening, so the log holds the whole run. The run ends when every
robot's task is done by the ground truth (the sim backend's poses, judged by the task's
own completion test, as the run's metrics judge it; never by what the agents claim),
when the duration ends, or on SIGINT/SIGTERM. Children
are then stopped in reverse order with SIGTERM (SIGKILL only for one that has not left
after :data:`STOP_GRACE_S`), the monitoring session and the router close, and the
metrics are computed from the recorder's log (:mod:`sim_backend.fleet.fleet_metrics`).
Children also stop by themselves if the orchestrator dies (``UNJAM_PARENT_PID``).
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from agent.control.config import METHODS
from agent.errors import ConfigError
from agent.runtime import live, recorder
from agent.runtime.certs import ROLES, robot_who
from agent.runtime.credentials import RunCredentials
from agent.runtime.process_support import PARENT_ENV, STACKS_SIGNAL, first_robots, wait_until
from agent.runtime.shutdown import ShutdownSignal
from agent.runtime.zenoh_config import (
    FLEET_LINK_CFG,
    FLEET_ZENOH_RUNTIME,
    ROUTER_ZENOH_RUNTIME,
    ZenohSettings,
    free_tcp_port,
    loopback_endpoint,
    open_router,
)
from agent.scenario import Scenario, load_scenario, resolve
from agent.wire import keys
from agent.wire.messages import NO_ROBOT, Event, EventKind, RunInfo
from sim_backend import backend_process
from sim_backend.metrics import RunMetrics

from .fleet_metrics import fleet_metrics
from .loop_figures import fleet_window, loop_figures
from .monitor import FleetMonitor

if TYPE_CHECKING:
    from agent.runtime.zenoh_transport import ZenohTransport

log = logging.getLogger(__name__)

STOP_GRACE_S = 5.0
"""How long a child gets to leave after SIGTERM before SIGKILL [s]."""
STACKS_WAIT_S = 1.0
"""How long a child that did not leave gets, after :data:`STACKS_SIGNAL`, to write its
threads' stacks to its log before SIGKILL [s] (it writes them at once)."""
LAST_WORDS_S = 1.0
"""How long the agents' last statistics and ``AGENT_STOPPED`` events, sent reliably as
they left, may take to arrive [s], before the recorder is stopped (the run's statistics
themselves come from the agents' stats files)."""
FRESH_CERTS = Path("")
"""``RunOptions.secure``: certificates made for this run, in ``<run>-logs/certs``."""
READY_TIMEOUT_S = 60.0
"""Deadline for each start-up step on a loaded machine [s]."""
VIEW_STATS = "live-view-stats.json"
"""The live view's figures (:meth:`agent.runtime.live.LiveView.figures`), in the run's
``-logs`` directory."""
PROGRESS_PERIOD_S = 0.5
LOG_PERIOD_S = 5.0
"""Progress period [s] when stderr is not a terminal (one line each, not a live line)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class RunOptions:
    """What ``unjam run`` does (see the CLI help for each field)."""

    scenario: str = "swap3"
    robots: int | None = None
    shaping: bool = True
    method: str | None = None
    """The deadlock method (``agent.control.config.METHODS``); ``None``: shaping on or off
    as ``shaping`` says."""
    duration_s: float | None = None
    out_dir: Path = Path("runs")
    rate_hz: float = 20.0
    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    agent_logs: bool = False
    progress: bool = True
    fleet: str = keys.DEFAULT_FLEET
    stop_when_done: bool = True
    record: bool = True
    mocap_hz: float = 50.0
    connect: tuple[str, ...] = ()
    """Routers to use instead of the embedded one (every process becomes their client)."""
    router_port: int | None = None
    """The embedded router's port on loopback (``None``: a free one)."""
    companion: tuple[str, ...] = ()
    """A command run alongside the fleet (``unjam bench hostile``'s hostile client): started
    with ``--connect <router endpoint>`` appended once every agent is alive, stopped with
    SIGTERM first when the run ends; its stderr goes to ``companion.log``."""
    companion_as: str | None = None
    """Whose credentials the companion holds on the embedded router (``robot-3``: a buggy
    or compromised robot of the fleet); ``None``: none, a stranger, whom the router
    refuses."""
    secure: Path | None = None
    """Secure mode: every process joins over mutual TLS with its certificate in this
    directory, the embedded router applies the fleet's access control
    (:mod:`agent.runtime.security`). :data:`FRESH_CERTS` makes them in the run's log
    directory. Otherwise the embedded router admits only the run's own processes, each
    with credentials made for the run (:mod:`agent.runtime.credentials`), and applies
    the same access control by user name."""
    python: str = sys.executable
    extra_agent_args: tuple[str, ...] = ()
    live: str | None = None
    """``HOST:PORT`` to serve the live view on (:mod:`agent.runtime.live`), or none."""

    def __post_init__(self) -> None:
        if self.robots is not None and self.robots < 1:
            raise ConfigError(field="--robots", problem=f"{self.robots} must be >= 1")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ConfigError(field="--duration", problem="must be > 0")
        if not 0.0 <= self.loss < 1.0:
            raise ConfigError(field="--loss", problem=f"{self.loss!r} must be in [0, 1)")
        for name, value in (("--delay-ms", self.delay_s), ("--jitter-ms", self.jitter_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(field=name, problem=f"{value * 1e3!r} must be >= 0 [ms]")
        if self.live is not None:
            live.parse_address(self.live)
        for name, value in (("--rate", self.rate_hz), ("--mocap-hz", self.mocap_hz)):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(field=name, problem=f"{value!r} must be > 0 [Hz]")
        if self.method is not None and self.method not in METHODS:
            raise ConfigError(field="--method", problem=f"{self.method!r} is not one of "
                              f"{', '.join(METHODS)}")

    @property
    def deadlock_method(self) -> str:
        """``method``, or shaping on or off as ``shaping`` says."""
        if self.method is not None:
            return self.method
        return "shaping" if self.shaping else "off"


@dataclass(frozen=True, kw_only=True, slots=True)
class RunResult:
    """How a run ended: ``metrics`` (``None`` if no log could be read), the ``mcap`` path,
    ``reason`` (``completed``, ``duration``, ``interrupted``, ``failed: ...``), ``clean``
    (every child left by itself after SIGTERM and the backend and recorder exited with
    0), ``lost_agents`` ids of agents that died during the run, ``startup_s`` until
    every agent was alive, ``elapsed_s`` of the run proper; ``agent_metrics`` each
    agent's last statistics (see :meth:`AgentNode.metrics`): the ones it wrote to its
    stats file as it stopped, with its age histograms, else the last it published."""

    metrics: RunMetrics | None
    mcap: Path
    reason: str
    clean: bool
    lost_agents: tuple[int, ...]
    startup_s: float
    elapsed_s: float
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    agent_metrics: dict[int, dict[str, float]] = field(default_factory=dict)
    view_figures: dict[str, float] | None = None
    """The live view's figures as it stopped (``None``: no ``--live``, or none written)."""

    @property
    def ok(self) -> bool:
        """The run ran and stopped cleanly (whether or not its task completed): what
        ``unjam run``'s exit status says."""
        return self.clean and not self.reason.startswith("failed")

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = self.metrics.to_json() if self.metrics is not None else {
            "success": False}
        out.update(mcap=str(self.mcap), reason=self.reason, clean=self.clean,
                   lost_agents=list(self.lost_agents), startup_s=self.startup_s,
                   elapsed_s=self.elapsed_s, exit_codes=dict(self.exit_codes))  # fmt: skip
        return out


class _Child:
    """One child process, its stderr going to a file in the run directory; ``runtime`` its
    ``$ZENOH_RUNTIME``."""

    def __init__(self, name: str, argv: Sequence[str], log_dir: Path,
                 runtime: str = FLEET_ZENOH_RUNTIME) -> None:  # fmt: skip
        self.name = name
        self._stderr: IO[bytes] = open(log_dir / f"{name}.log", "wb")
        env = dict(os.environ, **{PARENT_ENV: str(os.getpid()), "ZENOH_RUNTIME": runtime})
        self.proc = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=self._stderr,
                                     env=env, start_new_session=True)  # fmt: skip
        self.killed = False

    def alive(self) -> bool:
        return self.proc.poll() is None

    def terminate(self) -> None:
        if self.alive():
            self.proc.terminate()

    def wait_or_kill(self, deadline: float) -> int | None:
        try:
            return self.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.killed = True
            log.warning("%s (pid %d) did not stop in time after SIGTERM: killed (its "
                        "threads' stacks are in its log: %s)", self.name, self.proc.pid,
                        self._stderr.name)  # fmt: skip
            # where it is stuck, into its log (STACKS_SIGNAL), then SIGKILL
            self.proc.send_signal(STACKS_SIGNAL)
            try:
                return self.proc.wait(timeout=STACKS_WAIT_S)  # it may leave now, or die
            except subprocess.TimeoutExpired:
                self.proc.kill()
                return self.proc.wait()
        finally:
            self._stderr.close()


def _scenario_for(options: RunOptions) -> tuple[Scenario, Path]:
    path = resolve(options.scenario)
    scenario = load_scenario(path).with_options(method=options.deadlock_method)
    return first_robots(scenario, options.robots), path


def _progress(monitor: FleetMonitor, scenario: Scenario, elapsed: float, rate: float) -> str:
    with monitor.lock:
        states = list(monitor.states.values())
        alive, collisions = len(monitor.alive), monitor.collisions
    if scenario.workshop is not None:  # a station tour has no goal to be at: its visits
        task = f"tasks {sum(s.tasks_done for s in states)}"
    else:  # by the ground truth, as completion is judged
        task = f"at goal {sum(monitor.done())}/{len(scenario.robots)}"
    risk = [0, 0, 0, 0]
    for s in states:
        risk[int(s.risk)] += 1
    return (f"t={elapsed:5.1f}s  {task}  alive {alive}  "
            f"risk free/restricted/weak/strong {risk[0]}/{risk[1]}/{risk[2]}/{risk[3]}  "
            f"states {rate:5.0f}/s  collisions {collisions}")  # fmt: skip


def run_fleet(options: RunOptions, stop: threading.Event | None = None) -> RunResult:
    """Run ``options.scenario`` as a fleet of processes; see the module docstring.

    ``stop`` ends the run early (SIGINT/SIGTERM set it when called from the main thread).
    """
    scenario, path = _scenario_for(options)
    runtime = os.environ.get("ZENOH_RUNTIME", FLEET_ZENOH_RUNTIME)  # the children's
    os.environ.setdefault("ZENOH_RUNTIME", ROUTER_ZENOH_RUNTIME)  # before the first session
    duration = options.duration_s or scenario.world.steps * scenario.world.dt
    out_dir = options.out_dir
    name = f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        for k in range(2, 1000):  # two runs started in the same second get their own names
            if not ((out_dir / f"{name}.mcap").exists()
                    or (out_dir / f"{name}-logs").exists()):  # fmt: skip
                break
            name = f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}-{k}"
        log_dir = out_dir / f"{name}-logs"
        log_dir.mkdir()
    except OSError as exc:  # a file in the way, no permission, a read-only disk
        raise ConfigError(field="--out", problem=f"cannot make the run's directory: "
                          f"{exc.strerror or exc}", path=str(exc.filename or out_dir)) from None
    mcap = out_dir / f"{name}.mcap"
    signals = ShutdownSignal(event=stop)
    if threading.current_thread() is threading.main_thread():
        signals.install()
    credentials = _credentials(options, scenario)
    try:
        return _run(options, scenario, path, duration, mcap, _Spawn(log_dir, runtime),
                    signals.event, credentials)  # fmt: skip
    finally:
        signals.restore()
        if credentials is not None:
            credentials.remove()


@dataclass(frozen=True, slots=True)
class _Spawn:
    """Where children log (``log_dir``) and the ``$ZENOH_RUNTIME`` they run with."""

    log_dir: Path
    runtime: str

    def child(self, name: str, argv: Sequence[str]) -> _Child:
        return _Child(name, argv, self.log_dir, self.runtime)


def _certificates(options: RunOptions, scenario: Scenario, log_dir: Path) -> Path | None:
    """The directory of the run's certificates in secure mode (made when fresh)."""
    if options.secure is None:
        return None
    if options.secure != FRESH_CERTS:
        return options.secure
    from agent.runtime.certs import init_fleet

    directory = log_dir / "certs"
    init_fleet(directory, options.fleet, [r.id for r in scenario.robots])
    return directory


def _credentials(options: RunOptions, scenario: Scenario) -> RunCredentials | None:
    """Credentials for every process of a run on its embedded router (none in secure
    mode, whose certificates say who is who, nor on a router of ``--connect``)."""
    if options.connect or options.secure is not None:
        return None
    robots = [robot_who(r.id) for r in scenario.robots]
    made = RunCredentials(options.fleet, [*(w for w in ROLES if w != "router"), *robots])
    log.info("credentials of the run's processes: %s (removed when the run ends)",
             made.directory)  # fmt: skip
    return made


def _embedded_router(port: int, certs: Path | None, credentials: RunCredentials | None,
                     robots: Sequence[int]) -> Any:  # fmt: skip
    from agent.runtime.security import open_authenticated_router, open_secure_router

    if certs is not None:
        return open_secure_router(port, certs)
    if credentials is not None:
        return open_authenticated_router(port, credentials, robots)
    return open_router(port)


def _run(options: RunOptions, scenario: Scenario, path: Path, duration: float, mcap: Path,
         spawn: _Spawn, stop: threading.Event,
         credentials: RunCredentials | None) -> RunResult:  # fmt: skip
    log_dir = spawn.log_dir
    port = free_tcp_port() if options.router_port is None else options.router_port
    certs = _certificates(options, scenario, log_dir)
    endpoints = options.connect or (loopback_endpoint(port, protocol="tls" if certs else "tcp"),)
    client = ZenohSettings.client_of(*endpoints)
    if certs is not None:
        from agent.runtime.security import secure_settings

        client = secure_settings(client, certs, "operator", options.fleet)
    base = [options.python, "-m", "agent.runtime.cli"]
    world = [options.python, "-m", "sim_backend.fleet.cli"]
    secure = [] if certs is None else ["--secure", str(certs)]

    def fleet_args(who: str, cfg: tuple[tuple[str, str], ...] = ()) -> list[str]:
        auth = [] if credentials is None else ["--credentials", str(credentials.file(who))]
        return ["--fleet", options.fleet, *secure, *auth,
                *ZenohSettings.client_of(*endpoints, cfg=cfg).to_args()]

    robots = ["--robots", str(len(scenario.robots))]
    children: list[_Child] = []
    agents: dict[int, _Child] = {}
    reason = "interrupted"
    startup_s = elapsed = 0.0
    codes: dict[str, int | None] = {}
    router = (None if options.connect else
              _embedded_router(port, certs, credentials, [r.id for r in scenario.robots]))
    try:
        from agent.runtime.zenoh_config import open_session
        from agent.runtime.zenoh_transport import ZenohTransport

        # The monitor subscribes on the embedded router's own session. A client of it
        # here would share this process's one Zenoh thread (FLEET_ZENOH_RUNTIME), and
        # with every agent's last words at once filling that client's link, the router
        # waited for room that only the same thread could make: they came seconds late.
        transport = (ZenohTransport(router, owns_session=False) if router is not None
                     else ZenohTransport(open_session(client.to_config(), timeout_s=10.0)))
        monitor = FleetMonitor(transport, options.fleet, [r.id for r in scenario.robots],
                               follow_states=options.progress, scenario=scenario)
        try:
            t_start = time.monotonic()
            if options.connect:  # a shared router: the fleet's name must be free there
                taken = _alive_on_router(transport, options.fleet, stop)
                if taken:
                    raise _Abort(f"fleet {options.fleet!r} is already running on "
                                 f"{', '.join(endpoints)} ({len(taken)} live processes, "
                                 f"e.g. {taken[0]}); give this run another --fleet")  # fmt: skip
            if options.record:
                children.append(spawn.child("recorder", [*base, "record", "--out", str(mcap),
                                                         "--scenario", str(path), *robots,
                                                         *fleet_args("recorder")]))  # fmt: skip
                run_key = keys.run_key(options.fleet)
                if not wait_until(lambda: recorder.READY_DETAIL in monitor.ready  # plain mode
                              or transport.matched(run_key),  # the recorder may not speak
                              READY_TIMEOUT_S, stop, also=children):  # fmt: skip
                    raise _Abort("the recorder did not start")
            if options.live is not None:
                children.append(_Child("live-view", [
                    *base, "view", "--ws", options.live, "--scenario", str(path), *robots,
                    "--stats-out", str(log_dir / VIEW_STATS), *fleet_args("viewer")],
                    log_dir))  # fmt: skip
                if not wait_until(lambda: live.READY_DETAIL in monitor.ready, READY_TIMEOUT_S,
                              stop, also=children):  # fmt: skip
                    raise _Abort(f"the live view did not start (see {log_dir}/live-view.log)")
            backend = [*world, "sim-backend", "--scenario", str(path), "--mocap-hz",
                       f"{options.mocap_hz:g}", *robots, *fleet_args("backend")]  # fmt: skip
            children.append(spawn.child("sim-backend", backend))
            if not wait_until(lambda: backend_process.READY_DETAIL in monitor.ready,
                          READY_TIMEOUT_S, stop, also=children):  # fmt: skip
                raise _Abort("the sim backend did not start")
            core = list(children)
            for r in scenario.robots:
                argv = [*base, "agent", "--id", str(r.id), "--scenario", str(path), *robots,
                        "--rate", f"{options.rate_hz:g}", "--method", scenario.method,
                        "--loss", f"{options.loss:g}", "--delay-ms", f"{options.delay_s * 1e3:g}",
                        "--jitter-ms", f"{options.jitter_s * 1e3:g}",
                        "--seed", str(r.id), *options.extra_agent_args,
                        # the agents' links take small batches
                        *fleet_args(robot_who(r.id), FLEET_LINK_CFG)]  # fmt: skip
                if options.agent_logs:
                    argv += ["--log", str(log_dir / f"agent-{r.id}.mcap")]
                argv += ["--stats-out", str(_stats_path(log_dir, r.id))]
                agents[r.id] = spawn.child(f"agent-{r.id}", argv)
            children += agents.values()
            ids = set(agents)
            if not wait_until(lambda: ids <= monitor.alive, READY_TIMEOUT_S, stop,
                          also=children):  # fmt: skip
                dead = [c.name for c in children if not c.alive()]
                raise _Abort(f"not every agent came up (exited: {', '.join(dead) or 'none'}; "
                             f"see {log_dir})")
            startup_s = time.monotonic() - t_start
            if options.companion:
                holds = ([] if credentials is None or options.companion_as is None else
                         ["--credentials", str(credentials.file(options.companion_as))])
                children.append(spawn.child("companion", [*options.companion, *holds,
                                                          "--connect", endpoints[0]]))
            info = RunInfo(stamp_ns=time.time_ns(), run_id=mcap.stem, scenario=scenario.name,
                           n_robots=len(scenario.robots), shaping=scenario.shaping,
                           seed=scenario.seed, params_json=json.dumps({
                               "method": scenario.method, "rate_hz": options.rate_hz,
                               "loss": options.loss,
                               "delay_s": options.delay_s, "jitter_s": options.jitter_s,
                               "mocap_hz": options.mocap_hz,
                               "duration_s": duration, "source": str(path)}))  # fmt: skip
            transport.publish(keys.run_key(options.fleet), info.encode())
            transport.publish(keys.event_key(options.fleet, None), Event(
                robot_id=NO_ROBOT, stamp_ns=info.stamp_ns, kind=EventKind.RUN_STARTED,
                detail=info.run_id).encode())  # fmt: skip
            reason = _follow(monitor, scenario, duration, stop, core, options)
            elapsed = (time.time_ns() - info.stamp_ns) / 1e9
            transport.publish(keys.event_key(options.fleet, None), Event(
                robot_id=NO_ROBOT, stamp_ns=time.time_ns(), kind=EventKind.RUN_ENDED,
                detail=reason).encode())  # fmt: skip
        except _Abort as exc:
            reason = "interrupted" if stop.is_set() else f"failed: {exc}"
        finally:
            codes = _stop_all(children, agents, monitor)
            monitor.close()
            transport.close()
    finally:
        for child in children:  # never leave one behind, whatever happened above
            if child.alive():
                child.proc.kill()
                child.proc.wait()
        if router is not None:
            router.close()  # type: ignore[no-untyped-call]
    # A child that SIGTERM ended by its default action got it before it could install its
    # handler, still starting (Ctrl-C during the start-up): stopped as asked, not lost.
    stopped = (0, -signal.SIGTERM)
    lost = tuple(sorted(rid for rid, c in agents.items() if codes.get(c.name) not in
                        (*stopped, None) and not c.killed))  # fmt: skip
    core_ok = all(codes.get(c.name) in stopped for c in children
                  if not c.name.startswith("agent-"))  # fmt: skip
    clean = core_ok and not any(c.killed for c in children)
    metrics = fleet_metrics(mcap, scenario) if options.record and mcap.exists() else None
    with monitor.lock:
        agent_metrics = dict(monitor.metrics)
    for rid in agents:  # the agents' own last words, with their age histograms, if they left
        stats = read_agent_stats(_stats_path(log_dir, rid))
        if stats is not None:
            agent_metrics[rid] = stats
    view = _read_json(log_dir / VIEW_STATS) if options.live is not None else None
    return RunResult(metrics=metrics, mcap=mcap, reason=reason, clean=clean, lost_agents=lost,
                     startup_s=startup_s, elapsed_s=elapsed, exit_codes=codes,
                     agent_metrics=agent_metrics, view_figures=view)  # fmt: skip


def _read_json(path: Path) -> dict[str, float] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return {str(k): float(v) for k, v in data.items()}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, AttributeError, TypeError) as exc:
        log.warning("%s unreadable (%s: %s)", path, type(exc).__name__, exc)
        return None


FLEET_CHECK_S = 2.0
"""[s] How long a run on a shared router asks it for live robots of its fleet: a session
just connected can be answered before the router has told it of every token."""


def _alive_on_router(transport: ZenohTransport, fleet: str, stop: threading.Event) -> list[str]:
    """The liveliness tokens of ``fleet``'s robots that the router knows of, asked until
    one answer has some or :data:`FLEET_CHECK_S` has passed."""
    end = time.monotonic() + FLEET_CHECK_S
    while True:
        taken = transport.alive_tokens(keys.all_alive_expr(fleet), timeout_s=FLEET_CHECK_S)
        if taken or time.monotonic() >= end or stop.wait(0.2):
            return taken


class _Abort(Exception):
    """A start-up step failed; the run stops cleanly and says which."""


def _follow(monitor: FleetMonitor, scenario: Scenario, duration: float, stop: threading.Event,
            core: Sequence[_Child], options: RunOptions) -> str:  # fmt: skip
    """Wait for completion, the duration, a stop request or a core process's death."""
    t0 = time.monotonic()
    last_print, last_count = t0, monitor.received
    progress = options.progress
    show = progress and sys.stderr.isatty()
    seen_alive = gone = False
    try:
        while True:
            now = time.monotonic()
            done = options.stop_when_done and all(monitor.done())
            with monitor.lock:
                alive = bool(monitor.alive)
            if alive and gone:
                log.warning("agents are alive on the router again")
            elif not alive and seen_alive and not gone:
                why = ("the router is out of reach (or every agent died); the robots' "
                       "wheels stop by their watchdog, and the processes reconnect when it "
                       "is back" if options.connect else "every agent died")
                log.warning("no agent of fleet %r is alive any more: %s", options.fleet,
                            why)  # fmt: skip
            seen_alive, gone = seen_alive or alive, seen_alive and not alive
            if done and options.stop_when_done:
                return "completed"
            if now - t0 >= duration:
                return "duration"
            if stop.is_set():
                return "interrupted"
            dead = [c.name for c in core if not c.alive()]
            if dead:
                return f"failed: {', '.join(dead)} exited"
            if progress and now - last_print >= (PROGRESS_PERIOD_S if show else LOG_PERIOD_S):
                rate = (monitor.received - last_count) / (now - last_print)
                line = _progress(monitor, scenario, now - t0, rate)
                print(("\r" + line) if show else line, end="" if show else "\n",
                      file=sys.stderr, flush=True)  # fmt: skip
                last_print, last_count = now, monitor.received
            stop.wait(0.05)
    finally:
        if show:
            print(file=sys.stderr)


def _stats_path(log_dir: Path, robot_id: int) -> Path:
    return log_dir / f"agent-{robot_id}-stats.json"


def read_agent_stats(path: Path) -> dict[str, float] | None:
    """The last statistics an agent wrote with ``--stats-out`` (see
    ``AgentNode.write_stats``); ``None``, logged unless the file is simply absent (an
    agent killed before it could write), if there are none to read."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        values = data["values"]
        if not isinstance(values, dict):
            raise TypeError("'values' is not an object")
        return {str(name): float(value) for name, value in values.items()}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        log.warning("agent statistics %s unreadable (%s: %s); using what the bus brought",
                    path, type(exc).__name__, exc)  # fmt: skip
        return None


def _stop_all(children: list[_Child], agents: dict[int, _Child],
              monitor: FleetMonitor) -> dict[str, int | None]:  # fmt: skip
    """Agents first, then (once their last words are in) the live view, the backend, the
    recorder last."""
    codes: dict[str, int | None] = {}
    for child in children:
        if child.name == "companion":
            child.terminate()
            codes[child.name] = child.wait_or_kill(time.monotonic() + STOP_GRACE_S)
    order = [c for c in children if c.name.startswith("agent-")]
    for child in order:
        child.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    for child in order:
        codes[child.name] = child.wait_or_kill(deadline)
    running = {rid for rid, c in agents.items() if codes.get(c.name) == 0}
    never = threading.Event()
    wait_until(lambda: monitor.said_goodbye(running), LAST_WORDS_S, never)
    for name in ("live-view", "sim-backend", "recorder"):
        for child in children:
            if child.name == name:
                child.terminate()
                codes[name] = child.wait_or_kill(time.monotonic() + STOP_GRACE_S)
    return codes


def _loop_line(agent_metrics: dict[int, dict[str, float]]) -> str:
    """The agents' loops in one line: on time, neighbour-state and own-pose ages, over
    the fleet's steady state when every agent reached it ("" without statistics)."""
    reports = list(agent_metrics.values())
    if not reports:
        return ""
    window = fleet_window(reports)
    f = loop_figures(reports, window)

    def ms(x: float) -> str:
        return "-" if math.isnan(x) else f"{x:.0f}"

    return (f"agents' loops ({'steady state' if window else 'whole run'}): on time "
            f"{f['on_time_share']:.1%}, neighbour-state age p50/p99 {ms(f['state_age_p50_ms'])}"
            f"/{ms(f['state_age_p99_ms'])} ms (worst agent p99 "
            f"{ms(f['state_age_worst_agent_p99_ms'])} ms), own pose age p50/p99 "
            f"{ms(f['pose_age_p50_ms'])}/{ms(f['pose_age_p99_ms'])} ms")  # fmt: skip


def format_summary(result: RunResult) -> str:
    """A few human-readable lines about a run."""
    how = {"completed": "completed", "duration": "reached its duration",
           "interrupted": "interrupted"}.get(result.reason, result.reason)
    log_ = str(result.mcap) if result.mcap.exists() else "none written"
    lines = [f"run {how} after {result.elapsed_s:.1f} s (start-up "
             f"{result.startup_s:.1f} s); log {log_}"]  # fmt: skip
    m = result.metrics
    if m is not None:
        done = "-" if m.completion_time_s is None else f"{m.completion_time_s:.2f} s"
        gap = "-" if m.min_robot_gap_m is None else f"{m.min_robot_gap_m:.3f} m"
        lines.append(f"{m.scenario}: success {m.success}, completion {done}, robots at goal "
                     f"{m.robots_at_goal}/{m.robots}, mean path {m.path_length_m:.2f} m, "
                     f"min robot gap {gap}, collisions {m.collisions}, cycle p50/p99 "
                     f"{m.cycle_time_us.p50:.0f}/{m.cycle_time_us.p99:.0f} us")  # fmt: skip
        share = ", ".join(f"{k} {v:.1%}" for k, v in m.risk_time_share.items())
        lines.append(f"risk time share: {share}")
        lines.append(f"stalls: {m.stalled_robot_s:.1f} robot-s stalled, longest "
                     f"{m.longest_stall_s:.1f} s")
        lines += [f"{label}: {text}" for label, text in m.task_figures()]
    loops = _loop_line(result.agent_metrics)
    if loops:
        lines.append(loops)
    if result.lost_agents:
        lines.append(f"agents lost during the run: {list(result.lost_agents)}")
    if not result.clean:
        lines.append(f"not clean: exit codes {result.exit_codes}")
    return "\n".join(lines)


__all__ = ["FRESH_CERTS", "RunOptions", "RunResult", "format_summary", "run_fleet"]
