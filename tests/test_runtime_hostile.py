"""What a fleet process takes from a hostile or buggy client (in-memory transport): only a
bounded message, on a key that agrees with it, stamped no later than the clock allows,
and for the backend from one command source per robot."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from agent.control.types import RiskLevel
from agent.errors import WireError
from agent.runtime.transport import MemoryBus, MemoryTransport
from agent.scenario import load_scenario
from agent.wire import keys
from agent.wire.admission import (
    CLOCK_AHEAD_NS,
    MAX_BYTES,
    OversizedMessage,
    admit,
    admit_any,
)
from agent.wire.messages import (
    NO_ROBOT,
    Event,
    EventKind,
    Metrics,
    MocapPose,
    RobotState,
    RunInfo,
    VelocityCommand,
)
from sim_backend.backend_process import BackendNode, BackendOptions
from sim_backend.fleet.monitor import FleetMonitor

FLEET = keys.DEFAULT_FLEET
NOW = 1_000 * 1_000_000_000


def _state(robot_id: int, x: float, y: float, *, at_goal: bool = False,
           stamp_ns: int = NOW) -> RobotState:  # fmt: skip
    return RobotState(
        robot_id=robot_id, stamp_ns=stamp_ns, seq=1, x=x, y=y, heading=0.0, vx=0.0, vy=0.0,
        omega=0.0, goal_error=0.0 if at_goal else 1.0, risk=RiskLevel.COMPLETELY_FREE,
        D=float("inf"), theta=0.0, s=(1.0, 1.0), solve_time_us=1, cycle_time_us=1,
        n_constraints=0, qp_success=True, tasks_done=0, at_goal=at_goal, radius=0.2,
        rank=float(robot_id), stalled=False,
    )  # fmt: skip


def test_admit_takes_the_message_its_key_implies_and_refuses_the_rest() -> None:
    cmd = VelocityCommand(robot_id=3, stamp_ns=NOW, seq=1, vx=0.1, vy=0.0)
    assert admit(keys.cmd_key(FLEET, 3), cmd.encode(), VelocityCommand, now_ns=NOW) == cmd
    refusals = {
        "robot 99": (keys.cmd_key(FLEET, 99), cmd.encode(), VelocityCommand),
        "expected": (keys.event_key(FLEET, 3), cmd.encode(), VelocityCommand),
        "type 2 is not 3": (keys.mocap_key(FLEET, 3), cmd.encode(), MocapPose),
        "more than": (keys.cmd_key(FLEET, 3), cmd.encode() + b"\0", VelocityCommand),
    }
    for problem, (key, payload, cls) in refusals.items():
        with pytest.raises(WireError, match=problem):
            admit(key, payload, cls)
    fleet_wide = Event(robot_id=3, stamp_ns=NOW, kind=EventKind.COLLISION)
    with pytest.raises(WireError, match="names the fleet"):
        admit_any(keys.event_key(FLEET, None), fleet_wide.encode())
    ok = Event(robot_id=NO_ROBOT, stamp_ns=NOW, kind=EventKind.RUN_STARTED)
    assert admit_any(keys.event_key(FLEET, None), ok.encode()) == ok
    with pytest.raises(WireError, match="no message"):
        admit_any(keys.alive_key(FLEET, 3), ok.encode())


def test_admit_refuses_a_stamp_beyond_the_tolerance_ahead_of_the_clock() -> None:
    key = keys.cmd_key(FLEET, 3)
    within = VelocityCommand(robot_id=3, stamp_ns=NOW + CLOCK_AHEAD_NS, seq=1, vx=0.0, vy=0.0)
    assert admit(key, within.encode(), VelocityCommand, now_ns=NOW) == within
    beyond = VelocityCommand(robot_id=3, stamp_ns=NOW + CLOCK_AHEAD_NS + 1, seq=1, vx=0.0,
                             vy=0.0)  # fmt: skip
    with pytest.raises(WireError, match="ahead of this clock"):
        admit(key, beyond.encode(), VelocityCommand, now_ns=NOW)


def test_an_oversized_payload_is_refused_before_decoding() -> None:
    """A megabyte on a state key is refused by its size alone (a valid header does not
    make it decode), for every message class."""
    for cls, limit in MAX_BYTES.items():
        key = {RobotState: keys.state_key(FLEET, (0, 0), 1),
               VelocityCommand: keys.cmd_key(FLEET, 1), MocapPose: keys.mocap_key(FLEET, 1),
               Event: keys.event_key(FLEET, 1),
               Metrics: keys.metrics_key(FLEET, 1), RunInfo: keys.run_key(FLEET)}[cls]
        with pytest.raises(OversizedMessage) as info:
            admit(key, bytes(limit + 1), cls)
        assert (info.value.size, info.value.limit) == (limit + 1, limit)


def test_agent_metrics_fit_their_bound() -> None:
    from agent.runtime.agent_process import AgentNode, AgentOptions

    node = AgentNode(load_scenario("swap3"), AgentOptions(robot_id=0), MemoryTransport())
    node.start()
    assert len(node.metrics(final=True).encode()) <= MAX_BYTES[Metrics] // 2
    node.stop()


def _backend() -> tuple[BackendNode, MemoryBus, list[int]]:
    bus = MemoryBus()
    wall = [time.time_ns()]
    backend = BackendNode(load_scenario("swap3"), BackendOptions(watchdog_s=0.3),
                          MemoryTransport(bus), clock=lambda: wall[0])  # fmt: skip
    backend.start()
    return backend, bus, wall


def _command(bus_side: MemoryTransport, backend: BackendNode, robot: int, stamp_ns: int,
             vy: float, *, key_robot: int | None = None) -> list[float]:  # fmt: skip
    cmd = VelocityCommand(robot_id=robot, stamp_ns=stamp_ns, seq=1, vx=0.0, vy=vy)
    key = keys.cmd_key(FLEET, robot if key_robot is None else key_robot)
    bus_side.publish(key, cmd.encode())
    backend.apply_commands()
    return list(backend.physics.commands[backend.physics.index[robot]].tolist())


def test_backend_takes_a_command_only_on_its_robots_key() -> None:
    """A valid command for robot 1 published on another robot's key (or an unknown one's)
    never drives robot 1."""
    backend, bus, wall = _backend()
    agent = MemoryTransport(bus)
    assert _command(agent, backend, 1, wall[0], -0.2) == [0.0, -0.2, 0.0]
    rogue = MemoryTransport(bus)
    for key_robot in (99, 2):
        wall[0] += 10_000_000
        assert _command(rogue, backend, 1, wall[0], 0.5, key_robot=key_robot) == [0.0, -0.2, 0.0]
    assert backend.malformed.count == 2
    backend.stop()


def test_backend_takes_one_command_source_per_robot_until_it_goes_away(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The first session that speaks for a robot drives it; a second is dropped with one
    warning, even with newer stamps, until the first's agent leaves (its liveliness token
    goes away)."""
    backend, bus, wall = _backend()
    agent, rogue = MemoryTransport(bus), MemoryTransport(bus)
    token = agent.declare_liveliness(keys.alive_key(FLEET, 1))
    assert _command(agent, backend, 1, wall[0], -0.2) == [0.0, -0.2, 0.0]
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            wall[0] += 10_000_000
            assert _command(rogue, backend, 1, wall[0] + 90_000_000, 0.5) == [0.0, -0.2, 0.0]
    warned = [r.getMessage() for r in caplog.records if "second source" in r.getMessage()]
    assert len(warned) == 1 and "robot 1" in warned[0] and rogue.source_id in warned[0]
    assert backend.sources.refused == 3
    wall[0] += 10_000_000
    assert _command(agent, backend, 1, wall[0], -0.1) == [0.0, -0.1, 0.0]
    token.undeclare()  # the agent leaves: the next source that speaks takes the robot
    wall[0] += 10_000_000
    assert _command(rogue, backend, 1, wall[0], 0.3) == [0.0, 0.3, 0.0]
    assert backend.sources.owner(1) == rogue.source_id
    backend.stop()


