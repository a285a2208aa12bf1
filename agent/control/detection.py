"""Deadlock detection (Sec. IV-B): risk levels and the signed distance ``D``.

Inputs are the quantities of eq. (32) in the coordinates the CLF shape acts on:
``grad_V`` the CLF gradient, ``q1 = p^-1 gamma(V)^-1 G^-1 (f + g u_bar)`` and the
gradients ``grad_H`` of the CBFs in the lookahead set ``H_rho`` (eq. 24). Then
``q2 = -q1 + grad_V`` and a deadlock needs ``q2`` in ``Cone(grad_H)`` (Theorem 1, i).
Everything works in any dimension.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import cone
from .types import RiskLevel

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Detection:
    """Result of one detection: ``risk`` level, signed distance ``D`` (negative inside
    the potential deadlock region, ``inf`` with no safety force near), ``q1``, ``q2``,
    the distinct-direction lookahead gradients ``grad_H`` [K, k] and the indices into it
    of the boundary set ``grad_H_d`` (eq. 34)."""

    risk: RiskLevel
    D: float
    q1: FloatArray
    q2: FloatArray
    grad_H: FloatArray
    boundary: NDArray[np.int64]
    hull: cone.Cone


def lookahead_set(
    h: FloatArray, rho: FloatArray, active: NDArray[np.bool_]
) -> NDArray[np.int64]:
    """Indices of ``H_rho = {h_i | h_i <= rho_i, constraint i active}`` (eq. 24)."""
    return (active & (h <= rho)).nonzero()[0]


def stabilizing_terms(
    grad_V: FloatArray, f_gubar: FloatArray, G: FloatArray | None, p: float, gamma_V: float
) -> tuple[FloatArray, FloatArray]:
    """``(q1, q2)`` of eq. (32) from ``f + g u_bar`` and ``G = g g^T`` (``None``: identity)."""
    if gamma_V <= 0.0 or not np.any(f_gubar):
        q1 = np.zeros_like(grad_V)
    else:
        base = f_gubar if G is None else np.asarray(np.linalg.solve(G, f_gubar), dtype=float)
        q1 = base / (p * gamma_V)
    return q1, grad_V - q1


def _ray_distance(v: FloatArray, q: FloatArray) -> float:
    """Distance from ``q`` to the ray ``{t v, t >= 0}``."""
    t = float(v @ q)
    if t <= 0.0:
        return float(np.linalg.norm(q))
    return float(np.linalg.norm(cone.ray_offset(v, q)))


def detect(
    grad_V: FloatArray,
    q1: FloatArray,
    grad_H: FloatArray,
    e: FloatArray,
) -> Detection:
    """Classify the deadlock risk (Sec. IV-B, items 1-4) and compute ``D``.

    ``D`` follows Sec. V-E: in weak (and strong) deadlock ``D = -||delta_d||`` with
    ``delta_d`` of eq. (35) for the nearest valid boundary (``grad_h_c^T e >= 0``);
    when restricted deadlock-free ``D = ||delta_d||`` of eq. (40) (boundaries with
    ``grad_h_d^T q2 >= 0``; if none qualifies, the distance to the cone).
    """
    return classify(cone.Cone(grad_H), q1, grad_V - q1, e)


def classify(hull: cone.Cone, q1: FloatArray, q2: FloatArray, e: FloatArray) -> Detection:
    """:func:`detect` for the lookahead cone ``hull`` already built and ``q2 = grad_V -
    q1``."""
    A, boundary = hull.A, hull.boundary
    if A.shape[0] == 0:
        return Detection(RiskLevel.COMPLETELY_FREE, math.inf, q1, q2, A, boundary, hull)
    if hull.rows:  # a cone in the plane, in closed form
        qx, qy = q2.tolist()
        inside = hull.contains_xy(qx, qy)
        D = _signed_distance_xy(hull, qx, qy, e, inside)
        if not inside:
            D_out = hull.distance_xy(qx, qy) if D is None else D
            return Detection(RiskLevel.RESTRICTED_FREE, D_out, q1, q2, A, boundary, hull)
    else:
        inside = hull.contains(q2)
        signed = _signed_distance_2d if A.shape[1] == 2 else _signed_distance
        D = signed(A, boundary, q2, e, inside)
        if not inside:
            D_out = hull.distance(q2) if D is None else D
            return Detection(RiskLevel.RESTRICTED_FREE, D_out, q1, q2, A, boundary, hull)
    risk = RiskLevel.STRONG_DEADLOCK if hull.covers_space else RiskLevel.WEAK_DEADLOCK
    return Detection(risk, 0.0 if D is None else D, q1, q2, A, boundary, hull)


def _signed_distance(A: FloatArray, boundary: NDArray[np.int64], q2: FloatArray,
                     e: FloatArray, inside: bool) -> float | None:  # fmt: skip
    """``D`` of :func:`detect` in any dimension: outside the cone the distance to the
    nearest boundary ray with ``v^T q2 >= 0`` (``None`` if there is none), inside minus
    the distance to the nearest boundary line with ``v^T e >= 0`` (all if none
    qualifies)."""
    if not inside:
        masked = [i for i in boundary if float(A[i] @ q2) >= 0.0]
        return min(_ray_distance(A[i], q2) for i in masked) if masked else None
    valid = [i for i in boundary if float(A[i] @ e) >= 0.0] or list(boundary)
    return -min((float(np.linalg.norm(cone.ray_offset(A[i], q2))) for i in valid),
                default=0.0)  # fmt: skip


def _signed_distance_2d(A: FloatArray, boundary: NDArray[np.int64], q2: FloatArray,
                        e: FloatArray, inside: bool) -> float | None:  # fmt: skip
    """:func:`_signed_distance` for ``k = 2``, in scalar arithmetic (a handful of rows)."""
    return _signed_distance_rows([A[i].tolist() for i in boundary], float(q2[0]),
                                 float(q2[1]), e, inside)


def _signed_distance_xy(hull: cone.Cone, qx: float, qy: float, e: FloatArray,
                        inside: bool) -> float | None:  # fmt: skip
    """:func:`_signed_distance_2d` for a cone in the plane with ``q2 = (qx, qy)``."""
    rows = hull.rows
    return _signed_distance_rows([rows[i] for i in hull.boundary.tolist()], qx, qy, e, inside)


def _signed_distance_rows(rows: list[list[float]], qx: float, qy: float, e: FloatArray,
                          inside: bool) -> float | None:  # fmt: skip
    """:func:`_signed_distance_2d` over the boundary generators ``rows``."""
    if not inside:
        out = [_ray_distance_2d(vx, vy, qx, qy) for vx, vy in rows if vx * qx + vy * qy >= 0.0]
        return min(out) if out else None
    ex, ey = float(e[0]), float(e[1])
    valid = [(vx, vy) for vx, vy in rows if vx * ex + vy * ey >= 0.0] or rows
    return -min((_line_distance_2d(vx, vy, qx, qy) for vx, vy in valid), default=0.0)


def _line_distance_2d(vx: float, vy: float, qx: float, qy: float) -> float:
    """``||P_v q - q||`` (:func:`cone.ray_offset`) in the plane: ``|v x q| / ||v||``."""
    vv = vx * vx + vy * vy
    if vv <= 1e-12:  # as cone.ray_offset
        return math.hypot(qx, qy)
    t = (vx * qx + vy * qy) / vv
    return math.hypot(t * vx - qx, t * vy - qy)


def _ray_distance_2d(vx: float, vy: float, qx: float, qy: float) -> float:
    """:func:`_ray_distance` in the plane."""
    if vx * qx + vy * qy <= 0.0:
        return math.hypot(qx, qy)
    return _line_distance_2d(vx, vy, qx, qy)
