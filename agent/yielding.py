"""Right of way: which robot of a stalled pair backs out, and where it goes.

CLF shaping (Algorithm 1) resolves deadlocks in which a robot can turn its way out. It
cannot resolve a head-on meeting in a lane one robot wide (Fig. 23 b), nor a knot in a
junction whose arms are single lanes: there one robot has to go *back*, away from its
own goal, until the other has passed. In a synchronous, noise-free fleet nothing breaks
the symmetry of such a meeting, so the robots need a rule.

The rule here is right of way by priority, with priority inheritance (as in PIBT, Okumura
et al., 2022):

- every robot has a *rank*; a smaller rank is a stronger right of way. A stalled robot
  (:mod:`agent.control.stall`, stalled long enough that its stall is being resolved)
  ranks before every robot that is not, a robot whose task is done after every robot
  whose task is not (it has arrived and can step aside); within each group robots rank
  by id;
- a robot *yields* when a stalled robot of stronger rank is within ``contact_m`` of its
  body (surface to surface), whatever its own state: a robot that still creeps towards
  its goal makes way for one that has not moved on for a while;
- while it yields, a robot takes over the rank of the robot it yields to, so a third
  robot that blocks the yielding one yields in turn (a queue backs out as a whole);
- the yielding robot drives to a *refuge*: the nearest cell it can reach, without
  passing through the other robot, whose distance from the other robot's remaining
  route is at least both radii plus ``clearance_m``; when there is none within a metre,
  it steps aside instead, to the cell within a metre farthest from that route, if that
  clears the route by at least its own half-width (a corridor too narrow for a refuge
  but wide enough for two robots to pass close);
- it yields until the other robot's remaining route no longer passes within that
  distance of it nor of its own goal (the other has gone by), the other's task is done,
  or ``max_yield_s`` has passed; then it resumes its own route;
- a robot that can reach no refuge at all (a dead end behind it: the other robot's
  route ends where it stands) is *cornered*: it keeps its own route and ranks before
  every robot that is not cornered, so that the other robot yields to it instead (the
  backtracking step of PIBT). A rank taken over keeps its origin (the robot it came
  from), and no robot yields to one whose rank comes from itself, so yielding never
  runs in a circle. It stays cornered while it is stalled, for at most
  ``max_yield_s``.

Routes and refuges are computed on the static map of :mod:`agent.route`. This module is
the same for the batch simulator and for an agent process: it sees only positions,
radii, ranks and stall flags of the robots its owner senses.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from agent.route import Route

FloatArray = NDArray[np.float64]

DONE_RANK_OFFSET = 1 << 20
"""Added to the rank of a robot whose task is done, taken from that of a stalled robot
(robot ids are below this)."""


_LATERAL_REACH_M = 1.0
"""How far [m, along the grid] a robot looks for a place beside the other robot's route
when no full refuge is that close."""


@dataclass(frozen=True, kw_only=True, slots=True)
class YieldParams:
    """``contact_m`` [m] surface gap within which a stronger stalled robot makes a robot
    yield; ``clearance_m`` [m] extra distance a refuge keeps from the other's route;
    ``max_yield_s`` [s] the longest a robot yields to one other."""

    contact_m: float = 0.3
    clearance_m: float = 0.1
    max_yield_s: float = 30.0


def rank_origin(rank: float) -> int:
    """The id of the robot a rank comes from: its own, or the one whose rank a yielding
    robot took over."""
    return round(rank) % DONE_RANK_OFFSET


@dataclass(frozen=True, slots=True)
class Peer:
    """What a robot knows of one sensed neighbour: ``id``, position ``p`` [m], bounding
    radius [m], ``rank`` (smaller is stronger), whether it is ``stalled``."""

    id: int
    p: tuple[float, float]
    radius: float
    rank: float
    stalled: bool


@dataclass(slots=True)
class _Yield:
    """Yielding to ``other`` (or cornered by it, ``refuge`` ``None``) until ``until_s``."""

    other: int
    rank: float
    refuge: Route | None
    until_s: float
    need_m: float


class RightOfWay:
    """One robot's yielding state (the rule in the module docstring).

    ``route`` returns the own route to the goal; ``route_of(id)`` the route robot ``id``
    follows (``None`` if unknown).
    Call :meth:`update` once per cycle before the task is evaluated; while it returns a
    :class:`~agent.route.Route`, the robot drives to that refuge instead of its goal.
    """

    def __init__(self, robot_id: int, radius: float, route: Callable[[], Route],
                 route_of: Callable[[int], Route | None],
                 params: YieldParams | None = None) -> None:
        self.id = robot_id
        self.radius = radius
        self._route = route
        self.route_of = route_of
        self.params = params or YieldParams()
        self._yield: _Yield | None = None
        self.rank: float = robot_id

    @property
    def route(self) -> Route:
        """The own route to the goal."""
        return self._route()

    @property
    def refuge(self) -> Route | None:
        """The refuge's route while yielding, else ``None``."""
        return None if self._yield is None else self._yield.refuge

    @property
    def yielding_to(self) -> int | None:
        return None if self._yield is None else self._yield.other

    def own_rank(self, stalled: bool, done: bool) -> float:
        """Done robots rank last, stalled ones first, each group by id."""
        if done:
            return float(self.id + DONE_RANK_OFFSET)
        return float(self.id - DONE_RANK_OFFSET) if stalled else float(self.id)

    def update(self, t_s: float, p: tuple[float, float], stalled: bool, done: bool,
               peers: Sequence[Peer]) -> Route | None:
        """The refuge to drive to this cycle, or ``None`` to follow the own route."""
        y = self._yield
        if y is not None and self._finished(y, t_s, p, stalled, peers):
            self._yield = y = None
        mine = self.own_rank(stalled, done)
        if y is None:
            y = self._yield = self._start(t_s, p, mine, peers)
        self.rank = mine if y is None else min(y.rank, mine)
        return None if y is None else y.refuge

    def _start(self, t_s: float, p: tuple[float, float], mine: float,
               peers: Sequence[Peer]) -> _Yield | None:
        blockers = [q for q in peers if q.stalled and q.rank < mine
                    and rank_origin(q.rank) != self.id  # it yields to me: no cycle
                    and math.dist(p, q.p) - q.radius - self.radius <= self.params.contact_m]
        if not blockers:
            return None
        other = min(blockers, key=lambda q: q.rank)
        route = self.route_of(other.id)
        if route is None:
            return None
        need = self.radius + other.radius + self.params.clearance_m
        refuge = _refuge(self.route, route, p, other, need)
        until = t_s + self.params.max_yield_s
        if refuge is None:  # cornered: the other robot has to give way
            return _Yield(other=other.id, rank=float(self.id - 2 * DONE_RANK_OFFSET),
                          refuge=None, until_s=until,
                          need_m=need)
        return _Yield(other=other.id, rank=other.rank, refuge=refuge, until_s=until,
                      need_m=need)

    def _finished(self, y: _Yield, t_s: float, p: tuple[float, float], stalled: bool,
                  peers: Sequence[Peer]) -> bool:
        if t_s >= y.until_s:
            return True
        if y.refuge is None:
            return not stalled
        other = next((q for q in peers if q.id == y.other), None)
        if other is None:  # out of sensing range: it has gone
            return True
        if other.rank >= DONE_RANK_OFFSET:
            return True
        route = self.route_of(other.id)
        if route is None:
            return True
        # it has gone by when its remaining route passes neither here nor the own goal
        # (a robot that yielded from its goal goes back there)
        return min(route.path_clearance(other.p, p),
                   route.path_clearance(other.p, self.route.goal)) >= y.need_m


