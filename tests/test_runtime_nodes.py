"""Agent, backend and recorder nodes over the in-memory transport (no processes, no Zenoh)."""

from __future__ import annotations

import io
import logging
import math
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from agent.control.types import RiskLevel
from agent.errors import ConfigError
from agent.runtime import agent_log, agent_process, observation, own_pose
from agent.runtime.agent_process import DEFAULT_CELL_SIZE, AgentNode, AgentOptions
from agent.runtime.cells import CELL_KEEP_M, CellSubscriptions
from agent.runtime.histogram import DurationHistogram
from agent.runtime.loop_stats import STATE_AGE_HISTOGRAM
from agent.runtime.recorder import Recorder
from agent.runtime.transport import MemoryBus, MemoryTransport
from agent.scenario import load_scenario, parse_scenario
from agent.tasks import StationTour
from agent.wire import keys
from agent.wire.mcap_log import LogWriter, read_log
from agent.wire.messages import (
    Event,
    EventKind,
    Metrics,
    MocapPose,
    RobotState,
    VelocityCommand,
    decode,
)
from sim_backend.backend_process import BackendNode, BackendOptions, FleetPhysics
from sim_backend.fleet.orchestrator import read_agent_stats
from sim_backend.models import ModelState

FLEET = keys.DEFAULT_FLEET
M = TypeVar("M")
SECOND = 1_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.ns = 1_000 * SECOND

    def __call__(self) -> int:
        return self.ns

    def advance(self, seconds: float) -> None:
        self.ns += int(seconds * SECOND)


class Tap:
    """Everything published under ``expr`` on a bus, decoded."""

    def __init__(self, bus: MemoryBus, expr: str) -> None:
        self.transport = MemoryTransport(bus)
        self.messages: list[object] = []
        self.transport.subscribe(expr, lambda k, p: self.messages.append(decode(p, topic=k)))

    def of(self, cls: type[M]) -> list[M]:
        return [m for m in self.messages if isinstance(m, cls)]

    def events(self, kind: EventKind) -> list[Event]:
        return [e for e in self.of(Event) if e.kind == kind]


def _state(robot_id: int, x: float, y: float, stamp_ns: int) -> RobotState:
    return RobotState(
        robot_id=robot_id, stamp_ns=stamp_ns, seq=1, x=x, y=y, heading=0.0, vx=0.0, vy=0.0,
        omega=0.0, goal_error=1.0, risk=RiskLevel.COMPLETELY_FREE, D=float("inf"), theta=0.0,
        s=(1.0, 1.0), solve_time_us=1, cycle_time_us=1, n_constraints=0, qp_success=True,
        tasks_done=0, at_goal=False, radius=0.2, rank=float(robot_id), stalled=False,
    )  # fmt: skip


Setup = tuple[AgentNode, MemoryTransport, Tap, FakeClock]


@pytest.fixture
def setup() -> Setup:
    bus = MemoryBus()
    clock = FakeClock()
    scenario = load_scenario("swap3")
    node = AgentNode(scenario, AgentOptions(robot_id=0), MemoryTransport(bus), clock=clock)
    tap = Tap(bus, keys.fleet_expr(FLEET))
    node.start()
    return node, MemoryTransport(bus), tap, clock


def _pose(net: MemoryTransport, clock: FakeClock, x: float, y: float, seq: int = 1) -> None:
    pose = MocapPose(robot_id=0, stamp_ns=clock(), seq=seq, x=x, y=y)
    net.publish(keys.mocap_key(FLEET, 0), pose.encode())


def _publish_state(net: MemoryTransport, state: RobotState) -> None:
    cell = keys.cell_of(state.x, state.y, DEFAULT_CELL_SIZE)
    net.publish(keys.state_key(FLEET, cell, state.robot_id), state.encode())


def test_agent_stops_until_it_has_a_pose_then_publishes_command_and_state(setup: Setup) -> None:
    node, net, tap, clock = setup
    assert node.cycle() is None
    stop = tap.of(VelocityCommand)[-1]
    assert (stop.vx, stop.vy) == (0.0, 0.0)
    _pose(net, clock, 0.0, 2.0)
    out = node.cycle()
    assert out is not None and out.success
    cmd = tap.of(VelocityCommand)[-1]
    assert cmd.vy < 0  # swap3 robot 0 starts at (0, 2) and heads for (0, -2)
    state = tap.of(RobotState)[-1]
    assert (state.robot_id, state.x, state.y, state.at_goal) == (0, 0.0, 2.0, False)
    assert state.goal_error == pytest.approx(4.0)
    assert tap.events(EventKind.AGENT_STARTED)


