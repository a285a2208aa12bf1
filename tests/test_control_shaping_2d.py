"""The scalar 2-D paths of the shaping module agree with its generic code (eqs. 33-43).

Each test runs the public function twice on the same inputs, once on the 2-D fast path
and once with ``shaping._FAST_2D = False`` (the generic numpy code), and wants the same
result to ~1e-12: the same candidates in the same order, the same fitted and chosen
shape, the same rates. Detections come from :func:`detect`, so the cones, boundary sets
and risk levels are the ones the controller sees.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control import shaping
from agent.control.detection import Detection, detect
from agent.control.shaping import (
    EscapeParams,
    canonical,
    escape,
    escape_candidates,
    fit_shape,
    grad_V_rates,
    max_shape_angle,
    rebound_rates,
    rotation_2d,
    so_basis,
    virtual_cbf_rates,
)
from agent.control.types import RiskLevel

FloatArray = np.ndarray
T = TypeVar("T")
S_MIN, S_MAX = 0.05, 20.0
BASIS = so_basis(2)
TOL = 1e-12


def _prm(zeta: float = 0.0) -> EscapeParams:
    return EscapeParams(D0=0.3, mu=1.1, zeta=zeta, overshoot=math.radians(20),
                        max_angle=max_shape_angle(S_MIN, S_MAX), s_min=S_MIN, s_max=S_MAX)


@contextmanager
def _generic() -> Iterator[None]:
    old = shaping._FAST_2D
    shaping._FAST_2D = False
    try:
        yield
    finally:
        shaping._FAST_2D = old


def _same(a: object, b: object, tol: float) -> None:
    """Equal results: ``None`` / flags alike, arrays of one shape and dtype within ``tol``."""
    if isinstance(a, (tuple, list)):
        assert isinstance(b, type(a)) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y, tol)
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray)
        assert a.shape == b.shape and a.dtype == b.dtype == np.float64
        assert np.all(np.isfinite(a))
        scale = max(1.0, float(np.abs(b).max())) if b.size else 1.0
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol * scale)
    else:
        assert a == b


def _agree(f: Callable[..., T], *args: object, tol: float = TOL, **kwargs: object) -> T:
    """``f`` gives the same result on the 2-D fast path and on the generic path."""
    fast = f(*args, **kwargs)
    with _generic():
        slow = f(*args, **kwargs)
    _same(fast, slow, tol)
    return fast


def _conditioning(det: Detection) -> float:
    """``||q2|| / (distance of q2 to the nearest boundary generator's line)``, at least 1.

    Eqs. (36), (40) normalise that offset (``n = delta / ||delta||``), so a rounding
    difference of one ulp (numpy's dot products use fused multiply-adds, plain floats do
    not) grows by this factor; both paths are then equally accurate, not equal to 1e-12.
    """
    q2 = det.q2
    nq = float(np.linalg.norm(q2))
    dists = [float(np.linalg.norm(q2 - (v @ q2) / (v @ v) * v)) for v in det.grad_H[det.boundary]]
    nearest = min(dists, default=nq)
    return max(1.0, nq / nearest) if nearest > 0.0 else 1.0


def _unit(a: float) -> FloatArray:
    return np.array([math.cos(a), math.sin(a)])


finite = st.floats(-5.0, 5.0, allow_nan=False)
vec = st.tuples(finite, finite).map(lambda t: np.array(t))
angle = st.floats(-math.pi, math.pi)
scale = st.floats(S_MIN, S_MAX)
scales = st.tuples(scale, scale).map(lambda t: np.array(t))


@st.composite
def detections(draw: st.DrawFn) -> tuple[Detection, FloatArray]:
    """A realistic ``(Detection, e)``: a handful of gradients in a sector (so weak
    deadlocks are common), ``q1`` small or zero, ``grad_V`` inside or near the cone."""
    centre = draw(angle)
    half = draw(st.floats(0.05, 1.6))
    K = draw(st.integers(1, 5))
    rows = [_unit(centre + draw(st.floats(-half, half))) * draw(st.floats(0.2, 3.0))
            for _ in range(K)]
    grad_H = np.array(rows)
    e = _unit(centre + draw(st.floats(-2.0, 2.0))) * draw(st.floats(0.05, 5.0))
    q1 = draw(st.one_of(st.just(np.zeros(2)), vec.map(lambda v: 0.2 * v)))
    grad_V = draw(st.one_of(st.just(e.copy()), vec))
    return detect(grad_V, q1, grad_H, e), e


@settings(max_examples=200)
@given(case=detections(), zeta=st.sampled_from([0.0, 1.0, -1.0]))
def test_escape_candidates_and_escape_agree(
    case: tuple[Detection, FloatArray], zeta: float
) -> None:
    det, e = case
    prm = _prm(zeta)
    tol = TOL * _conditioning(det)
    _agree(escape_candidates, det, e, prm, tol=tol)
    _agree(escape, det, e, prm, tol=tol)


@settings(max_examples=200)
@given(e=vec, w=vec, cap=st.floats(0.1, 1.5))
def test_fit_shape_agrees(e: FloatArray, w: FloatArray, cap: float) -> None:
    for s_min, s_max in ((S_MIN, S_MAX), (0.5, 2.0)):  # both branches of eq. (33)
        _agree(fit_shape, e, w, max_angle=cap, s_min=s_min, s_max=s_max)


@settings(max_examples=200)
@given(th=angle, th_r=angle, s=scales, s_r=scales, flip=st.booleans())
def test_canonical_agrees(
    th: float, th_r: float, s: FloatArray, s_r: FloatArray, flip: bool
) -> None:
    Q = rotation_2d(th)
    if flip:  # a reflection (det < 0), as eigh may return
        Q[:, 0] = -Q[:, 0]
    _agree(canonical, Q, s, rotation_2d(th_r), s_r)


@settings(max_examples=200)
@given(th=angle, th_r=angle, s=scales, s_r=scales, k=st.floats(0.0, 5.0))
def test_rebound_rates_agree(
    th: float, th_r: float, s: FloatArray, s_r: FloatArray, k: float
) -> None:
    _agree(rebound_rates, rotation_2d(th), s, rotation_2d(th_r), s_r, k, BASIS)


@settings(max_examples=200)
@given(case=detections(), th=angle, s=scales, om=finite, sd=vec,
       D0=st.floats(0.0, 1.0), beta=st.floats(0.1, 10.0))
def test_virtual_cbf_rates_and_grad_V_rates_agree(
    case: tuple[Detection, FloatArray], th: float, s: FloatArray, om: float, sd: FloatArray,
    D0: float, beta: float,
) -> None:
    det, e = case
    Q = rotation_2d(th)
    _agree(grad_V_rates, Q, s, e, BASIS)
    _agree(virtual_cbf_rates, det, Q, s, e, np.array([om]), sd, D0=D0, beta=beta,
           basis=BASIS, tol=TOL * _conditioning(det))


def test_some_generated_cases_are_weak_and_restricted() -> None:
    """The strategy reaches the weak and restricted cases the fast paths are for."""
    seen: set[RiskLevel] = set()

    @settings(max_examples=100)
    @given(case=detections())
    def collect(case: tuple[Detection, FloatArray]) -> None:
        seen.add(case[0].risk)

    collect()
    assert {RiskLevel.WEAK_DEADLOCK, RiskLevel.RESTRICTED_FREE} <= seen


def test_degenerate_inputs_agree_without_nans() -> None:
    """``q2`` on a generator line, ``e`` parallel or opposite to ``w``, zero vectors."""
    prm, prm_z = _prm(), _prm(1.0)
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    cases = [
        # q2 exactly on a boundary generator (the ``away`` branch), with and without q1
        (np.array([2.0, 0.0]), np.zeros(2), A, np.array([1.0, 0.5])),
        (np.array([2.0, 0.0]), np.array([0.1, 0.0]), A, np.array([1.0, 0.0])),
        # a single generator: ``centre`` is along it, the perpendicular is used
        (np.array([1.0, 0.0]), np.zeros(2), A[:1], np.array([1.0, 0.0])),
        # the degenerate case of Appendix A (half-plane cone, e along its normal)
        (np.array([1.0, 0.0]), np.zeros(2), np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]),
         np.array([1.0, 0.0])),
        # q2 = 0
        (np.zeros(2), np.zeros(2), A, np.array([1.0, 1.0])),
    ]
    for grad_V, q1, grad_H, e in cases:
        det = detect(grad_V, q1, grad_H, e)
        for p in (prm, prm_z):
            _agree(escape_candidates, det, e, p)
            _agree(escape, det, e, p)
        for Q in (np.eye(2), rotation_2d(0.3)):
            _agree(virtual_cbf_rates, det, Q, np.ones(2), e, np.array([0.2]),
                   np.array([0.1, -0.1]), D0=0.3, beta=1.0, basis=BASIS)
    e = np.array([1.0, 2.0])
    for w in (np.zeros(2), 3.0 * e, -e, np.array([1e-14, 0.0])):
        _agree(fit_shape, e, w, max_angle=prm.max_angle, s_min=S_MIN, s_max=S_MAX)
        _agree(fit_shape, w, e, max_angle=prm.max_angle, s_min=S_MIN, s_max=S_MAX)
    _agree(canonical, np.eye(2), np.ones(2), np.eye(2), np.ones(2))


def test_fast_path_is_taken_by_default() -> None:
    assert shaping._FAST_2D
