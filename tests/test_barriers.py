"""Known answers and gradient checks for the CBF rows (eqs. 6c, 45b, 49b-c)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agent.control import barriers, geometry
from agent.control.types import BarrierKind, BarrierRows, FloatArray, Polygon

L_SHAPE = Polygon(vertices=np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2.0]]))
RECT = Polygon(vertices=np.array([[-0.3, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.3, 0.2]]))


def square(cx: float, cy: float, side: float = 1.0) -> Polygon:
    h = side / 2
    return Polygon(vertices=np.array(
        [[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]]))


def check_rows(rows: BarrierRows, m: int, n: int, kind: BarrierKind) -> None:
    assert rows.h.shape == (m,) and rows.grad_h.shape == (m, n) and rows.kind.shape == (m,)
    assert rows.kind.dtype == np.int8 and np.all(rows.kind == kind)
    assert np.all(np.isfinite(rows.h)) and np.all(np.isfinite(rows.grad_h))


def smooth_fd(h: Callable[[FloatArray], FloatArray], x: FloatArray, eps: float = 1e-6
              ) -> FloatArray | None:
    """Central differences of ``h`` [M] at ``x`` [n] -> [M, n], or ``None`` when a
    one-sided difference disagrees (a kink within ``eps``: not a smooth point)."""
    cols = []
    h0 = h(x)
    for i in range(x.shape[0]):
        dx = np.zeros_like(x)
        dx[i] = eps
        hp, hm = h(x + dx), h(x - dx)
        fwd, bwd = (hp - h0) / eps, (h0 - hm) / eps
        if not np.allclose(fwd, bwd, atol=1e-4):
            return None
        cols.append((hp - hm) / (2 * eps))
    return np.column_stack(cols)


# ---------------------------------------------------------------- known answers


def test_robot_discs_known_values() -> None:
    x = np.array([0.0, 0.0, 0.7])
    rows = barriers.robot_discs(x, np.array([[3.0, 4.0], [0.0, -1.0]]), np.array([1.0, 0.4]))
    check_rows(rows, 2, 3, BarrierKind.ROBOT)
    assert np.allclose(rows.h, [0.5 * (25 - 1), 0.5 * (1 - 0.16)])
    assert np.allclose(rows.grad_h, [[-3, -4, 0], [0, 1, 0]])
    other = barriers.robot_discs(x[:2], np.array([[3.0, 4.0]]), 1.0, kind=BarrierKind.OBSTACLE)
    check_rows(other, 1, 2, BarrierKind.OBSTACLE)


def test_circle_obstacles_known_values() -> None:
    rows = barriers.circle_obstacles(np.array([0.0, 0.0]), np.array([[1.0, 0.0, 0.5]]), 0.2)
    check_rows(rows, 1, 2, BarrierKind.OBSTACLE)
    assert np.allclose(rows.h, [0.5 * (1 - 0.7**2)])
    assert np.allclose(rows.grad_h, [[-1.0, 0.0]])


def test_coincident_centres_give_a_deterministic_unit_direction() -> None:
    x = np.array([1.0, 2.0, 0.0])
    rows = barriers.circle_obstacles(x, np.array([[1.0, 2.0, 0.5], [0.0, 2.0, 0.1]]), 0.2)
    check_rows(rows, 2, 3, BarrierKind.OBSTACLE)
    assert np.allclose(rows.h[0], -0.5 * 0.7**2)
    assert np.allclose(rows.grad_h, [[1, 0, 0], [1, 0, 0]])
    rows = barriers.robot_discs(x, x[None, :2], 0.4)
    assert np.allclose(rows.grad_h, [[1, 0, 0]])


def test_connectivity_known_values() -> None:
    rows = barriers.connectivity(np.array([0.0, 0.0]), np.array([[1.0, 0.0], [0.0, 3.0]]), 2.0)
    check_rows(rows, 2, 2, BarrierKind.CONNECTIVITY)
    assert np.allclose(rows.h, [0.5 * (4 - 1), 0.5 * (4 - 9)])
    assert np.allclose(rows.grad_h, [[1, 0], [0, 3]])  # -(p - p_j): towards the neighbour


def test_workspace_bounds_known_values() -> None:
    rows = barriers.workspace_bounds(np.array([1.0, 2.0, 0.3]), (-1.0, 0.0, 4.0, 3.0), 0.2)
    check_rows(rows, 4, 3, BarrierKind.BOUNDS)
    assert np.allclose(rows.h, [2 - 0.2, 2 - 0.2, 3 - 0.2, 1 - 0.2])
    assert np.allclose(rows.grad_h, [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]])


def test_polygon_obstacles_known_values() -> None:
    x = np.array([3.0, 0.5, 0.0])
    rows = barriers.polygon_obstacles(x, [L_SHAPE, square(3, 3)], 0.2)
    check_rows(rows, 2, 3, BarrierKind.OBSTACLE)
    assert np.allclose(rows.h, [0.5 * (1 - 0.04), 0.5 * (4 - 0.04)])
    assert np.allclose(rows.grad_h, [[1, 0, 0], [0, -2, 0]])
    inside = barriers.polygon_obstacles(np.array([0.5, 0.3]), [L_SHAPE], 0.2)
    assert np.allclose(inside.h, [0.5 * (-0.09 - 0.04)])
    assert np.allclose(inside.grad_h, [[0, -0.3]])  # |sd| times the outward unit normal
    packed = barriers.polygon_obstacles(x, geometry.pack([L_SHAPE, square(3, 3)]), 0.2)
    assert np.array_equal(packed.h, rows.h)


def test_polygon_robot_separated_squares() -> None:
    unit = square(0, 0)
    rows = barriers.polygon_robot(np.array([0.0, 0.0, 0.0]), unit, [square(2.5, 0)],
                                  BarrierKind.ROBOT, margin=0.1)
    check_rows(rows, 1, 3, BarrierKind.ROBOT)
    assert np.allclose(rows.h, [1.5 - 0.1])
    assert np.allclose(rows.grad_h[:, :2], [[-1, 0]])
    # Square vs square face to face: turning either way brings a corner closer.
    assert abs(rows.grad_h[0, 2]) < 1e-4
    overlap = barriers.polygon_robot(np.array([0.0, 0.0]), unit, [square(0.75, 0.1)],
                                     BarrierKind.OBSTACLE)
    check_rows(overlap, 1, 2, BarrierKind.OBSTACLE)
    assert np.allclose(overlap.h, [-0.25])
    assert np.allclose(overlap.grad_h, [[-1, 0]])


def test_polygon_robot_rotation_gradient_known_answer() -> None:
    # A rectangle turned by theta > 0 facing a wall at x = 1: its nearest corner is the
    # body-frame (0.3, -0.2), at world x = 0.3 cos(theta) + 0.2 sin(theta).
    theta = 0.3
    wall = Polygon(vertices=np.array([[1.0, -5.0], [3.0, -5.0], [3.0, 5.0], [1.0, 5.0]]))
    rows = barriers.polygon_robot(np.array([0.0, 0.0, theta]), RECT, [wall],
                                  BarrierKind.OBSTACLE)
    corner_x = 0.3 * math.cos(theta) + 0.2 * math.sin(theta)
    assert np.allclose(rows.h, [1.0 - corner_x])
    dsd = -(-0.3 * math.sin(theta) + 0.2 * math.cos(theta))
    assert np.allclose(rows.grad_h, [[-1.0, 0.0, dsd]], atol=1e-7)


def test_polygon_robot_heterogeneous_and_non_convex() -> None:
    x = np.array([1.6, 1.6, 0.0])
    others = [L_SHAPE, geometry.place(RECT, np.array([4.0, 1.6, 0.5]))]
    rows = barriers.polygon_robot(x, square(0, 0, 0.8), others, BarrierKind.OBSTACLE)
    assert np.allclose(rows.h[0], 0.2)  # in the notch: 0.2 from both inner edges
    pre = barriers.polygon_robot(x, square(0, 0, 0.8), geometry.split_convex(others),
                                 BarrierKind.OBSTACLE)
    assert np.array_equal(pre.h, rows.h) and np.array_equal(pre.grad_h, rows.grad_h)
    # An L-shaped robot at (5, 5) with a square in its notch [6, 7] x [6, 7].
    concave_robot = barriers.polygon_robot(np.array([5.0, 5.0, 0.0]), L_SHAPE,
                                           [square(6.6, 6.6, 0.8)], BarrierKind.ROBOT)
    assert np.allclose(concave_robot.h, [0.2])


@pytest.mark.parametrize("n", [2, 3])
def test_empty_inputs(n: int) -> None:
    x = np.zeros(n)
    for rows in (
        barriers.robot_discs(x, np.zeros((0, 2)), 0.4),
        barriers.robot_discs(x, np.zeros((0, 2)), np.zeros(0)),
        barriers.circle_obstacles(x, np.zeros((0, 3)), 0.2),
        barriers.connectivity(x, np.zeros((0, 2)), 1.2),
        barriers.polygon_obstacles(x, [], 0.2),
        barriers.polygon_robot(x, RECT, [], BarrierKind.ROBOT),
        barriers.polygon_robot(x, RECT, geometry.split_convex([]), BarrierKind.OBSTACLE),
    ):
        assert rows.count == 0 and rows.grad_h.shape == (0, n) and rows.kind.dtype == np.int8


def test_degenerate_contacts_produce_no_nan() -> None:
    rows = barriers.polygon_obstacles(np.array([1.0, 1.0, 0.0]), [L_SHAPE], 0.2)  # on a vertex
    check_rows(rows, 1, 3, BarrierKind.OBSTACLE)
    touching = barriers.polygon_robot(np.array([1.0, 0.0, 0.0]), square(0, 0),
                                      [square(0, 0), square(1, 1)], BarrierKind.ROBOT)
    check_rows(touching, 2, 3, BarrierKind.ROBOT)
    assert np.allclose(np.linalg.norm(touching.grad_h[:, :2], axis=1), 1.0)


# ---------------------------------------------------- gradients vs differences

coords = st.floats(-3, 3)
states = st.tuples(coords, coords, st.floats(-math.pi, math.pi)).map(np.array)
centres = st.lists(st.tuples(coords, coords), min_size=1, max_size=6).map(np.array)


@settings(max_examples=50, deadline=None)
@given(states, centres, st.sampled_from([2, 3]))
def test_radial_barrier_gradients_match_differences(
    x: FloatArray, c: FloatArray, n: int
) -> None:
    x = x[:n]
    assume(np.min(np.linalg.norm(c - x[:2], axis=1)) > 1e-3)
    circles = np.column_stack([c, np.full(len(c), 0.3)])
    builders: list[Callable[[FloatArray], BarrierRows]] = [
        lambda y: barriers.robot_discs(y, c, 0.4),
        lambda y: barriers.circle_obstacles(y, circles, 0.2),
        lambda y: barriers.connectivity(y, c, 1.2),
        lambda y: barriers.workspace_bounds(y, (-4.0, -4.0, 4.0, 4.0), 0.2),
    ]
    for build in builders:
        fd = smooth_fd(lambda y: build(y).h, x)  # noqa: B023
        assert fd is not None
        assert np.allclose(build(x).grad_h, fd, atol=1e-6)


@st.composite
def star_polygons(draw: st.DrawFn) -> Polygon:
    """A simple CCW star-shaped (generally non-convex) polygon."""
    k = draw(st.integers(3, 7))
    gaps = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=k, max_size=k)))
    angles = np.cumsum(gaps / gaps.sum() * 2 * np.pi)
    radii = np.array(draw(st.lists(st.floats(0.3, 1.5), min_size=k, max_size=k)))
    c = np.array(draw(st.tuples(st.floats(-1, 1), st.floats(-1, 1))))
    return Polygon(vertices=c + radii[:, None] * np.column_stack([np.cos(angles),
                                                                  np.sin(angles)]))


@settings(max_examples=100, deadline=None)
@given(states, st.lists(star_polygons(), min_size=1, max_size=3))
def test_polygon_obstacle_gradients_match_differences(
    x: FloatArray, polygons: list[Polygon]
) -> None:
    polygons = [*polygons, L_SHAPE]
    fd = smooth_fd(lambda y: barriers.polygon_obstacles(y, polygons, 0.2).h, x)
    assume(fd is not None)
    assert fd is not None
    rows = barriers.polygon_obstacles(x, polygons, 0.2)
    check_rows(rows, len(polygons), 3, BarrierKind.OBSTACLE)
    assert np.allclose(rows.grad_h, fd, atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(states, st.lists(star_polygons(), min_size=1, max_size=3), st.booleans())
def test_polygon_robot_gradients_match_differences(
    x: FloatArray, others: list[Polygon], concave_robot: bool
) -> None:
    footprint = Polygon(vertices=L_SHAPE.vertices * 0.4 - 0.3) if concave_robot else RECT
    def h(y: FloatArray) -> FloatArray:
        return barriers.polygon_robot(y, footprint, others, BarrierKind.OBSTACLE, 0.05).h
    fd = smooth_fd(h, x, eps=1e-5)
    assume(fd is not None)
    assert fd is not None
    rows = barriers.polygon_robot(x, footprint, others, BarrierKind.OBSTACLE, 0.05)
    check_rows(rows, len(others), 3, BarrierKind.OBSTACLE)
    assert np.allclose(rows.grad_h, fd, atol=1e-4)
    assert np.allclose(np.linalg.norm(rows.grad_h[:, :2], axis=1), 1.0)
