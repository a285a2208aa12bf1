"""Knots: robots that stay stalled together get one joint plan.

Right of way (:mod:`agent.yielding`) settles a pair: one robot backs out, the other
passes. It does not settle a puzzle: three robots in the arms of a T junction of
single lanes, each going to another arm, need one to back deeper into its arm so that
a second can park there for a moment while a third passes; four robots swapping in a
corridor with one bay need to enter the bay in turn. No local rule finds such
sequences; a search over the robots' joint moves does.

A *knot* is formed when a robot stands in a lane (where walls, polygon obstacles and the
workspace's bounds, leave a clearance below ``lane_radii`` of its radii: two robots
cannot pass side by side there, and no CLF shape gets one round the other) and is
stalled (:mod:`agent.control.stall`: 5 cm of progress in 5 s), or sooner, after
``lane_wait_s`` without ``progress_margin_m`` of progress: it and every robot within
``join_m`` (surface to surface) of a member, transitively, up to ``max_robots`` nearest,
whether they are stalled,
moving or done. A robot whose knot would take in a member of a running knot waits
``retry_s`` and tries again: the running plan may be what it waits for, and a plan that
stops making progress is dropped (below). Replanning a running knot whenever a robot
released from it stalled again threw away plans that were working: layouts where a
doorway's queue re-formed its knot every second, 30 times, with nobody arriving.

Between round obstacles robots can go round each other's, and CLF shaping with right of
way resolves most stalls there: with knots formed wherever a stalled robot stood in a
narrow gap of any obstacles, `unjam sim circle20` (Table II's layout) took 46.9 s
instead of 35.9 s, its fleet knotted into plans of 10 to 20 robots. So a robot in a
gap between round obstacles knots only when it has made no progress for ``gap_wait_s``,
twice the window that names a stall: the escalation for what shaping and right of way
did not resolve.

The knot is planned on a roadmap of the static map (:mod:`agent.knot.roadmap`) with
vertices a body plus ``spacing_margin_m`` apart: the members start from vertices
assigned with the least sum of squared distances and go to the free vertex nearest
their goal (a done robot's goal is where it stands). LaCAM (:mod:`agent.knot.lacam`)
runs ``attempts`` seeded searches, every other one from the goals back to the starts,
none with more than half the budget; detours are taken out, and the plan whose
execution is shortest is kept. How long a search takes varies by orders of magnitude
with its seed and direction (on the stress suite's junctions, of eight searches of one
problem often one or two found a plan within 40,000 iterations, after 300 to 30,000),
and many plans need one long search. So a problem not solved keeps its paused
searches: when its robots, still stuck, knot again on the same problem, the planning
starts two searches further on, seeds not yet tried first, then the first ones go on
where they stopped (LaCAM is complete: given iterations enough, a search finds a plan
if one exists), up to ``search_limit`` iterations in all, after which the problem is
not searched again. The
plan is executed as an action dependency graph (:mod:`agent.knot.schedule`): each robot
aims at its next vertex once the robots it waits for have moved on. The QP of eq. (6)
still filters every command, with every ``alpha`` ``planned_alpha_scale`` times larger
(:class:`agent.control.config.ControllerConfig`), so the plan never overrides safety; it
only chooses where each robot heads.

The margin is measured: with 4 cm the QP's robot barriers slow robots that pass their
neighbours that close (moving members averaged 0.36 m/s on stress layout junction:5
and took 60 s for a plan whose dependency graph allows 24 s at 1 m/s); with 12 cm,
the stress suite's junctions went from 65% to 75% of robots arriving in time.

A robot leaves its knot once its remaining path meets no other member's (it then drives
its own route) or at its plan's end. A knot whose member makes no progress on the plan
for ``abort_s`` (something the plan did not know of, a robot outside the knot, stands in
the way) is planned again at once, from where its robots are. When no plan is found
within the search budget, or in the plan nobody waits for anybody (the roadmap does not
see the knot), the robots fall back to right of way and may knot again after
``retry_s``.

This runs where every member's state is known: in the batch simulator, which holds the
whole fleet, it is computed once per knot. An agent process knows only what its
neighbours publish, and the wire carries no plans, so distributed agents resolve stalls
by right of way alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from agent.route import ClearanceMap

from .lacam import Config, Lacam, compress
from .roadmap import Roadmap, build_roadmap
from .schedule import Schedule, execution_s, schedule

FloatArray = NDArray[np.float64]


PAUSED_SEARCHES = 8
"""At most this many unsolved knot problems keep their searches for a retry."""


@dataclass(frozen=True, kw_only=True, slots=True)
class KnotParams:
    """``join_m`` [m] surface gap that puts a robot into a knot; ``lane_wait_s`` [s]
    without ``progress_margin_m`` [m] of progress after which a robot in a lane knots
    before its stall is named; ``gap_wait_s`` [s] without it after which a robot in a
    gap as narrow as a lane between any obstacles (round ones too) knots; ``max_robots`` per
    knot; ``spacing_margin_m`` [m] added to the widest body for the roadmap's spacing;
    ``arrive_m`` [m] how near a vertex counts as reached (``pass_m`` for one the robot
    passes on through); ``abort_s`` [s] without plan
    progress before a knot is dropped; ``retry_s`` [s] before its robots knot again;
    ``search_work`` the search budget (LaCAM iterations) of one planning, at most half
    of it to each of ``attempts`` searches with different seeds (the plan whose
    execution is shortest wins); a problem not solved keeps its searches, which go on
    when its knot forms again, up to ``search_limit`` iterations in all."""

    join_m: float = 3.0
    lane_wait_s: float = 2.0
    lane_radii: float = 2.5
    gap_wait_s: float = 10.0
    progress_margin_m: float = 0.05
    max_robots: int = 10
    spacing_margin_m: float = 0.12
    arrive_m: float = 0.08
    pass_m: float = 0.2
    abort_s: float = 4.0
    retry_s: float = 1.0
    search_work: int = 20_000
    attempts: int = 8
    search_limit: int = 160_000


@dataclass(slots=True)
class _Knot:
    members: list[int]
    """Indices of the fleet's robots, in plan order."""
    roadmap: Roadmap
    plan: Schedule
    reached: list[int]
    """Per member the last plan step whose vertex it reached (-1: not yet the first)."""
    progress: list[float]
    """Per member ``reached``, plus 1/2 while it heads on (:class:`Schedule`)."""
    moved_s: list[float]
    released: list[bool]
    contact: list[int]
    """Per member :meth:`Schedule.last_contact`."""


