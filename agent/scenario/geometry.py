"""Planar geometry the simulator needs: polygons, signed distances, clearances.

This is the simulator's own ground truth for sensing and for the safety metrics, kept
independent of the controller's barrier functions so that one checks the other.
Polygons are ``[V, 2]`` vertex arrays, counter-clockwise; signed distances are
negative inside.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def signed_area(vertices: FloatArray) -> float:
    """Shoelace area [m^2], positive for counter-clockwise vertices."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def is_convex(vertices: FloatArray) -> bool:
    """Whether the counter-clockwise polygon turns left (or goes straight) at every vertex."""
    d = np.roll(vertices, -1, axis=0) - vertices
    cross = d[:, 0] * np.roll(d[:, 1], -1) - d[:, 1] * np.roll(d[:, 0], -1)
    return bool(np.all(cross >= -1e-12))


def is_simple(vertices: FloatArray) -> bool:
    """Whether no two non-adjacent edges of the polygon touch or cross."""
    v = len(vertices)
    a, b = vertices, np.roll(vertices, -1, axis=0)
    for i in range(v):
        for j in range(i + 1, v):
            if j == i + 1 or (i == 0 and j == v - 1):
                continue
            if _segments_intersect(a[i], b[i], a[j], b[j]):
                return False
    return True


def _cross(o: FloatArray, p: FloatArray, q: FloatArray) -> float:
    return float((p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0]))


def _segments_intersect(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> bool:
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True

    def on(a: FloatArray, b: FloatArray, c: FloatArray, d: float) -> bool:
        return abs(d) <= 1e-12 and (
            min(a[0], b[0]) - 1e-12 <= c[0] <= max(a[0], b[0]) + 1e-12
            and min(a[1], b[1]) - 1e-12 <= c[1] <= max(a[1], b[1]) + 1e-12
        )

    return on(q1, q2, p1, d1) or on(q1, q2, p2, d2) or on(p1, p2, q1, d3) or on(p1, p2, q2, d4)


def posed(footprint: FloatArray, x: float, y: float, theta: float) -> FloatArray:
    """A body-frame ``footprint`` [V, 2] placed at pose ``(x, y, theta)`` [m, rad]."""
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    out: FloatArray = footprint @ rot.T + np.array([x, y])
    return out


def inside(points: FloatArray, vertices: FloatArray) -> BoolArray:
    """Whether each of ``points`` [P, 2] lies inside the polygon (crossing number)."""
    px, py = points[:, 0:1], points[:, 1:2]
    a, b = vertices, np.roll(vertices, -1, axis=0)
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    straddle = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (py - ay) * (bx - ax) / (by - ay)
    crossings = np.count_nonzero(straddle & (px < x_cross), axis=1)
    result: BoolArray = crossings % 2 == 1
    return result


def boundary_distance(points: FloatArray, vertices: FloatArray) -> FloatArray:
    """Distance [m] from each of ``points`` [P, 2] to the polygon's boundary."""
    a = vertices
    ab = np.roll(vertices, -1, axis=0) - a
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("pek,ek->pe", ap, ab) / np.einsum("ek,ek->e", ab, ab), 0.0, 1.0)
    d = ap - t[:, :, None] * ab[None, :, :]
    dist: FloatArray = np.sqrt(np.min(np.einsum("pek,pek->pe", d, d), axis=1))
    return dist


def signed_distance(points: FloatArray, vertices: FloatArray) -> FloatArray:
    """Signed distance [m] from ``points`` [P, 2] to the polygon, negative inside."""
    d = boundary_distance(points, vertices)
    out: FloatArray = np.where(inside(points, vertices), -d, d)
    return out


def polygon_gap(a: FloatArray, b: FloatArray) -> float:
    """Surface-to-surface clearance [m] of two polygons, negative when they overlap.

    Apart: the exact distance (closest vertex-edge pair). Overlapping: minus the
    penetration depth, exact for two convex polygons (smallest separating overlap over
    both polygons' edge normals); for a non-convex one the deepest vertex of one inside
    the other (an under-estimate when edges cross without a vertex inside).
    """
    in_b = inside(a, b)
    in_a = inside(b, a)
    if not (in_b.any() or in_a.any() or _edges_cross(a, b)):
        return float(min(boundary_distance(a, b).min(), boundary_distance(b, a).min()))
    if is_convex(a) and is_convex(b):
        return -_sat_depth(a, b)
    depth = 0.0
    if in_b.any():
        depth = max(depth, float(boundary_distance(a[in_b], b).max()))
    if in_a.any():
        depth = max(depth, float(boundary_distance(b[in_a], a).max()))
    return -depth


def _edges_cross(a: FloatArray, b: FloatArray) -> bool:
    """Whether any edge of ``a`` properly crosses any edge of ``b`` (vectorised)."""
    p1, p2 = a[:, None, :], np.roll(a, -1, axis=0)[:, None, :]
    q1, q2 = b[None, :, :], np.roll(b, -1, axis=0)[None, :, :]

    def cross(o: FloatArray, p: FloatArray, q: FloatArray) -> FloatArray:
        r: FloatArray = (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (
            p[..., 1] - o[..., 1]
        ) * (q[..., 0] - o[..., 0])
        return r

    d1, d2 = cross(q1, q2, p1), cross(q1, q2, p2)
    d3, d4 = cross(p1, p2, q1), cross(p1, p2, q2)
    return bool(np.any((d1 * d2 < 0) & (d3 * d4 < 0)))


def _sat_depth(a: FloatArray, b: FloatArray) -> float:
    """Penetration depth [m] of two overlapping convex polygons (separating axes)."""
    best = math.inf
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        pa, pb = a @ normals.T, b @ normals.T
        overlap = np.minimum(pa.max(axis=0) - pb.min(axis=0), pb.max(axis=0) - pa.min(axis=0))
        best = min(best, float(overlap.min()))
    return max(best, 0.0)


def bounding_radius(footprint: FloatArray) -> float:
    """Radius [m] of the smallest origin-centred disc containing ``footprint``."""
    return float(np.max(np.hypot(footprint[:, 0], footprint[:, 1])))
