"""Executing a joint plan one robot at a time: an action dependency graph.

A plan (:mod:`agent.knot.lacam`) is a sequence of joint configurations, one per step,
but robots do not move in lockstep: one is held up by a neighbour, another is faster.
The plan is executed as an action dependency graph (Hönig et al., "Persistent and Robust
Execution of MAPF Schedules in Warehouses", RA-L 2019): robot ``i`` starts its move of
step ``t`` (from vertex ``Q_t[i]`` to ``Q_{t+1}[i]``) only when every other robot ``j``
whose swept segment of an earlier step ``t' < t`` comes closer than the roadmap's spacing
to that move has completed step ``t'`` (its progress is at least ``t' + 1``), and, when
``i`` follows ``j`` into the vertex ``j`` leaves in the same step, once ``j`` has set off
(progress ``t + 1/2``: the QP keeps the follower off the leader's back).
Every dependency points back in plan time, so the graph has no cycle and the robots
finish the plan in any timing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from .lacam import Config
from .roadmap import Roadmap, segment_distance


@dataclass(frozen=True, slots=True)
class Schedule:
    """Per robot its ``paths`` (a vertex per plan step) and, per move step, the
    ``needs``: ``{j: progress}`` that robot ``j`` must have reached first. A robot's
    progress is the last step whose vertex it reached, plus 1/2 while it heads on to the
    next one."""

    paths: tuple[tuple[int, ...], ...]
    needs: tuple[tuple[dict[int, float], ...], ...]

    @property
    def steps(self) -> int:
        return len(self.paths[0]) - 1 if self.paths else 0

    def ready(self, i: int, t: int, progress: Sequence[float]) -> bool:
        """Whether robot ``i`` may start its move of step ``t``."""
        return all(progress[j] >= k for j, k in self.needs[i][t].items())

    def last_contact(self, i: int) -> int:
        """The last plan step robot ``i`` shares with another (as one that waits or one
        waited for); past it the robot's remaining path meets no one's."""
        last = 0
        for t, need in enumerate(self.needs[i]):
            if need:
                last = t + 1
        for j, row in enumerate(self.needs):
            if j == i:
                continue
            for need in row:
                if i in need:
                    last = max(last, math.ceil(need[i]))
        return last


def schedule(rm: Roadmap, plan: Sequence[Config]) -> Schedule:
    """The dependency graph of ``plan`` (module docstring)."""
    n = len(plan[0])
    T = len(plan) - 1
    paths = tuple(tuple(Q[i] for Q in plan) for i in range(n))
    P = rm.point
    D = rm.spacing - 1e-9
    needs: list[list[dict[int, float]]] = [[{} for _ in range(T)] for _ in range(n)]
    for i in range(n):
        for t in range(T):
            u, v = paths[i][t], paths[i][t + 1]
            if u == v:
                continue
            a, b = P(u), P(v)
            need = needs[i][t]
            for j in range(n):
                if j == i:
                    continue
                pj = paths[j]
                if pj[t] == v and pj[t + 1] != v:  # follows j into the vertex it leaves
                    need[j] = t + 0.5
                    continue
                for s in range(t - 1, -1, -1):
                    if segment_distance(a, b, P(pj[s]), P(pj[s + 1])) < D:
                        need[j] = s + 1
                        break
    return Schedule(paths=paths, needs=tuple(tuple(row) for row in needs))


def execution_s(rm: Roadmap, plan: Schedule, speed: float) -> float:
    """How long ``plan`` takes [s] when every move runs at ``speed`` [m/s] and starts as
    soon as its dependencies allow (the plan's critical path)."""
    n, T = len(plan.paths), plan.steps
    reached = [0] * n
    progress = [0.0] * n
    busy: list[float | None] = [None] * n
    clock = 0.0
    while True:
        for m in range(n):
            path = plan.paths[m]
            while reached[m] < T and busy[m] is None:
                k = reached[m]
                if path[k + 1] == path[k]:
                    reached[m] = k + 1
                    progress[m] = k + 1.0
                    continue
                if plan.ready(m, k, progress):
                    busy[m] = clock + math.dist(rm.point(path[k]), rm.point(path[k + 1])) / speed
                    progress[m] = k + 0.5
                break
        running = [b for b in busy if b is not None]
        if not running:
            return clock if all(r >= T for r in reached) else math.inf
        clock = min(running)
        for m in range(n):
            b = busy[m]
            if b is not None and b <= clock:
                busy[m] = None
                reached[m] += 1
                progress[m] = float(reached[m])
