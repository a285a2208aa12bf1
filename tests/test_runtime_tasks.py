"""Formation and workshop tasks inside the agent node (in-memory transport, fake clock):
the formation error comes from the graph neighbours' received states, which are also
the connectivity links; station visits become task_completed events and tasks_done."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.control.types import RiskLevel
from agent.runtime.agent_process import DEFAULT_CELL_SIZE, AgentNode, AgentOptions
from agent.runtime.transport import MemoryBus, MemoryTransport
from agent.tasks import StationTour
from agent.wire import keys
from agent.wire.messages import Event, EventKind, MocapPose, RobotState, decode
from sim_backend.scenario import load_scenario

FLEET = keys.DEFAULT_FLEET
SECOND = 1_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.ns = 1_000 * SECOND

    def __call__(self) -> int:
        return self.ns


def _state(robot_id: int, x: float, y: float, stamp_ns: int) -> RobotState:
    return RobotState(
        robot_id=robot_id, stamp_ns=stamp_ns, seq=1, x=x, y=y, heading=0.0, vx=0.0, vy=0.0,
        omega=0.0, goal_error=0.0, risk=RiskLevel.COMPLETELY_FREE, D=float("inf"), theta=0.0,
        s=(1.0, 1.0), solve_time_us=1, cycle_time_us=1, n_constraints=0, qp_success=True,
        tasks_done=0, at_goal=False, radius=0.15,
    )  # fmt: skip


def _node(name: str, robot_id: int) -> tuple[AgentNode, MemoryTransport, list[object],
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


def _pose(net: MemoryTransport, clock: FakeClock, robot_id: int, x: float, y: float,
          heading: float = 0.0, seq: int = 1) -> None:
    pose = MocapPose(robot_id=robot_id, stamp_ns=clock(), seq=seq, x=x, y=y, heading=heading)
    net.publish(keys.mocap_key(FLEET, robot_id), pose.encode())


def test_formation_error_and_links_come_from_graph_neighbours_states() -> None:
    node, net, _, clock = _node("formation-obstacle", 1)  # follower, neighbours 0 and 3
    sc = node.scenario
    start = {r.id: r.start for r in sc.robots}
    _pose(net, clock, 1, *start[1])
    node.cycle()  # subscribes the cells around the pose
    for rid in (0, 2, 3):
        x, y = start[rid]
        if rid == 0:
            x += 0.3  # the leader moved ahead by 0.3 m
        state = _state(rid, x, y, clock())
        net.publish(keys.state_key(FLEET, rid, keys.cell_of(x, y, DEFAULT_CELL_SIZE)),
                    state.encode())
    out = node.cycle()
    obs = node.last_observation
    assert out is not None and obs is not None
    # e = (p1 - p0 - f10) + (p1 - p3 - f13) = (-0.3, 0) + 0 (eq. 48); robot 2 is not used
    assert np.allclose(obs.e, [-0.3, 0.0])
    assert np.allclose(obs.links, [[start[0][0] + 0.3, start[0][1]], list(start[3])])
    assert out.u[0] > 0  # it follows the leader


def test_a_station_visit_in_the_agent_is_a_task_completed_event() -> None:
    node, net, heard, clock = _node("workshop", 0)
    tour = node.task
    assert isinstance(tour, StationTour)
    st = tour.station
    # on the stand-off circle, west of the workpiece, facing it (heading 0)
    _pose(net, clock, 0, st.center[0] - st.radius, st.center[1], 0.0)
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
