"""Joint plans for a knot of robots on a roadmap: LaCAM over PIBT steps.

The search is LaCAM (Okumura, "LaCAM: Search-Based Algorithm for Quick Multi-Agent
Pathfinding", AAAI 2023): a depth-first search over joint configurations whose successors
come from one step of PIBT (priority inheritance with backtracking, Okumura et al.,
2022) under lazily generated constraints, so that it is complete on the graph given
enough nodes: every joint move is eventually tried.

One step moves each robot along an edge or keeps it in place. Robots are bodies, not
points, so two moves of the same step are compatible (:func:`compatible`) only if

- they end on different vertices and do not swap;
- their swept segments stay at least ``spacing`` apart; or one robot *follows* the
  other into the vertex it leaves, the leader's next vertex stays ``spacing`` clear of
  the follower's segment and the follower's start of the leader's (the follower
  starts once the leader has arrived: :mod:`agent.knot.schedule`);
- following never closes a cycle (a rotation cannot be executed one robot after the
  other).

The rules are symmetric in time (a step is allowed exactly when its reverse is), so a
plan searched from the goals back to the starts, reversed, is a plan.
"""

from __future__ import annotations

import heapq
import random
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from .roadmap import EDGE_REACH, Roadmap, point_segment_distance, segment_distance

Config = tuple[int, ...]


@dataclass(eq=False, slots=True)
class _Node:
    Q: Config
    parent: _Node | None
    priority: list[float]
    order: list[int]
    g: float
    h: float
    tree: deque[tuple[tuple[int, int], ...]] = field(default_factory=deque)
    neighbours: set[_Node] = field(default_factory=set)


def compatible(rm: Roadmap, a: int, b: int, c: int, d: int) -> bool:
    """Whether one robot moving ``a``->``b`` and another ``c``->``d`` in the same step is
    allowed (module docstring)."""
    if b == d:
        return False
    if a == b and c == d:
        return True
    if a == d and b == c:
        return False
    D = rm.spacing - 1e-9
    P = rm.point
    if b == c and c != d:  # the first follows the second
        return (point_segment_distance(P(d), P(a), P(b)) >= D
                and point_segment_distance(P(a), P(c), P(d)) >= D)
    if d == a and a != b:  # the second follows the first
        return (point_segment_distance(P(b), P(c), P(d)) >= D
                and point_segment_distance(P(c), P(a), P(b)) >= D)
    if a == b:
        return a not in rm.blocked(c, d)
    if c == d:
        return c not in rm.blocked(a, b)
    return segment_distance(P(a), P(b), P(c), P(d)) >= D


def compatibility(rm: Roadmap) -> Callable[[int, int, int, int], bool]:
    """:func:`compatible` on ``rm``, remembered per pair of moves (a search asks about the
    same few pairs over and over)."""
    memo: dict[tuple[int, int, int, int], bool] = {}

    def ok(a: int, b: int, c: int, d: int) -> bool:
        key = (a, b, c, d)
        hit = memo.get(key)
        if hit is None:
            hit = memo[key] = compatible(rm, a, b, c, d)
        return hit

    return ok


def valid_step(rm: Roadmap, Q: Config, Qn: Sequence[int],
               compat: Callable[[int, int, int, int], bool] | None = None) -> bool:
    """Whether moving every robot from ``Q`` to ``Qn`` in one step is allowed."""
    n = len(Q)
    ok = compat or (lambda a, b, c, d: compatible(rm, a, b, c, d))
    for i in range(n):
        for j in range(i + 1, n):
            if not ok(Q[i], Qn[i], Q[j], Qn[j]):
                return False
    # following must not close a cycle
    leader = {i: Q.index(Qn[i]) for i in range(n) if Qn[i] != Q[i] and Qn[i] in Q}
    for start in leader:
        seen = {start}
        k = leader.get(start)
        while k is not None:
            if k in seen:
                return False
            seen.add(k)
            k = leader.get(k)
    return True