class KnotPlanner:
    """The knots of one fleet (module docstring). ``radii`` bounding radii [m] and
    ``goals`` [N, 2] of the robots, indexed as the fleet; ``cmap`` the static map,
    ``walls`` its walls alone (default: ``cmap``)."""

    def __init__(self, cmap: ClearanceMap, radii: Sequence[float],
                 goals: FloatArray, walls: ClearanceMap | None = None,
                 params: KnotParams | None = None) -> None:
        self.map = cmap
        self.walls = walls or cmap
        """The map of walls alone (polygons and bounds) that lanes are measured on."""
        self.radii = np.asarray(radii, dtype=np.float64)
        self.goals = np.asarray(goals, dtype=np.float64)
        self.params = params or KnotParams()
        self.knots: list[_Knot] = []
        self._knot_of: dict[int, _Knot] = {}
        self._retry_at = np.full(len(radii), -math.inf)
        self._roadmaps: dict[tuple[int, int], Roadmap] = {}
        self._unsolved: set[tuple[int, tuple[int, ...], tuple[int, ...]]] = set()
        """Knot problems (roadmap, start and goal vertices) searched to their limit."""
        self._searches: dict[tuple[int, tuple[int, ...], tuple[int, ...]],
                             list[tuple[Lacam, bool]]] = {}
        """Searches of knot problems not solved yet, paused: a knot formed again on the
        same problem goes on with them (and whether each runs backwards)."""
        self._planned: dict[tuple[int, tuple[int, ...], tuple[int, ...]], int] = {}
        """How many times each problem of ``_searches`` was planned."""
        self._best = np.full(len(radii), math.inf)
        self._best_s = np.zeros(len(radii))
        self.plans = 0
        self.failures = 0

    def _in_lane(self, p: FloatArray, i: int, cmap: ClearanceMap | None = None) -> bool:
        """Whether the robot stands where two robots of its size cannot pass side by
        side (clearance below ``lane_radii`` of its radii: a lane narrower than about
        five radii, where two discs need four), among the walls (default) or on
        ``cmap``."""
        m = cmap or self.walls
        row, col = m.cell_of(float(p[0]), float(p[1]))
        return bool(m.clearance[row, col] < self.params.lane_radii * self.radii[i])

    def update(self, t_s: float, P: FloatArray, stalled: Sequence[bool],
               done: Sequence[bool], progress_m: Sequence[float | None]
               ) -> list[tuple[float, float] | None]:
        """Per robot the vertex to aim at this cycle, or ``None`` (its own task).

        ``stalled`` per robot whether it is stalled (:mod:`agent.control.stall`);
        ``progress_m`` what its stall monitor watches (``None``: unknown)."""
        prm = self.params
        for i in range(len(P)):
            got = progress_m[i]
            if done[i] or got is None or got < self._best[i] - prm.progress_margin_m:
                self._best[i] = math.inf if done[i] or got is None else got
                self._best_s[i] = t_s
            if i in self._knot_of or t_s < self._retry_at[i] or done[i]:
                continue
            waited = t_s - self._best_s[i]
            if ((stalled[i] or waited >= prm.lane_wait_s) and self._in_lane(P[i], i)) \
                    or (waited >= prm.gap_wait_s and self._in_lane(P[i], i, self.map)):
                self._form(t_s, i, P, done)
        out: list[tuple[float, float] | None] = [None] * len(P)
        for knot in list(self.knots):
            self._advance(t_s, knot, P, out)
        return out

    # ------------------------------------------------------------------ forming
    def _form(self, t_s: float, seed: int, P: FloatArray, done: Sequence[bool]) -> None:
        prm = self.params
        gap = np.hypot(P[:, 0] - P[seed, 0], P[:, 1] - P[seed, 1])
        members = [seed]
        frontier = [seed]
        while frontier and len(members) < prm.max_robots:
            k = frontier.pop(0)
            surface = (np.hypot(P[:, 0] - P[k, 0], P[:, 1] - P[k, 1])
                       - self.radii - self.radii[k])
            for j in np.argsort(surface).tolist():
                if surface[j] > prm.join_m or len(members) >= prm.max_robots:
                    break
                if j not in members:
                    members.append(j)
                    frontier.append(j)
        # a knot it touches is left to run: its plan may be what the robot waits for,
        # and one that stops making progress is dropped (``abort_s``), after which
        # its robots may knot with this one
        if any(j in self._knot_of for j in members):
            self._retry_at[seed] = t_s + prm.retry_s
            return
        members = sorted(members, key=lambda j: gap[j])
        knot = self._plan(t_s, members, P, done)
        if knot is None:
            self.failures += 1
            for j in members:
                self._retry_at[j] = t_s + prm.retry_s
            return
        self.plans += 1
        self.knots.append(knot)
        for j in knot.members:
            self._knot_of[j] = knot

    def _roadmap(self, half_width: float, spacing: float) -> Roadmap:
        key = (round(half_width * 1000), round(spacing * 1000))
        rm = self._roadmaps.get(key)
        if rm is None:
            rm = self._roadmaps[key] = build_roadmap(self.map, half_width, spacing)
        return rm

    def _plan(self, t_s: float, members: list[int], P: FloatArray,
              done: Sequence[bool]) -> _Knot | None:
        prm = self.params
        # a vertex must be reachable in any heading: the free space of the widest
        # bounding disc (a polygon turned its narrow side on fits more, not less)
        widest = float(self.radii[members].max())
        rm = self._roadmap(widest, 2.0 * widest + prm.spacing_margin_m)
        if rm.size < len(members):
            return None
        starts = self._start_vertices(rm, P[members])
        goals: list[int] = []
        taken: set[int] = set()
        for j, s in zip(members, starts, strict=True):
            aim = P[j] if done[j] else self.goals[j]
            v = self._goal_vertex(rm, (float(aim[0]), float(aim[1])), s, taken)
            if v is None:
                return None
            goals.append(v)
            taken.add(v)
        problem = (id(rm), tuple(starts), tuple(goals))
        if problem in self._unsolved:
            return None  # searched to its limit or to exhaustion: it would fail again
        search = self._searches.get(problem)
        if search is None:
            while len(self._searches) >= PAUSED_SEARCHES:
                oldest = next(iter(self._searches))
                del self._searches[oldest]
                self._planned.pop(oldest, None)
            self._planned[problem] = 0
            # every other search runs backwards, from the goals to the starts: PIBT pushes
            # robots towards their goals, into a lane's dead end when the robot that must
            # let them pass is already at its goal; backwards it pushes them out
            search = self._searches[problem] = [
                (Lacam(rm, goals, starts, seed=a // 2), True) if a % 2 == 1
                else (Lacam(rm, starts, goals, seed=a // 2), False)
                for a in range(prm.attempts)]
        found: list[tuple[float, int, list[Config]]] = []
        spent = 0
        # each planning of the problem starts two searches further on (round the eight),
        # every search taking at most half the budget: the first planning runs seed 0
        # forwards and backwards, the next ones new seeds, and then the old ones go on
        first = 2 * self._planned[problem] % prm.attempts
        self._planned[problem] += 1
        order = [(first + k) % prm.attempts for k in range(prm.attempts)]
        for a in order:
            solver, backwards = search[a]
            if solver.exhausted:
                continue
            before = solver.work
            path = solver.solve(max_work=before + min(prm.search_work - spent,
                                                      prm.search_work // 2))
            spent += solver.work - before
            if path is not None:
                if backwards:
                    path = path[::-1]
                found.append((execution_s(rm, schedule(rm, path), 1.0), a, path))
            if spent >= prm.search_work:
                break
        live = [a for a, (solver, _) in enumerate(search) if not solver.exhausted]
        if found or not live or sum(sv.work for sv, _ in search) >= prm.search_limit:
            del self._searches[problem]  # solved, or never will be: free its memory
            del self._planned[problem]
        if not found:
            if problem not in self._searches:
                self._unsolved.add(problem)
            return None
        # the most promising plans, with their detours taken out
        plans = [schedule(rm, compress(rm, path)) for _, _, path in sorted(found)[:2]]
        plan = min(plans, key=lambda sch: execution_s(rm, sch, 1.0))
        if not any(plan.last_contact(m) for m in range(len(members))):
            return None  # nobody waits for anybody: the knot is not one the roadmap sees
        n = len(members)
        return _Knot(members=members, roadmap=rm, plan=plan, reached=[-1] * n,
                     progress=[-1.0] * n,
                     moved_s=[t_s] * n, released=[False] * n,
                     contact=[plan.last_contact(m) for m in range(n)])

    @staticmethod
    def _start_vertices(rm: Roadmap, P: FloatArray) -> list[int]:
        """One vertex per robot at ``P`` [m, 2], all different, with the least sum of
        squared distances (an assignment whose straight moves to the vertices do not
        cross: two robots side by side at a lane's end are not sent past each other,
        as the nearest free vertex, taken in turn, can)."""
        d2 = ((P[:, None, :] - rm.xy[None, :, :]) ** 2).sum(axis=2)
        rows, cols = linear_sum_assignment(d2)
        out = [0] * len(P)
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            out[r] = int(c)
        return out

    @staticmethod
    def _goal_vertex(rm: Roadmap, aim: tuple[float, float], start: int,
                     taken: set[int]) -> int | None:
        """The free vertex nearest ``aim`` that ``start`` can reach."""
        gap = np.hypot(rm.xy[:, 0] - aim[0], rm.xy[:, 1] - aim[1])
        reach = rm.distances_to(start)
        for v in np.argsort(gap).tolist():
            if v not in taken and math.isfinite(float(reach[v])):
                return int(v)
        return None

    # ------------------------------------------------------------------ executing
    def _advance(self, t_s: float, knot: _Knot, P: FloatArray,
                 out: list[tuple[float, float] | None]) -> None:
        prm = self.params
        plan, rm = knot.plan, knot.roadmap
        T = plan.steps
        reached, progress = knot.reached, knot.progress
        for m, i in enumerate(knot.members):
            if knot.released[m]:
                continue
            p = (float(P[i, 0]), float(P[i, 1]))
            path = plan.paths[m]
            while True:
                k = reached[m]
                if k < 0:
                    target, near = rm.point(path[0]), prm.arrive_m
                elif k >= T:
                    target = rm.point(path[T])
                    break
                elif path[k + 1] == path[k]:
                    reached[m] = k + 1
                    progress[m] = k + 1.0
                    continue
                elif plan.ready(m, k, progress):
                    target = rm.point(path[k + 1])
                    progress[m] = k + 0.5
                    # a vertex the robot passes on through is reached from further off
                    through = k + 2 <= T and path[k + 2] != path[k + 1] \
                        and plan.ready(m, k + 1, progress)
                    near = prm.pass_m if through else prm.arrive_m
                else:  # waiting for others is progress on the plan
                    target = rm.point(path[k])
                    knot.moved_s[m] = t_s
                    break
                if math.dist(p, target) > near:
                    break
                reached[m] = k + 1
                progress[m] = k + 1.0
                knot.moved_s[m] = t_s
            if knot.contact[m] == 0 or (reached[m] >= 0 and reached[m] >= min(T, knot.contact[m])):
                knot.released[m] = True
                reached[m] = T
                progress[m] = float(T)
                self._knot_of.pop(i, None)
                self._retry_at[i] = t_s + prm.retry_s
                self._best[i] = math.inf  # its own task's progress is timed afresh
                continue
            out[i] = target
        live = [m for m in range(len(knot.members)) if not knot.released[m]]
        if not live:
            self.knots.remove(knot)
        elif any(t_s - knot.moved_s[m] > prm.abort_s for m in live):
            self._drop(knot, t_s, retry=False)  # planned again at once, from here
            for i in knot.members:
                out[i] = None

    def _drop(self, knot: _Knot, t_s: float, *, retry: bool) -> None:
        if knot in self.knots:
            self.knots.remove(knot)
        for i in knot.members:
            if self._knot_of.get(i) is knot:
                del self._knot_of[i]
            if retry:
                self._retry_at[i] = t_s + self.params.retry_s
