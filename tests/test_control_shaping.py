"""Lemma 1, the degenerate case of Appendix A and the invariants of the shaping module."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agent.control import cone
from agent.control.detection import detect
from agent.control.shaping import (
    EscapeParams,
    P_of,
    cayley_step,
    escape,
    fit_shape,
    hat,
    max_shape_angle,
    so_basis,
)
from agent.control.types import RiskLevel

PRM = EscapeParams(D0=0.3, mu=1.1, zeta=0.0, overshoot=math.radians(20),
                   max_angle=max_shape_angle(0.05, 20.0), s_min=0.05, s_max=20.0)


def _unit(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


@settings(max_examples=300, deadline=None)
@given(
    centre=st.floats(-math.pi, math.pi),
    half_width=st.floats(0.05, 1.45),
    n_extra=st.integers(0, 3),
    where=st.floats(0.0, 1.0),
    mag=st.floats(0.1, 10.0),
    data=st.data(),
)
def test_lemma_1_escape_from_any_weak_deadlock(
    centre: float, half_width: float, n_extra: int, where: float, mag: float,
    data: st.DataObject,
) -> None:
    """f = 0, u_bar = 0 (q1 = 0): for a weak deadlock with e not parallel to n_c, the
    module finds (Q, S) with grad_V' = Q S Q^T e outside the cone (Lemma 1)."""
    lo, hi = centre - half_width, centre + half_width
    angles = [lo, hi] + [data.draw(st.floats(lo, hi)) for _ in range(n_extra)]
    A = np.array([_unit(a) * data.draw(st.floats(0.2, 3.0)) for a in angles])
    # e inside the cone (so q2 = e is a weak deadlock with P = I), away from n_c
    e = _unit(lo + where * (hi - lo)) * mag
    # away from the degenerate case: the nearest cone edge is within the shape's reach
    gap = min(where, 1 - where) * (hi - lo)
    assume(gap < 0.95 * PRM.max_angle)
    det = detect(e.copy(), np.zeros(2), A, e)
    assert det.risk == RiskLevel.WEAK_DEADLOCK and det.D <= 0
    new = escape(det, e, PRM)
    assert new is not None
    Q, s = new
    assert np.all(s > 0) and np.isclose(np.linalg.det(Q), 1.0)
    assert not cone.in_cone(A, P_of(Q, s) @ e)


def _escape_prm(zeta: float) -> EscapeParams:
    return EscapeParams(D0=1.5, mu=1.1, zeta=zeta, overshoot=math.radians(20),
                        max_angle=max_shape_angle(0.05, 20.0), s_min=0.05, s_max=20.0)


def test_reference_direction_falls_back_when_its_turn_cannot_escape() -> None:
    """A weak deadlock with a nominal input (q1 != 0): the only candidate turning q2 the
    way zeta = +1 prefers (eq. 39) is pushed beyond the shape's reach by eq. 37, so the
    module turns the other way rather than staying in the deadlock."""
    A = np.array([[0.347, 0.227], [-0.74, 0.078], [-0.748, 1.231]])
    e, q1 = np.array([-0.106, 1.534]), np.array([0.262, 0.542])
    q2 = np.array([-0.335, 2.108])
    det = detect(q2 + q1, q1, A, e)
    assert det.risk == RiskLevel.WEAK_DEADLOCK
    for zeta in (1.0, 0.0, -1.0):
        new = escape(det, e, _escape_prm(zeta))
        assert new is not None, zeta
        assert not cone.in_cone(A, P_of(*new) @ e - q1)


@settings(max_examples=300, deadline=None)
@given(a0=st.floats(-math.pi, math.pi), width=st.floats(0.2, 2.8),
       inner=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=3),
       scales=st.lists(st.floats(0.3, 2.0), min_size=5, max_size=5),
       where=st.floats(0.05, 0.95), mag=st.floats(0.5, 4.0),
       q1=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)),
       theta=st.floats(-0.3, 0.3), log_s=st.tuples(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7)))