def _refuge(own: Route, theirs: Route, p: tuple[float, float], other: Peer,
            need: float) -> Route | None:
    """A route to the nearest reachable cell at least ``need`` [m] from ``theirs``'s
    remaining path (cells where the own body would overlap the other robot's bounding disc
    are impassable on the way)."""
    cmap = own.map
    mask = theirs.path_mask(other.p)
    if mask is None:
        return None
    cell = cmap.params.cell
    dist_to_path = np.asarray(ndimage.distance_transform_edt(~mask), dtype=np.float64) * cell
    rows, cols = cmap.shape
    i0, j0 = cmap.cell_of(*p)
    oi, oj = cmap.cell_of(*other.p)
    ii, jj = np.ogrid[:rows, :cols]
    body = np.hypot(ii - oi, jj - oj) * cell < other.radius + own.half_width
    passable = own.passable & ~body
    passable[i0, j0] = True
    graph = own.grid_graph(passable, weighted=False)
    reach = np.asarray(dijkstra(graph, directed=False, indices=i0 * cols + j0),
                       dtype=np.float64).reshape(rows, cols)
    ok = np.isfinite(reach)
    safe = ok & (dist_to_path >= need)
    near = ok & (reach <= _LATERAL_REACH_M)
    nearest = float(np.where(safe, reach, np.inf).min()) if safe.any() else math.inf
    if nearest > _LATERAL_REACH_M and near.any():
        # no refuge close by: step aside where the other robot's route is farthest, if
        # that clears at least the own radius (the other's CBFs take it round the rest)
        side = np.where(near, dist_to_path, -1.0)
        if float(side.max()) >= own.half_width:
            target = np.unravel_index(int(np.argmax(side)), side.shape)
            return Route(cmap, cmap.centre(int(target[0]), int(target[1])), own.half_width)
    if not safe.any():
        return None
    target = np.unravel_index(int(np.argmin(np.where(safe, reach, np.inf))), reach.shape)
    goal = cmap.centre(int(target[0]), int(target[1]))
    return Route(cmap, goal, own.half_width)
