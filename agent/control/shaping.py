"""The CLF shaping module (Algorithm 1, eqs. 29-43).

The CLF is ``V = 1/2 e^T P e`` with ``P = Q S Q^T`` (eq. 29), ``Q`` in ``SO(k)`` and
``S = diag(s)``; its gradient is ``grad_V = Q S Q^T e`` (eq. 30). The shape evolves by
``Q_dot = Q hat(omega)``, ``S_dot = diag(s_dot)`` (eq. 31). In weak deadlock the shape
jumps (eqs. 35-38, 33); otherwise a virtual controller (eqs. 40-43) rebounds it to the
user's shape ``(Q_r, S_r)`` while keeping ``q2`` at least ``D0`` away from the
potential deadlock region. ``s`` stays in ``[s_min, s_max]`` so ``P`` is always
positive definite.

In 2-D (``k = 2``, the common case) every function here runs on plain floats: the
vectors hold two entries, where numpy's per-call overhead (~1 us) would dominate. The
scalar paths compute the same expressions in the same order as the generic ones, so
results agree up to rounding (numpy's dot products fuse multiply-adds): ~1e-15
relative, more only where the generic code is itself ill-conditioned (``q2`` within
~1e-7 of a generator's line). ``_FAST_2D = False`` routes 2-D inputs through the
generic code (the tests compare the two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import cone
from .detection import Detection

FloatArray = NDArray[np.float64]
_EPS = 1e-12
_FAST_2D = True
"""Take the scalar 2-D paths (``False``: the generic code, for testing)."""

_Vec2 = tuple[float, float]
_Shape2 = tuple[float, float, float, float, float, float]
"""A 2-D shape ``(Q00, Q01, Q10, Q11, s1, s2)``."""
_SO2_BASIS = [[0.0, -1.0], [1.0, 0.0]]


def rotation_2d(theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def user_rotation(k: int, theta: float) -> FloatArray:
    """``Q_r``: a rotation by ``theta`` in the first two coordinates (identity if k < 2)."""
    Q = np.eye(k)
    if k >= 2:
        Q[:2, :2] = rotation_2d(theta)
    return Q


def P_of(Q: FloatArray, s: FloatArray) -> FloatArray:
    """``P = Q diag(s) Q^T`` (eq. 29)."""
    return (Q * s) @ Q.T


def so_basis(k: int) -> list[FloatArray]:
    """A basis of ``so(k)``: ``E_ab = e_b e_a^T - e_a e_b^T`` for ``a < b`` (``k(k-1)/2``)."""
    out = []
    for a in range(k):
        for b in range(a + 1, k):
            E = np.zeros((k, k))
            E[b, a] = 1.0
            E[a, b] = -1.0
            out.append(E)
    return out


def hat(omega: FloatArray, basis: list[FloatArray], k: int) -> FloatArray:
    W = np.zeros((k, k))
    for w, E in zip(omega, basis, strict=True):
        W += w * E
    return W


def grad_V_rates(
    Q: FloatArray, s: FloatArray, e: FloatArray, basis: list[FloatArray]
) -> tuple[FloatArray, FloatArray]:
    """Jacobians of ``grad_V`` w.r.t. the virtual inputs (eq. 42).

    ``d/dt (Q S Q^T e) = Q (hat(omega) S - S hat(omega) + diag(s_dot)) Q^T e``, so it is
    ``J_omega @ omega + J_s @ s_dot`` with ``J_omega`` [k, k(k-1)/2], ``J_s`` [k, k].
    """
    if _FAST_2D and Q.shape[0] == 2 and _is_so2_basis(basis):
        Jw0, Jw1, Js00, Js01, Js10, Js11 = _grad_V_rates_2d(Q, s, e)
        return np.array([[Jw0], [Jw1]]), np.array([[Js00, Js01], [Js10, Js11]])
    y = Q.T @ e
    J_s = Q * y
    cols = [Q @ (E @ (s * y) - s * (E @ y)) for E in basis]
    J_omega = np.stack(cols, axis=1) if cols else np.zeros((Q.shape[0], 0))
    return J_omega, J_s


def _is_so2_basis(basis: list[FloatArray]) -> bool:
    """Whether ``basis`` is :func:`so_basis` ``(2)``, the one the 2-D scalar paths assume."""
    return len(basis) == 1 and basis[0].tolist() == _SO2_BASIS


def _grad_V_rates_2d(
    Q: FloatArray, s: FloatArray, e: FloatArray
) -> tuple[float, float, float, float, float, float]:
    """:func:`grad_V_rates` for ``k = 2`` and ``E = [[0, -1], [1, 0]]`` in scalars:
    ``(J_omega[0], J_omega[1], J_s[0, 0], J_s[0, 1], J_s[1, 0], J_s[1, 1])``."""
    (q00, q01), (q10, q11) = Q.tolist()
    s0, s1 = s.tolist()
    e0, e1 = e.tolist()
    y0, y1 = q00 * e0 + q10 * e1, q01 * e0 + q11 * e1  # Q^T e
    # E (s y) - s (E y) with E y = (-y1, y0)
    c0, c1 = -(s1 * y1) - s0 * -y1, s0 * y0 - s1 * y0
    return (q00 * c0 + q01 * c1, q10 * c0 + q11 * c1,
            q00 * y0, q01 * y1, q10 * y0, q11 * y1)


def cayley_step(Q: FloatArray, W: FloatArray, dt: float) -> FloatArray:
    """``Q exp(W dt)``: exact in 2-D, the Cayley transform (exactly orthogonal) above."""
    k = Q.shape[0]
    if k == 2:
        return Q @ rotation_2d(float(W[1, 0]) * dt)
    A = 0.5 * dt * W
    return Q @ np.linalg.solve(np.eye(k) - A, np.eye(k) + A)


def _rotation_log_vec(R: FloatArray, basis: list[FloatArray]) -> FloatArray:
    """Coordinates of a skew matrix pointing from ``I`` towards rotation ``R``.

    Exact (the angle) for k = 2; for k >= 3 the skew part of ``R``, a descent direction
    of ``||Q - Q_r||_F^2`` that vanishes only at ``R = I``.
    """
    k = R.shape[0]
    if k == 2:
        return np.array([math.atan2(R[1, 0], R[0, 0])])
    S = 0.5 * (R - R.T)
    return np.array([float(np.sum(S * E)) / 2.0 for E in basis])


def canonical(Q: FloatArray, s: FloatArray, Q_r: FloatArray, s_r: FloatArray) -> tuple[
    FloatArray, FloatArray
]:
    """Among the representations ``(Q, s)`` of the same ``P``, the one nearest ``(Q_r, s_r)``.

    Column order and signs of ``Q`` are free (``P`` is unchanged when ``Q``'s columns and
    ``s`` are permuted together, or a column flips sign); picking the nearest keeps the
    rebound (Algorithm 1, line 20) short instead of spinning through an equivalent shape.
    """
    k = Q.shape[0]
    if k == 2 and _FAST_2D:
        return _canonical_2d(Q, s, Q_r, s_r)
    if k == 2:
        best: tuple[float, FloatArray, FloatArray] | None = None
        th_r = math.atan2(Q_r[1, 0], Q_r[0, 0])
        th = math.atan2(Q[1, 0], Q[0, 0]) if np.linalg.det(Q) > 0 else math.atan2(
            -Q[1, 0], -Q[0, 0])
        for m in range(4):
            cand_th = th + m * math.pi / 2
            cand_s = s if m % 2 == 0 else s[::-1]
            d = abs(math.remainder(cand_th - th_r, 2 * math.pi))
            cost = d + float(np.sum(np.abs(np.log(cand_s / s_r))))
            if best is None or cost < best[0]:
                best = (cost, rotation_2d(th_r + math.remainder(cand_th - th_r, 2 * math.pi)),
                        np.array(cand_s, dtype=float))
        assert best is not None
        return best[1], best[2]
    order = np.argsort(s)[np.argsort(np.argsort(s_r))]
    Qn, sn = Q[:, order].copy(), s[order].copy()
    for j in range(k):
        if float(Qn[:, j] @ Q_r[:, j]) < 0:
            Qn[:, j] = -Qn[:, j]
    if np.linalg.det(Qn) < 0:
        Qn[:, 0] = -Qn[:, 0]
    return Qn, sn


def _canonical_2d(Q: FloatArray, s: FloatArray, Q_r: FloatArray, s_r: FloatArray) -> tuple[
    FloatArray, FloatArray
]:
    """:func:`canonical` for ``k = 2`` in scalars: the four candidates are ``Q``'s angle
    plus quarter turns, with ``s`` swapped on odd ones; only the winner is built."""
    (q00, q01), (q10, q11) = Q.tolist()
    s0, s1 = s.tolist()
    r0, r1 = s_r.tolist()
    th_r = math.atan2(float(Q_r[1, 0]), float(Q_r[0, 0]))
    th = math.atan2(q10, q00) if q00 * q11 - q01 * q10 > 0 else math.atan2(-q10, -q00)
    log_cost = (abs(math.log(s0 / r0)) + abs(math.log(s1 / r1)),   # s as it is
                abs(math.log(s1 / r0)) + abs(math.log(s0 / r1)))   # s swapped
    best_cost, best_rem, best_m = math.inf, 0.0, -1
    for m in range(4):
        rem = math.remainder(th + m * math.pi / 2 - th_r, 2 * math.pi)
        cost = abs(rem) + log_cost[m % 2]
        if best_m < 0 or cost < best_cost:
            best_cost, best_rem, best_m = cost, rem, m
    s_new = [s0, s1] if best_m % 2 == 0 else [s1, s0]
    return rotation_2d(th_r + best_rem), np.array(s_new)


def _eig_sym_2d(P: FloatArray, s_min: float, s_max: float) -> tuple[FloatArray, FloatArray]:
    """``(Q, s)`` with ``P = Q diag(s) Q^T`` for a symmetric 2x2 ``P``, in closed form.

    ``Q = R(theta)`` with ``theta = atan2(2 b, a - c) / 2`` for ``P = [[a, b], [b, c]]``;
    ``s`` clipped to ``[s_min, s_max]``.
    """
    a, b, c = float(P[0, 0]), 0.5 * float(P[0, 1] + P[1, 0]), float(P[1, 1])
    mean, rad = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    theta = 0.5 * math.atan2(2.0 * b, a - c)
    s_vals = np.array([min(max(mean + rad, s_min), s_max), min(max(mean - rad, s_min), s_max)])
    return rotation_2d(theta), s_vals


def fit_shape(
    e: FloatArray, w: FloatArray, *, max_angle: float, s_min: float, s_max: float
) -> tuple[FloatArray, FloatArray] | None:
    """Shape ``(Q, s)`` whose gradient ``Q S Q^T e`` points along ``w`` (eq. 33).

    Closed form. Preferably the smallest change of ``P`` (see below); when that needs
    eigenvalues outside the bounds, the smallest condition number: if ``w`` is at angle
    ``phi`` from ``e`` (in the plane they span), the eigenvalue ratio ``r = (sec phi - tan phi)^2``
    and an eigenvector at ``psi = atan(1 / sqrt(r))`` from ``e`` towards ``w`` give
    ``P e`` exactly along ``w``; the scale makes ``e^T P e = ||e||^2`` (``V`` is
    continuous across the jump) unless that would leave ``[s_min, s_max]``, in which
    case ``P`` is scaled into the bounds (the direction, which is what eq. 33 is about,
    is kept). ``phi`` is capped at ``max_angle`` (:func:`max_shape_angle`). Directions
    outside the plane keep eigenvalue 1. ``None`` when ``e`` or ``w`` vanishes or
    ``w = -e``.
    """
    k = e.shape[0]
    if k == 2 and _FAST_2D:
        e0, e1 = e.tolist()
        w0, w1 = w.tolist()
        fit = _fit_shape_2d(e0, e1, w0, w1, max_angle, s_min, s_max)
        if fit is None:
            return None
        q00, q01, q10, q11, s0, s1 = fit
        return np.array([[q00, q01], [q10, q11]]), np.array([s0, s1])
    ne, nw = float(np.linalg.norm(e)), float(np.linalg.norm(w))
    if k < 2 or ne <= _EPS or nw <= _EPS:
        return None
    eh = e / ne
    c = float(eh @ w) / nw
    t_vec = w / nw - c * eh
    nt = float(np.linalg.norm(t_vec))
    if nt <= 1e-12:
        if c <= 0:
            return None
        return np.eye(k), np.ones(k)
    th = t_vec / nt
    phi = min(math.atan2(nt, c), max_angle)
    # First choice, the smallest change of P: ``P = w w^T / (w^T e) + I - e e^T/|e|^2``
    # (identity off the plane, ``P e = w``, ``e^T P e = |e|^2``), if its eigenvalues
    # (``L`` and ``1/L`` with ``L + 1/L = 2 + tan^2 phi``) fit the bounds.
    tau2 = math.tan(phi) ** 2
    L = 0.5 * (2.0 + tau2 + math.sqrt((2.0 + tau2) ** 2 - 4.0))
    if L <= s_max and 1.0 / L >= s_min:
        w_fit = (eh + math.tan(phi) * th) * ne
        P = np.outer(w_fit, w_fit) / float(w_fit @ e) + np.eye(k) - np.outer(eh, eh)
        if k == 2:
            return _eig_sym_2d(P, s_min, s_max)
        vals, vecs = np.linalg.eigh(0.5 * (P + P.T))
        if np.linalg.det(vecs) < 0:
            vecs[:, 0] = -vecs[:, 0]
        return vecs, np.clip(vals, s_min, s_max)
    # Otherwise the best-conditioned P that turns e by phi.
    t = 1.0 / math.cos(phi) - math.tan(phi)
    r = t * t
    psi = math.atan2(1.0, t)
    u1 = math.cos(psi) * eh + math.sin(psi) * th
    u2 = math.sin(psi) * eh - math.cos(psi) * th
    lam1 = 1.0 / (math.cos(psi) ** 2 + r * math.sin(psi) ** 2)
    lam2 = r * lam1
    if lam1 > s_max:
        lam1, lam2 = s_max, r * s_max
    if lam2 < s_min:
        lam1, lam2 = s_min / r, s_min
    cols = [u1, u2]
    if k > 2:  # complete an orthonormal basis of the remaining directions
        B = np.linalg.qr(np.column_stack([u1, u2, np.eye(k)]))[0]
        cols += [B[:, i] for i in range(2, k)]
    Q = np.column_stack(cols)
    s_vals = np.ones(k)
    s_vals[0], s_vals[1] = lam1, lam2
    s_vals = np.clip(s_vals, s_min, s_max)
    if np.linalg.det(Q) < 0:
        Q[:, 1] = -Q[:, 1]
    return Q, s_vals


def _fit_shape_2d(
    e0: float, e1: float, w0: float, w1: float, max_angle: float, s_min: float, s_max: float
) -> _Shape2 | None:
    """:func:`fit_shape` for ``k = 2`` in scalars, the same steps in the same order."""
    ne, nw = math.sqrt(e0 * e0 + e1 * e1), math.sqrt(w0 * w0 + w1 * w1)
    if ne <= _EPS or nw <= _EPS:
        return None
    eh0, eh1 = e0 / ne, e1 / ne
    c = (eh0 * w0 + eh1 * w1) / nw
    t0, t1 = w0 / nw - c * eh0, w1 / nw - c * eh1
    nt = math.sqrt(t0 * t0 + t1 * t1)
    if nt <= 1e-12:
        if c <= 0:
            return None
        return 1.0, 0.0, 0.0, 1.0, 1.0, 1.0
    th0, th1 = t0 / nt, t1 / nt
    phi = min(math.atan2(nt, c), max_angle)
    tau2 = math.tan(phi) ** 2
    L = 0.5 * (2.0 + tau2 + math.sqrt((2.0 + tau2) ** 2 - 4.0))
    if L <= s_max and 1.0 / L >= s_min:
        tp = math.tan(phi)
        f0, f1 = (eh0 + tp * th0) * ne, (eh1 + tp * th1) * ne
        den = f0 * e0 + f1 * e1
        # P = f f^T / (f^T e) + I - eh eh^T, then _eig_sym_2d
        a = f0 * f0 / den + 1.0 - eh0 * eh0
        b = f0 * f1 / den - eh0 * eh1
        cc = f1 * f1 / den + 1.0 - eh1 * eh1
        mean, rad = 0.5 * (a + cc), math.hypot(0.5 * (a - cc), b)
        theta = 0.5 * math.atan2(2.0 * b, a - cc)
        cs, sn = math.cos(theta), math.sin(theta)
        return (cs, -sn, sn, cs, min(max(mean + rad, s_min), s_max),
                min(max(mean - rad, s_min), s_max))
    t = 1.0 / math.cos(phi) - math.tan(phi)
    r = t * t
    psi = math.atan2(1.0, t)
    cp, sp = math.cos(psi), math.sin(psi)
    u10, u11 = cp * eh0 + sp * th0, cp * eh1 + sp * th1
    u20, u21 = sp * eh0 - cp * th0, sp * eh1 - cp * th1
    lam1 = 1.0 / (cp ** 2 + r * sp ** 2)
    lam2 = r * lam1
    if lam1 > s_max:
        lam1, lam2 = s_max, r * s_max
    if lam2 < s_min:
        lam1, lam2 = s_min / r, s_min
    if u10 * u21 - u20 * u11 < 0:
        u20, u21 = -u20, -u21
    return (u10, u20, u11, u21, min(max(lam1, s_min), s_max),
            min(max(lam2, s_min), s_max))


@dataclass(frozen=True, slots=True)
class EscapeParams:
    D0: float
    mu: float
    zeta: float
    overshoot: float
    max_angle: float
    s_min: float
    s_max: float


def max_shape_angle(s_min: float, s_max: float) -> float:
    """Largest angle between ``grad_V = P e`` and ``e`` for ``s`` in ``[s_min, s_max]``.

    With condition number ``kappa = s_max / s_min`` the angle between ``x`` and ``P x``
    is at most ``arccos(2 sqrt(kappa) / (1 + kappa)) = atan((sqrt(kappa) -
    1/sqrt(kappa)) / 2)``, reached by :func:`fit_shape`. This is the modulation limit of
    the shaping module (Appendix A): a weak deadlock whose cone edge is farther from
    ``e`` than this cannot be escaped.
    """
    rk = math.sqrt(s_max / s_min)
    return math.atan((rk - 1.0 / rk) / 2.0)


def _within_reach(
    proj: FloatArray, n: FloatArray, D0: float, e: FloatArray, max_angle: float
) -> FloatArray | None:
    """``q2_c = proj + D0 n`` (eq. 36) with ``D0`` halved until ``q2_c`` is within
    ``max_angle`` of ``e`` (so eq. 33 can fit it and ``x^T q2_c > 0``, Lemma 1)."""
    ne = float(np.linalg.norm(e))
    cos_min = math.cos(0.98 * max_angle)
    for _ in range(12):
        q2c = proj + D0 * n
        nq = float(np.linalg.norm(q2c))
        if nq > _EPS and float(q2c @ e) >= cos_min * nq * ne:
            return q2c
        D0 *= 0.5
    return None


def escape_candidates(det: Detection, e: FloatArray, prm: EscapeParams) -> list[FloatArray]:
    """Candidate ``q2`` vectors outside the cone, nearest first (eqs. 35-39).

    For every boundary generator with ``grad_h_c^T e >= 0`` (Algorithm 1, line 5):
    ``delta_d = P q2 - q2`` (35), ``q2_c = P q2 + D0 n(delta_d)`` (36), amplified by
    ``max(-mu q1^T e / q2_c^T e, 1)`` into the feasible half-space (37); with a reference
    direction ``zeta`` (2-D) the candidates turning ``q2`` that way come first (39) and
    the others after them, so that :func:`escape` turns the other way only when no shape
    turning the preferred way leaves the cone (with a nominal input, eq. 37 can push a
    candidate beyond the shape's reach); each group ordered by ``||q2 - q2_c||`` (38).
    ``D0`` is capped at ``tan(overshoot) ||P q2||`` so a short ``q2`` is not turned
    through a half-turn, and halved while the candidate lies beyond the shape's reach
    (:func:`max_shape_angle`).
    """
    A, q1, q2 = det.grad_H, det.q1, det.q2
    k = q2.shape[0]
    if k == 2 and _FAST_2D:
        return [np.array(c) for c in _escape_candidates_2d(det, e, prm)]
    cands: list[FloatArray] = []
    centre = np.sum(A / np.linalg.norm(A, axis=1, keepdims=True), axis=0)
    for i in det.boundary:
        v = A[i]
        if float(v @ e) < 0.0:
            continue
        vh = v / float(np.linalg.norm(v))
        proj = abs(float(vh @ q2)) * vh
        delta = proj - q2
        nd = float(np.linalg.norm(delta))
        if nd <= 1e-9 * max(1.0, float(np.linalg.norm(q2))):
            away = -(centre - float(centre @ vh) * vh)
            if float(np.linalg.norm(away)) <= 1e-9 and k == 2:
                away = np.array([-vh[1], vh[0]]) * (prm.zeta or 1.0)
            if float(np.linalg.norm(away)) <= 1e-9:
                continue
            delta = away
            nd = float(np.linalg.norm(delta))
        D0 = min(prm.D0, math.tan(prm.overshoot) * float(np.linalg.norm(proj)))
        q2c = _within_reach(proj, delta / nd, D0, e, prm.max_angle)
        if q2c is None:
            continue
        a = float(q2c @ e)
        q2c = max(-prm.mu * float(q1 @ e) / a, 1.0) * q2c
        cands.append(q2c)
    cands.sort(key=lambda c: float(np.linalg.norm(q2 - c)))
    if prm.zeta != 0.0 and k == 2:  # stable sort: the preferred turn first, in (38) order
        cands.sort(key=lambda c: np.sign(q2[0] * c[1] - q2[1] * c[0]) != np.sign(prm.zeta))
    return cands


def _sign(x: float) -> int:
    return (x > 0.0) - (x < 0.0)


def _escape_candidates_2d(det: Detection, e: FloatArray, prm: EscapeParams) -> list[_Vec2]:
    """:func:`escape_candidates` for ``k = 2`` in scalars (with :func:`_within_reach`)."""
    rows = det.hull.rows or det.grad_H.tolist()  # the same generators, as floats
    q10, q11 = det.q1.tolist()
    q20, q21 = det.q2.tolist()
    e0, e1 = e.tolist()
    ne = math.sqrt(e0 * e0 + e1 * e1)
    nq2 = math.sqrt(q20 * q20 + q21 * q21)
    cos_min = math.cos(0.98 * prm.max_angle)
    q1e = q10 * e0 + q11 * e1
    centre: _Vec2 | None = None
    cands: list[_Vec2] = []
    for i in det.boundary.tolist():
        v0, v1 = rows[i]
        if v0 * e0 + v1 * e1 < 0.0:
            continue
        nv = math.sqrt(v0 * v0 + v1 * v1)
        vh0, vh1 = v0 / nv, v1 / nv
        t = abs(vh0 * q20 + vh1 * q21)
        p0, p1 = t * vh0, t * vh1
        d0, d1 = p0 - q20, p1 - q21
        nd = math.sqrt(d0 * d0 + d1 * d1)
        if nd <= 1e-9 * max(1.0, nq2):
            if centre is None:
                c0 = c1 = 0.0
                for r0, r1 in rows:
                    nr = math.sqrt(r0 * r0 + r1 * r1)
                    c0, c1 = c0 + r0 / nr, c1 + r1 / nr
                centre = (c0, c1)
            c0, c1 = centre
            cv = c0 * vh0 + c1 * vh1
            d0, d1 = -(c0 - cv * vh0), -(c1 - cv * vh1)
            if math.sqrt(d0 * d0 + d1 * d1) <= 1e-9:
                z = prm.zeta or 1.0
                d0, d1 = -vh1 * z, vh0 * z
            nd = math.sqrt(d0 * d0 + d1 * d1)
            if nd <= 1e-9:
                continue
        D0 = min(prm.D0, math.tan(prm.overshoot) * math.sqrt(p0 * p0 + p1 * p1))
        n0, n1 = d0 / nd, d1 / nd
        for _ in range(12):  # _within_reach
            x0, x1 = p0 + D0 * n0, p1 + D0 * n1
            nq = math.sqrt(x0 * x0 + x1 * x1)
            a = x0 * e0 + x1 * e1
            if nq > _EPS and a >= cos_min * nq * ne:
                f = max(-prm.mu * q1e / a, 1.0)
                cands.append((f * x0, f * x1))
                break
            D0 *= 0.5
    cands.sort(key=lambda c: math.sqrt((q20 - c[0]) ** 2 + (q21 - c[1]) ** 2))
    if prm.zeta != 0.0:
        sz = _sign(prm.zeta)
        cands.sort(key=lambda c: _sign(q20 * c[1] - q21 * c[0]) != sz)
    return cands


def _escape_2d(det: Detection, e: FloatArray, prm: EscapeParams) -> _Shape2 | None:
    """:func:`escape` for ``k = 2`` in scalars; only the containment test takes an array."""
    q10, q11 = det.q1.tolist()
    e0, e1 = e.tolist()
    for c0, c1 in _escape_candidates_2d(det, e, prm):
        fit = _fit_shape_2d(e0, e1, c0 + q10, c1 + q11, prm.max_angle, prm.s_min, prm.s_max)
        if fit is None:
            continue
        a0, a1, b0, b1, s0, s1 = fit  # Q = [[a0, a1], [b0, b1]]
        # P = (Q * s) @ Q^T, then P e - q1
        p00 = a0 * s0 * a0 + a1 * s1 * a1
        p01 = a0 * s0 * b0 + a1 * s1 * b1
        p10 = b0 * s0 * a0 + b1 * s1 * a1
        p11 = b0 * s0 * b0 + b1 * s1 * b1
        if not det.hull.contains_xy(p00 * e0 + p01 * e1 - q10, p10 * e0 + p11 * e1 - q11,
                                    rel_tol=1e-6):
            return fit
    return None


def escape(
    det: Detection, e: FloatArray, prm: EscapeParams
) -> tuple[FloatArray, FloatArray] | None:
    """New shape ``(Q, s)`` taking ``q2`` out of the cone (Algorithm 1, lines 3-16).

    Each candidate ``q2'`` gives ``grad_V' = q2' + q1`` (eq. 32), fitted by eq. (33); the
    first whose fitted shape really leaves the cone wins. ``None``: no shape escapes
    (e.g. the degenerate case of Appendix A), and the shape is left as it is.
    """
    if _FAST_2D and e.shape[0] == 2:
        shape = _escape_2d(det, e, prm)
        if shape is None:
            return None
        q00, q01, q10, q11, s0, s1 = shape
        return np.array([[q00, q01], [q10, q11]]), np.array([s0, s1])
    for q2c in escape_candidates(det, e, prm):
        fit = fit_shape(e, q2c + det.q1, max_angle=prm.max_angle, s_min=prm.s_min,
                        s_max=prm.s_max)
        if fit is None:
            continue
        Q, s = fit
        q2_new = P_of(Q, s) @ e - det.q1
        if not det.hull.contains(q2_new, rel_tol=1e-6):
            return Q, s
    return None


def rebound_rates(
    Q: FloatArray, s: FloatArray, Q_r: FloatArray, s_r: FloatArray, k_rebound: float,
    basis: list[FloatArray],
) -> tuple[FloatArray, FloatArray]:
    """Reference virtual inputs ``(omega_r, s_dot_r)`` that drive the shape to ``(Q_r, S_r)``."""
    if _FAST_2D and Q.shape[0] == 2:
        (a00, a01), (a10, a11) = Q.tolist()
        (b00, _), (b10, _) = Q_r.tolist()
        s0, s1 = s.tolist()
        r0, r1 = s_r.tolist()
        # the angle of Q^T Q_r (_rotation_log_vec)
        ang = math.atan2(a01 * b00 + a11 * b10, a00 * b00 + a10 * b10)
        return (np.array([k_rebound * ang]),
                np.array([-k_rebound * (s0 - r0), -k_rebound * (s1 - r1)]))
    omega_r = k_rebound * _rotation_log_vec(Q.T @ Q_r, basis)
    sdot_r = -k_rebound * (s - s_r)
    return omega_r, sdot_r


def virtual_cbf_rates(
    det: Detection,
    Q: FloatArray,
    s: FloatArray,
    e: FloatArray,
    omega_r: FloatArray,
    sdot_r: FloatArray,
    *,
    D0: float,
    beta: float,
    basis: list[FloatArray],
) -> tuple[FloatArray, FloatArray, bool]:
    """The virtual controller of eq. (43) in closed form.

    ``D = ||delta_d||`` with ``delta_d`` from eq. (40): the offset of ``q2`` from the
    nearest boundary generator that opposes it (``grad_h_d^T q2 >= 0``). With
    ``n = delta_d / D``, ``D_dot = n^T (J_omega omega + J_s s_dot)`` (eq. 42), and
    ``min ||z - z_r||^2 s.t. D_dot >= -beta (D - D0)`` (eqs. 41, 43) is the projection of
    ``z_r`` onto one half-space. Returns ``(omega, s_dot, constraint_was_active)``.
    """
    if _FAST_2D and Q.shape[0] == 2 and _is_so2_basis(basis):
        return _virtual_cbf_rates_2d(det, Q, s, e, omega_r, sdot_r, D0, beta)
    A, q2 = det.grad_H, det.q2
    best: FloatArray | None = None
    bestD = math.inf
    for i in det.boundary:
        v = A[i]
        if float(v @ q2) < 0.0:
            continue
        d = -cone.ray_offset(v, q2)
        nd = float(np.linalg.norm(d))
        if nd < bestD:
            best, bestD = d, nd
    if best is None or bestD <= _EPS:
        return omega_r, sdot_r, False
    n = best / bestD
    J_omega, J_s = grad_V_rates(Q, s, e, basis)
    a = np.concatenate([n @ J_omega, n @ J_s])
    z_r = np.concatenate([omega_r, sdot_r])
    b = -beta * (bestD - D0)
    aa = float(a @ a)
    slack = float(a @ z_r) - b
    if slack >= 0.0 or aa <= _EPS:
        return omega_r, sdot_r, False
    z = z_r + (-slack / aa) * a
    return z[: omega_r.shape[0]], z[omega_r.shape[0] :], True


def _virtual_cbf_rates_2d(
    det: Detection, Q: FloatArray, s: FloatArray, e: FloatArray, omega_r: FloatArray,
    sdot_r: FloatArray, D0: float, beta: float,
) -> tuple[FloatArray, FloatArray, bool]:
    """:func:`virtual_cbf_rates` for ``k = 2`` (basis :func:`so_basis` ``(2)``) in scalars."""
    (zw,) = omega_r.tolist()
    z1, z2 = sdot_r.tolist()
    w, d1, d2, active = virtual_cbf_rates_planar(det, Q, s, e, zw, z1, z2, D0=D0, beta=beta)
    if not active:
        return omega_r, sdot_r, False
    return np.array([w]), np.array([d1, d2]), True


def virtual_cbf_rates_planar(
    det: Detection, Q: FloatArray, s: FloatArray, e: FloatArray, zw: float, z1: float,
    z2: float, *, D0: float, beta: float,
) -> tuple[float, float, float, bool]:
    """:func:`virtual_cbf_rates` of a 2-D shape with the reference rates as floats
    ``(omega_r, s_dot_r) = (zw, (z1, z2))``: ``(omega, s_dot_1, s_dot_2, active)``."""
    rows = det.hull.rows or det.grad_H.tolist()  # the same generators, as floats
    q0, q1 = det.q2.tolist()
    best: _Vec2 | None = None
    bestD = math.inf
    for i in det.boundary.tolist():
        v0, v1 = rows[i]
        vq = v0 * q0 + v1 * q1
        if vq < 0.0:
            continue
        vv = v0 * v0 + v1 * v1
        if vv <= _EPS:  # -cone.ray_offset(v, q2)
            d0, d1 = q0, q1
        else:
            t = vq / vv
            d0, d1 = -(t * v0 - q0), -(t * v1 - q1)
        nd = math.sqrt(d0 * d0 + d1 * d1)
        if nd < bestD:
            best, bestD = (d0, d1), nd
    if best is None or bestD <= _EPS:
        return zw, z1, z2, False
    n0, n1 = best[0] / bestD, best[1] / bestD
    Jw0, Jw1, Js00, Js01, Js10, Js11 = _grad_V_rates_2d(Q, s, e)
    a0, a1, a2 = n0 * Jw0 + n1 * Jw1, n0 * Js00 + n1 * Js10, n0 * Js01 + n1 * Js11
    b = -beta * (bestD - D0)
    aa = a0 * a0 + a1 * a1 + a2 * a2
    slack = a0 * zw + a1 * z1 + a2 * z2 - b
    if slack >= 0.0 or aa <= _EPS:
        return zw, z1, z2, False
    f = -slack / aa
    return zw + f * a0, z1 + f * a1, z2 + f * a2, True