def test_reference_direction_only_orders_the_escapes(
    a0: float, width: float, inner: list[float], scales: list[float], where: float,
    mag: float, q1: tuple[float, float], theta: float, log_s: tuple[float, float],
) -> None:
    """With a shape near the user's and a nominal input, zeta = +-1 escapes whenever
    zeta = 0 does (eq. 39 says which way to prefer, not to give up), and every escape
    leaves the cone. (e inside the cone, so most draws are weak deadlocks.)"""
    angles = [a0, a0 + width] + [a0 + t * width for t in inner]
    A = np.array([_unit(a) * k for a, k in zip(angles, scales, strict=False)])
    e_, q1_ = _unit(a0 + where * width) * mag, np.array(q1)
    P = P_of(np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]]),
             np.exp(np.array(log_s)))
    det = detect(P @ e_, q1_, A, e_)
    assume(det.risk == RiskLevel.WEAK_DEADLOCK)
    found = {z: escape(det, e_, _escape_prm(z)) for z in (0.0, 1.0, -1.0)}
    for new in found.values():
        if new is not None:
            assert not cone.in_cone(A, P_of(*new) @ e_ - q1_)
    if found[0.0] is not None:
        assert found[1.0] is not None and found[-1.0] is not None


def test_degenerate_case_of_appendix_a_is_handled_without_nans() -> None:
    """Cone(grad_H) = the half-space whose normal is e: no escape exists (Fig. 22 a)."""
    e = np.array([1.0, 0.0])
    A = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    det = detect(e.copy(), np.zeros(2), A, e)
    assert det.risk == RiskLevel.WEAK_DEADLOCK
    assert np.isfinite(det.D)
    assert escape(det, e, PRM) is None


def test_near_degenerate_case_escapes_fig_22_b() -> None:
    e = np.array([1.0, 0.2])  # 11 degrees off n_c: within the reach of s in [0.05, 20]
    A = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    det = detect(e.copy(), np.zeros(2), A, e)
    new = escape(det, e, PRM)
    assert new is not None
    assert not cone.in_cone(A, P_of(*new) @ e)


@settings(max_examples=200, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi),
       st.floats(0.01, 10.0))
def test_fit_shape_is_positive_definite_and_points_along_w(
    ex: float, ey: float, ang: float, wn: float
) -> None:
    e = np.array([ex, ey])
    assume(np.linalg.norm(e) > 1e-3)
    w = wn * _unit(math.atan2(ey, ex) + ang * 0.265)  # within the 84.3 degree reach
    fit = fit_shape(e, w, max_angle=max_shape_angle(0.05, 20.0), s_min=0.05, s_max=20.0)
    assert fit is not None
    Q, s = fit
    P = P_of(Q, s)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    g = P @ e
    cos = float(g @ w) / (np.linalg.norm(g) * np.linalg.norm(w))
    assert cos > 1 - 1e-6
    if np.all((s > 0.05) & (s < 20.0)):
        assert np.isclose(e @ P @ e, e @ e)  # V is continuous across the jump
    assert np.all((s >= 0.05) & (s <= 20.0))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=3, max_size=3), st.floats(0.001, 1.0))
def test_shape_dynamics_keep_Q_a_rotation(omega: list[float], dt: float) -> None:
    """Eq. (31a) integrated by the Cayley map stays in SO(3)."""
    basis = so_basis(3)
    Q = np.eye(3)
    for _ in range(20):
        Q = cayley_step(Q, hat(np.array(omega), basis, 3), dt)
    assert np.allclose(Q.T @ Q, np.eye(3), atol=1e-9)
    assert np.isclose(np.linalg.det(Q), 1.0)


def test_detection_works_in_three_dimensions() -> None:
    e = np.array([1.0, 1.0, 1.0])
    A = np.eye(3)
    assert detect(e, np.zeros(3), A, e).risk == RiskLevel.WEAK_DEADLOCK
    assert detect(-e, np.zeros(3), A, e).risk == RiskLevel.RESTRICTED_FREE
    A6 = np.vstack([np.eye(3), -np.eye(3)])
    assert detect(e, np.zeros(3), A6, e).risk == RiskLevel.STRONG_DEADLOCK
    assert detect(e, np.zeros(3), np.zeros((0, 3)), e).risk == RiskLevel.COMPLETELY_FREE


@settings(max_examples=200, deadline=None)
@given(st.floats(0.05, 20), st.floats(0.05, 20), st.floats(-math.pi, math.pi))
def test_closed_form_2d_eigen_decomposition(s1: float, s2: float, theta: float) -> None:
    from agent.control.shaping import _eig_sym_2d, rotation_2d

    R = rotation_2d(theta)
    P = R @ np.diag([s1, s2]) @ R.T
    Q, s = _eig_sym_2d(P, 0.01, 100.0)
    assert np.allclose(P_of(Q, s), P, atol=1e-9 * max(s1, s2))
    assert np.isclose(np.linalg.det(Q), 1.0)
    assert s[0] >= s[1]
