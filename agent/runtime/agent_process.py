"""One robot as its own process: ``unjam agent --id N --scenario FILE [zenoh flags]``.

The control loop runs on its own clock (default 20 Hz), asynchronously from every other
process. Each cycle (Fig. 6 of the paper, one robot):

1. take the latest own pose (``MocapPose`` from motion capture or the sim backend) and
   the latest state of every neighbour heard from;
2. evaluate the task (``e = p - p_goal``, eq. 45; a formation's eqs. 47-48 from the
   graph neighbours' positions; a station tour's stand-off error and heading input,
   Sec. VIII-A) and build the observation: live neighbours within sensing range as
   robots, stale or lost ones as stationary disc obstacles at their last known
   position, the graph neighbours' positions as connectivity links (eq. 49b), the
   scenario's obstacles and bounds;
3. run the deadlock-aware controller (CLF-MCBF-QP, eq. 6, with Algorithm 1);
4. publish the ``VelocityCommand`` and the ``RobotState`` (pose, velocity, risk level,
   ``D`` of eqs. 35/40, CLF shape of eq. 30, solve statistics), plus events.

A robot whose own pose is older than ``pose_timeout_s`` is stopped instead (a zero
command), and its state says where it was last measured, stamped then, at rest.

Network callbacks only store the latest value; the loop never waits on the network
(puts drop rather than block). Poses and neighbour states queue on their subscriptions
and are taken at the start of each cycle (``Transport.poll``). Neighbour states arrive
over a range-limited radio: the agent subscribes to the state keys of the spatial cells
that intersect its communication disc (re-subscribing as it moves; never to its own
states), drops states from beyond the exact communication radius, and may pass
everything through a seeded :class:`LossyLink`.
A neighbour whose latest state is older than ``stale_after_s`` (by its stamp: one held
up on the way is as stale as one never followed by another), or whose liveliness
token went away, is kept as a stationary obstacle at its last known position (a disc
covering the stretch it may have drifted on its last command), unless it fell silent
at the very edge of the radio range (it left the range, and would be heard again on
its way back; if its token then goes away it becomes such an obstacle after all).
A robot whose token went away is followed through motion capture while it is dead, so
one that died out of range, never heard, is still an obstacle where it stands.
The own pose is carried forward by its age at the last command, for the controller to
the cycle's start and for the published state to its publication, so neighbours get the
robot's own best estimate rather than a measurement it has already moved on from (the
robot knows the command it drove on meanwhile, they do not); fresh neighbours are
carried forward at their published velocity by the age of their state. Both
compensate the loop and network latency (the batch runner, sensing instantly, needs
neither).

Formation robots (Sec. VI-C) depend on their graph neighbours ``N_i``, wherever they
are: the default radio range covers the connectivity radius ``R_c`` (plus the same
margins as the sensing reach), and a smaller explicit one is refused. Until a robot has
heard every graph neighbour at least once it holds still (zero command, status
``waiting for graph neighbours``), still publishing its state: with a neighbour missing,
eq. 47/48 is only a partial sum and that edge's connectivity CBF is missing, so a
leader would drive off before its team is up. From then on each graph neighbour's
position, for the error and for the links, is its latest state carried forward at its
velocity by the state's age, at most :data:`PREDICTION_HORIZON_S` (as for collision
neighbours). One that falls silent, whether lost, stale, held up or gone out of radio
range, keeps that last known (carried) position for its link, forever if need be: the
connectivity CBF then keeps the robot within ``R_c`` of where the neighbour was
(conservative: it does not run away from a team mate it cannot hear), and a
``STALE_NEIGHBOUR`` event says so once, whether or not it is within sensing range.
A dead graph neighbour's link follows its motion-capture pose.

Malformed bytes are counted and logged, never raised.
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from agent.control.controller import Controller
from agent.control.types import (
    ControlOutput,
    Neighbours,
    Observation,
    RiskLevel,
)
from agent.errors import ConfigError, WireError
from agent.scenario import Scenario
from agent.sensing import sensed_obstacles
from agent.tasks import Task, tasks_counted
from agent.wire import keys
from agent.wire.mcap_log import LogWriter
from agent.wire.messages import (
    Event,
    EventKind,
    Message,
    Metrics,
    MocapPose,
    RobotState,
    VelocityCommand,
)

from .histogram import DurationHistogram
from .process_support import (
    CLOCK_AHEAD_NS,
    MalformedCounter,
    cpu_seconds,
    decode_counted,
    overtaken,
    rss_mb,
    scene_of,
    serve,
)
from .transport import Handle, LinkModel, LossyLink, Transport
from .zenoh_config import ZenohSettings

log = logging.getLogger(__name__)

_XY_OFFSET: int = RobotState.DTYPE.fields["x"][1]  # type: ignore[index]
assert RobotState.DTYPE.fields["y"][1] == _XY_OFFSET + 8  # type: ignore[index]
_XY = struct.Struct("<dd")
"""The position ``(x, y)`` inside a ``RobotState`` payload."""

Clock = Callable[[], int]
"""Fleet clock [ns] (``time.time_ns`` in distributed runs: stamps are compared across
processes on one host or on hosts kept in sync by NTP/PTP)."""

DEFAULT_COMM_RADIUS = 2.0
"""[m] Radio range: the sensing reach (1.0 m + two 0.2 m radii) plus a margin."""
DEFAULT_CELL_SIZE = 1.0
"""[m] Side of the spatial cells in state keys (a fleet-wide constant)."""
RANGE_EDGE_M = 0.3
"""[m] A neighbour that falls silent while it was within this distance of the edge of the
radio range is taken to have left the range (it is forgotten: if it came back it would
be heard); one that falls silent nearer is kept as a stationary obstacle."""
PREDICTION_HORIZON_S = 0.2
"""[s] A fresh neighbour's position is carried forward at its velocity by the age of its
state, and the own pose at the last command by its age, at most this long."""
_HORIZON_NS = int(PREDICTION_HORIZON_S * 1e9)
CELL_SLACK_M = 0.2
"""[m] Padding of the subscribed disc, so cells are recomputed only every 10 cm of travel."""
UNCERTAIN_SPEED_SHARE = 0.5
"""A neighbour's state older than one control period also grows its disc, by this share
of the speed bound per second of extra age: the carried-forward position misses the
velocity changes of that time (lossy or slow links, loaded machines)."""
POSE_STOP_WARN_PERIOD_S = 10.0
"""[s] Each stretch of pose stops is logged with its cause, at most this often."""
NO_POSE_WARN_S = 5.0
"""[s] An agent that has had no pose of its own this long after it started says so, once."""
STALE_DRIFT_S = 0.5
"""[s] How long a silent neighbour may have kept moving on its last command (until a
base's watchdog stops it): its obstacle disc covers that stretch of its path."""
_DRIFT_NS = int(STALE_DRIFT_S * 1e9)
STATE_AGE_HISTOGRAM = "state_age_hist_ms"
"""Metrics name prefix of an agent's neighbour-state age histogram (final statistics)."""
POSE_AGE_HISTOGRAM = "pose_age_hist_ms"
"""Metrics name prefix of an agent's own-pose age histogram (final statistics)."""
_NO_NEIGHBOURS = Neighbours()
_NO_LINKS = np.zeros((0, 2))
_NO_LINKS.flags.writeable = False


DEFAULT_PHASE_GROUPS = 4
"""Loops of one host cycle in this many phases of the period (:func:`first_slot`)."""


def first_slot(now_s: float, period_s: float, index: int, phase_groups: int) -> float:
    """The first control slot [s] at or after ``now_s`` on the host's monotonic clock.

    ``index`` is the robot's place in the scenario's list of robots (not its id, which the
    user chooses: ids that are all multiples of G would share one phase). With
    ``phase_groups`` G > 0, slots fall at ``k period + (index mod G) period / G``: the
    loops of one host cycle in G phases, whenever each one started. The agents of a
    phase publish their states together, so each neighbour receives its messages in
    bursts, and a Zenoh session spends about half the CPU per message on bursts of four
    that it spends on single messages (``bench/zenoh_bursts.py``). With 50 agents on two
    cores and G = 4, the agents took 4-11% less CPU in seven of eight interleaved pairs of
    runs, and the fleet's p99 state age was lower in six (bench/RESULTS.md). Fewer phases
    make longer bursts of cycles: with one, the last loops of a 50-agent fleet start
    their cycles late. On separate hosts the phases are unrelated and change nothing.
    G = 0: the loop keeps the phase of ``now_s``.
    """
    if phase_groups <= 0:
        return now_s
    offset = (index % phase_groups) / phase_groups * period_s
    return math.ceil((now_s - offset) / period_s) * period_s + offset


@dataclass(frozen=True, kw_only=True, slots=True)
class AgentOptions:
    """How one agent runs (validated when built).

    ``robot_id`` which scenario robot; ``fleet`` key chunk; ``rate_hz`` control rate;
    ``comm_radius`` [m] range of the emulated radio (states from farther are dropped);
    it must exceed the fleet's sensing reach ``sensing_radius + 2 max radius``, and in a
    formation the connectivity radius ``R_c`` (graph neighbours may be that far), by
    :data:`RANGE_EDGE_M`; ``None``: the larger of the two plus that plus 0.3 m, at
    least :data:`DEFAULT_COMM_RADIUS`; ``cell_size`` [m] of the spatial state cells, the same
    for the whole fleet (smaller cells follow the disc more closely, so fewer states
    arrive only to be dropped, at the price of more subscriptions); ``None``: half the
    default radio range, at least :data:`DEFAULT_CELL_SIZE` (both defaults depend only
    on fleet-wide values, so every agent of a scenario agrees on them);
    ``stale_after_s`` age after which a neighbour's state makes it a stationary obstacle
    (by its stamp, so a state held up on the way counts too, or by how long nothing newer
    has arrived);
    ``pose_timeout_s`` age of the own pose after which the robot is stopped (the longer of
    its age by its stamp and the time since it arrived);
    ``shaping`` overrides the scenario's CLF shaping switch (``None``: keep);
    ``margin_m`` [m] added to every neighbour's radius, for what latency leaves
    uncompensated (the batch runner has none, its sensing being instantaneous);
    ``metrics_period_s`` how often running statistics are published;
    ``phase_groups`` in how many phases of the period the loops of one host cycle
    (:func:`first_slot`; 0: each loop keeps the phase of its start).
    """

    robot_id: int
    fleet: str = keys.DEFAULT_FLEET
    rate_hz: float = 20.0
    comm_radius: float | None = None
    cell_size: float | None = None
    stale_after_s: float = 0.5
    pose_timeout_s: float = 0.5
    shaping: bool | None = None
    metrics_period_s: float = 2.0
    margin_m: float = 0.01
    phase_groups: int = DEFAULT_PHASE_GROUPS

    def __post_init__(self) -> None:
        keys.check_fleet(self.fleet)
        checks = (
            ("rate_hz", self.rate_hz),
            ("stale_after_s", self.stale_after_s), ("pose_timeout_s", self.pose_timeout_s),
            ("metrics_period_s", self.metrics_period_s),
            ("comm_radius", 1.0 if self.comm_radius is None else self.comm_radius),
            ("cell_size", 1.0 if self.cell_size is None else self.cell_size),
        )  # fmt: skip
        for name, value in checks:
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(field=name, problem=f"{value!r} must be a number > 0")
        if isinstance(self.phase_groups, bool) or not isinstance(self.phase_groups, int) or (
                self.phase_groups < 0):  # fmt: skip
            raise ConfigError(field="phase_groups",
                              problem=f"{self.phase_groups!r} must be an integer >= 0")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ConfigError(field="margin_m", problem=f"{self.margin_m!r} must be >= 0 [m]")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def radio_range(scenario: Scenario, options: AgentOptions) -> tuple[float, float]:
    """``(comm_radius, cell_size)`` [m] of ``options`` in ``scenario`` (see AgentOptions)."""
    reach = scenario.controller.sensing_radius + 2 * max(r.radius for r in scenario.robots)
    linked = {i for edge in scenario.link_edges() for i in edge}
    R_c = max((scenario.controller_config(i).R_c for i in sorted(linked)), default=0.0)
    auto = max(DEFAULT_COMM_RADIUS, max(reach, R_c) + RANGE_EDGE_M + 0.3)
    comm = auto if options.comm_radius is None else options.comm_radius
    if comm < reach + RANGE_EDGE_M:
        raise ConfigError(field="comm_radius", problem=f"{comm:g} m is less than the sensing "
                          f"reach {reach:g} m + {RANGE_EDGE_M:g} m")  # fmt: skip
    if comm < R_c + RANGE_EDGE_M:
        raise ConfigError(field="comm_radius", problem=f"{comm:g} m is less than the "
                          f"formation's connectivity radius R_c {R_c:g} m + "
                          f"{RANGE_EDGE_M:g} m: graph neighbours would go unheard")  # fmt: skip
    cell = max(DEFAULT_CELL_SIZE, auto / 2) if options.cell_size is None else options.cell_size
    return comm, cell


class _Neighbour:
    """What the agent knows of one other robot."""

    __slots__ = ("distance", "lost", "received_ns", "stale_reported", "state")

    def __init__(self, state: RobotState, received_ns: int, distance: float) -> None:
        self.state = state
        self.received_ns = received_ns
        self.distance = distance
        """How far it was [m] when its latest state arrived."""
        self.lost = False
        self.stale_reported = False


@dataclass(slots=True)
class LoopStats:
    """Timing of the control loop since ``started_s``: cycles run, on time, skipped periods.

    ``cpu_at_start`` the process's CPU time [s] then; ``ages_before`` and
    ``pose_ages_before`` copies of the agent's neighbour-state and own-pose age
    histograms then (the window's ages are the ones added after; ``None``: all of them).
    """

    cycles: int = 0
    on_time: int = 0
    skipped: int = 0
    started_s: float = 0.0
    cpu_at_start: float = 0.0
    ages_before: DurationHistogram | None = None
    pose_ages_before: DurationHistogram | None = None

    @property
    def on_time_share(self) -> float:
        scheduled = self.cycles + self.skipped
        return self.on_time / scheduled if scheduled else math.nan

    def count(self, on_time: bool, skipped: int) -> None:
        """One cycle run, and the slots it overran."""
        self.cycles += 1
        self.on_time += on_time
        self.skipped += skipped


class AgentNode:
    """One robot's agent over any :class:`Transport` (Zenoh, in-memory, lossy link).

    :meth:`start` declares its subscriptions and liveliness token, :meth:`cycle` runs
    one control cycle, :meth:`run` loops on the agent's own clock until ``stop`` is set,
    :meth:`stop` publishes the final statistics and closes the local log. Closing the
    transport stays with its owner.
    """

    def __init__(self, scenario: Scenario, options: AgentOptions, transport: Transport, *,
                 log_path: str | None = None, stats_path: str | None = None,
                 clock: Clock = time.time_ns) -> None:  # fmt: skip
        self.options = options
        self.id = options.robot_id
        if options.shaping is not None:
            scenario = scenario.with_options(shaping=options.shaping)
        self.scenario = scenario
        self.spec = scenario.robot(self.id)
        self._phase_index = [r.id for r in scenario.robots].index(self.id)
        self.config = scenario.controller_config(self.id)
        self.n = scenario.model.n
        self.controller = Controller(self.config, n=self.n)
        self.task: Task = scenario.task(self.id)
        self.transport = transport
        self.clock = clock
        self._obstacles = scenario.obstacles()
        self.comm_radius, self.cell_size = radio_range(scenario, options)
        self._pose_timeout_ns = int(options.pose_timeout_s * 1e9)
        self._stale_ns = int(options.stale_after_s * 1e9)
        self.malformed = MalformedCounter(f"agent {self.id}")
        self.states_received = 0
        self.states_out_of_range = 0
        self.pose_stops = 0
        """Cycles that stopped the robot for want of a pose newer than ``pose_timeout_s``."""
        self._clock_warned: set[int] = set()
        """Robots whose states came stamped ahead of this clock (logged once each)."""
        self._pose: tuple[MocapPose, int] | None = None
        self._no_pose_warned = False
        self._twin_warned = False
        self._pose_stopped = False
        self._pose_warned_at = -math.inf
        self._neighbours: dict[int, _Neighbour] = {}
        self._graph = frozenset(self.task.peers) | frozenset(self.task.links)
        """Graph neighbours (formation error and connectivity links)."""
        self._graph_states: dict[int, RobotState] = {}
        """Each graph neighbour's latest state, kept however long it stays silent."""
        self._waiting_warned = False
        self._departed: dict[int, _Neighbour] = {}
        """Neighbours taken to have left the radio range, kept in case they turn out dead."""
        self._liveliness: deque[tuple[int, bool]] = deque()
        self._dead: dict[int, Handle] = {}
        self._dead_poses: dict[int, MocapPose] = {}
        self._radii = {r.id: r.radius for r in scenario.robots}
        self._others = set(self._radii) - {self.id}
        self._alive: set[int] = set()
        self._footprints = {r.id: r.body.footprint for r in scenario.robots}
        self._polygonal = self.spec.footprint is not None
        """A polygonal robot sees polygonal neighbours by their footprints, as the batch
        runner does: both sides of a pair then guard the same signed distance (eq. 6c
        per robot, each taking the other as static, adds up to a barrier of the pair);
        a footprint against the other's bounding disc would give each robot a different
        barrier, and two robots each keeping its own could still overlap."""
        self._lock = threading.Lock()
        self._pending: deque[Event] = deque()
        self._cells: dict[keys.Cell, Handle] = {}
        self._cells_at: tuple[float, float] | None = None
        self._handles: list[Handle] = []
        self._older: Handle | None = None
        """Subscription to the state keys of an older unjam, until one is heard of."""
        self._older_said = False
        self._seq = 0
        self._risk = RiskLevel.COMPLETELY_FREE
        self._at_goal = False
        self._at_goal_now = False
        self._tasks_done = 0
        self._tasks_done_now = 0
        self._error_now = 0.0
        self._qp_ok = True
        self._last_cycle_ns: int | None = None
        self._last_cmd = (0.0, 0.0, 0.0)
        self._last_logged_pose = -1
        self._ages = DurationHistogram()
        """Age [ms] of every fresh neighbour state a cycle used (stamp to use)."""
        self._pose_ages = DurationHistogram()
        """Age [ms] of the own motion-capture pose when a cycle used it (the measurement
        behind the state it publishes)."""
        self._next_metrics_s = 0.0
        self.stats = LoopStats()
        """The loop since :meth:`start`."""
        self.steady: LoopStats | None = None
        """The loop since this agent first saw every robot of the scenario alive: the
        fleet's steady state, without the start-up of the others (which, on one machine,
        competes with the running loops for the CPU)."""
        self.last_output: ControlOutput | None = None
        self.unheard: tuple[int, ...] = tuple(sorted(self._graph))
        """Graph neighbours not heard from yet; the robot holds still while any remain."""
        self.last_observation: Observation | None = None
        self._stats_path = stats_path
        self._log = LogWriter(log_path, source="agent", robot_id=self.id,
                              scene=scene_of(scenario)) if log_path else None  # fmt: skip
        self._fleet = options.fleet
        self._state_key_cache: dict[keys.Cell, str] = {}
        self._cmd_key = keys.cmd_key(self._fleet, self.id)
        self._event_key = keys.event_key(self._fleet, self.id)

    # -- network side (callbacks: store and return) -------------------------------------
    def start(self) -> None:
        """Subscribe to the own pose and to liveliness, declare the own token."""
        t = self.transport
        self._handles.append(t.subscribe(keys.mocap_key(self._fleet, self.id), self._on_mocap,
                                        queued=True))  # fmt: skip
        self._handles.append(t.subscribe_liveliness(keys.all_alive_expr(self._fleet),
                                                    self._on_alive))  # fmt: skip
        self._handles.append(t.declare_liveliness(keys.alive_key(self._fleet, self.id)))
        self._older = t.subscribe(keys.older_states_expr(self._fleet), self._on_older_state,
                                  queued=True)  # fmt: skip
        x, y = self.spec.start
        self._update_cells(x, y)
        self._emit(EventKind.AGENT_STARTED, detail=f"rate {self.options.rate_hz:g} Hz")
        self.stats.started_s = time.monotonic()
        self.stats.cpu_at_start = cpu_seconds()

    def _on_mocap(self, key: str, payload: bytes) -> None:
        pose = decode_counted(MocapPose, key, payload, self.malformed)
        if pose is not None and pose.robot_id == self.id:
            self._pose = (pose, self.clock())

    def _on_state(self, key: str, payload: bytes) -> None:
        self.states_received += 1
        own = self._pose
        distance = 0.0
        if own is not None and len(payload) == RobotState.SIZE:
            # The radio's exact range (cells only bound it from above), checked on the raw
            # position so that what the radio would not deliver is never decoded.
            x, y = _XY.unpack_from(payload, _XY_OFFSET)
            pose = own[0]
            distance = math.hypot(x - pose.x, y - pose.y)
            if distance > self.comm_radius:  # False for NaN: decoding then rejects it
                self.states_out_of_range += 1
                return
        state = decode_counted(RobotState, key, payload, self.malformed)
        if state is None:
            return
        rid = state.robot_id
        if rid == self.id:  # cells are subscribed remote only: another process says so
            if not self._twin_warned:
                self._twin_warned = True
                log.error("agent %d: another process publishes states as robot %d on fleet "
                          "%r (a second `unjam agent --id %d`?); the robot's wheels then "
                          "take two controllers' commands: stop one of them", self.id,
                          rid, self._fleet, rid)  # fmt: skip
            return
        now = self.clock()
        if state.stamp_ns - now > CLOCK_AHEAD_NS and rid not in self._clock_warned:
            self._clock_warned.add(rid)
            log.warning("agent %d: robot %d's state is stamped %.2f s ahead of this clock; "
                        "states and poses are judged stale by their stamps, so keep the "
                        "hosts' clocks in sync (NTP or PTP)", self.id, rid,
                        (state.stamp_ns - now) / 1e9)  # fmt: skip
        with self._lock:
            known = self._neighbours.get(rid)
            if known is None:
                self._departed.pop(rid, None)
                self._neighbours[rid] = _Neighbour(state, now, distance)
            elif not overtaken(state.stamp_ns, known.state.stamp_ns,
                               known.state.stamp_ns - known.received_ns):  # fmt: skip
                known.state, known.received_ns, known.distance = state, now, distance
                known.lost = False
            if rid in self._graph:
                self._graph_states[rid] = self._neighbours[rid].state

    def _on_older_state(self, key: str, payload: bytes) -> None:
        """A state on the key layout of unjam before 0.2.0: said once, then the
        loop lets the subscription go (see :func:`keys.older_states_expr`)."""
        if self._older_said:
            return
        self._older_said = True
        log.error("agent %d: a state arrived on %s, the key layout of an older unjam "
                  "(before 0.2.0, one key per robot); agents of that version and of this "
                  "one do not hear each other's states, so run one version on the whole "
                  "fleet %r", self.id, key, self._fleet)  # fmt: skip

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            rid = keys.parse_key(key).robot_id
        except WireError as exc:
            self.malformed.add(exc)
            return
        if rid is None or rid == self.id:
            return
        if not alive:
            with self._lock:
                departed = self._departed.pop(rid, None)
                if departed is not None:  # it died after leaving the range: it may be near
                    self._neighbours.setdefault(rid, departed)
                known = self._neighbours.get(rid)
                if known is not None:
                    known.lost = True
        self._liveliness.append((rid, alive))  # the loop follows dead robots' mocap poses
        self._emit(EventKind.NEIGHBOUR_JOINED if alive else EventKind.NEIGHBOUR_LOST, other=rid)

    def _follow_liveliness(self) -> None:
        """Follow the motion-capture pose of every robot whose liveliness token went away,
        and start :attr:`steady` when every other robot has been seen alive.

        A dead robot stops where its wheels' watchdog left it, possibly out of radio
        range of this one and never heard; its mocap pose (the infrastructure still sees
        it) makes it an obstacle wherever it is. Declared from the loop, not the callback.
        """
        while self._liveliness:
            rid, alive = self._liveliness.popleft()
            if alive:
                self._alive.add(rid)
            else:
                self._alive.discard(rid)
            handle = self._dead.pop(rid, None)
            if handle is not None:
                handle.undeclare()
            self._dead_poses.pop(rid, None)
            if not alive and rid in self._radii:
                key = keys.mocap_key(self._fleet, rid)
                self._dead[rid] = self.transport.subscribe(key, self._on_dead_pose, queued=True)
        if self.steady is None and self._alive >= self._others:
            self.steady = LoopStats(started_s=time.monotonic(), cpu_at_start=cpu_seconds(),
                                    ages_before=self._ages.copy(),
                                    pose_ages_before=self._pose_ages.copy())  # fmt: skip

    def _on_dead_pose(self, key: str, payload: bytes) -> None:
        pose = decode_counted(MocapPose, key, payload, self.malformed)
        if pose is not None and pose.robot_id in self._dead:
            self._dead_poses[pose.robot_id] = pose

    def neighbour_ids(self) -> list[int]:
        """Robots heard from (within radio range at the time), fresh, stale or lost."""
        with self._lock:
            return sorted(self._neighbours)

    @property
    def subscribed_cells(self) -> list[keys.Cell]:
        return sorted(self._cells)

    def _emit(self, kind: EventKind, *, value: float = 0.0, other: int | None = None,
              detail: str = "") -> None:  # fmt: skip
        """Queue an event (published by the loop, so callbacks never publish)."""
        self._pending.append(Event(robot_id=self.id, stamp_ns=self.clock(), kind=kind,
                                   value=value, other=other, detail=detail[:200]))  # fmt: skip

    def _update_cells(self, x: float, y: float) -> None:
        """Follow the cells that intersect the communication disc around ``(x, y)``.

        The disc is padded by :data:`CELL_SLACK_M` and only recomputed after the robot
        has moved half that far, so the subscription always covers the true disc; a cell
        is let go only once it is a further slack away (hysteresis: a robot moving along
        a cell boundary does not declare and undeclare the same subscriptions).
        """
        last = self._cells_at
        if last is not None and math.hypot(x - last[0], y - last[1]) < 0.5 * CELL_SLACK_M:
            return
        self._cells_at = (x, y)
        size = self.cell_size
        wanted = set(keys.cells_within(x, y, self.comm_radius + CELL_SLACK_M, size))
        if wanted <= self._cells.keys() and len(self._cells) <= len(wanted) + 8:
            return
        keep = set(keys.cells_within(x, y, self.comm_radius + 2 * CELL_SLACK_M, size))
        for cell in [c for c in self._cells if c not in keep]:
            self._cells.pop(cell).undeclare()
        for cell in wanted - self._cells.keys():
            key = keys.state_key(self._fleet, cell)
            self._cells[cell] = self.transport.subscribe(key, self._on_state, queued=True,
                                                         remote=True)  # not its own states

    # -- control side ------------------------------------------------------------------
    def _publish(self, key: str, message: Message, now: int, *, reliable: bool = False) -> None:
        data = message.encode()
        self.transport.publish(key, data, reliable=reliable)
        if self._log is not None:
            self._log.write(message, log_time_ns=now, data=data)

    def _flush_events(self, now: int, *, reliable: bool = False) -> None:
        while self._pending:
            self._publish(self._event_key, self._pending.popleft(), now, reliable=reliable)

    def _observation(self, x: np.ndarray, now: int) -> tuple[Observation, list[Event]]:
        """Neighbours within sensing range; stale or lost ones become disc obstacles."""
        cfg = self.config
        px, py = float(x[0]), float(x[1])
        stale_ns = self._stale_ns
        horizon_ns = _HORIZON_NS
        margin = self.options.margin_m
        uncertain_speed = UNCERTAIN_SPEED_SHARE * self.config.v_max
        ids, positions, radii, headings, margins = [], [], [], [], []
        extra: list[tuple[float, float, float]] = []
        events: list[Event] = []
        graph = self._graph
        with self._lock:
            known = list(self._neighbours.items())
            graph_states = dict(self._graph_states) if graph else {}
        dead = dict(self._dead_poses)
        for rid, pose in dead.items():  # dead robots: where motion capture sees them
            r = self._radii[rid]
            if math.hypot(pose.x - px, pose.y - py) <= cfg.sensing_radius + self.spec.radius + r:
                extra.append((pose.x, pose.y, r + margin))
        edge = self.comm_radius - RANGE_EDGE_M
        for rid, nb in known:
            if rid in dead:
                continue
            st = nb.state
            age = now - st.stamp_ns
            silent = nb.lost or now - nb.received_ns > stale_ns
            if rid in graph:  # its link holds at its last known place: say so, near or far
                quiet = silent or age > stale_ns
                if quiet and not nb.stale_reported:
                    events.append(self._stale_event(rid, age, now))
                nb.stale_reported = quiet
            if silent and not nb.lost and nb.distance > edge:
                with self._lock:  # last heard at the edge of the range: it left the range
                    if self._neighbours.get(rid) is nb:
                        self._departed[rid] = self._neighbours.pop(rid)
                continue
            reach = cfg.sensing_radius + self.spec.radius + st.radius
            if math.hypot(st.x - px, st.y - py) > reach:
                continue
            held_up = not silent and age > stale_ns  # heard just now, but sent that long ago
            if held_up:
                self._ages.add(age / 1e6)  # (delayed on the way): used, as an obstacle
            if silent or held_up:  # a disc over where it may have drifted
                drift = min(max(age, 0), _DRIFT_NS) / 1e9
                dx, dy = 0.5 * st.vx * drift, 0.5 * st.vy * drift
                extra.append((st.x + dx, st.y + dy, st.radius + margin + math.hypot(dx, dy)))
                if not nb.stale_reported:
                    nb.stale_reported = True
                    events.append(self._stale_event(rid, age, now))
                continue
            nb.stale_reported = False
            self._ages.add(age / 1e6)
            ids.append(rid)
            ahead = min(max(age, 0), horizon_ns) / 1e9  # where it is now, at its velocity
            positions.append((st.x + st.vx * ahead, st.y + st.vy * ahead))
            late = max(ahead - self.options.period_s, 0.0)  # older than the loop alone makes it
            clearance = margin + uncertain_speed * late
            radii.append(st.radius + clearance)
            margins.append(clearance)
            headings.append(st.heading + st.omega * ahead)
        if ids:
            footprints = None
            if self._polygonal:
                footprints = tuple(self._footprints.get(rid) for rid in ids)
            neighbours = Neighbours(
                ids=np.array(ids, dtype=np.int64), positions=np.array(positions),
                radii=np.array(radii, dtype=float), headings=np.array(headings, dtype=float),
                footprints=footprints, margins=np.array(margins) if footprints else None,
            )  # fmt: skip
        else:
            neighbours = _NO_NEIGHBOURS
        ob = self._obstacles
        if ob.circles.shape[0] or ob.polygons:
            sensed = sensed_obstacles(np.array([[px, py]]), np.array([self.spec.radius]),
                                      np.array([cfg.sensing_radius]), ob)[0]  # fmt: skip
        else:
            sensed = ob  # only the bounds, always known
        if extra:
            sensed = replace(sensed, circles=np.vstack([sensed.circles, np.array(extra)]))
        places = self._graph_places(graph, graph_states, dead, now) if graph else {}
        peers = {rid: places[rid] for rid in self.task.peers if rid in places}
        status = self.task.evaluate(x, peers)
        links = _NO_LINKS
        if self.task.links:
            links = np.array([places[rid] for rid in self.task.links
                              if rid in places]).reshape(-1, 2)  # fmt: skip
        if graph:
            self.unheard = tuple(sorted(graph - places.keys()))
        obs = Observation(x=x, e=status.e, neighbours=neighbours, obstacles=sensed,
                          u_bar=status.u_bar, links=links)
        self._at_goal_now = status.done
        self._error_now = status.error_norm
        self._tasks_done_now = status.tasks_done
        return obs, events

    @staticmethod
    def _graph_places(graph: frozenset[int], states: dict[int, RobotState],
                      dead: dict[int, MocapPose], now: int) -> dict[int, np.ndarray]:  # fmt: skip
        """Graph neighbours' positions [2]: a dead one's motion-capture pose (heard before
        or not), else its latest state carried forward at its velocity by its age (at
        most the prediction horizon), fresh or not; the unheard ones are missing."""
        out = {}
        for rid in graph:
            pose, st = dead.get(rid), states.get(rid)
            if pose is not None:
                out[rid] = np.array([pose.x, pose.y])
            elif st is not None:
                ahead = min(max(now - st.stamp_ns, 0), _HORIZON_NS) / 1e9
                out[rid] = np.array([st.x + st.vx * ahead, st.y + st.vy * ahead])
        return out

    def _stale_event(self, rid: int, age_ns: int, now: int) -> Event:
        """``STALE_NEIGHBOUR``: robot ``rid``'s last state is ``age_ns`` old."""
        return Event(robot_id=self.id, stamp_ns=now, kind=EventKind.STALE_NEIGHBOUR,
                     value=age_ns / 1e9, other=rid)  # fmt: skip

    def _hold(self) -> ControlOutput:
        """Zero command while graph neighbours are still unheard (a formation's start)."""
        c = self.controller
        return ControlOutput(
            u=np.zeros(self.n), success=True,
            status=f"waiting for graph neighbours {list(self.unheard)}", delta=0.0,
            risk=RiskLevel.COMPLETELY_FREE, D=math.inf, Q=c.Q.copy(), s=c.s.copy(),
            active=np.zeros(0, dtype=np.int64), n_constraints=0, solve_time_s=0.0,
            cycle_time_s=0.0,
        )  # fmt: skip

    def cycle(self) -> ControlOutput | None:
        """One control cycle; the output, or ``None`` when the robot had no fresh pose."""
        self.transport.poll()  # what arrived since the last cycle: poses, neighbour states
        now = self.clock()
        self._flush_events(now)
        self._follow_liveliness()
        if self._older_said and self._older is not None:  # said: no need to hear more
            self._older.undeclare()
            self._older = None
        own = self._pose
        dt = self.options.period_s
        if self._last_cycle_ns is not None:
            dt = min(max((now - self._last_cycle_ns) / 1e9, 1e-3), 5 * self.options.period_s)
        self._last_cycle_ns = now
        # the pose's age by its stamp: one held up on the way is as old as one not renewed
        if own is None or now - min(own[1], own[0].stamp_ns) > self._pose_timeout_ns:
            if own is None and not self._no_pose_warned and (
                    time.monotonic() - self.stats.started_s > NO_POSE_WARN_S):  # fmt: skip
                self._no_pose_warned = True
                log.warning("agent %d: no motion-capture pose on %s after %.0f s; is the "
                            "sim backend (or the mocap bridge) running on this fleet and "
                            "network?", self.id, keys.mocap_key(self._fleet, self.id),
                            NO_POSE_WARN_S)  # fmt: skip
            if own is not None:
                self.pose_stops += 1
                if not self._pose_stopped:  # a new stretch of stops: say why (now and then)
                    self._pose_stopped = self._warn_pose_stop(own, now)
            self._seq += 1
            stop = VelocityCommand(robot_id=self.id, stamp_ns=now, seq=self._seq, vx=0.0, vy=0.0)
            self._publish(self._cmd_key, stop, now)
            self._last_cmd = (0.0, 0.0, 0.0)
            if own is not None:  # where it stopped, by its last measurement: neighbours
                # take it for the stale obstacle it is, and a backend restarted meanwhile
                # starts the robot there (backend_process.BackendNode.resume)
                pose = own[0]
                out = self.last_output if self.last_output is not None else self._hold()
                state = self._state(pose.x, pose.y, pose.heading, pose.stamp_ns, out,
                                    0.0, 0.0, 0.0)  # fmt: skip
                self._publish(self._state_key(pose.x, pose.y), state, now)
            return None
        self._pose_stopped = False
        pose = own[0]
        if self._log is not None and pose.seq != self._last_logged_pose:
            self._log.write(pose, log_time_ns=own[1])
            self._last_logged_pose = pose.seq
        self._pose_ages.add((now - pose.stamp_ns) / 1e6)
        # Where the robot is now, not when it was measured: the last command carried it on.
        x = np.array(self._carried(pose, now)[1 : 1 + self.n])
        self._update_cells(pose.x, pose.y)
        obs, events = self._observation(x, now)
        if self.unheard:  # a formation robot holds still until each graph neighbour is heard
            if not self._waiting_warned:
                self._waiting_warned = True
                log.info("agent %d: holding still until it hears graph neighbours %s",
                         self.id, list(self.unheard))  # fmt: skip
            out = self._hold()
        else:
            out = self.controller.step(obs, dt=dt)
        self.last_observation, self.last_output = obs, out
        self._seq += 1
        u = out.u
        if self.n == 3:  # body-frame input -> world-frame command (the backend turns it back)
            c, s = math.cos(float(x[2])), math.sin(float(x[2]))
            vx, vy, omega = c * u[0] - s * u[1], s * u[0] + c * u[1], float(u[2])
        else:
            vx, vy, omega = float(u[0]), float(u[1]), 0.0
        cmd = VelocityCommand(robot_id=self.id, stamp_ns=now, seq=self._seq, vx=vx, vy=vy,
                              omega=omega)  # fmt: skip
        self._publish(self._cmd_key, cmd, now)
        # The state as of its publication: until then the last command still drove.
        stamp, sx, sy, sheading = self._carried(pose, self.clock())
        self._last_cmd = (vx, vy, omega)
        state = self._state(sx, sy, sheading, stamp, out, vx, vy, omega)
        self._publish(self._state_key(pose.x, pose.y), state, now)
        events += self._transitions(out, now)
        for event in events:
            self._publish(self._event_key, event, now)
        return out

    def _state_key(self, x: float, y: float) -> str:
        """The key of the cell holding ``(x, y)``, where the state goes."""
        cell = keys.cell_of(x, y, self.cell_size)
        key = self._state_key_cache.get(cell)
        if key is None:
            key = self._state_key_cache.setdefault(cell, keys.state_key(self._fleet, cell))
        return key

    def _warn_pose_stop(self, own: tuple[MocapPose, int], now: int) -> bool:
        """Why the robot stopped for want of a fresh pose, at most every
        :data:`POSE_STOP_WARN_PERIOD_S`: none arrived lately (the backend or motion
        capture, or the router, out of reach), or one arrived already old (held up on
        the way, or clocks apart). Whether it said so (else a later cycle tries again)."""
        t = time.monotonic()
        if t - self._pose_warned_at < POSE_STOP_WARN_PERIOD_S:
            return False
        self._pose_warned_at = t
        pose, arrived_ns = own
        old, quiet = (now - pose.stamp_ns) / 1e9, (now - arrived_ns) / 1e9
        if quiet > self.options.pose_timeout_s:
            log.warning("agent %d: stopping, its pose is %.2f s old: none has arrived for "
                        "%.2f s (is the sim backend or motion capture running, and the "
                        "router reachable?); counted as pose_stops", self.id, old,
                        quiet)  # fmt: skip
        else:
            log.warning("agent %d: stopping, its pose is %.2f s old by its stamp although "
                        "it arrived %.2f s ago (held up on the way, or this host's clock is "
                        "ahead of the backend's); counted as pose_stops", self.id, old,
                        quiet)  # fmt: skip
        return True

    def _carried(self, pose: MocapPose, t_ns: int) -> tuple[int, float, float, float]:
        """``(stamp_ns, x, y, heading)``: ``pose`` carried forward by the last command to
        ``t_ns``, or to :data:`PREDICTION_HORIZON_S` after its measurement if that is
        earlier (``stamp_ns`` says which)."""
        ahead_ns = min(max(t_ns - pose.stamp_ns, 0), _HORIZON_NS)
        ahead = ahead_ns / 1e9
        vx, vy, omega = self._last_cmd
        return (pose.stamp_ns + ahead_ns, pose.x + vx * ahead, pose.y + vy * ahead,
                pose.heading + omega * ahead)  # fmt: skip

    def _state(self, x: float, y: float, heading: float, stamp_ns: int, out: ControlOutput,
               vx: float, vy: float, omega: float) -> RobotState:  # fmt: skip
        """The state as of ``stamp_ns``: ``x``, ``y``, ``heading`` are the pose carried
        forward to then."""
        D = out.D if not math.isnan(out.D) else math.inf
        return RobotState(
            robot_id=self.id, stamp_ns=stamp_ns, seq=self._seq & 0xFFFF_FFFF, x=x, y=y,
            heading=heading, vx=vx, vy=vy, omega=omega,
            goal_error=self._error_now, risk=out.risk, D=D, theta=out.theta,
            s=tuple(out.s[:3].tolist()),
            solve_time_us=min(int(out.solve_time_s * 1e6), 0xFFFF_FFFF),
            cycle_time_us=min(int(out.cycle_time_s * 1e6), 0xFFFF_FFFF),
            n_constraints=min(out.n_constraints, 0xFFFF), qp_success=out.success,
            tasks_done=tasks_counted(self._tasks_done_now, self._at_goal_now),
            at_goal=self._at_goal_now,
            radius=self.spec.radius,
        )  # fmt: skip

    def _transitions(self, out: ControlOutput, now: int) -> list[Event]:
        """Events for risk-level changes (Sec. IV-B), goal reached, QP failure."""
        events = []

        def event(kind: EventKind, value: float = 0.0, detail: str = "") -> None:
            events.append(Event(robot_id=self.id, stamp_ns=now, kind=kind, value=value,
                                detail=detail[:200]))  # fmt: skip

        old, new = self._risk, out.risk
        if new != old:
            D = out.D if math.isfinite(out.D) else 0.0
            if new == RiskLevel.STRONG_DEADLOCK:
                event(EventKind.ENTERED_STRONG_DEADLOCK, D)
            elif new == RiskLevel.WEAK_DEADLOCK and old < RiskLevel.WEAK_DEADLOCK:
                event(EventKind.ENTERED_WEAK_DEADLOCK, D)
            elif new < RiskLevel.WEAK_DEADLOCK <= old:
                event(EventKind.LEFT_DEADLOCK)
            self._risk = new
        if self._at_goal_now and not self._at_goal:
            event(EventKind.GOAL_REACHED, self._error_now)
            event(EventKind.TASK_COMPLETED, 1.0)
        if self._tasks_done_now > self._tasks_done:  # a station tour's visit (Sec. VIII-A)
            event(EventKind.TASK_COMPLETED, float(self._tasks_done_now))
        self._tasks_done = self._tasks_done_now
        self._at_goal = self._at_goal_now
        if not out.success and self._qp_ok:
            event(EventKind.QP_FAILED, detail=out.status)
        self._qp_ok = out.success
        return events

    # -- the loop ----------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Cycle at ``rate_hz`` on the monotonic clock until ``stop`` is set.

        Slots keep the phase :func:`first_slot` gives the loop. A cycle is on time when it
        starts within half a period of its slot and ends before the next slot; slots that
        pass while a cycle overruns are skipped.
        """
        period = self.options.period_s
        slot = first_slot(time.monotonic(), period, self._phase_index, self.options.phase_groups)
        self._next_metrics_s = slot + self.options.metrics_period_s
        if stop.wait(max(0.0, slot - time.monotonic())):
            return
        self.stats.started_s, self.stats.cpu_at_start = time.monotonic(), cpu_seconds()
        while not stop.is_set():
            began = time.monotonic()
            self.cycle()
            ended = time.monotonic()
            on_time = began - slot <= 0.5 * period and ended <= slot + period
            slot += period
            missed = 0
            if ended > slot:  # overran: the slots already gone are skipped
                missed = math.ceil((ended - slot) / period)
                slot += missed * period
            self.stats.count(on_time, missed)
            if self.steady is not None:
                self.steady.count(on_time, missed)
            if ended >= self._next_metrics_s:
                self.publish_metrics()
                self._next_metrics_s = ended + self.options.metrics_period_s
            stop.wait(max(0.0, slot - time.monotonic()))

    def _windowed(self, stats: LoopStats) -> tuple[DurationHistogram, DurationHistogram]:
        """The neighbour-state and own-pose ages taken in the window of ``stats``."""
        ages, pose_ages = self._ages, self._pose_ages
        if stats.ages_before is not None:
            ages = ages.minus(stats.ages_before)
        if stats.pose_ages_before is not None:
            pose_ages = pose_ages.minus(stats.pose_ages_before)
        return ages, pose_ages

    def _loop_values(self, stats: LoopStats | None, prefix: str, now_s: float, cpu_s: float,
                     histograms: bool) -> list[tuple[str, float]]:  # fmt: skip
        names = ("cycles", "on_time", "skipped", "rate_hz", "on_time_share",
                 "state_age_p50_ms", "state_age_p99_ms", "state_samples", "pose_age_p50_ms",
                 "pose_age_p99_ms", "cpu_cores", "elapsed_s")  # fmt: skip
        if stats is None:
            return [(prefix + name, math.nan) for name in names]
        elapsed = max(now_s - stats.started_s, 1e-9)
        ages, pose_ages = self._windowed(stats)
        age_p50, age_p99 = ages.percentiles((50, 99))
        pose_p50, pose_p99 = pose_ages.percentiles((50, 99))
        values = (float(stats.cycles), float(stats.on_time), float(stats.skipped),
                  stats.cycles / elapsed, stats.on_time_share, age_p50, age_p99,
                  float(ages.total), pose_p50, pose_p99, (cpu_s - stats.cpu_at_start) / elapsed,
                  elapsed)  # fmt: skip
        out = [(prefix + name, value) for name, value in zip(names, values, strict=True)]
        if histograms:
            out += ages.to_values(prefix + STATE_AGE_HISTOGRAM)
            out += pose_ages.to_values(prefix + POSE_AGE_HISTOGRAM)
        return out

    def metrics(self, *, final: bool = False, histograms: bool = False) -> Metrics:
        """Running statistics: rate, on-time share, neighbour-state ages, CPU, memory.

        The loop's figures come twice: since the agent started, and with the prefix
        ``steady_`` since it first saw the whole fleet alive (NaN until then). Age
        percentiles cover the whole window, to within half a millisecond
        (:class:`DurationHistogram`); ``final`` is 1 in an agent's last statistics. With
        ``histograms`` the windows' age histograms come too, under
        :data:`STATE_AGE_HISTOGRAM` and :data:`POSE_AGE_HISTOGRAM` (prefixed likewise),
        so that a fleet's percentiles can be taken over all of its agents' ages (a few
        hundred values: written to the stats file, see :meth:`stop`, not sent).
        """
        now_s, cpu_s = time.monotonic(), cpu_seconds()
        values = (
            *self._loop_values(self.stats, "", now_s, cpu_s, histograms),
            *self._loop_values(self.steady, "steady_", now_s, cpu_s, histograms),
            ("states_received", float(self.states_received)),
            ("states_out_of_range", float(self.states_out_of_range)),
            ("pose_stops", float(self.pose_stops)),
            ("malformed", float(self.malformed.count)),
            ("rss_mb", rss_mb()),
            ("cpu_s", cpu_s),
            ("final", float(final)),
        )
        return Metrics(stamp_ns=self.clock(), robot_id=self.id, values=values)

    def publish_metrics(self, *, final: bool = False) -> None:
        """Publish :meth:`metrics`; the ``final`` ones (at :meth:`stop`) reliably."""
        now = self.clock()
        self._publish(keys.metrics_key(self._fleet, self.id), self.metrics(final=final), now,
                      reliable=final)  # fmt: skip

    def write_stats(self, path: str) -> None:
        """The last statistics with the age histograms, as JSON ``{"robot_id", "values"}``
        in ``path`` (written whole or not at all: to a temporary file, then renamed)."""
        values = dict(self.metrics(final=True, histograms=True).values)
        tmp = f"{path}.{os.getpid()}.tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as out:
                json.dump({"robot_id": self.id, "values": values}, out)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):  # the write failed half-way: leave nothing behind
                os.unlink(tmp)

    def stop(self) -> None:
        """Final statistics (also to the stats file, if given), then ``AGENT_STOPPED``;
        undeclare; close the local log."""
        now = self.clock()
        try:
            if self._stats_path is not None:
                try:
                    self.write_stats(self._stats_path)
                except OSError as exc:
                    log.error("agent %d: cannot write its statistics to %s: %s", self.id,
                              self._stats_path, exc)  # fmt: skip
            self.publish_metrics(final=True)
            self._emit(EventKind.AGENT_STOPPED, value=float(self.stats.cycles))
            self._flush_events(now, reliable=True)
        finally:
            older = [self._older] if self._older is not None else []
            for handle in [*older, *self._dead.values(), *self._cells.values(),
                           *reversed(self._handles)]:  # fmt: skip
                handle.undeclare()
            self._older = None
            self._dead.clear()
            self._cells.clear()
            self._handles.clear()
            if self._log is not None:
                self._log.close()


def run_agent(scenario: Scenario, options: AgentOptions, settings: ZenohSettings, *,
              link: LinkModel | None = None, log_path: str | None = None,
              stats_path: str | None = None) -> int:  # fmt: skip
    """The ``unjam agent`` process: join the fleet, loop until SIGINT/SIGTERM, leave cleanly."""
    scenario.robot(options.robot_id)  # a robot the scenario does not have fails before joining

    def radio(session: Transport) -> Transport:
        return session if link is None else LossyLink(session, link)

    def build(transport: Transport) -> AgentNode:
        return AgentNode(scenario, options, transport, log_path=log_path, stats_path=stats_path)

    return serve(settings, build, wrap=radio)


__all__ = ["POSE_AGE_HISTOGRAM", "STATE_AGE_HISTOGRAM", "AgentNode", "AgentOptions",
           "LoopStats", "first_slot", "run_agent"]
