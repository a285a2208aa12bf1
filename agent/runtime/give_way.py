"""Stall resolution in one agent: the route around static obstacles and the right of way.

The same behaviour as the batch runner with shaping on (``sim_backend.runner``), for one
robot that knows its neighbours only by what they publish:

- when the controller counts the robot stalled (:mod:`agent.control.stall`), its
  :class:`~agent.tasks.RoutedNavigationTask` engages its route (from then on it aims at
  the route's carrot);
- a :class:`~agent.yielding.RightOfWay` decides each cycle whether the robot yields and
  to which refuge; while it yields, the task error is the offset from the refuge's
  carrot. Its peers are the live neighbours the observation senses as robots, at their
  carried-forward positions, with the bounding radius, ``rank`` and ``stalled`` flag of
  their latest ``RobotState``; the robot publishes its own rank (inherited while it
  yields) and stall flag in its state in turn.

One departure from the batch runner: there, the route a robot yields from is the other
robot's current one, its refuge's while the other yields itself. An agent does not know
another's refuge (it is not on the wire), so it always takes the other robot's route to
its goal. A neighbour's route is built from the scenario the first time the right of way
asks for it (one Dijkstra over the static map: about 50 ms on circle20's map) and kept;
building every robot's route when the agent starts would cost each agent of a 20-robot
fleet about a second of CPU, most of it for robots it never yields to.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from agent.route import Route
from agent.scenario import Scenario
from agent.tasks import RoutedNavigationTask, Task, TaskStatus
from agent.wire.messages import RobotState
from agent.yielding import Peer, RightOfWay


class GiveWay:
    """One robot's route engagement and right of way (module docstring).

    Build it with :meth:`of` (``None`` where the batch runner has none: shaping off, or a
    task without a route). Call :meth:`apply` once per cycle with the task's status;
    ``rank`` is then what the robot's state says.
    """

    __slots__ = ("_routes", "_scenario", "right_of_way", "task")

    def __init__(self, scenario: Scenario, robot_id: int, task: RoutedNavigationTask) -> None:
        self._scenario = scenario
        self.task = task
        self._routes: dict[int, Route | None] = {}
        radius = scenario.robot(robot_id).radius
        self.right_of_way = RightOfWay(robot_id, radius, task.route, self.route_of)

    @staticmethod
    def of(scenario: Scenario, robot_id: int, task: Task) -> GiveWay | None:
        """The robot's stall resolution, if it has one."""
        if not scenario.shaping or not isinstance(task, RoutedNavigationTask):
            return None
        return GiveWay(scenario, robot_id, task)

    @property
    def rank(self) -> float:
        return self.right_of_way.rank

    @property
    def routes_built(self) -> int:
        """Neighbours' routes built so far."""
        return sum(route is not None for route in self._routes.values())

    def route_of(self, robot_id: int) -> Route | None:
        """Robot ``robot_id``'s route to its goal (``None``: it has none, or the scenario
        does not have the robot)."""
        if robot_id not in self._routes:
            route = None
            if any(r.id == robot_id for r in self._scenario.robots):
                task = self._scenario.task(robot_id)
                route = task.route if isinstance(task, RoutedNavigationTask) else None
            self._routes[robot_id] = route
        return self._routes[robot_id]

    def apply(self, t_s: float, x: NDArray[np.float64], status: TaskStatus, stalled: bool,
              peers: Sequence[Peer]) -> TaskStatus:  # fmt: skip
        """The status to control on this cycle, at time ``t_s`` [s] (the controller's
        clock) and position ``x``: the task's ``status``, re-evaluated on the route once
        the robot is ``stalled``, with the refuge's carrot as its error while it yields."""
        if stalled and not self.task.engaged:
            self.task.engage()
            status = self.task.evaluate(x)
        p = (float(x[0]), float(x[1]))
        refuge = self.right_of_way.update(t_s, p, stalled, status.done, peers)
        if refuge is None:
            return status
        cx, cy = refuge.carrot(*p)
        return replace(status, e=np.array([p[0] - cx, p[1] - cy]))


def peer_of(state: RobotState, x: float, y: float) -> Peer:
    """What the right of way knows of a neighbour whose latest state is ``state``, at its
    carried-forward position ``(x, y)`` [m]."""
    return Peer(id=state.robot_id, p=(x, y), radius=state.radius, rank=state.rank,
                stalled=state.stalled)
