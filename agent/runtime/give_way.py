"""Stall resolution in one agent: the route around static obstacles and the right of way.

The same behaviour as the batch runner with shaping on (``sim_backend.runner``), for one
robot that knows its neighbours only by what they publish:

- when the controller has counted the robot stalled (:mod:`agent.control.stall`) for
  its ``stall_act_s``, its :class:`~agent.tasks.RoutedNavigationTask` engages its route
  (from then on it aims at the route's carrot);
- a :class:`~agent.yielding.RightOfWay` decides each cycle whether the robot yields and
  to which refuge; while it yields, the task error is the offset from the refuge's
  carrot. Its peers are the live neighbours the observation senses as robots, at their
  carried-forward positions, with the bounding radius, ``rank`` and ``stalled`` flag of
  their latest ``RobotState``; the robot publishes its own rank (inherited while it
  yields) and stall flag in its state in turn.

Two departures from the batch runner:

- there, the route a robot yields from is the other robot's current one, its refuge's
  while the other yields itself. An agent does not know another's refuge (it is not on
  the wire), so it always takes the other robot's route to its goal;
- the right of way of a robot that yields, or that has a stalled neighbour it may yield
  to, runs on a worker thread, and the cycle waits for it at most :data:`WAIT_S` (any
  other update only sets the robot's rank, and runs in the cycle).
  Nearly every update takes well under a millisecond and is used in its own cycle, as
  in the batch runner; the one that starts a yield searches the map for a refuge
  (about 140 ms on circle20's map, 20 ms on swap3's), and a cycle that blocked for it
  would leave the robot's base on its last command for several periods. Until such an
  update is done the robot keeps the refuge (or none) of the last finished one, and
  the next cycle after it uses its result; the scipy searches release the GIL, so the
  control loop keeps its rate meanwhile (``bench/give_way_timing.py``).

A neighbour's route is built from the scenario the first time the right of way asks for
it (one Dijkstra over the static map: about 70 ms on circle20's map) and kept; building
every other robot's route when the agent starts would cost each agent of circle20 1.1 s
of CPU, most of it for robots it never yields to.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from agent.route import Route
from agent.scenario import Scenario
from agent.tasks import RoutedNavigationTask, Task, TaskStatus
from agent.wire.messages import RobotState
from agent.yielding import Peer, RightOfWay

WAIT_S = 0.01
"""[s] The longest a control cycle waits for the right of way's update."""


class GiveWay:
    """One robot's route engagement and right of way (module docstring).

    Build it with :meth:`of` (``None`` where the batch runner has none: shaping off, or a
    task without a route). Call :meth:`apply` once per cycle with the task's status;
    ``rank`` is then what the robot's state says. :meth:`settle` waits for an update
    still running; :meth:`close` stops the worker.
    """

    __slots__ = ("_pending", "_refuge", "_routes", "_scenario", "_worker", "rank",
                 "right_of_way", "task")  # fmt: skip

    def __init__(self, scenario: Scenario, robot_id: int, task: RoutedNavigationTask) -> None:
        self._scenario = scenario
        self.task = task
        self._routes: dict[int, Route | None] = {}
        radius = scenario.robot(robot_id).radius
        self.right_of_way = RightOfWay(robot_id, radius, lambda: task.route, self.route_of)
        """Touched by the worker alone while an update runs."""
        self.rank: float = self.right_of_way.rank
        self._refuge: Route | None = None
        self._pending: Future[tuple[Route | None, float]] | None = None
        self._worker = ThreadPoolExecutor(max_workers=1,
                                          thread_name_prefix=f"right-of-way-{robot_id}")

    @staticmethod
    def of(scenario: Scenario, robot_id: int, task: Task) -> GiveWay | None:
        """The robot's stall resolution, if it has one."""
        if not scenario.shaping or not isinstance(task, RoutedNavigationTask):
            return None
        return GiveWay(scenario, robot_id, task)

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
        the robot is ``stalled`` (for ``stall_act_s``: its stall is being resolved), with
        the refuge's carrot as its error while it yields."""
        if stalled and not self.task.engaged:
            self.task.engage()
            status = self.task.evaluate(x)
        p = (float(x[0]), float(x[1]))
        if self._pending is None and self.right_of_way.yielding_to is None and not any(
                q.stalled for q in peers):  # fmt: skip
            # not yielding, and no stalled neighbour to yield to: no search, no thread
            self._refuge, self.rank = self._update(t_s, p, stalled, status.done, peers)
        else:
            if self._pending is None:
                self._pending = self._worker.submit(self._update, t_s, p, stalled,
                                                    status.done, tuple(peers))  # fmt: skip
            self.settle(WAIT_S)
        refuge = self._refuge
        if refuge is None:
            return status
        cx, cy = refuge.carrot(*p)
        return replace(status, e=np.array([p[0] - cx, p[1] - cy]))

    def _update(self, t_s: float, p: tuple[float, float], stalled: bool, done: bool,
                peers: Sequence[Peer]) -> tuple[Route | None, float]:  # fmt: skip
        refuge = self.right_of_way.update(t_s, p, stalled, done, peers)
        return refuge, self.right_of_way.rank

    def settle(self, timeout_s: float | None = None) -> bool:
        """Take the running update's result once it is done, waiting at most
        ``timeout_s`` [s] (``None``: until it is); whether none is still running."""
        pending = self._pending
        if pending is None:
            return True
        try:
            self._refuge, self.rank = pending.result(timeout=timeout_s)
        except TimeoutError:
            return False
        self._pending = None
        return True

    def close(self) -> None:
        """Stop the worker (after the update it runs, if any)."""
        self._worker.shutdown(wait=True, cancel_futures=True)


def peer_of(state: RobotState, x: float, y: float) -> Peer:
    """What the right of way knows of a neighbour whose latest state is ``state``, at its
    carried-forward position ``(x, y)`` [m]."""
    return Peer(id=state.robot_id, p=(x, y), radius=state.radius, rank=state.rank,
                stalled=state.stalled)
