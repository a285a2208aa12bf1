"""Surface gaps between the world's bodies over time: robots (discs or footprints) and
obstacles (circles and polygons), exact, computed from bounding-disc lower bounds.

Robot-robot and robot-obstacle gaps of many poses are first bounded from below by the
bounding discs (vectorised); only entries that could be a minimum or a collision are
refined with the exact polygon geometry (:mod:`agent.scenario.geometry`).
:func:`refined_min` gives a run's minimum gap and collision onsets, :func:`min_gaps_per_robot`
each robot's smallest gaps; the simulator's safety metrics and the log analysis both
measure with them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import geometry

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True, slots=True)
class Bodies:
    """The robots' bodies, one per pose column: bounding-disc ``radii`` [N] [m] and
    body-frame ``footprints`` (vertices [V, 2] [m]; ``None``: the robot is its disc)."""

    radii: FloatArray
    footprints: tuple[FloatArray | None, ...]


@dataclass(frozen=True, slots=True)
class GapTable:
    """Gaps of many body pairs over time, known from below.

    ``lower`` [T, C] lower bounds of the gaps [m] (bounding discs), exact in columns
    where ``exact`` [C]; ``gap(t, c)`` the exact gap; ``owners`` [C, 2] the robot
    indices of each column (-1: an obstacle).
    """

    lower: FloatArray
    exact: NDArray[np.bool_]
    gap: Callable[[int, int], float]
    owners: NDArray[np.int64]


def robot_gap_table(P: FloatArray, H: FloatArray, bodies: Bodies) -> GapTable:
    """Every robot pair ``i < j``: positions ``P`` [T, N, 2], headings ``H`` [T, N]."""
    radii, fps = bodies.radii, bodies.footprints
    ii, jj = np.triu_indices(radii.size, k=1)
    diff = P[:, ii] - P[:, jj]
    lower = np.hypot(diff[..., 0], diff[..., 1]) - radii[ii] - radii[jj]
    exact = np.array([fps[i] is None and fps[j] is None for i, j in zip(ii, jj, strict=True)],
                     dtype=bool).reshape(-1)

    def gap(t: int, p: int) -> float:
        i, j = int(ii[p]), int(jj[p])
        return _body_gap(fps[i], radii[i], P[t, i], H[t, i], fps[j], radii[j], P[t, j],
                         H[t, j])

    return GapTable(lower, exact, gap, np.stack([ii, jj], axis=1).astype(np.int64))


def obstacle_gap_table(P: FloatArray, H: FloatArray, bodies: Bodies, circles: FloatArray,
                        polygons: Sequence[FloatArray]) -> GapTable:
    """One column per robot and obstacle (circles ``(x, y, r)`` [K, 3] first, then
    ``polygons``, world-frame vertices)."""
    radii, fps = bodies.radii, bodies.footprints
    cols: list[FloatArray] = []
    exact_cols: list[bool] = []
    refine: list[Callable[[int], float]] = []
    owners: list[int] = []
    for i in range(radii.size):
        for cx, cy, cr in circles:
            dc = np.hypot(P[:, i, 0] - cx, P[:, i, 1] - cy)
            cols.append(dc - radii[i] - cr)
            refine.append(_circle_refiner(fps[i], P[:, i], H[:, i], (cx, cy), cr))
        for verts in polygons:
            cols.append(geometry.signed_distance(P[:, i], verts) - radii[i])
            refine.append(_polygon_refiner(fps[i], P[:, i], H[:, i], verts))
        count = len(circles) + len(polygons)
        exact_cols += [fps[i] is None] * count
        owners += [i] * count
    lower = np.stack(cols, axis=1) if cols else np.zeros((P.shape[0], 0))

    def gap(t: int, p: int) -> float:
        return refine[p](t)

    index = np.array(owners, dtype=np.int64)
    return GapTable(lower, np.array(exact_cols, dtype=bool), gap,
                     np.stack([index, np.full_like(index, -1)], axis=1))


def min_gaps_per_robot(positions: FloatArray, headings: FloatArray, bodies: Bodies, *,
                       circles: FloatArray | None = None,
                       polygons: Sequence[FloatArray] = (),
                       chunk: int = 4096) -> tuple[FloatArray, FloatArray]:
    """Each robot's smallest surface gap [m] to any other robot and to any obstacle.

    ``positions`` [T, N, 2], ``headings`` [T, N] (NaN where a robot has no state: those
    entries are skipped); ``circles`` ``(x, y, r)`` [K, 3] and ``polygons`` (world
    vertices) the obstacles. Gaps are exact as in :func:`clearances` (polygon gaps for
    footprints, refined only where the bounding discs could be the minimum); ``inf``
    where a robot has no partner or no obstacle. Computed ``chunk`` time steps at a time.
    Returns ``(robot_gap [N], obstacle_gap [N])``.
    """
    N = bodies.radii.size
    circles = np.zeros((0, 3)) if circles is None else np.asarray(circles).reshape(-1, 3)
    robot_best = np.full(N * (N - 1) // 2, np.inf)
    obstacle_best = np.full(N * (circles.shape[0] + len(polygons)), np.inf)
    pairs = obstacles = None
    for lo in range(0, positions.shape[0], chunk):
        P, H = positions[lo : lo + chunk], headings[lo : lo + chunk]
        pairs = robot_gap_table(P, H, bodies)
        robot_best = _column_minima(pairs, robot_best)
        if obstacle_best.size:
            obstacles = obstacle_gap_table(P, H, bodies, circles, polygons)
            obstacle_best = _column_minima(obstacles, obstacle_best)
    robot_gap = np.full(N, np.inf)
    obstacle_gap = np.full(N, np.inf)
    if pairs is not None:
        for side in (0, 1):
            np.minimum.at(robot_gap, pairs.owners[:, side], robot_best)
    if obstacles is not None:
        np.minimum.at(obstacle_gap, obstacles.owners[:, 0], obstacle_best)
    return robot_gap, obstacle_gap


def _column_minima(table: GapTable, best: FloatArray) -> FloatArray:
    """The exact minimum of each column of ``table`` (NaN entries skipped), and ``best``
    [C], whichever is smaller; only entries below a column's best so far are refined."""
    lower = np.where(np.isnan(table.lower), np.inf, table.lower)
    out = best.copy()
    if lower.size == 0:
        return out
    out[table.exact] = np.minimum(out[table.exact], lower[:, table.exact].min(axis=0))
    for c in np.flatnonzero(~table.exact):
        column = lower[:, c]
        for t in np.argsort(column, kind="stable"):
            if column[t] >= out[c]:
                break
            out[c] = min(out[c], table.gap(int(t), int(c)))
    return out


