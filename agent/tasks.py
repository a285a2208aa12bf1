"""Task logic: what a robot's CLF drives to zero.

The controller only sees a task through two numbers per cycle: the control error ``e``
(the paper's ``x`` of eq. 29, so ``V = 0.5 e^T P e``) and an optional nominal input
``u_bar`` (eq. 6a). A task turns a robot's own state, plus the positions of the robots
its error depends on, into those two and says whether it is done.

Navigation (Sec. VI-B, eq. 45) is ``e = p - p_goal``, done within 0.05 m. The other
tasks of the paper fit the same shape:

- leader-follower formation (Sec. VI-C): ``e`` from eqs. 47-48 over the graph
  neighbours named by :attr:`Task.peers`, whose positions the caller passes in;
- workstation visits (Sec. VIII-A): the stand-off error
  ``e = (||p - p_k|| - R_k) * unit(p - p_k)`` with a heading ``u_bar``; a tour over
  stations is a stateful task that moves on to the next station when a visit is done.

Tasks are pure functions of their inputs except for such explicit sequencing; the
caller evaluates a task exactly once per control cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agent.errors import ConfigError
from agent.route import Route

FloatArray = NDArray[np.float64]

GOAL_TOLERANCE_M = 0.05
"""Navigation success radius [m] (Table II protocol: within 0.05 m of the goal)."""


@dataclass(frozen=True, slots=True)
class TaskStatus:
    """One evaluation of a task.

    ``e`` control error [k] in the robot's position coordinates [m; world frame];
    ``u_bar`` nominal input [m] in the robot's input coordinates, or ``None`` for none
    (eq. 6a with ``u_bar = 0``); ``done`` whether the task's completion test holds.
    """

    e: FloatArray
    u_bar: FloatArray | None
    done: bool
    tasks_done: int = 0
    """Tasks completed so far (a station tour counts its visits; others stay 0)."""
    progress_m: float | None = None
    """What progress is measured on [m] when it is not ``||e||``: a routed navigation's
    remaining route length (the stall monitor watches it)."""

    @property
    def error_norm(self) -> float:
        """``||e||`` [m]."""
        return math.hypot(*self.e.tolist())


def tasks_counted(tasks_done: int, done: bool) -> int:
    """The tasks a robot reports as completed: a station tour's visits, and a task that is
    done (a goal reached, a formation held) as one. The agents' states and the batch
    metrics count this way, so ``unjam run`` and ``unjam sim`` report alike."""
    return max(int(tasks_done), int(done))


class Task(Protocol):
    """What one robot is trying to do."""

    @property
    def peers(self) -> tuple[int, ...]:
        """Ids of the robots whose positions the error depends on (graph neighbours)."""
        ...

    @property
    def links(self) -> tuple[int, ...]:
        """Ids of the robots that must stay within the communication radius ``R_c``
        (connectivity CBFs, eq. 49b); their positions go into ``Observation.links``."""
        ...

    def evaluate(self, x: FloatArray, peer_positions: Mapping[int, FloatArray]) -> TaskStatus:
        """Control error, nominal input and completion for own state ``x`` [n].

        ``peer_positions`` maps each id in :attr:`peers` to that robot's position [2].
        """
        ...


class _Alone:
    """A task that depends on no other robot: no peers, no connectivity links."""

    __slots__ = ()

    @property
    def peers(self) -> tuple[int, ...]:
        return ()

    @property
    def links(self) -> tuple[int, ...]:
        return ()


@dataclass(frozen=True, kw_only=True, slots=True)
class NavigationTask(_Alone):
    """Go to ``goal`` [m; world frame]: ``e = p - p_goal`` (eq. 45), no nominal input.

    Done when ``||p - p_goal|| <= tolerance`` [m].
    """

    goal: tuple[float, float]
    tolerance: float = GOAL_TOLERANCE_M

    def __post_init__(self) -> None:
        if len(self.goal) != 2 or not all(math.isfinite(g) for g in self.goal):
            raise ConfigError(field="goal", problem="must be two finite numbers [x, y]")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ConfigError(field="tolerance", problem="must be > 0")

    def evaluate(
        self, x: FloatArray, peer_positions: Mapping[int, FloatArray] | None = None
    ) -> TaskStatus:
        ex, ey = float(x[0]) - self.goal[0], float(x[1]) - self.goal[1]
        return TaskStatus(e=np.array([ex, ey]), u_bar=None,
                          done=math.hypot(ex, ey) <= self.tolerance)  # fmt: skip


class RoutedNavigationTask(_Alone):
    """Go to ``goal`` (eq. 45), around static obstacles once the robot has stalled.

    Until :meth:`engage` is called, ``e = p - p_goal`` exactly as eq. 45. After it (the
    caller engages the route when the robot stalls), ``e = p - carrot`` where the carrot
    is the farthest point of the shortest route to the goal that is in line of sight
    (:mod:`agent.route`); that is the goal itself whenever the goal is in sight, so the
    route changes the motion only where a wall stands between the robot and its goal.
    The route stays engaged to the end.

    Engaging only on a stall is a measured choice: aimed at the route from the start, the
    Table II fleet funnels into the same gaps between obstacles (10 seeds: 90% success,
    mean completion 40.1 s, against 100% and 29.2 s for eq. 45).

    Done when ``||p - p_goal|| <= tolerance`` [m]; ``progress_m`` (what the stall
    monitor watches) is the route's length from ``p`` once the route is engaged, the
    straight distance before. The route is computed when it is first needed (``route``,
    one Dijkstra over the map's grid), so robots that never stall never pay for it.
    """

    __slots__ = ("_make_route", "_route", "engaged", "goal", "tolerance")

    def __init__(self, *, goal: tuple[float, float], route: Callable[[], Route],
                 tolerance: float = GOAL_TOLERANCE_M) -> None:
        if len(goal) != 2 or not all(math.isfinite(g) for g in goal):
            raise ConfigError(field="goal", problem="must be two finite numbers [x, y]")
        if not (math.isfinite(tolerance) and tolerance > 0):
            raise ConfigError(field="tolerance", problem="must be > 0")
        self.goal = (float(goal[0]), float(goal[1]))
        self._make_route = route
        self._route: Route | None = None
        self.tolerance = tolerance
        self.engaged = False

    @property
    def route(self) -> Route:
        """The shortest routes to the goal (computed on first use)."""
        if self._route is None:
            self._route = self._make_route()
        return self._route

    def engage(self) -> None:
        """Aim at the route's carrot from now on."""
        self.engaged = True

    def evaluate(
        self, x: FloatArray, peer_positions: Mapping[int, FloatArray] | None = None
    ) -> TaskStatus:
        px, py = float(x[0]), float(x[1])
        straight = math.hypot(px - self.goal[0], py - self.goal[1])
        if not self.engaged:
            return TaskStatus(e=np.array([px - self.goal[0], py - self.goal[1]]), u_bar=None,
                              done=straight <= self.tolerance, progress_m=straight)
        cx, cy = self.route.carrot(px, py)
        return TaskStatus(e=np.array([px - cx, py - cy]), u_bar=None,
                          done=straight <= self.tolerance,
                          progress_m=self.route.distance_m(px, py))


@dataclass(frozen=True, kw_only=True, slots=True)
class FormationTask:
    """One robot of a leader-follower formation (Sec. VI-C, eqs. 47-48).

    ``offsets`` holds ``(j, f_ij)`` for every graph neighbour ``j``, with the formation
    offset ``f_ij = p_d_i - p_d_j`` [m]. The leader also has its own ``goal`` ``p_d_i``;
    a follower has ``goal = None``. The control error is

    - leader (eq. 47): ``e = (p_i - p_d_i) + sum_j (p_i - p_j - f_ij)``;
    - follower (eq. 48): ``e = sum_j (p_i - p_j - f_ij)``.

    ``target`` [m] is the robot's own place in the target formation; it only decides
    ``done`` (``||p_i - target|| <= tolerance``), the control uses neighbours' states
    alone. Every graph neighbour is also a connectivity link (eq. 49b).
    """

    offsets: tuple[tuple[int, tuple[float, float]], ...]
    target: tuple[float, float]
    goal: tuple[float, float] | None = None
    tolerance: float = GOAL_TOLERANCE_M

    def __post_init__(self) -> None:
        ids = [j for j, _ in self.offsets]
        if len(set(ids)) != len(ids):
            raise ConfigError(field="offsets", problem="a neighbour is listed twice")
        for j, f in self.offsets:
            if len(f) != 2 or not all(math.isfinite(v) for v in f):
                raise ConfigError(field=f"offsets[{j}]", problem="must be two finite numbers")
        for name, point in (("target", self.target), ("goal", self.goal)):
            if point is not None and (len(point) != 2
                                      or not all(math.isfinite(v) for v in point)):
                raise ConfigError(field=name, problem="must be two finite numbers [x, y]")
        if self.goal is None and not self.offsets:
            raise ConfigError(field="offsets", problem="a follower needs graph neighbours")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ConfigError(field="tolerance", problem="must be > 0")

    @property
    def is_leader(self) -> bool:
        return self.goal is not None

    @property
    def peers(self) -> tuple[int, ...]:
        return tuple(j for j, _ in self.offsets)

    @property
    def links(self) -> tuple[int, ...]:
        return self.peers

    def evaluate(self, x: FloatArray, peer_positions: Mapping[int, FloatArray]) -> TaskStatus:
        """Eqs. 47-48 from the neighbours' positions; a missing neighbour is left out.

        Every neighbour should be given: a partial sum is not the paper's error, and the
        missing neighbour's connectivity CBF is missing too. The distributed agent
        therefore holds its robot still until it has heard every graph neighbour once,
        and from then on passes each one's last known position carried forward (see
        :mod:`agent.runtime.agent_process`); leaving one out only keeps the error
        defined for diagnostics.
        """
        p = np.asarray(x[:2], dtype=np.float64)
        e = np.zeros(2)
        if self.goal is not None:
            e += p - np.asarray(self.goal, dtype=np.float64)
        for j, f in self.offsets:
            pj = peer_positions.get(j)
            if pj is None:
                continue
            e += p - np.asarray(pj[:2], dtype=np.float64) - np.asarray(f, dtype=np.float64)
        at = math.hypot(p[0] - self.target[0], p[1] - self.target[1]) <= self.tolerance
        return TaskStatus(e=e, u_bar=None, done=bool(at))


def formation_error(p: FloatArray, p_j: FloatArray, f_ij: FloatArray,
                    p_d: FloatArray | None = None) -> FloatArray:
    """Eqs. 47-48 over arrays: ``p`` [2], neighbours ``p_j`` [K, 2], offsets [K, 2].

    With ``p_d`` [2] the leader's error (eq. 47), without it a follower's (eq. 48).
    """
    e: FloatArray = (np.asarray(p, dtype=np.float64)[None, :] - np.asarray(p_j) -
                     np.asarray(f_ij)).reshape(-1, 2).sum(axis=0)
    if p_d is not None:
        e = e + np.asarray(p, dtype=np.float64) - np.asarray(p_d, dtype=np.float64)
    return e


@dataclass(frozen=True, kw_only=True, slots=True)
class Station:
    """Workstation ``k`` (Sec. VIII-A): stand-off circle of centre ``center`` ``p_k`` [m]
    and radius ``radius`` ``R_k`` [m] around its workpiece."""

    name: str
    center: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        if len(self.center) != 2 or not all(math.isfinite(c) for c in self.center):
            raise ConfigError(field="center", problem="must be two finite numbers [x, y]")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ConfigError(field="radius", problem="must be > 0")


def wrap_angle(a: float) -> float:
    """``a`` [rad] wrapped to ``[-pi, pi)``."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def standoff_error(p: FloatArray, station: Station) -> FloatArray:
    """``e = (||p - p_k|| - R_k) * unit(p - p_k)`` [m] (Sec. VIII-A).

    At the centre itself the direction is ``+x`` (deterministic, unit length).
    """
    d = np.asarray(p[:2], dtype=np.float64) - np.asarray(station.center, dtype=np.float64)
    r = math.hypot(d[0], d[1])
    unit = d / r if r > 0.0 else np.array([1.0, 0.0])
    e: FloatArray = (r - station.radius) * unit
    return e


class StationTour(_Alone):
    """Visit ``stations`` in order, forever, starting at index ``first`` (Sec. VIII-A).

    Each cycle: the stand-off error of the current station (:func:`standoff_error`), a
    heading target ``theta_r`` facing the station centre and the nominal input
    ``u_bar = [0, 0, -heading_gain * wrap(theta - theta_r)]`` (body-frame ``vx, vy``
    zero). A visit completes when ``||e|| <= tolerance`` [m] and
    ``|wrap(theta - theta_r)| <= heading_tolerance`` [rad]; the tour then counts it and
    moves on to the next station (the returned status is already the next station's).
    ``done`` is never true: a tour does not end. Stateful: evaluate once per cycle.

    A visit counts only on arrival: after completing a visit to a station, another
    visit to that same station (a one-station tour, or one naming it twice in a row)
    counts only once the robot has left its stand-off band (``||e|| > tolerance``) and
    come back. Scenario files reject such tours; this keeps a hand-built one from
    counting a visit every cycle while the robot stands still.
    """

    def __init__(self, stations: tuple[Station, ...], *, first: int = 0,
                 tolerance: float = GOAL_TOLERANCE_M, heading_tolerance: float = 0.1,
                 heading_gain: float = 0.8) -> None:
        if not stations:
            raise ConfigError(field="stations", problem="a tour needs at least one station")
        if not 0 <= first < len(stations):
            raise ConfigError(field="first", problem=f"must be in [0, {len(stations)})")
        for name, v in (("tolerance", tolerance), ("heading_tolerance", heading_tolerance),
                        ("heading_gain", heading_gain)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(field=name, problem="must be > 0")
        self.stations = stations
        self.index = first
        self.completed = 0
        self._holding: Station | None = None
        """The station of the last completed visit while the robot is still in its band."""
        self.tolerance = tolerance
        self.heading_tolerance = heading_tolerance
        self.heading_gain = heading_gain

    @property
    def station(self) -> Station:
        """The station being visited now."""
        return self.stations[self.index]

    def _status(self, x: FloatArray) -> tuple[FloatArray, float]:
        st = self.station
        e = standoff_error(x, st)
        theta = float(x[2]) if x.shape[0] >= 3 else 0.0
        theta_r = math.atan2(st.center[1] - float(x[1]), st.center[0] - float(x[0]))
        return e, wrap_angle(theta - theta_r)

    def evaluate(self, x: FloatArray,
                 peer_positions: Mapping[int, FloatArray] | None = None) -> TaskStatus:
        x = np.asarray(x, dtype=np.float64)
        held = self._holding
        if held is not None:
            r = standoff_error(x, held)
            if math.hypot(r[0], r[1]) > self.tolerance:  # it left: the next arrival counts
                held = self._holding = None
        e, dtheta = self._status(x)
        turned = x.shape[0] < 3 or abs(dtheta) <= self.heading_tolerance
        arrived = held is None or held != self.station
        if arrived and math.hypot(e[0], e[1]) <= self.tolerance and turned:
            self.completed += 1
            self._holding = self.station
            self.index = (self.index + 1) % len(self.stations)
            e, dtheta = self._status(x)
        u_bar = None
        if x.shape[0] >= 3:
            u_bar = np.array([0.0, 0.0, -self.heading_gain * dtheta])
        return TaskStatus(e=e, u_bar=u_bar, done=False, tasks_done=self.completed)