class Lacam:
    """Solve one knot: robots at vertices ``starts`` to vertices ``goals`` on ``rm``."""

    def __init__(self, rm: Roadmap, starts: Sequence[int], goals: Sequence[int],
                 *, seed: int = 0) -> None:
        if len(starts) != len(goals) or len(set(starts)) != len(starts) \
                or len(set(goals)) != len(goals):
            raise ValueError("starts and goals must be distinct vertices, one per robot")
        self.rm = rm
        self.starts = tuple(int(v) for v in starts)
        self.goals = tuple(int(v) for v in goals)
        self.n = len(starts)
        self.dist = [rm.distances_to(g) for g in self.goals]
        self.rng = random.Random(seed)
        self.nodes = 0
        self.work = 0
        """Iterations of the search so far (the budget's unit)."""
        self._compat = compatibility(rm)
        self._found_at = 0
        self._stack: list[_Node] | None = None
        self._explored: dict[Config, _Node] = {}
        self._best: _Node | None = None
        self._step_m = EDGE_REACH * rm.spacing
        """The longest edge [m]: ``h`` counts steps no larger than this (admissible)."""

    def solve(self, *, max_work: int = 20_000, refine_work: int = 0) -> list[Config] | None:
        """The configurations from the starts to the goals, or ``None`` if none was found
        within the budgets (or none exists).

        This is LaCAM* (Okumura, IJCAI 2023): after the first solution the search goes on
        for up to ``refine_work`` more iterations, rewiring known configurations to cheaper
        parents and pruning nodes that cannot beat the best solution; the cost of a step
        is the number of robots not resting at their goals. The budgets count iterations
        (one constraint tried at one node each), not time, so that a run replays the
        same on any machine.

        The search can be resumed: ``max_work`` caps every iteration since the search
        began, so a call with a larger one goes on from where the last call stopped (a
        search interleaved with others, or continued later, ends exactly as one
        uninterrupted search with the larger budget would)."""
        if self._stack is None:
            if any(self.dist[i][self.starts[i]] == float("inf") for i in range(self.n)):
                self._stack = []
                return None
            scale = 1.0 + max(float(self.dist[i][self.starts[i]]) for i in range(self.n))
            prio = [float(self.dist[i][self.starts[i]]) / scale for i in range(self.n)]
            root = self._node(self.starts, None, prio, 0.0)
            self._explored = {root.Q: root}
            self._stack = [root]
        stack, explored = self._stack, self._explored
        while stack:
            if self.work >= max_work:
                break
            if self._best is not None and self.work >= self._found_at + refine_work:
                break
            self.work += 1
            N = stack[-1]
            if self._best is None and N.Q == self.goals:
                self._best = N
                self._found_at = self.work
            best = self._best
            if best is not None and N.g + N.h >= best.g:
                stack.pop()
                continue
            if not N.tree:
                stack.pop()
                continue
            C = N.tree.popleft()
            if len(C) < self.n:
                i = N.order[len(C)]
                Q, ok = N.Q, self._compat
                options = [N.Q[i], *self.rm.neighbours[N.Q[i]]]
                self.rng.shuffle(options)
                # a constraint that clashes with one already in C can only give
                # configurations :func:`valid_step` refuses, as can all below it
                N.tree.extend((*C, (i, v)) for v in options
                              if all(ok(Q[i], v, Q[j], w) for j, w in C))
            Qn = self._step(N, C)
            if Qn is None:
                continue
            known = explored.get(Qn)
            if known is not None:
                N.neighbours.add(known)
                if best is not None:  # costs only matter once there is a bound
                    self._rewire(N)
                if best is None or known.g + known.h < best.g:
                    stack.append(known)
                continue
            child = self._node(Qn, N, self._priorities(N, Qn), N.g + self._cost(N.Q, Qn))
            N.neighbours.add(child)
            explored[Qn] = child
            stack.append(child)
        return None if self._best is None else self._path(self._best)

    @property
    def exhausted(self) -> bool:
        """Whether the search has tried every joint move it can reach: with no plan
        found, none exists on this roadmap."""
        return self._stack is not None and not self._stack

    def _cost(self, Q: Config, Qn: Config) -> float:
        g = self.goals
        rest = 0
        for i in range(self.n):
            if Q[i] == g[i] == Qn[i]:
                rest += 1
        return float(self.n - rest)

    def _rewire(self, start: _Node) -> None:
        """Dijkstra from ``start`` over known transitions: cheaper parents win."""
        heap = [(start.g, id(start), start)]
        while heap:
            g, _, N = heapq.heappop(heap)
            if g > N.g:
                continue
            for M in N.neighbours:
                cost = N.g + self._cost(N.Q, M.Q)
                if cost < M.g:
                    M.g = cost
                    M.parent = N
                    heapq.heappush(heap, (cost, id(M), M))

    def _node(self, Q: Config, parent: _Node | None, prio: list[float], g: float) -> _Node:
        self.nodes += 1
        order = sorted(range(self.n), key=lambda i: -prio[i])
        h = sum(float(self.dist[i][v]) for i, v in enumerate(Q)) / self._step_m
        node = _Node(Q=Q, parent=parent, priority=prio, order=order, g=g, h=h)
        node.tree.append(())
        return node

    def _priorities(self, N: _Node, Qn: Config) -> list[float]:
        return [p + 1.0 if Qn[i] != self.goals[i] else p - int(p)
                for i, p in enumerate(N.priority)]

    @staticmethod
    def _path(N: _Node) -> list[Config]:
        out = []
        node: _Node | None = N
        while node is not None:
            out.append(node.Q)
            node = node.parent
        return out[::-1]

    # ------------------------------------------------------------------ PIBT step
    def _step(self, N: _Node, C: tuple[tuple[int, int], ...]) -> Config | None:
        Q = N.Q
        Qn = [-1] * self.n
        for i, v in C:
            Qn[i] = v
        self._occupant = {v: i for i, v in enumerate(Q)}
        for i in N.order:
            if Qn[i] == -1 and not self._pibt(i, Q, Qn):
                return None
        return tuple(Qn) if valid_step(self.rm, Q, Qn, self._compat) else None

    def _pibt(self, i: int, Q: Config, Qn: list[int]) -> bool:
        rm = self.rm
        u = Q[i]
        options = [u, *rm.neighbours[u]]
        self.rng.shuffle(options)
        options.sort(key=lambda v: self.dist[i][v])
        swap = self._swap_agent(i, options[0], Q, Qn)
        if swap is not None:
            options.reverse()  # back away, pulling the other along (LaCAM3's swap)
        for v in options:
            if not self._fits(i, u, v, Q, Qn):
                continue
            Qn[i] = v
            k = self._occupant.get(v)
            if v != u and k is not None and Qn[k] == -1 and not self._pibt(k, Q, Qn):
                Qn[i] = -1
                continue
            if swap is not None and v != u and Qn[swap] == -1 \
                    and u not in Qn and self._fits(swap, Q[swap], u, Q, Qn):
                Qn[swap] = u
            return True
        Qn[i] = u
        return False

    # the swap of LaCAM3 (Okumura, "Engineering LaCAM*", AAMAS 2024): in a lane, a robot
    # whose best step is into a robot coming the other way backs off to the next branch
    # with the other in tow, where they can pass
    def _swap_agent(self, i: int, best: int, Q: Config, Qn: list[int]) -> int | None:
        j = self._occupant.get(best)
        if j is not None and j != i and Qn[j] == -1 \
                and self._swap_required(i, j, Q[i], Q[j]) and self._swap_possible(Q[j], Q[i]):
            return j
        if best != Q[i]:
            for w in self.rm.neighbours[Q[i]]:
                k = self._occupant.get(w)
                if k is not None and Qn[k] == -1 and best != Q[k] \
                        and self._swap_required(k, i, Q[i], best) \
                        and self._swap_possible(best, Q[i]):
                    return k
        return None

    def _pull_options(self, v_puller: int, v_pusher: int) -> tuple[int, int]:
        """How many neighbours of ``v_puller`` the pair could back into, and one."""
        nbrs = self.rm.neighbours
        n, last = len(nbrs[v_puller]), -1
        for w in nbrs[v_puller]:
            a = self._occupant.get(w)
            if w == v_pusher or (len(nbrs[w]) == 1 and a is not None and self.goals[a] == w):
                n -= 1
            else:
                last = w
        return n, last

    def _swap_required(self, pusher: int, puller: int, v_pusher: int, v_puller: int) -> bool:
        d_push, d_pull = self.dist[pusher], self.dist[puller]
        for _ in range(self.rm.size):
            if not d_push[v_puller] < d_push[v_pusher]:
                break
            n, nxt = self._pull_options(v_puller, v_pusher)
            if n >= 2:
                return False  # they can pass here
            if n <= 0:
                break
            v_pusher, v_puller = v_puller, nxt
        return bool(d_pull[v_pusher] < d_pull[v_puller]
                    and (d_push[v_pusher] == 0 or d_push[v_puller] < d_push[v_pusher]))

    def _swap_possible(self, v_pusher: int, v_puller: int) -> bool:
        origin = v_pusher
        for _ in range(self.rm.size):
            if v_puller == origin:
                return False
            n, nxt = self._pull_options(v_puller, v_pusher)
            if n >= 2:
                return True
            if n <= 0:
                return False
            v_pusher, v_puller = v_puller, nxt
        return False

    def _fits(self, i: int, u: int, v: int, Q: Config, Qn: list[int]) -> bool:
        """Whether ``i`` may move ``u``->``v`` given the robots decided so far, and no
        undecided robot stands where the move would touch it."""
        blocked = self.rm.blocked(u, v)
        for j in range(self.n):
            if j == i:
                continue
            if Qn[j] == -1:
                if Q[j] in blocked:
                    return False
            elif not self._compat(u, v, Q[j], Qn[j]):
                return False
        return True