def test_an_agent_without_a_pose_says_where_it_waits_for_one_once(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    node, _, _, _ = setup
    with caplog.at_level(logging.WARNING, logger=agent_process.__name__):
        node.cycle()  # just started: quiet
        node.stats.started_s -= own_pose.NO_POSE_WARN_S + 1.0  # as if started long ago
        node.cycle()
        node.cycle()
    warned = [r.getMessage() for r in caplog.records if "no motion-capture pose" in r.message]
    assert len(warned) == 1 and keys.mocap_key(FLEET, 0) in warned[0]


def test_neighbour_within_range_is_a_robot_and_a_stale_one_an_obstacle(setup: Setup) -> None:
    node, net, tap, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()  # subscribes the cells around the pose
    _publish_state(net, _state(1, 0.0, 1.4, clock()))
    node.cycle()
    obs = node.last_observation
    assert obs is not None and obs.neighbours.ids.tolist() == [1]
    clock.advance(1.0)  # past stale_after_s with no news from robot 1
    _pose(net, clock, 0.0, 2.0, seq=2)
    node.cycle()
    obs = node.last_observation
    assert obs is not None and obs.neighbours.count == 0
    assert obs.obstacles.circles.tolist() == [[0.0, 1.4, pytest.approx(0.21)]]
    assert [e.other for e in tap.events(EventKind.STALE_NEIGHBOUR)] == [1]
    _publish_state(net, _state(1, 0.0, 1.3, clock()))  # it speaks again: a robot again
    node.cycle()
    assert node.last_observation is not None
    assert node.last_observation.neighbours.ids.tolist() == [1]


def test_a_state_that_arrives_late_is_stale_by_its_stamp(setup: Setup) -> None:
    """A state held up on the way (a loaded router) is as old as its stamp says, however
    recently it arrived: past ``stale_after_s`` it makes an obstacle, as silence does, and
    it is reported once however many such states follow."""
    node, net, tap, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    for k in range(3):
        clock.advance(0.05)
        _publish_state(net, _state(1, 0.0, 1.4, clock() - int(0.8 * SECOND)))  # sent 0.8 s ago
        _pose(net, clock, 0.0, 2.0, seq=2 + k)
        node.cycle()
        obs = node.last_observation
        assert obs is not None and obs.neighbours.count == 0
        assert obs.obstacles.circles.tolist() == [[0.0, 1.4, pytest.approx(0.21)]]
    assert [e.other for e in tap.events(EventKind.STALE_NEIGHBOUR)] == [1]
    values = dict(node.metrics(histograms=True).values)
    ages = DurationHistogram.from_values(values, STATE_AGE_HISTOGRAM)
    assert ages is not None and ages.total == 3 and ages.max_ms >= 800.0  # used: counted
    _publish_state(net, _state(1, 0.0, 1.3, clock()))  # on time again: a robot again
    node.cycle()
    assert node.last_observation is not None
    assert node.last_observation.neighbours.ids.tolist() == [1]
    clock.advance(1.0)  # a newer state than that one, but again 0.7 s on the way
    _publish_state(net, _state(1, 0.0, 1.3, clock() - int(0.7 * SECOND)))
    _pose(net, clock, 0.0, 2.0, seq=9)
    node.cycle()
    assert node.last_observation is not None and node.last_observation.neighbours.count == 0
    assert [e.other for e in tap.events(EventKind.STALE_NEIGHBOUR)] == [1, 1]


def test_a_pose_that_arrives_late_stops_the_robot(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    """The own pose is as old as its stamp says: one held up on the way for longer than
    ``pose_timeout_s`` stops the robot, however recently it arrived (and says so, once)."""
    node, net, tap, clock = setup
    _pose(net, clock, 0.0, 2.0)
    assert node.cycle() is not None
    late = MocapPose(robot_id=0, stamp_ns=clock() - int(0.7 * SECOND), seq=2, x=0.0, y=2.0)
    clock.advance(0.05)
    net.publish(keys.mocap_key(FLEET, 0), late.encode())
    with caplog.at_level(logging.WARNING, logger=agent_process.__name__):
        assert node.cycle() is None
        assert node.cycle() is None
    cmd = tap.of(VelocityCommand)[-1]
    assert (cmd.vx, cmd.vy, cmd.omega) == (0.0, 0.0, 0.0)
    assert dict(node.metrics().values)["pose_stops"] == 2.0
    warned = [r.getMessage() for r in caplog.records if "pose is" in r.message]
    assert len(warned) == 1 and "0.75 s old" in warned[0]
    _pose(net, clock, 0.0, 2.0, seq=3)  # on time again
    assert node.cycle() is not None


def test_a_state_stamped_ahead_of_the_clock_is_refused(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    """A state stamped more than CLOCK_AHEAD_S ahead of the receiver's clock (a clock that
    disagrees, a forged stamp) is refused and said; one within the tolerance is kept."""
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    with caplog.at_level(logging.WARNING):
        for k in range(3):
            _publish_state(net, _state(1, 0.0, 1.4, clock() + SECOND + k))
        _publish_state(net, _state(2, 0.0, 1.0, clock() + int(0.05 * SECOND)))  # within
        node.cycle()
    warned = [r.getMessage() for r in caplog.records if "ahead of this clock" in r.message]
    assert len(warned) == 3 and "1.000 s ahead" in warned[0]
    assert node.neighbour_ids() == [2]
    assert node.malformed.count == 3


def test_a_state_stamped_in_the_future_does_not_hide_the_ones_after_it(setup: Setup) -> None:
    """Older states than the latest are dropped (overtaken on the way), but one stamped far
    ahead of the clock (a clock stepped back, a forged stamp) is refused: the robot's real
    states keep coming through, and it stays where they say."""
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    _publish_state(net, _state(1, 0.0, 1.3, clock()))
    node.cycle()
    _publish_state(net, _state(1, 0.0, 1.2, clock() - int(0.01 * SECOND)))  # overtaken
    node.cycle()
    assert node.last_observation is not None
    assert node.last_observation.neighbours.positions[0].tolist() == [0.0, 1.3]
    _publish_state(net, _state(1, -1.0, 2.0, clock() + 3600 * SECOND))  # from the future
    for k in range(3):
        clock.advance(0.05)
        _pose(net, clock, 0.0, 2.0, seq=2 + k)
        _publish_state(net, _state(1, 0.0, 1.3 - 0.01 * k, clock()))
        node.cycle()
        obs = node.last_observation
        assert obs is not None and obs.neighbours.ids.tolist() == [1]
        assert obs.neighbours.positions[0].tolist() == pytest.approx([0.0, 1.3 - 0.01 * k])


def test_a_robot_stopped_for_want_of_a_pose_still_says_where_it_is(setup: Setup) -> None:
    """Its state is its last measurement, stamped then, at rest: neighbours take it for a
    stale obstacle there, and a restarted backend starts the robot there."""
    node, net, tap, clock = setup
    _pose(net, clock, 0.3, 1.7)
    assert node.cycle() is not None
    measured = clock()
    clock.advance(1.0)  # no pose for a second: the robot stops
    assert node.cycle() is None
    state = tap.of(RobotState)[-1]
    assert (state.x, state.y, state.vx, state.vy) == (0.3, 1.7, 0.0, 0.0)
    assert state.stamp_ns == measured


def test_pose_stops_say_each_time_whether_poses_stopped_or_came_late(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    """Each stretch of pose stops is logged with its cause: no pose arriving (the backend
    or the router gone) is not blamed on delays or clocks."""
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    with caplog.at_level(logging.WARNING, logger=agent_process.__name__):
        assert node.cycle() is not None
        clock.advance(1.0)  # nothing arrives for a second
        assert node.cycle() is None and node.cycle() is None  # one stretch, said once
        _pose(net, clock, 0.0, 2.0, seq=2)
        assert node.cycle() is not None
        node.pose.warned_at = -math.inf  # (the log's rate limit, 10 s, has passed)
        late = MocapPose(robot_id=0, stamp_ns=clock() - int(0.7 * SECOND), seq=3, x=0.0,
                         y=2.0)  # fmt: skip
        net.publish(keys.mocap_key(FLEET, 0), late.encode())
        assert node.cycle() is None
    said = [r.getMessage() for r in caplog.records if "stopping" in r.getMessage()]
    assert len(said) == 2
    assert "none has arrived for 1.00 s" in said[0] and "held up" not in said[0]
    assert "0.70 s old by its stamp although it arrived 0.00 s ago" in said[1]


def test_a_second_agent_with_the_same_id_is_reported(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    with caplog.at_level(logging.ERROR, logger=agent_process.__name__):
        for _ in range(3):
            _publish_state(net, _state(0, 0.0, 1.9, clock()))  # robot 0, from elsewhere
            node.cycle()
    said = [r.getMessage() for r in caplog.records if "another process" in r.getMessage()]
    assert len(said) == 1 and "unjam agent --id 0" in said[0]


def test_a_state_on_another_robots_key_is_dropped_and_said(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    """No spoofing: a state naming robot 1 on robot 2's key is not robot 1's (keys.py,
    agent.wire.admission)."""
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    cell = keys.cell_of(0.0, 1.5, DEFAULT_CELL_SIZE)
    before = node.malformed.count
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            net.publish(keys.state_key(FLEET, cell, 2), _state(1, 0.0, 1.5, clock()).encode())
            node.cycle()
    said = [r.getMessage() for r in caplog.records if "dropped message" in r.getMessage()]
    assert said and "the key names robot 2, the payload robot 1" in said[0]
    assert keys.state_key(FLEET, cell, 2) in said[0]
    assert node.neighbour_ids() == [] and node.malformed.count == before + 3
    _publish_state(net, _state(1, 0.0, 1.5, clock()))  # on its own key: heard
    assert node.neighbour_ids() == [1]


def test_a_state_on_the_older_key_layout_is_reported_once(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    """Agents of an older unjam (one state key per cell) and of this one do not hear each
    other: the agent says so once, and lets the subscription go."""
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    older = keys.state_key(FLEET, (0, 1), 7).removesuffix("/7")
    with caplog.at_level(logging.ERROR, logger=agent_process.__name__):
        _publish_state(net, _state(1, 0.0, 1.5, clock()))  # this layout: no complaint
        node.cycle()
        assert not [r for r in caplog.records if "older unjam" in r.getMessage()]
        for _ in range(3):
            net.publish(older, _state(7, 0.0, 1.5, clock()).encode())
            node.cycle()
    said = [r.getMessage() for r in caplog.records if "older unjam" in r.getMessage()]
    assert len(said) == 1 and older in said[0]
    assert not node.radio.listens_to_older  # undeclared by the loop once said
    assert 7 not in node.neighbour_ids()  # not taken for a neighbour either


def test_states_from_beyond_the_radio_range_are_dropped(setup: Setup) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    cells = node.subscribed_cells
    assert (0, 0) in cells and (1, 0) in cells and len(cells) <= 25
    _publish_state(net, _state(2, 1.9, 2.0, clock()))  # subscribed cell, 1.9 m: heard
    _publish_state(net, _state(1, 1.5, 0.5, clock()))  # subscribed cell, 2.12 m: dropped
    _publish_state(net, _state(3, 30.0, 30.0, clock()))  # cell not subscribed
    assert node.neighbour_ids() == [2]


def test_cell_subscriptions_cover_the_disc_and_let_far_cells_go() -> None:
    """Along a walk in 2.5 cm steps: every cell the 2 m disc touches is subscribed, and
    after each recomputation none lies farther than CELL_KEEP_M beyond the disc."""
    transport = MemoryTransport(MemoryBus())
    cells = CellSubscriptions(transport, FLEET, 1, 2.0, 1.0, lambda key, payload: None)
    x = y = 0.3
    for step in range(800):
        heading = 0.7 * (step // 100)  # a new direction every 2.5 m
        x, y = x + 0.025 * math.cos(heading), y + 0.025 * math.sin(heading)
        cells.follow(x, y)
        held = set(cells.subscribed)
        assert set(keys.cells_within(x, y, 2.0, 1.0)) <= held
        at = cells._at
        assert at is not None
        assert held <= set(keys.cells_within(*at, 2.0 + CELL_KEEP_M, 1.0))
    cells.close()
    assert cells.subscribed == []


def test_lost_liveliness_makes_a_neighbour_an_obstacle(setup: Setup) -> None:
    node, net, tap, clock = setup
    other = MemoryTransport(net.bus)
    token = other.declare_liveliness(keys.alive_key(FLEET, 1))
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    _publish_state(net, _state(1, 0.0, 1.4, clock()))
    token.undeclare()
    node.cycle()
    obs = node.last_observation
    assert obs is not None and obs.neighbours.count == 0
    assert obs.obstacles.circles.tolist() == [[0.0, 1.4, pytest.approx(0.21)]]
    assert [e.other for e in tap.events(EventKind.NEIGHBOUR_JOINED)] == [1]
    assert [e.other for e in tap.events(EventKind.NEIGHBOUR_LOST)] == [1]


def test_malformed_bytes_are_counted_never_raised(setup: Setup) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    net.publish(keys.mocap_key(FLEET, 0), b"not an unjam message")
    net.publish(keys.state_key(FLEET, (0, 0), 1), b"UJ\x01\x01truncated")
    net.publish(keys.state_key(FLEET, (0, 0), 1), MocapPose(robot_id=1, stamp_ns=0, x=0,
                                                               y=0).encode())  # fmt: skip
    assert node.malformed.count == 3
    assert net.callback_errors == 0 and node.transport.callback_errors == 0
    assert node.cycle() is not None


def test_agent_stop_undeclares_and_reports(setup: Setup) -> None:
    node, net, tap, _ = setup
    node.stop()
    assert tap.events(EventKind.AGENT_STOPPED)
    assert node.subscribed_cells == []
    net.publish(keys.mocap_key(FLEET, 0), b"garbage")
    assert node.malformed.count == 0  # nothing is listening any more


def test_backend_integrates_commands_and_stops_a_robot_whose_commands_stop() -> None:
    bus = MemoryBus()
    scenario = load_scenario("swap3")
    wall = [time.time_ns()]  # commands age by their stamps on this clock, whatever the load
    backend = BackendNode(scenario, BackendOptions(watchdog_s=1.0), MemoryTransport(bus),
                          clock=lambda: wall[0])  # fmt: skip
    tap = Tap(bus, keys.fleet_expr(FLEET))
    backend.start()
    start = backend.physics.poses()[0].copy()
    cmd = VelocityCommand(robot_id=0, stamp_ns=wall[0], seq=1, vx=0.0, vy=-0.5)
    MemoryTransport(bus).publish(keys.cmd_key(FLEET, 0), cmd.encode())
    backend.apply_commands()
    for _ in range(10):
        backend.physics.step(0.01)
    backend.publish_mocap()
    moved = backend.physics.poses()[0]
    assert moved[1] == pytest.approx(start[1] - 0.05)
    assert [p.y for p in tap.of(MocapPose) if p.robot_id == 0][-1] == pytest.approx(moved[1])
    assert not tap.events(EventKind.WATCHDOG_STOP)
    wall[0] += 2 * SECOND  # no newer command since: it is older than the watchdog
    backend.apply_commands()
    assert [e.robot_id for e in tap.events(EventKind.WATCHDOG_STOP)] == [0]
    assert backend.physics.commands[0].tolist() == [0.0, 0.0, 0.0]
    backend.stop()


def test_a_backend_started_in_a_new_run_puts_robots_at_their_starts(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bus = MemoryBus()
    scenario = load_scenario("swap3")
    backend = BackendNode(scenario, BackendOptions(), MemoryTransport(bus))
    with caplog.at_level(logging.WARNING):
        assert backend.resume(wait_s=60.0) == []  # no agent alive: nothing to wait for
        backend.start()
    assert not [r for r in caplog.records if "started while" in r.getMessage()]
    starts = np.array([r.start for r in scenario.robots])
    np.testing.assert_allclose(backend.physics.poses()[:, :2], starts)
    backend.stop()


def _publishing(agents: MemoryTransport, where: dict[int, tuple[float, float]],
                stop: threading.Event) -> threading.Thread:  # fmt: skip
    """A thread publishing each robot's state in ``where``, every 10 ms until ``stop``."""

    def publish() -> None:
        while not stop.is_set():
            for rid, (x, y) in where.items():
                _publish_state(agents, _state(rid, x, y, time.time_ns()))
            stop.wait(0.01)

    thread = threading.Thread(target=publish)
    thread.start()
    return thread


def test_a_restarted_backend_continues_the_robots_whose_agents_run(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Agents 0 and 1 are alive and publishing: their robots continue where their states
    put them, and robot 2, whose agent is not running, starts at its start."""
    bus = MemoryBus()
    scenario = load_scenario("swap3")
    agents = MemoryTransport(bus)
    for rid in (0, 1):
        agents.declare_liveliness(keys.alive_key(FLEET, rid))
    where = {0: (0.7, 1.1), 1: (-1.2, -0.3)}
    backend = BackendNode(scenario, BackendOptions(), MemoryTransport(bus))
    stop = threading.Event()
    thread = _publishing(agents, where, stop)
    try:
        with caplog.at_level(logging.WARNING):
            assert backend.resume(wait_s=60.0) == [0, 1]  # returns once both are heard
    finally:
        stop.set()
        thread.join()
    poses = backend.physics.poses()[:, :2]
    np.testing.assert_allclose(poses, [where[0], where[1], scenario.robots[2].start])
    said = [r.getMessage() for r in caplog.records if "started while" in r.getMessage()]
    assert len(said) == 1 and "2 robots continue" in said[0] and "not heard" not in said[0]


def test_a_restarted_backend_starts_a_silent_agents_robot_at_its_start(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """An agent alive but silent (it publishes no state before it has a pose) leaves its
    robot at its start, once the wait is over."""
    bus = MemoryBus()
    scenario = load_scenario("swap3")
    MemoryTransport(bus).declare_liveliness(keys.alive_key(FLEET, 2))
    backend = BackendNode(scenario, BackendOptions(), MemoryTransport(bus))
    with caplog.at_level(logging.WARNING):
        assert backend.resume(wait_s=0.05) == []
    starts = np.array([r.start for r in scenario.robots])
    np.testing.assert_allclose(backend.physics.poses()[:, :2], starts)
    said = [r.getMessage() for r in caplog.records if "started while" in r.getMessage()]
    assert len(said) == 1 and "robots [2] (not heard) at their starts" in said[0]


def _clocked_backend(*, watchdog_s: float) -> tuple[BackendNode, MemoryBus, Tap, list[int]]:
    """A started swap3 backend on an injected wall clock (``wall[0]`` [ns]), a tap on its
    fleet's topics and the bus."""
    bus = MemoryBus()
    wall = [time.time_ns()]
    backend = BackendNode(load_scenario("swap3"), BackendOptions(watchdog_s=watchdog_s),
                          MemoryTransport(bus), clock=lambda: wall[0])  # fmt: skip
    tap = Tap(bus, keys.fleet_expr(FLEET))
    backend.start()
    return backend, bus, tap, wall


def test_backend_stops_a_robot_whose_command_arrives_fresh_but_was_stamped_long_ago(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Commands held up on the way (an overloaded router) are judged by their stamps: the
    wheels stop, ``WATCHDOG_STOP`` carries the age, and the log says why, once."""
    backend, bus, tap, wall = _clocked_backend(watchdog_s=0.3)
    t0, send = wall[0], MemoryTransport(bus)

    def command(seq: int, stamp_ns: int) -> list[float]:
        cmd = VelocityCommand(robot_id=0, stamp_ns=stamp_ns, seq=seq, vx=0.0, vy=-0.5)
        send.publish(keys.cmd_key(FLEET, 0), cmd.encode())
        backend.apply_commands()
        return list(backend.physics.commands[0].tolist())

    assert command(1, t0) == [0.0, -0.5, 0.0]
    wall[0] = t0 + 2_000_000_000  # the next ones arrive now, sent 1.95 s and 1.9 s ago
    with caplog.at_level(logging.WARNING):
        assert command(2, t0 + 50_000_000) == [0.0, 0.0, 0.0]
        assert command(3, t0 + 100_000_000) == [0.0, 0.0, 0.0]
    stops = tap.events(EventKind.WATCHDOG_STOP)
    assert [e.robot_id for e in stops] == [0] and stops[0].value == pytest.approx(1.95)
    assert sum("after its stamp" in r.getMessage() for r in caplog.records) == 1
    wall[0] += 10_000_000
    assert command(4, wall[0]) == [0.0, -0.5, 0.0]  # on time again: it drives
    backend.stop()


def test_backend_says_held_up_only_of_commands_that_arrived_old(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Commands that stop coming (a router down, the end of a run) stop the wheels by the
    watchdog without blaming the network's delay or the clocks."""
    backend, bus, tap, wall = _clocked_backend(watchdog_s=0.3)
    cmd = VelocityCommand(robot_id=0, stamp_ns=wall[0] - 5_000_000, seq=1, vx=0.0, vy=-0.5)
    MemoryTransport(bus).publish(keys.cmd_key(FLEET, 0), cmd.encode())  # 5 ms on the way
    with caplog.at_level(logging.WARNING):
        backend.apply_commands()
        wall[0] += 298_000_000  # its stamp is 0.303 s old, its arrival 0.298 s ago
        backend.apply_commands()
        wall[0] += 1_000_000_000
        backend.apply_commands()
    assert [e.robot_id for e in tap.events(EventKind.WATCHDOG_STOP)] == [0]
    assert not [r for r in caplog.records if "its stamp" in r.getMessage()]
    backend.stop()


def test_backend_command_stamped_in_the_future_does_not_freeze_the_wheels(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """One command stamped an hour ahead (a clock stepped back, a forged stamp) is refused
    and logged, and the robot's next real commands drive it; a command overtaken by a
    believable one is still dropped."""
    backend, bus, _, wall = _clocked_backend(watchdog_s=0.3)
    send = MemoryTransport(bus)

    def command(seq: int, stamp_ns: int, vy: float) -> list[float]:
        cmd = VelocityCommand(robot_id=0, stamp_ns=stamp_ns, seq=seq, vx=0.0, vy=vy)
        send.publish(keys.cmd_key(FLEET, 0), cmd.encode())
        backend.apply_commands()
        return list(backend.physics.commands[0].tolist())

    assert command(1, wall[0], -0.5) == [0.0, -0.5, 0.0]
    assert command(2, wall[0] - 10_000_000, -0.1) == [0.0, -0.5, 0.0]  # overtaken: dropped
    with caplog.at_level(logging.WARNING):
        assert command(3, wall[0] + 3600 * SECOND, 0.0) == [0.0, -0.5, 0.0]  # refused
        wall[0] += 50_000_000
        assert command(4, wall[0], -0.4) == [0.0, -0.4, 0.0]
        wall[0] += 50_000_000
        assert command(5, wall[0], -0.3) == [0.0, -0.3, 0.0]
    assert sum("ahead of this clock" in r.getMessage() for r in caplog.records) == 1
    assert backend.malformed.count == 1
    backend.stop()


def test_backend_reports_a_collision_once_when_it_begins() -> None:
    physics = FleetPhysics(load_scenario("swap3"))
    assert physics.new_collisions() == []
    x0 = physics.states[0].x
    physics.states[1] = ModelState(x=x0 + np.array([0.3, 0.0]), v=np.zeros(2))
    started = physics.new_collisions()
    assert [(i, j) for i, j, _ in started] == [(0, 1)]
    assert started[0][2] == pytest.approx(-0.1)
    assert physics.new_collisions() == []  # still overlapping: not a new collision


def _recording() -> tuple[Recorder, LogWriter, io.BytesIO, MemoryTransport]:
    """A started recorder writing to a buffer, and a session on its bus."""
    bus = MemoryBus()
    buffer = io.BytesIO()
    writer = LogWriter(buffer, source="recorder", scene_hz=0)
    recorder = Recorder(MemoryTransport(bus), writer)
    recorder.start()
    return recorder, writer, buffer, MemoryTransport(bus)


def test_recorder_writes_what_it_hears_and_counts_foreign_bytes() -> None:
    recorder, writer, buffer, net = _recording()
    net.publish(keys.mocap_key(FLEET, 4), MocapPose(robot_id=4, stamp_ns=5, x=1, y=2).encode())
    net.publish(keys.cmd_key(FLEET, 4), b"\x00\x01foreign")
    recorder.stop()
    net.publish(keys.mocap_key(FLEET, 4), MocapPose(robot_id=4, stamp_ns=6, x=1, y=2).encode())
    writer.close()
    buffer.seek(0)
    contents = read_log(buffer)
    assert recorder.malformed.count == 1
    assert len(contents.table(MocapPose).rows) == 1
    assert [e.detail for _, e in contents.events()] == ["recorder"]


def test_recorder_files_a_message_only_under_the_key_that_implies_it() -> None:
    """A pose sent on an event key or on a command key is not ground truth: it is refused."""
    recorder, writer, buffer, net = _recording()
    now = time.time_ns()
    pose = MocapPose(robot_id=3, stamp_ns=now, x=1, y=2).encode()
    net.publish(keys.event_key(FLEET, 999), pose)
    net.publish(keys.cmd_key(FLEET, 3), pose)
    net.publish(keys.mocap_key(FLEET, 4), pose)
    net.publish(keys.mocap_key(FLEET, 3), MocapPose(robot_id=3, stamp_ns=now + 10**9, x=1,
                                                    y=2).encode())  # fmt: skip
    net.publish(keys.mocap_key(FLEET, 3), pose)
    recorder.stop()
    writer.close()
    buffer.seek(0)
    rows = read_log(buffer).table(MocapPose).rows
    assert recorder.malformed.count == 4
    assert rows["robot_id"].tolist() == [3] and rows["stamp_ns"].tolist() == [now]


def test_agent_senses_only_obstacles_within_sensing_range() -> None:
    bus = MemoryBus()
    clock = FakeClock()
    scenario = load_scenario("circle20")
    node = AgentNode(scenario, AgentOptions(robot_id=0), MemoryTransport(bus), clock=clock)
    node.start()
    net = MemoryTransport(bus)
    obstacle = scenario.circles[0]
    cx, cy = obstacle.center
    for seq, (x, y) in enumerate([(cx + obstacle.radius + 0.5, cy), (cx + 30.0, cy + 30.0)]):
        pose = MocapPose(robot_id=0, stamp_ns=clock(), seq=seq, x=x, y=y)
        net.publish(keys.mocap_key(FLEET, 0), pose.encode())
        node.cycle()
        obs = node.last_observation
        assert obs is not None
        near = [tuple(c) for c in obs.obstacles.circles.tolist()]
        assert ((cx, cy, obstacle.radius) in near) == (seq == 0)
        assert all(np.hypot(c[0] - x, c[1] - y) - c[2] <= 1.2 + 1e-9 for c in near)
    node.stop()


def test_a_neighbour_silent_at_the_edge_of_the_range_left_it_and_is_forgotten(
    setup: Setup,
) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    _publish_state(net, _state(1, 1.9, 2.0, clock()))  # 1.9 m: near the 2 m edge
    _publish_state(net, _state(2, 0.0, 1.2, clock()))  # 0.8 m: well inside
    node.cycle()
    clock.advance(1.0)
    _pose(net, clock, 0.6, 2.0, seq=2)  # the robot moved towards where robot 1 was
    node.cycle()
    obs = node.last_observation
    assert obs is not None and obs.obstacles.circles.tolist() == [[0.0, 1.2, pytest.approx(0.21)]]
    assert node.neighbour_ids() == [2]


def test_fresh_neighbours_are_carried_forward_by_the_age_of_their_state(setup: Setup) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    moving = replace(_state(1, 0.0, 1.2, clock() - SECOND // 10), vx=0.5)
    _publish_state(net, moving)
    node.cycle()
    obs = node.last_observation
    assert obs is not None
    assert obs.neighbours.positions.tolist() == [[pytest.approx(0.05), pytest.approx(1.2)]]
    # 0.1 s old where the loop alone makes 0.05 s: the disc grows by 0.5 v_max * 0.05 s
    assert obs.neighbours.radii.tolist() == [pytest.approx(0.2 + 0.01 + 0.025)]


# -- formation and workshop tasks in the agent ------------------------------------------
# The formation error comes from the graph neighbours' received states, which are also
# the connectivity links; station visits become task_completed events and tasks_done.


def _task_node(name: str, robot_id: int) -> tuple[AgentNode, MemoryTransport, list[object],
                                             FakeClock]:
    bus = MemoryBus()
    clock = FakeClock()
    node = AgentNode(load_scenario(name), AgentOptions(robot_id=robot_id),
                     MemoryTransport(bus), clock=clock)
    heard: list[object] = []
    tap = MemoryTransport(bus)
    tap.subscribe(keys.fleet_expr(FLEET), lambda k, p: heard.append(decode(p, topic=k)))
    node.start()
    return node, MemoryTransport(bus), heard, clock


def _pose_of(net: MemoryTransport, clock: FakeClock, robot_id: int, x: float, y: float,
             heading: float = 0.0, seq: int = 1) -> None:
    pose = MocapPose(robot_id=robot_id, stamp_ns=clock(), seq=seq, x=x, y=y, heading=heading)
    net.publish(keys.mocap_key(FLEET, robot_id), pose.encode())


def test_formation_error_and_links_come_from_graph_neighbours_states() -> None:
    node, net, _, clock = _task_node("formation-obstacle", 1)  # follower, neighbours 0 and 3
    sc = node.scenario
    start = {r.id: r.start for r in sc.robots}
    _pose_of(net, clock, 1, *start[1])
    node.cycle()  # subscribes the cells around the pose
    for rid in (0, 2, 3):
        x, y = start[rid]
        if rid == 0:
            x += 0.3  # the leader moved ahead by 0.3 m
        state = _state(rid, x, y, clock())
        net.publish(keys.state_key(FLEET, keys.cell_of(x, y, DEFAULT_CELL_SIZE), rid),
                    state.encode())
    out = node.cycle()
    obs = node.last_observation
    assert out is not None and obs is not None
    # e = (p1 - p0 - f10) + (p1 - p3 - f13) = (-0.3, 0) + 0 (eq. 48); robot 2 is not used
    assert np.allclose(obs.e, [-0.3, 0.0])
    assert np.allclose(obs.links, [[start[0][0] + 0.3, start[0][1]], list(start[3])])
    assert out.u[0] > 0  # it follows the leader


def test_a_station_visit_in_the_agent_is_a_task_completed_event() -> None:
    node, net, heard, clock = _task_node("workshop", 0)
    tour = node.task
    assert isinstance(tour, StationTour)
    st = tour.station
    # on the stand-off circle, west of the workpiece, facing it (heading 0)
    _pose_of(net, clock, 0, st.center[0] - st.radius, st.center[1], 0.0)
    node.cycle()
    done = [m for m in heard if isinstance(m, Event) and m.kind == EventKind.TASK_COMPLETED]
    assert [e.value for e in done] == [1.0]
    states = [m for m in heard if isinstance(m, RobotState)]
    assert states[-1].tasks_done == 1 and not states[-1].at_goal
    assert tour.station is not st
    # the heading input turns it to the next station's workpiece
    nxt = tour.station
    theta_r = math.atan2(nxt.center[1] - st.center[1], nxt.center[0] - st.center[0] + st.radius)
    assert node.last_observation is not None and node.last_observation.u_bar is not None
    assert node.last_observation.u_bar[2] == pytest.approx(-0.8 * (0.0 - theta_r))


# A line of three: 0 (leader) - 1 - 2, 1.5 m apart, beyond the sensing reach 1.3 m.
GRAPH_LINE = """
[world]
dt = 0.05
steps = 100
[controller]
sensing_radius = 1.0
R_c = {R_c}
[formation]
leader = 0
edges = [[0, 1], [1, 2]]
[[robots]]
radius = 0.15
start = [0.0, 0.0]
goal = [5.0, 0.0]
[[robots]]
radius = 0.15
start = [-1.5, 0.0]
goal = [3.5, 0.0]
[[robots]]
radius = 0.15
start = [-3.0, 0.0]
goal = [2.0, 0.0]
"""


def _line_node(robot_id: int, R_c: float = 1.6, **options: float) -> tuple[
        AgentNode, MemoryTransport, list[object], FakeClock]:  # fmt: skip
    bus = MemoryBus()
    clock = FakeClock()
    scenario = parse_scenario(GRAPH_LINE.format(R_c=R_c), source="line.toml")
    node = AgentNode(scenario, AgentOptions(robot_id=robot_id, **options),  # type: ignore[arg-type]
                     MemoryTransport(bus), clock=clock)  # fmt: skip
    heard: list[object] = []
    tap = MemoryTransport(bus)
    tap.subscribe(keys.fleet_expr(FLEET), lambda k, p: heard.append(decode(p, topic=k)))
    node.start()
    return node, MemoryTransport(bus), heard, clock


def _say(node: AgentNode, net: MemoryTransport, state: RobotState) -> None:
    """Publish ``state`` under the cell key of the node's fleet-wide cell size."""
    cell = keys.cell_of(state.x, state.y, node.cell_size)
    net.publish(keys.state_key(FLEET, cell, state.robot_id), state.encode())


def test_the_radio_covers_the_connectivity_radius_and_refuses_less() -> None:
    node, net, _, clock = _line_node(0, R_c=3.0)
    assert node.comm_radius >= 3.0 + agent_process.RANGE_EDGE_M
    _pose_of(net, clock, 0, 0.0, 0.0)
    node.cycle()
    _say(node, net, _state(1, -2.5, 0.0, clock()))  # a graph neighbour 2.5 m away
    node.cycle()
    obs = node.last_observation
    assert obs is not None and node.states_out_of_range == 0
    assert obs.links.tolist() == [[-2.5, 0.0]]
    with pytest.raises(ConfigError) as err:  # enough for sensing, not for R_c
        _line_node(0, R_c=3.0, comm_radius=2.5)
    assert err.value.field == "comm_radius" and "R_c" in str(err.value)


def test_a_formation_robot_holds_still_until_it_has_heard_every_graph_neighbour() -> None:
    node, net, heard, clock = _line_node(1)  # follower between 0 and 2
    _pose_of(net, clock, 1, -1.5, 0.0)
    node.cycle()
    out = node.cycle()
    assert out is not None and not out.u.any() and node.unheard == (0, 2)
    _say(node, net, _state(0, 0.0, 0.0, clock()))
    out = node.cycle()
    assert out is not None and not out.u.any() and node.unheard == (2,)
    cmds = [m for m in heard if isinstance(m, VelocityCommand)]
    states = [m for m in heard if isinstance(m, RobotState) and m.robot_id == 1]
    assert len(cmds) == len(states) == 3 and not any(c.vx or c.vy for c in cmds)
    _say(node, net, _state(2, -2.9, 0.0, clock()))  # 0.1 m too close: e = (-0.1, 0)
    out = node.cycle()
    assert out is not None and out.u[0] > 0 and node.unheard == ()
    # a leader with nothing heard does not drive off either
    leader, net, _, clock = _task_node("formation-obstacle", 0)
    _pose_of(net, clock, 0, *leader.spec.start)
    leader.cycle()
    out = leader.cycle()
    assert out is not None and not out.u.any() and out.success


@pytest.mark.parametrize("distance", [1.5, 2.0])  # out of sensing range; at the radio's edge
def test_graph_neighbours_are_carried_forward_and_kept_where_they_fell_silent(
    distance: float,
) -> None:
    node, net, heard, clock = _line_node(1)
    x0 = -1.5 + distance
    assert distance > 1.0 + 0.3  # beyond sensing reach: never an obstacle disc
    _pose_of(net, clock, 1, -1.5, 0.0)
    node.cycle()
    _say(node, net, replace(_state(0, x0, 0.0, clock() - SECOND // 10), vx=0.5))
    _say(node, net, _state(2, -3.0, 0.0, clock()))
    node.cycle()
    obs = node.last_observation
    assert obs is not None
    # carried forward by its 0.1 s age, as collision neighbours are (eq. 48 uses it too)
    assert obs.links.tolist() == [[pytest.approx(x0 + 0.05), 0.0], [-3.0, 0.0]]
    assert obs.e.tolist() == pytest.approx([2 * -1.5 - (x0 + 0.05) + 3.0 - 0.0, 0.0],
                                           abs=1e-9)  # f_10 = -1.5, f_12 = 1.5: sum 0
    for k in range(10):  # the leader falls silent for 10 s; robot 2 keeps talking
        clock.advance(1.0)
        _pose_of(net, clock, 1, -1.5, 0.0, seq=2 + k)
        _say(node, net, _state(2, -3.0, 0.0, clock()))
        node.cycle()
    obs = node.last_observation
    assert obs is not None
    # its link stays at its last known place, carried at most the prediction horizon
    ahead = observation.PREDICTION_HORIZON_S
    assert obs.links.tolist() == [[pytest.approx(x0 + 0.5 * ahead), 0.0], [-3.0, 0.0]]
    assert obs.obstacles.circles.shape[0] == 0
    stale = [m for m in heard if isinstance(m, Event) and m.kind == EventKind.STALE_NEIGHBOUR]
    assert [e.other for e in stale] == [0]


def test_a_neighbour_that_left_the_range_and_then_died_is_an_obstacle_again(
    setup: Setup,
) -> None:
    node, net, _, clock = setup
    other = MemoryTransport(net.bus)
    token = other.declare_liveliness(keys.alive_key(FLEET, 1))
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    _publish_state(net, replace(_state(1, 1.9, 2.0, clock()), vx=0.4))
    clock.advance(1.0)
    _pose(net, clock, 0.0, 2.0, seq=2)
    node.cycle()
    assert node.neighbour_ids() == []  # silent at the edge: taken to have left the range
    token.undeclare()  # ... but it died there
    _pose(net, clock, 1.0, 2.0, seq=3)
    node.cycle()
    obs = node.last_observation
    assert obs is not None and obs.neighbours.count == 0
    (x, y, r), = obs.obstacles.circles.tolist()  # where it may have drifted: 0.2 m on
    assert (x, y, r) == (pytest.approx(2.0), pytest.approx(2.0), pytest.approx(0.31))


def test_a_dead_robot_never_heard_is_an_obstacle_where_motion_capture_sees_it(
    setup: Setup,
) -> None:
    node, net, tap, clock = setup
    token = MemoryTransport(net.bus).declare_liveliness(keys.alive_key(FLEET, 2))
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    token.undeclare()  # robot 2 dies far away, never heard by robot 0
    node.cycle()  # the loop starts following robot 2's mocap pose
    dead = MocapPose(robot_id=2, stamp_ns=clock(), seq=1, x=0.0, y=1.0)
    net.publish(keys.mocap_key(FLEET, 2), dead.encode())
    node.cycle()
    obs = node.last_observation
    assert obs is not None
    assert obs.obstacles.circles.tolist() == [[0.0, 1.0, pytest.approx(0.21)]]
    MemoryTransport(net.bus).declare_liveliness(keys.alive_key(FLEET, 2))  # restarted
    node.cycle()
    node.cycle()
    assert node.last_observation is not None
    assert node.last_observation.obstacles.circles.shape[0] == 0
    assert [e.other for e in tap.events(EventKind.NEIGHBOUR_JOINED)] == [2, 2]


def test_backend_reports_a_robot_entering_an_obstacle() -> None:
    scenario = load_scenario("circle20")
    physics = FleetPhysics(scenario)
    assert physics.new_collisions() == []
    k = 3
    cx, cy = scenario.circles[k].center
    physics.states[5] = ModelState(x=np.array([cx + scenario.circles[k].radius, cy]),
                                   v=np.zeros(2))  # fmt: skip
    ((i, j, gap),) = physics.new_collisions()
    assert (i, j) == (5, -1 - k) and gap == pytest.approx(-0.2)


def test_polygonal_agents_guard_one_barrier_per_pair() -> None:
    """Workshop robots (rectangles) see each other by footprint, heading carried forward
    like position: both sides of a pair then keep the same signed distance >= margin.
    (Seen as the other's bounding disc, each robot guarded a different barrier, and in
    the distributed workshop two robots overlapped by up to 6 cm, each keeping its own.)"""
    from agent.control import geometry
    from agent.control.types import BarrierKind

    bus, clock = MemoryBus(), FakeClock()
    scenario = load_scenario("workshop")
    poses = {0: (1.0, 1.0, 0.3), 1: (1.28, 1.12, -0.5)}
    nodes = {i: AgentNode(scenario, AgentOptions(robot_id=i, margin_m=0.01), MemoryTransport(bus),
                          clock=clock) for i in poses}  # fmt: skip
    net = MemoryTransport(bus)
    for i, node in nodes.items():
        node.start()
        x, y, th = poses[i]
        net.publish(keys.mocap_key(FLEET, i), MocapPose(robot_id=i, stamp_ns=clock(), seq=1, x=x,
                                                         y=y, heading=th).encode())  # fmt: skip
    for node in nodes.values():
        node.cycle()  # subscribes, publishes its state
    for node in nodes.values():
        node.cycle()  # hears the other
    h = {}
    for i, node in nodes.items():
        obs = node.last_observation
        assert obs is not None and obs.neighbours.footprints is not None
        rows = node.controller.rows(obs)
        h[i] = float(rows.h[rows.kind == BarrierKind.ROBOT][0])
    fp = scenario.robot(0).body.footprint
    assert fp is not None
    true = geometry.polygon_signed_distance(geometry.place(fp, np.array(poses[0])),
                                            geometry.place(fp, np.array(poses[1])))  # fmt: skip
    assert true > 0.02
    assert h[0] == pytest.approx(true - 0.01, abs=1e-9)  # the clock stood still: no drift
    assert h[1] == pytest.approx(true - 0.01, abs=1e-9)


def test_steady_statistics_start_once_the_whole_fleet_is_alive(setup: Setup) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    assert node.steady is None  # swap3 has robots 1 and 2, neither seen yet
    values = dict(node.metrics().values)
    assert math.isnan(values["steady_cycles"]) and values["cycles"] == node.stats.cycles
    net.declare_liveliness(keys.alive_key(FLEET, 1))
    node.cycle()
    assert node.steady is None  # one of two
    token = MemoryTransport(net.bus).declare_liveliness(keys.alive_key(FLEET, 2))
    node.cycle()
    steady = node.steady
    assert steady is not None and steady.cycles == 0
    node.stats.count(True, 0)
    steady.count(False, 2)
    values = dict(node.metrics().values)
    assert values["steady_cycles"] == 1 and values["steady_skipped"] == 2
    assert values["steady_on_time_share"] == pytest.approx(0.0)
    assert values["on_time_share"] == pytest.approx(1.0)
    token.undeclare()  # a robot leaving later does not restart the window
    node.cycle()
    assert node.steady is steady


def test_steady_state_ages_are_the_ones_taken_after_it_began(setup: Setup) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    _publish_state(net, _state(1, 0.0, 1.4, clock() - 30_000_000))  # 30 ms old when used
    node.cycle()
    net.declare_liveliness(keys.alive_key(FLEET, 1))
    net.declare_liveliness(keys.alive_key(FLEET, 2))
    _publish_state(net, _state(1, 0.0, 1.4, clock() - 5_000_000))  # 5 ms
    node.cycle()  # the window opens in this cycle, before its ages are taken
    values = dict(node.metrics().values)
    assert values["steady_state_samples"] == 1
    assert values["steady_state_age_p99_ms"] == pytest.approx(5.0, abs=DurationHistogram.BIN_MS)
    assert values["state_samples"] == 2
    assert values["state_age_p99_ms"] > 29.0


def test_an_agent_leaves_its_last_statistics_with_its_histograms(tmp_path: Path) -> None:
    """At stop: the stats file holds the age histograms (the fleet's percentiles pool them),
    and the last published statistics, marked final, come before AGENT_STOPPED."""
    bus, clock = MemoryBus(), FakeClock()
    path = tmp_path / "agent-0-stats.json"
    node = AgentNode(load_scenario("swap3"), AgentOptions(robot_id=0), MemoryTransport(bus),
                     clock=clock, stats_path=str(path))  # fmt: skip
    tap = Tap(bus, keys.fleet_expr(FLEET))
    net = MemoryTransport(bus)
    node.start()
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    _publish_state(net, _state(1, 0.0, 1.4, clock() - 10_000_000))
    for _ in range(3):  # the same state used three times: 10, 20 and 30 ms old
        node.cycle()
        clock.advance(0.01)
    node.stop()
    values = read_agent_stats(path)
    assert values is not None and values["final"] == 1.0 and values["state_samples"] == 3
    ages = DurationHistogram.from_values(values, STATE_AGE_HISTOGRAM)
    assert ages is not None and ages.total == 3
    assert ages.percentiles((50,))[0] == pytest.approx(20.0, abs=DurationHistogram.BIN_MS)
    # robots 1 and 2 never came up: no steady window, so no histogram of it
    assert DurationHistogram.from_values(values, "steady_" + STATE_AGE_HISTOGRAM) is None
    kinds = [type(m).__name__ if not isinstance(m, Event) else m.kind.name for m in tap.messages]
    last_metrics = len(kinds) - 1 - kinds[::-1].index("Metrics")
    assert kinds.index("AGENT_STOPPED") > last_metrics
    final = [m for m in tap.of(Metrics) if m.as_dict().get("final")]
    assert len(final) == 1 and not any("/" in name for name, _ in final[0].values)  # small


def test_an_unwritable_stats_file_is_logged_and_the_agent_still_says_goodbye(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bus, clock = MemoryBus(), FakeClock()
    path = tmp_path / "gone" / "agent-0-stats.json"  # its directory does not exist
    node = AgentNode(load_scenario("swap3"), AgentOptions(robot_id=0), MemoryTransport(bus),
                     clock=clock, stats_path=str(path))  # fmt: skip
    tap = Tap(bus, keys.fleet_expr(FLEET))
    node.start()
    with caplog.at_level(logging.ERROR):
        node.stop()
    assert str(path) in caplog.text and not path.parent.exists()
    assert tap.events(EventKind.AGENT_STOPPED)
    assert any(m.as_dict().get("final") for m in tap.of(Metrics))


def test_a_stats_file_half_written_leaves_nothing_behind(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    node = AgentNode(load_scenario("swap3"), AgentOptions(robot_id=0), MemoryTransport(MemoryBus()),
                     clock=FakeClock(), stats_path=str(tmp_path / "s.json"))  # fmt: skip

    def disk_full(obj: object, out: io.TextIOBase) -> None:
        out.write("{")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(agent_log.json, "dump", disk_full)
    node.stop()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text", ["", '{"robot_id": 0, "values": {"a": 1', '{"values": [1]}',
                                  '{"robot_id": 0}', '{"values": {"a": "x"}}'])  # fmt: skip
def test_a_broken_stats_file_is_reported_and_skipped(
    tmp_path: Path, text: str, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "agent-3-stats.json"
    path.write_text(text, encoding="utf-8")
    with caplog.at_level(logging.WARNING):
        assert read_agent_stats(path) is None
    assert str(path) in caplog.text
    assert read_agent_stats(tmp_path / "absent.json") is None  # killed before writing: quiet


def test_the_state_is_the_pose_carried_forward_to_its_publication(setup: Setup) -> None:
    node, net, tap, clock = setup
    _pose(net, clock, 0.0, 2.0)
    measured = clock()
    node.cycle()
    cmd = tap.of(VelocityCommand)[-1]
    assert cmd.vy < 0
    clock.advance(0.03)  # no new pose: the robot drove on at the command meanwhile
    node.cycle()
    state = tap.of(RobotState)[-1]
    assert state.stamp_ns == measured + 30_000_000
    assert state.x == pytest.approx(0.03 * cmd.vx) and state.y == pytest.approx(2.0 + 0.03 * cmd.vy)
    values = dict(node.metrics().values)
    assert values["pose_age_p99_ms"] == pytest.approx(30.0, abs=0.5)


def test_the_state_is_stamped_when_it_is_sent_not_when_its_cycle_began() -> None:
    bus = MemoryBus()
    clock = FakeClock()

    def ticking() -> int:  # a millisecond passes at every reading, as a loaded cycle takes
        clock.advance(0.001)
        return clock()

    node = AgentNode(load_scenario("swap3"), AgentOptions(robot_id=0), MemoryTransport(bus),
                     clock=ticking)  # fmt: skip
    tap = Tap(bus, keys.fleet_expr(FLEET))
    node.start()
    net = MemoryTransport(bus)
    measured = clock()  # the pose's stamp (the agent's readings tick the clock on)
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    first = tap.of(VelocityCommand)[-1]
    node.cycle()
    began = tap.of(VelocityCommand)[-1].stamp_ns
    state = tap.of(RobotState)[-1]
    assert state.stamp_ns > began
    driven = (state.stamp_ns - measured) / 1e9
    assert state.y == pytest.approx(2.0 + first.vy * driven)


def test_a_graph_neighbour_that_dies_unheard_is_linked_where_mocap_sees_it() -> None:
    """A team mate that died before this robot ever heard it does not hold the robot for
    ever: its motion-capture pose is where its link is."""
    node, net, _, clock = _line_node(1)  # a follower of robots 0 and 2
    token = MemoryTransport(net.bus).declare_liveliness(keys.alive_key(FLEET, 2))
    _pose_of(net, clock, 1, -1.5, 0.0)
    node.cycle()
    _say(node, net, _state(0, 0.0, 0.0, clock()))
    token.undeclare()  # robot 2 dies, never heard
    node.cycle()
    dead = MocapPose(robot_id=2, stamp_ns=clock(), seq=1, x=-3.0, y=0.0)
    net.publish(keys.mocap_key(FLEET, 2), dead.encode())
    for k in range(3):
        clock.advance(0.05)
        _pose_of(net, clock, 1, -1.5, 0.0, seq=2 + k)
        _say(node, net, _state(0, 0.0, 0.0, clock()))
        out = node.cycle()
    assert node.unheard == () and out is not None and not out.status.startswith("waiting")
    obs = node.last_observation
    assert obs is not None and [-3.0, 0.0] in obs.links.tolist()


def test_a_stretch_of_pose_stops_within_the_log_limit_is_said_when_it_may_be(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    with caplog.at_level(logging.WARNING, logger=agent_process.__name__):
        node.cycle()
        clock.advance(1.0)
        node.cycle()  # said
        _pose(net, clock, 0.0, 2.0, seq=2)
        node.cycle()
        clock.advance(1.0)
        node.cycle()  # a second stretch, within 10 s of the first word: not yet
        node.pose.warned_at = -math.inf  # the limit has passed, the stretch goes on
        node.cycle()
    said = [r.getMessage() for r in caplog.records if "stopping" in r.getMessage()]
    assert len(said) == 2


def test_first_slot_puts_each_phase_group_at_its_share_of_the_period() -> None:
    period = 0.05
    now = 1234.5678
    assert agent_process.first_slot(now, period, 3, 0) == now  # no groups: its own phase
    slots = [agent_process.first_slot(now, period, rid, 4) for rid in range(8)]
    for rid, slot in enumerate(slots):
        assert now <= slot < now + period
        phase = (slot - (rid % 4) * period / 4) / period
        assert phase == pytest.approx(round(phase), abs=1e-9)  # k period + its group's share
    assert slots[:4] == slots[4:]  # one group, one phase, whatever the id
    assert len({round(s % period, 9) for s in slots}) == 4
    with pytest.raises(ConfigError, match="phase_groups"):
        AgentOptions(robot_id=0, phase_groups=-1)


SPREAD_IDS = """
[world]
dt = 0.05
steps = 100
[[robots]]
id = 4
start = [0.0, 0.0]
goal = [1.0, 0.0]
[[robots]]
id = 8
start = [0.0, 1.0]
goal = [1.0, 1.0]
"""


def test_the_phase_group_is_the_robots_place_in_the_scenario_not_its_id() -> None:
    scenario = parse_scenario(SPREAD_IDS, source="ids.toml")
    bus = MemoryBus()
    slots = []
    for rid in (4, 8):  # both multiples of 4: by id they would share one phase
        node = AgentNode(scenario, AgentOptions(robot_id=rid), MemoryTransport(bus),
                         clock=FakeClock())  # fmt: skip
        slots.append(agent_process.first_slot(100.0, 0.05, node.phase_index, 4))
    assert slots[1] - slots[0] == pytest.approx(0.05 / 4)


def test_the_loop_cycles_in_the_phase_of_its_group(monkeypatch: pytest.MonkeyPatch) -> None:
    bus = MemoryBus()
    scenario = parse_scenario(SPREAD_IDS, source="ids.toml")  # robot 8 is the second
    node = AgentNode(scenario, AgentOptions(robot_id=8, phase_groups=4),
                     MemoryTransport(bus), clock=FakeClock())  # fmt: skip
    period = node.options.period_s
    firsts: list[float] = []
    real = agent_process.first_slot

    def first_slot(now_s: float, period_s: float, index: int, groups: int) -> float:
        assert (period_s, index, groups) == (period, 1, 4)
        firsts.append(real(now_s, period_s, index, groups))
        return firsts[-1]

    starts: list[float] = []
    stop = threading.Event()

    def cycle() -> None:
        starts.append(time.monotonic())
        if len(starts) == 8:
            stop.set()

    monkeypatch.setattr(agent_process, "first_slot", first_slot)
    monkeypatch.setattr(node, "cycle", cycle)
    thread = threading.Thread(target=node.run, args=(stop,))
    thread.start()
    thread.join(timeout=30)
    assert not thread.is_alive() and len(firsts) == 1
    for i, t in enumerate(starts):  # never before its slot (a late one skips slots: later)
        assert t >= firsts[0] + i * period - 1e-3
    lateness = sorted((t - firsts[0] + 1e-3) % period - 1e-3 for t in starts)
    assert lateness[len(starts) // 2] < 0.008  # most start at their slots (a loaded host: late)


def _stall(node: AgentNode, net: MemoryTransport, clock: FakeClock, x: float, y: float,
           seconds: float, neighbour: RobotState | None = None) -> None:
    """Cycle the agent for ``seconds`` with its pose held at ``(x, y)`` (and a
    neighbour's state re-published each cycle)."""
    for _ in range(round(seconds / 0.05)):
        if neighbour is not None:
            _publish_state(net, replace(neighbour, stamp_ns=clock()))
        pose = MocapPose(robot_id=node.id, stamp_ns=clock(), seq=node.outbox.seq + 1, x=x, y=y)
        net.publish(keys.mocap_key(FLEET, node.id), pose.encode())
        node.cycle()
        clock.advance(0.05)


def test_an_agent_that_makes_no_progress_says_when_its_stall_begins_and_ends(
        setup: Setup) -> None:  # fmt: skip
    node, net, tap, clock = setup
    assert node.give_way is not None and not node.give_way.task.engaged
    act_s = node.controller.config.stall_act_s
    _stall(node, net, clock, 0.0, 2.0, 4.5)  # swap3 robot 0 held at its start
    assert not tap.events(EventKind.STALL_STARTED) and not tap.of(RobotState)[-1].stalled
    _stall(node, net, clock, 0.0, 2.0, 1.0)
    (started,) = tap.events(EventKind.STALL_STARTED)
    assert started.value == pytest.approx(4.0)  # the task error, 4 m from its goal
    assert not tap.of(RobotState)[-1].stalled  # named, not yet resolved
    _stall(node, net, clock, 0.0, 2.0, act_s)
    state = tap.of(RobotState)[-1]
    assert state.stalled and node.give_way.task.engaged  # resolved: the route engaged
    assert state.rank == RobotState.own_rank(0, True, False) < 0.0  # stalled robots first
    assert node.last_observation is not None and node.last_observation.routed
    _stall(node, net, clock, 0.0, 1.8, 0.05)  # 20 cm nearer: progress
    (ended,) = tap.events(EventKind.STALL_ENDED)
    assert ended.value == pytest.approx((ended.stamp_ns - started.stamp_ns) / 1e9)
    assert act_s <= ended.value <= act_s + 1.0
    assert not tap.of(RobotState)[-1].stalled
    assert node.progress.stalled_since_ns is None
    node.stop()


def test_an_agent_next_to_a_stronger_stalled_neighbour_yields_and_inherits_its_rank(
) -> None:  # fmt: skip
    bus = MemoryBus()
    clock = FakeClock()
    node = AgentNode(load_scenario("swap3"), AgentOptions(robot_id=1), MemoryTransport(bus),
                     clock=clock)  # fmt: skip
    tap = Tap(bus, keys.fleet_expr(FLEET))
    node.start()
    net = MemoryTransport(bus)
    x, y = node.spec.start
    ox, oy = load_scenario("swap3").robot(0).goal
    d = math.hypot(x - ox, y - oy)
    ahead = replace(_state(0, x + 0.5 * (x - ox) / d, y + 0.5 * (y - oy) / d, clock()),
                    stalled=True, rank=RobotState.own_rank(0, True, False))
    # robot 0 stalled (its stall resolved), 10 cm away, robot 1 on its way to its goal
    assert node.give_way is not None
    _stall(node, net, clock, x, y, 0.05)  # alone: not yielding
    assert node.give_way.right_of_way.yielding_to is None
    assert [st for st in tap.of(RobotState) if st.robot_id == 1][-1].rank == 1.0
    _stall(node, net, clock, x, y, 0.1, ahead)
    assert node.give_way.settle(timeout_s=10.0)  # the refuge search, on the worker thread
    _stall(node, net, clock, x, y, 0.05, ahead)  # a cycle with its result
    assert node.give_way.settle(timeout_s=10.0)
    assert node.give_way.right_of_way.yielding_to == 0
    assert node.give_way.routes_built == 1  # robot 0's route, built when it was needed
    state = [st for st in tap.of(RobotState) if st.robot_id == 1][-1]
    assert (state.rank, state.stalled) == (ahead.rank, False)  # inherited; not stalled itself
    refuge = node.give_way.right_of_way.refuge
    assert refuge is not None
    e = node.last_observation.e if node.last_observation is not None else None
    assert e is not None
    cx, cy = refuge.carrot(x, y)
    assert (float(e[0]), float(e[1])) == pytest.approx((x - cx, y - cy))  # aims at the refuge
    node.stop()


def test_a_version_1_neighbour_state_is_a_peer_that_is_not_stalled(setup: Setup) -> None:
    node, net, _, clock = setup
    _pose(net, clock, 0.0, 2.0)
    node.cycle()
    old = _state(1, 0.0, 1.4, clock()).encode()
    v1 = bytearray(old[: -9])
    v1[2] = 1
    cell = keys.cell_of(0.0, 1.4, DEFAULT_CELL_SIZE)
    net.publish(keys.state_key(FLEET, cell, 1), bytes(v1))
    _pose(net, clock, 0.0, 2.0, seq=2)
    node.cycle()
    (peer,) = node.observer.peers
    assert (peer.id, peer.rank, peer.stalled) == (1, 1.0, False)
    assert node.malformed.count == 0


class _SlowRightOfWay:
    """A right of way whose update waits until the test lets it finish."""

    def __init__(self, refuge: object) -> None:
        self.refuge = refuge
        self.release = threading.Event()
        self.rank = 1.0
        self.yielding_to: int | None = None

    def update(self, *_: object) -> object:
        assert self.release.wait(timeout=10.0)
        self.rank, self.yielding_to = 0.0, 0
        return self.refuge


def test_a_slow_right_of_way_update_does_not_hold_up_the_cycle() -> None:
    """The refuge search runs on a worker thread: the cycle goes on with the last result,
    and the next cycle after the search uses its refuge."""
    from agent.route import Route
    from agent.runtime.give_way import GiveWay
    from agent.yielding import Peer

    scenario = load_scenario("swap3")
    task = scenario.task(1)
    way = GiveWay.of(scenario, 1, task)
    assert way is not None
    refuge = Route(way.task.route.map, (-1.0, -1.5), way.task.route.half_width)
    slow = _SlowRightOfWay(refuge)
    way.right_of_way = slow  # type: ignore[assignment]
    x = np.array([1.0, 0.5])
    status = task.evaluate(x)
    stalled = [Peer(id=0, p=(1.3, 0.5), radius=0.2, rank=-1.0, stalled=True)]
    try:
        held = way.apply(6.0, x, status, True, stalled)
        assert not way.settle(0.0) and way.rank == 1.0  # returned, the update still running
        assert np.array_equal(held.e, way.task.evaluate(x).e)  # no refuge yet: the route
        slow.release.set()
        assert way.settle(timeout_s=10.0) and way.rank == 0.0
        aimed = way.apply(6.05, x, status, True, stalled)
        cx, cy = refuge.carrot(1.0, 0.5)
        assert aimed.e.tolist() == pytest.approx([1.0 - cx, 0.5 - cy])
        assert not np.allclose(aimed.e, held.e)
    finally:
        slow.release.set()
        way.close()
