"""Known answers and invariants for the planar geometry under the barrier functions."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agent.control import geometry
from agent.control.types import FloatArray, Polygon

L_SHAPE = Polygon(vertices=np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2.0]]))
"""An L: the unit square [1, 2] x [1, 2] is the notch (outside)."""


def square(cx: float, cy: float, side: float = 1.0) -> Polygon:
    h = side / 2
    return Polygon(vertices=np.array(
        [[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]]))


# ------------------------------------------------- independent slow references


def ref_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> float:
    ab = b - a
    t = 0.0 if not ab.any() else min(1.0, max(0.0, float(np.dot(p - a, ab) / np.dot(ab, ab))))
    return float(np.linalg.norm(p - (a + t * ab)))


def ref_edges(v: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
    return [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]


def ref_inside(p: FloatArray, v: FloatArray) -> bool:
    inside = False
    for a, b in ref_edges(v):
        if (a[1] > p[1]) != (b[1] > p[1]):
            x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
            inside ^= bool(p[0] < x)
    return inside


def ref_signed_distance(p: FloatArray, v: FloatArray) -> float:
    d = min(ref_segment_distance(p, a, b) for a, b in ref_edges(v))
    return -d if ref_inside(p, v) else d


def ref_segments_cross(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray) -> bool:
    def orient(p: FloatArray, q: FloatArray, r: FloatArray) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    return (orient(a, b, c) * orient(a, b, d) < 0) and (orient(c, d, a) * orient(c, d, b) < 0)


def ref_polygon_gap(u: FloatArray, v: FloatArray) -> float | None:
    """Separation distance of two polygons, or ``None`` when they overlap."""
    if any(ref_segments_cross(a, b, c, d) for a, b in ref_edges(u) for c, d in ref_edges(v)):
        return None
    if ref_inside(u[0], v) or ref_inside(v[0], u):
        return None
    return min(
        min(ref_segment_distance(p, a, b) for p in u for a, b in ref_edges(v)),
        min(ref_segment_distance(p, a, b) for p in v for a, b in ref_edges(u)),
    )


# ---------------------------------------------------------------- strategies


@st.composite
def star_polygons(draw: st.DrawFn, convex: bool = False) -> Polygon:
    """A simple CCW polygon, star-shaped about its centre (a cyclic convex one if asked)."""
    k = draw(st.integers(3, 8))
    gaps = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=k, max_size=k)))
    angles = np.cumsum(gaps / gaps.sum() * 2 * np.pi) + draw(st.floats(0, 2 * np.pi))
    if convex:
        radii = np.full(k, draw(st.floats(0.3, 1.5)))
    else:
        radii = np.array(draw(st.lists(st.floats(0.3, 1.5), min_size=k, max_size=k)))
    c = np.array(draw(st.tuples(st.floats(-2, 2), st.floats(-2, 2))))
    v = c + radii[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    return Polygon(vertices=v)


points = st.tuples(st.floats(-4, 4), st.floats(-4, 4)).map(np.array)


# ------------------------------------------------------------------ polygons


def test_area_orientation_and_convexity() -> None:
    assert math.isclose(geometry.signed_area(L_SHAPE.vertices), 3.0)
    cw = Polygon(vertices=L_SHAPE.vertices[::-1])
    assert math.isclose(geometry.signed_area(cw.vertices), -3.0)
    assert math.isclose(geometry.polygon_area(cw), 3.0)
    assert np.array_equal(geometry.make_ccw(cw).vertices, L_SHAPE.vertices)
    assert geometry.make_ccw(L_SHAPE).vertices is not None
    assert geometry.is_convex(square(0, 0))
    assert not geometry.is_convex(L_SHAPE)
    collinear = Polygon(vertices=np.array([[0, 0], [1, 0], [2, 0], [2, 1], [0, 1.0]]))
    assert geometry.is_convex(collinear)


def test_bounding_radius_and_place() -> None:
    rect = Polygon(vertices=np.array([[-0.3, -0.4], [0.3, -0.4], [0.3, 0.4], [-0.3, 0.4]]))
    assert math.isclose(geometry.bounding_radius(rect), 0.5)
    assert math.isclose(geometry.bounding_radius(rect, np.array([0.3, 0.4])), 1.0)
    placed = geometry.place(rect, np.array([1.0, 2.0, math.pi / 2]))
    assert np.allclose(placed.vertices[0], [1.4, 1.7])  # (-0.3, -0.4) turned by 90 deg
    assert geometry.signed_area(placed.vertices) > 0
    assert np.allclose(geometry.place(rect, np.array([1.0, 2.0])).vertices,
                       rect.vertices + np.array([1.0, 2.0]))


@settings(max_examples=60, deadline=None)
@given(star_polygons())
def test_convex_pieces_tile_the_polygon(polygon: Polygon) -> None:
    pieces = geometry.convex_pieces(polygon)
    assert all(geometry.is_convex(p) and geometry.signed_area(p.vertices) > 0 for p in pieces)
    assert math.isclose(sum(geometry.polygon_area(p) for p in pieces),
                        geometry.polygon_area(polygon), rel_tol=1e-9)
    # Points inside the polygon lie in some piece; points outside in none.
    rng = np.random.default_rng(0)
    pts = rng.uniform(-4, 4, size=(200, 2))
    whole = geometry.points_in_polygons(pts, [polygon])[:, 0]
    anyp = geometry.points_in_polygons(pts, list(pieces)).any(axis=1)
    assert np.array_equal(whole, anyp)


def test_decomposition_of_awkward_polygons() -> None:
    u_shape = Polygon(vertices=np.array(
        [[0, 0], [3, 0], [3, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3.0]]))
    collinear_l = Polygon(vertices=np.array(
        [[0, 0], [1, 0], [2, 0], [2, 1], [1.5, 1], [1, 1], [1, 1.5], [1, 2], [0, 2], [0, 1.0]]))
    repeated_l = Polygon(vertices=np.array([[0, 0], [2, 0], [2, 0], [2, 1], [1, 1], [1, 2],
                                            [0, 2.0]]))
    probe = square(1.5, 1.5, 0.6)  # in the slot of the U, in the notch of the Ls
    for polygon in (u_shape, collinear_l, repeated_l):
        pieces = geometry.convex_pieces(polygon)
        assert all(geometry.is_convex(p) for p in pieces)
        assert math.isclose(sum(geometry.polygon_area(p) for p in pieces),
                            geometry.polygon_area(polygon))
        assert math.isclose(geometry.polygon_signed_distance(probe, polygon), 0.2)


def test_convex_polygon_is_its_own_piece() -> None:
    (piece,) = geometry.convex_pieces(square(0, 0))
    assert np.array_equal(piece.vertices, square(0, 0).vertices)
    assert len(geometry.convex_pieces(L_SHAPE)) == 2


# ------------------------------------------------------------ point vs polygon


def test_l_shape_signs_inside_and_outside() -> None:
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5], [3.0, -1.0], [-1.0, 0.5]])
    sd, grad = geometry.signed_distance(pts, [L_SHAPE])
    assert np.allclose(sd[:, 0], [-0.5, -0.5, -0.5, 0.5, math.sqrt(2), 1.0])
    assert np.allclose(grad[3, 0], [0.0, 1.0])  # notch: two equidistant edges, first wins
    assert np.allclose(grad[4, 0], [math.sqrt(0.5), -math.sqrt(0.5)])  # vertex feature
    assert np.allclose(grad[5, 0], [-1.0, 0.0])
    assert np.allclose(grad[0, 0], [0.0, -1.0])  # inside: outward to the nearest edge
    inside = geometry.points_in_polygons(pts, [L_SHAPE])[:, 0]
    assert list(inside) == [True, True, True, False, False, False]


def test_signed_distance_on_the_boundary_uses_the_edge_normal() -> None:
    pts = np.array([[1.0, 1.5], [2.0, 0.0], [1.0, 0.0]])
    sd, grad = geometry.signed_distance(pts, [L_SHAPE])
    assert np.allclose(sd, 0.0)
    assert np.all(np.isfinite(grad))
    assert np.allclose(np.linalg.norm(grad, axis=-1), 1.0)
    assert np.allclose(grad[0, 0], [1.0, 0.0])  # the notch's vertical edge faces +x


def test_many_points_many_polygons_match_the_reference() -> None:
    rng = np.random.default_rng(1)
    polys = [L_SHAPE, square(3, 0), Polygon(vertices=np.array([[-2, -2], [-1, -2], [-1.5, -1.0]]))]
    pts = rng.uniform(-3, 4, size=(50, 2))
    sd, grad = geometry.signed_distance(pts, polys)
    ref = np.array([[ref_signed_distance(p, q.vertices) for q in polys] for p in pts])
    assert sd.shape == (50, 3) and grad.shape == (50, 3, 2)
    assert np.allclose(sd, ref, atol=1e-12)
    assert np.allclose(np.linalg.norm(grad, axis=-1), 1.0)


@settings(max_examples=100, deadline=None)
@given(star_polygons(), points)
def test_signed_distance_matches_brute_force(polygon: Polygon, p: FloatArray) -> None:
    sd, grad = geometry.signed_distance(p[None], [polygon])
    assert math.isclose(sd[0, 0], ref_signed_distance(p, polygon.vertices), abs_tol=1e-12)
    # The gradient points from the nearest boundary point to p (outside) / away (inside).
    q = p - sd[0, 0] * grad[0, 0]
    assert math.isclose(
        min(ref_segment_distance(q, a, b) for a, b in ref_edges(polygon.vertices)), 0.0,
        abs_tol=1e-9)


def test_empty_inputs() -> None:
    sd, grad = geometry.signed_distance(np.zeros((4, 2)), [])
    assert sd.shape == (4, 0) and grad.shape == (4, 0, 2)
    sd, grad = geometry.signed_distance(np.zeros((0, 2)), [L_SHAPE])
    assert sd.shape == (0, 1) and grad.shape == (0, 1, 2)
    assert geometry.points_in_polygons(np.zeros((0, 2)), [L_SHAPE]).shape == (0, 1)
    pd = geometry.polygon_distances([square(0, 0).vertices[None]], geometry.split_convex([]))
    assert pd.sd.shape == (1, 0) and pd.direction.shape == (1, 0, 2)


# --------------------------------------------------------- polygon vs polygon


def test_separated_and_overlapping_squares() -> None:
    assert math.isclose(geometry.polygon_signed_distance(square(0, 0), square(1.5, 0)), 0.5)
    assert math.isclose(geometry.polygon_signed_distance(square(0, 0), square(2, 2)),
                        math.sqrt(2))  # corner to corner
    assert math.isclose(geometry.polygon_signed_distance(square(0, 0), square(0.7, 0.1)), -0.3)
    assert math.isclose(geometry.polygon_signed_distance(square(0, 0), square(1.0, 0)), 0.0,
                        abs_tol=1e-15)  # touching
    assert math.isclose(geometry.polygon_signed_distance(square(0, 0), square(0, 0, 0.5)), -0.75)
    diamond = geometry.place(square(0, 0), np.array([2.0, 0.0, math.pi / 4]))
    assert math.isclose(geometry.polygon_signed_distance(square(0, 0), diamond),
                        1.5 - math.sqrt(0.5))


def test_square_in_the_notch_of_the_l() -> None:
    assert math.isclose(geometry.polygon_signed_distance(square(1.6, 1.6), L_SHAPE), 0.1)
    assert math.isclose(geometry.polygon_signed_distance(L_SHAPE, square(1.6, 1.6)), 0.1)
    assert geometry.polygon_signed_distance(square(1.4, 1.4), L_SHAPE) < 0


def test_witness_directions() -> None:
    pieces = [square(0, 0).vertices[None]]
    pd = geometry.polygon_distances(pieces, geometry.split_convex(
        [square(1.5, 0), square(0.8, 0.0), square(2, 2)]))
    assert np.allclose(pd.sd, [[0.5, -0.2, math.sqrt(2)]])
    r = math.sqrt(0.5)
    assert np.allclose(pd.direction[0], [[-1.0, 0.0], [-1.0, 0.0], [-r, -r]])


@settings(max_examples=100, deadline=None)
@given(star_polygons(), star_polygons(convex=True))
def test_polygon_distance_matches_brute_force(a: Polygon, b: Polygon) -> None:
    sd = geometry.polygon_signed_distance(a, b)
    ref = ref_polygon_gap(a.vertices, b.vertices)
    assert np.isfinite(sd)
    assume(ref is None or ref > 1e-9)  # the reference cannot tell touching from overlap
    if ref is None:
        assert sd <= 1e-12
    else:
        assert math.isclose(sd, ref, abs_tol=1e-12)


@settings(max_examples=60, deadline=None)
@given(star_polygons(convex=True), star_polygons(convex=True))
def test_convex_penetration_is_the_shortest_separating_move(a: Polygon, b: Polygon) -> None:
    pd = geometry.polygon_distances([a.vertices[None]], geometry.split_convex([b]))
    sd, direction = float(pd.sd[0, 0]), pd.direction[0, 0]
    assume(sd < -1e-3)
    assert math.isclose(float(np.linalg.norm(direction)), 1.0)
    # Moving a by the depth along the direction just separates them (touching).
    moved = Polygon(vertices=a.vertices - (sd - 1e-9) * direction)
    assert ref_polygon_gap(moved.vertices, b.vertices) is not None
    assert math.isclose(geometry.polygon_signed_distance(moved, b), 0.0, abs_tol=1e-8)
