"""Whether each robot of a scenario can reach its goal at all, from an occupancy grid.

For every robot on its own (the others absent), the question is whether its bounding
disc can move from its start to its goal without touching an obstacle or leaving the
world bounds. The grid answers it conservatively:

- grid points lie ``cell`` apart over the world bounds; at each, the clearance is the
  exact distance to the nearest obstacle surface or bound (negative inside);
- a point is free for a disc of radius ``r`` when its clearance is at least
  ``r + cell / 2``. Clearance is 1-Lipschitz, so the segment between two 4-neighbour
  free points keeps clearance ``>= r``: a grid path is a collision-free motion;
- free points are split into 4-connected components (run-length labelling, rows of
  runs joined where they overlap), and start and goal are joined to free grid points
  near them by segments that keep clearance ``>= r``.

So a layout reported feasible has a collision-free path for every robot alone. One
reported infeasible has no path that keeps about ``1.2 cell`` (1.2 cm) more than ``r``
from every obstacle: a gap narrower than the disc plus that margin counts as closed.
A polygonal robot is checked as its bounding disc, so a gap it could pass only turned
sideways counts as closed too. Robots among each other are not part of the check: the
generators keep starts and goals out of passages (:mod:`sim_backend.stress.families`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agent.scenario import Scenario, geometry

FloatArray = NDArray[np.float64]
CELL_M = 0.01
"""Grid spacing [m] of the check."""
_CHUNK = 200_000


@dataclass(frozen=True, kw_only=True, slots=True)
class Feasibility:
    """The check's answer: ``feasible`` when every robot can reach its goal alone;
    ``problems`` one sentence per robot that cannot."""

    feasible: bool
    problems: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class _Grid:
    x0: float
    y0: float
    cell: float
    clearance: FloatArray  # [rows, cols], row = y index


def check_feasibility(scenario: Scenario, *, cell: float = CELL_M) -> Feasibility:
    """Whether every robot of ``scenario`` can reach its goal (see the module docstring)."""
    grid = clearance_grid(scenario, cell=cell)
    problems: list[str] = []
    labels_by_radius: dict[float, _Components] = {}
    for r in scenario.robots:
        comps = labels_by_radius.get(r.radius)
        if comps is None:
            comps = _Components(grid.clearance >= r.radius + cell / 2)
            labels_by_radius[r.radius] = comps
        ends = clearances(scenario, np.array([r.start, r.goal], dtype=np.float64))
        a = _attach(grid, comps, r.start, float(ends[0]), r.radius)
        b = _attach(grid, comps, r.goal, float(ends[1]), r.radius)
        what = f"robot {r.id} (bounding radius {r.radius:g} m)"
        if a is None:
            problems.append(f"{what}: no free space next to its start")
        elif b is None:
            problems.append(f"{what}: no free space next to its goal")
        elif a != b:
            problems.append(f"{what}: its goal {list(r.goal)} cannot be reached from its "
                            f"start {list(r.start)}")
    return Feasibility(feasible=not problems, problems=tuple(problems))


def clearance_grid(scenario: Scenario, *, cell: float = CELL_M) -> _Grid:
    """Clearance [m] at grid points ``cell`` apart over the scenario's world bounds (or
    the box around every start, goal and obstacle, 1 m wider, without bounds)."""
    bounds = scenario.world.bounds
    if bounds is None:
        pts = [p for r in scenario.robots for p in (r.start, r.goal)]
        pts += [c.center for c in scenario.circles]
        pts += [v for poly in scenario.polygons for v in poly.vertices]
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        (x0, y0), (x1, y1) = (min(xs) - 1.0, min(ys) - 1.0), (max(xs) + 1.0, max(ys) + 1.0)
    else:
        (x0, y0), (x1, y1) = bounds
    gx = x0 + cell / 2 + cell * np.arange(max(1, int((x1 - x0) / cell)))
    gy = y0 + cell / 2 + cell * np.arange(max(1, int((y1 - y0) / cell)))
    X, Y = np.meshgrid(gx, gy)
    P = np.stack([X.reshape(-1), Y.reshape(-1)], axis=1)
    clear = clearances(scenario, P, cap=_cap(scenario, cell))
    return _Grid(x0=x0, y0=y0, cell=cell, clearance=clear.reshape(X.shape))


def _cap(scenario: Scenario, cell: float) -> float:
    """Clearances above this [m] are kept as this: no robot's answer depends on them."""
    return max((r.radius for r in scenario.robots), default=0.0) + 2 * cell