def refined_min(lower: FloatArray, exact: NDArray[np.bool_],
                 gap: Callable[[int, int], float], tol: float) -> tuple[float | None, int]:
    """Exact minimum and collision onsets of a gap matrix known from below.

    ``lower`` [T, P] lower bounds of the gaps (exact in columns where ``exact``);
    ``gap(t, p)`` the exact gap. Only entries that could be colliding or could be the
    minimum are refined.
    """
    if lower.size == 0:
        return None, 0
    values = lower.copy()
    known = np.broadcast_to(exact[None, :], lower.shape).copy()
    for t, p in np.argwhere(~known & (lower < -tol)):
        values[t, p] = gap(int(t), int(p))
        known[t, p] = True
    best = float(values[known].min()) if known.any() else math.inf
    candidates = np.argwhere(~known)
    order = np.argsort(lower[~known], kind="stable")
    for c in order:
        t, p = candidates[c]
        if lower[t, p] >= best:
            break
        values[t, p] = gap(int(t), int(p))
        best = min(best, float(values[t, p]))
    colliding = values < -tol
    onsets = colliding[0].sum() + (colliding[1:] & ~colliding[:-1]).sum()
    return best, int(onsets)


def _body_gap(fa: FloatArray | None, ra: float, pa: FloatArray, ha: float,
              fb: FloatArray | None, rb: float, pb: FloatArray, hb: float) -> float:
    if fa is None and fb is None:
        return float(math.hypot(pa[0] - pb[0], pa[1] - pb[1]) - ra - rb)
    if fa is None:
        assert fb is not None
        poly = geometry.posed(fb, float(pb[0]), float(pb[1]), float(hb))
        return float(geometry.signed_distance(pa[None, :], poly)[0]) - ra
    if fb is None:
        poly = geometry.posed(fa, float(pa[0]), float(pa[1]), float(ha))
        return float(geometry.signed_distance(pb[None, :], poly)[0]) - rb
    return geometry.polygon_gap(geometry.posed(fa, float(pa[0]), float(pa[1]), float(ha)),
                                geometry.posed(fb, float(pb[0]), float(pb[1]), float(hb)))


def _circle_refiner(fp: FloatArray | None, P: FloatArray, H: FloatArray,
                    center: tuple[float, float], radius: float) -> Callable[[int], float]:
    c = np.array([center])

    def gap(t: int) -> float:
        assert fp is not None  # disc robots' columns are exact and never refined
        poly = geometry.posed(fp, float(P[t, 0]), float(P[t, 1]), float(H[t]))
        return float(geometry.signed_distance(c, poly)[0]) - radius

    return gap


def _polygon_refiner(fp: FloatArray | None, P: FloatArray, H: FloatArray,
                     verts: FloatArray) -> Callable[[int], float]:
    def gap(t: int) -> float:
        assert fp is not None
        return geometry.polygon_gap(
            geometry.posed(fp, float(P[t, 0]), float(P[t, 1]), float(H[t])), verts)

    return gap