def test_completion_is_judged_from_the_backends_poses_not_the_agents_claims() -> None:
    """A burst of states that say "at goal" ends nothing; poses at the goals do."""
    scenario = load_scenario("swap3")
    bus = MemoryBus()
    ids = [r.id for r in scenario.robots]
    monitor = FleetMonitor(MemoryTransport(bus), FLEET, ids, scenario=scenario)
    net = MemoryTransport(bus)
    now = time.time_ns()
    for r in scenario.robots:
        net.publish(keys.state_key(FLEET, (0, 0), r.id), _state(r.id, 0.0, 0.0, at_goal=True,
                                                                stamp_ns=now).encode())  # fmt: skip
    assert monitor.done() == [False] * len(ids)
    for r in scenario.robots:
        x, y = r.start
        net.publish(keys.mocap_key(FLEET, r.id), MocapPose(robot_id=r.id, stamp_ns=now, x=x,
                                                           y=y).encode())  # fmt: skip
    assert monitor.done() == [False] * len(ids)
    for r in scenario.robots[:-1]:
        x, y = r.goal
        net.publish(keys.mocap_key(FLEET, r.id), MocapPose(robot_id=r.id, stamp_ns=now, x=x,
                                                           y=y).encode())  # fmt: skip
    assert monitor.done() == [True] * (len(ids) - 1) + [False]
    last = scenario.robots[-1]
    net.publish(keys.mocap_key(FLEET, last.id), MocapPose(robot_id=last.id, stamp_ns=now,
                x=float(last.goal[0]), y=float(last.goal[1])).encode())  # fmt: skip
    assert all(monitor.done())
    assert not np.isnan(monitor.poses).any()
    monitor.close()


def test_the_hostile_bench_judges_each_hostile_run_against_the_clean_one() -> None:
    from sim_backend.fleet.hostile_bench import RunFigures, format_figures, verdict

    clean = RunFigures(states_per_s=400.0, on_time_share=0.995, watchdog_stops=0,
                       collisions=0, robots_at_goal=20, completion_time_s=30.0)  # fmt: skip
    refused = RunFigures(states_per_s=390.0, on_time_share=0.992, watchdog_stops=0,
                         collisions=0, robots_at_goal=20, completion_time_s=32.0,
                         client={"connected": False, "refused": 310, "big": 0, "junk": 0,
                                 "error": "Unable to connect"})  # fmt: skip
    robot = RunFigures(states_per_s=370.0, on_time_share=0.95, watchdog_stops=3,
                       collisions=1, robots_at_goal=19, completion_time_s=None,
                       client={"connected": True, "refused": 0, "big": 30, "junk": 150_000,
                               "keys": 202})  # fmt: skip
    figures = {"clean": clean, "hostile": refused, "compromised": robot}
    assert all(met for _, met, _ in verdict(figures, "hostile"))
    assert [met for _, met, _ in verdict(figures, "compromised")] == [False] * 6
    text = format_figures(figures)
    assert "refused 310 times, never connected" in text
    assert "sent 30 large puts, 150000 junk messages over 202 keys" in text
    assert text.count("MISSED") == 6
