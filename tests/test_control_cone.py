"""Known answers for the conical-hull primitives (Notation, eq. 34, Sec. IV-B)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control import cone
from agent.control.detection import detect
from agent.control.types import RiskLevel


def test_nnls_projects_onto_a_2d_sector() -> None:
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    lam, r = cone.nnls(A, np.array([2.0, 3.0]))
    assert np.allclose(lam, [2.0, 3.0]) and r < 1e-12
    lam, r = cone.nnls(A, np.array([-1.0, 2.0]))
    assert np.allclose(lam, [0.0, 2.0]) and np.isclose(r, 1.0)


def test_membership_and_distance() -> None:
    A = np.array([[1.0, 1.0], [1.0, -1.0]])
    assert cone.in_cone(A, np.array([1.0, 0.0]))
    assert not cone.in_cone(A, np.array([0.0, 1.0]))
    assert np.isclose(cone.distance_to_cone(A, np.array([-1.0, 0.0])), 1.0)


def test_boundary_set_of_three_vectors_in_a_sector() -> None:
    A = np.array([[1.0, 0.2], [1.0, 0.0], [1.0, -0.3]])
    assert list(cone.boundary_set(A)) == [0, 2]


def test_covers_space() -> None:
    tri = np.array([[np.cos(a), np.sin(a)] for a in (0.0, 2.1, 4.2)])
    assert cone.covers_space(tri)
    assert not cone.covers_space(tri[:2])
    half = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    assert not cone.covers_space(half)  # a half-plane: weak, the degenerate case's cone
    cube = np.vstack([np.eye(3), -np.eye(3)])
    assert cone.covers_space(cube)
    assert not cone.covers_space(cube[:5])


def test_unique_directions_drops_parallel_duplicates() -> None:
    A = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    assert list(cone.unique_directions(A)) == [1, 2]


vec = st.lists(st.floats(-5, 5, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(st.lists(vec, min_size=1, max_size=6), vec)
def test_nnls_is_optimal(gens: list[list[float]], target: list[float]) -> None:
    """KKT of NNLS: lambda >= 0, gradient >= 0 on zeros, = 0 on the support."""
    A = np.array(gens)
    b = np.array(target)
    lam, r = cone.nnls(A, b)
    assert np.all(lam >= 0)
    grad = A @ (A.T @ lam - b)
    scale = 1e-6 * (1 + np.abs(A).max() ** 2) * (1 + np.linalg.norm(b) + lam.sum())
    assert np.all(grad >= -scale)
    assert np.all(np.abs(grad[lam > 1e-9]) <= scale)
    assert np.isclose(r, np.linalg.norm(A.T @ lam - b))


def _ill_conditioned(A: np.ndarray) -> bool:
    """Nearly parallel generators, or a gap between neighbours of nearly pi."""
    ang = np.sort(np.arctan2(A[:, 1], A[:, 0]))
    gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi])
    return A.shape[0] > 1 and bool(gaps.min() < 1e-3 or np.abs(gaps - np.pi).min() < 1e-3)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=7),
       st.tuples(st.floats(-5, 5), st.floats(-5, 5)))
def test_closed_form_2d_cone_agrees_with_nnls(
    gens: list[tuple[float, float]], target: tuple[float, float]
) -> None:
    A = np.array(gens)
    A = A[np.linalg.norm(A, axis=1) > 1e-3]
    b = np.array(target)
    if A.shape[0] == 0 or np.linalg.norm(b) < 1e-3:
        return
    if _ill_conditioned(A):
        return
    hull = cone.Cone(A)
    _, r = cone.nnls(A, b)
    nb = np.linalg.norm(b)
    # near-parallel generators (within ~4.5e-5 rad) are merged: compare outside that band
    if r > 1e-3 * nb:
        assert not hull.contains(b)
        assert np.isclose(hull.distance(b), r, rtol=1e-3, atol=1e-9)
    elif r < 1e-9 * nb:
        assert hull.contains(b)
    uniq = A[cone.unique_directions(A)]
    ang = np.sort(np.arctan2(uniq[:, 1], uniq[:, 0]))
    gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi])
    knife_edge = np.isclose(gaps, np.pi, atol=1e-6).any() or np.isclose(
        gaps + np.roll(gaps, 1), np.pi, atol=1e-6).any()
    if not knife_edge:  # gaps of exactly pi are decided by tolerances, not geometry
        assert hull.covers_space == cone.covers_space(uniq)
        want = {tuple(np.round(uniq[i] / np.linalg.norm(uniq[i]), 3))
                for i in cone.boundary_set(uniq)}
        got = {tuple(np.round(hull.A[i] / np.linalg.norm(hull.A[i]), 3)) for i in hull.boundary}
        assert got == want


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=6),
       st.tuples(st.floats(-5, 5), st.floats(-5, 5)), st.tuples(st.floats(-5, 5), st.floats(-5, 5)))
def test_planar_detection_matches_the_general_one(
    gens: list[tuple[float, float]], grad_V: tuple[float, float], e: tuple[float, float]
) -> None:
    """The plane's scalar ``D`` (eqs. 35, 40) equals the any-dimension code's, run on the
    same vectors embedded in 3-D (where cone membership is decided by NNLS)."""
    A = np.array(gens)
    A = A[np.linalg.norm(A, axis=1) > 1e-3]
    g, ev = np.array(grad_V), np.array(e)
    if A.shape[0] == 0 or np.linalg.norm(g) < 1e-3:
        return
    if _ill_conditioned(A):
        return
    _, r = cone.nnls(A, g)
    if 1e-9 * np.linalg.norm(g) < r < 1e-3 * np.linalg.norm(g):
        return  # on the cone's edge: membership is a matter of tolerance
    plane = detect(g, np.zeros(2), A, ev)
    embed = lambda v: np.column_stack([v, np.zeros(len(v))]) if v.ndim == 2 else np.r_[v, 0.0]  # noqa: E731
    space = detect(embed(g), np.zeros(3), embed(A), embed(ev))
    assert (plane.risk == RiskLevel.RESTRICTED_FREE) == (space.risk == RiskLevel.RESTRICTED_FREE)
    assert np.isclose(plane.D, space.D, rtol=1e-9, atol=1e-12)