def clearances(scenario: Scenario, P: FloatArray, *, cap: float = math.inf) -> FloatArray:
    """Distance [m] from each of ``P`` [K, 2] to the nearest obstacle surface or world
    bound (negative inside), or ``cap`` where that is more."""
    clear = np.full(P.shape[0], cap, dtype=np.float64)
    X, Y = P[:, 0], P[:, 1]
    if scenario.world.bounds is not None:
        (x0, y0), (x1, y1) = scenario.world.bounds
        np.minimum(clear, np.minimum(np.minimum(X - x0, x1 - X), np.minimum(Y - y0, y1 - Y)),
                   out=clear)
    for c in scenario.circles:
        np.minimum(clear, np.hypot(X - c.center[0], Y - c.center[1]) - c.radius, out=clear)
    for poly in scenario.polygons:
        v = poly.array()
        (bx0, by0), (bx1, by1) = v.min(axis=0), v.max(axis=0)
        # points farther than ``cap`` from the polygon's box keep what they have
        near = np.flatnonzero((X >= bx0 - cap) & (X <= bx1 + cap)
                              & (Y >= by0 - cap) & (Y <= by1 + cap))
        for lo in range(0, near.size, _CHUNK):
            idx = near[lo : lo + _CHUNK]
            clear[idx] = np.minimum(clear[idx], geometry.signed_distance(P[idx], v))
    return clear


class _Components:
    """4-connected components of a boolean grid, by run-length labelling."""

    def __init__(self, free: NDArray[np.bool_]) -> None:
        self.free = free
        rows, cols = free.shape
        padded = np.zeros((rows, cols + 2), dtype=np.int8)
        padded[:, 1:-1] = free
        edges = np.diff(padded, axis=1)
        self.row_runs: list[tuple[NDArray[np.int64], NDArray[np.int64], int]] = []
        parent: list[int] = []
        prev: tuple[NDArray[np.int64], NDArray[np.int64], int] | None = None
        for i in range(rows):
            starts = np.flatnonzero(edges[i] == 1)
            ends = np.flatnonzero(edges[i] == -1) - 1  # inclusive
            first = len(parent)
            parent.extend(range(first, first + starts.size))
            if prev is not None:
                ps, pe, pfirst = prev
                a = b = 0
                while a < ps.size and b < starts.size:
                    if ps[a] <= ends[b] and starts[b] <= pe[a]:
                        _union(parent, pfirst + a, first + b)
                    if pe[a] < ends[b]:
                        a += 1
                    else:
                        b += 1
            prev = (starts, ends, first)
            self.row_runs.append(prev)
        self.parent = parent

    def label(self, row: int, col: int) -> int | None:
        """Component of grid point ``(row, col)``, ``None`` if it is not free."""
        if not (0 <= row < self.free.shape[0] and 0 <= col < self.free.shape[1]):
            return None
        if not self.free[row, col]:
            return None
        starts, _ends, first = self.row_runs[row]
        k = int(np.searchsorted(starts, col, side="right")) - 1
        return _find(self.parent, first + k)


def _attach(grid: _Grid, comps: _Components, p: tuple[float, float], clear_p: float,
            r: float) -> int | None:
    """The component of the nearest free grid point that ``p`` (clearance ``clear_p``)
    reaches in a straight line keeping clearance ``>= r``, ``None`` if there is none."""
    c = grid.cell
    col = (p[0] - grid.x0) / c - 0.5
    row = (p[1] - grid.y0) / c - 0.5
    best: tuple[float, int] | None = None
    for dr in range(-2, 4):
        for dc in range(-2, 4):
            i, j = math.floor(row) + dr, math.floor(col) + dc
            label = comps.label(i, j)
            if label is None:
                continue
            q = (grid.x0 + (j + 0.5) * c, grid.y0 + (i + 0.5) * c)
            dist = math.dist(p, q)
            # 1-Lipschitz clearance: its minimum on the segment is at least this
            if (clear_p + float(grid.clearance[i, j]) - dist) / 2 >= r and (
                    best is None or dist < best[0]):
                best = (dist, label)
    return None if best is None else best[1]


def _find(parent: list[int], i: int) -> int:
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:
        parent[i], i = root, parent[i]
    return root


def _union(parent: list[int], a: int, b: int) -> None:
    ra, rb = _find(parent, a), _find(parent, b)
    if ra != rb:
        parent[max(ra, rb)] = min(ra, rb)