COMPRESS_WINDOW = 16
"""The longest detour [steps] :func:`compress` tries to take out..."""
COMPRESS_PASSES = 3
"""... in at most this many passes over the plan."""


def compress(rm: Roadmap, plan: Sequence[Config]) -> list[Config]:
    """``plan`` with detours taken out, as long as every step stays allowed
    (:func:`valid_step`): a robot that leaves a vertex and comes back to it waits there
    instead, and one that comes back next to a vertex it left waits there and then steps
    straight to where its detour led; steps in which no robot moves are dropped. LaCAM's first
    plans wander (PIBT moves every robot that can get closer, and backs robots off to let
    others pass); this keeps the moves that matter."""
    Q = [list(c) for c in plan]
    n, T = len(Q[0]), len(Q) - 1
    ok = compatibility(rm)

    def steps_ok(t0: int, t1: int) -> bool:
        return all(valid_step(rm, tuple(Q[t]), Q[t + 1], ok) for t in range(t0, t1))

    for _ in range(COMPRESS_PASSES):
        changed = False
        for i in range(n):
            for t0 in range(T - 1):
                a = Q[t0][i]
                near = rm.neighbours[a]
                for t1 in range(min(T, t0 + COMPRESS_WINDOW), t0 + 1, -1):
                    c = Q[t1][i]
                    if c != a and c not in near:
                        continue
                    # wait at a, then (if c is not a) step straight to c
                    keep = Q[t1 - 1][i] if c == a else a
                    if all(Q[t][i] == a for t in range(t0, t1 - 1)) and Q[t1 - 1][i] == keep:
                        break
                    old = [Q[t][i] for t in range(t0 + 1, t1)]
                    for t in range(t0 + 1, t1):
                        Q[t][i] = a
                    if steps_ok(t0, min(t1 + 1, T)):
                        changed = True
                        break
                    for t, v in zip(range(t0 + 1, t1), old, strict=True):
                        Q[t][i] = v
        if not changed:
            break
    out: list[Config] = [tuple(Q[0])]
    for row in Q[1:]:
        if tuple(row) != out[-1]:
            out.append(tuple(row))
    return out
