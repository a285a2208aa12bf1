"""Conical hulls of force vectors: membership, distance, boundary set, whole-space test.

``Cone(T) = {sum_i lambda_i tau_i | lambda_i >= 0}`` (Notation, Sec. III). All functions
take the generators as the rows of ``A`` [K, n] and work for any dimension ``n``. They
rest on one exact small solver, non-negative least squares (Lawson-Hanson active set),
which for the handful of generators a robot sees converges in a few iterations.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_EPS = 1e-12
_ANG_TOL = math.sqrt(2e-9)
"""Angle [rad] below which two 2-D generators count as parallel (as in
:func:`unique_directions`: ``cos(angle) > 1 - 1e-9``)."""


def nnls(A: FloatArray, b: FloatArray, max_iter: int = 60) -> tuple[FloatArray, float]:
    """Solve ``min_{lambda >= 0} ||A^T lambda - b||`` for generators ``A`` [K, n], ``b`` [n].

    Returns ``(lambda [K], residual norm)``; ``A^T lambda`` is the projection of ``b``
    onto ``Cone(rows of A)``. Lawson-Hanson active-set method, exact for small ``K``.
    """
    K = A.shape[0]
    lam = np.zeros(K)
    if K == 0:
        return lam, float(np.linalg.norm(b))
    M = A.T  # [n, K]: columns are generators
    passive = np.zeros(K, dtype=bool)
    scale = max(float(np.abs(M).max()), _EPS) * max(float(np.linalg.norm(b)), 1.0)
    tol = 1e-12 * scale * K
    for _ in range(max_iter):
        w = M.T @ (b - M @ lam)
        w[passive] = -np.inf
        j = int(np.argmax(w))
        if w[j] <= tol:
            break
        passive[j] = True
        for _inner in range(max_iter):
            idx = np.flatnonzero(passive)
            z_p, *_ = np.linalg.lstsq(M[:, idx], b, rcond=None)
            if np.all(z_p > 0):
                lam[:] = 0.0
                lam[idx] = z_p
                break
            neg = z_p <= 0
            cur = lam[idx]
            denom = cur[neg] - z_p[neg]
            step = np.min(np.where(denom > 0, cur[neg] / np.where(denom > 0, denom, 1.0), 1.0))
            lam[idx] = cur + step * (z_p - cur)
            passive &= lam > _EPS * scale
            lam[~passive] = 0.0
            if not passive.any():
                break
    r = float(np.linalg.norm(M @ lam - b))
    return lam, r


def in_cone(A: FloatArray, b: FloatArray, rel_tol: float = 1e-7) -> bool:
    """Whether ``b`` lies in ``Cone(rows of A)`` (relative tolerance on the residual)."""
    nb = float(np.linalg.norm(b))
    if nb <= _EPS:
        return True
    if A.shape[0] == 0:
        return False
    _, r = nnls(A, b)
    return r <= rel_tol * nb


def distance_to_cone(A: FloatArray, b: FloatArray) -> float:
    """Euclidean distance from ``b`` to ``Cone(rows of A)``."""
    return nnls(A, b)[1]


def unique_directions(A: FloatArray, cos_tol: float = 1e-9) -> NDArray[np.int64]:
    """Indices of rows of ``A`` with distinct directions (zero rows dropped).

    Parallel duplicates would otherwise hide each other from the boundary test (34).
    """
    norms = np.linalg.norm(A, axis=1)
    keep: list[int] = []
    units: list[FloatArray] = []
    for i in np.argsort(-norms):
        if norms[i] <= _EPS:
            continue
        u = A[i] / norms[i]
        if all(float(u @ v) < 1.0 - cos_tol for v in units):
            keep.append(int(i))
            units.append(u)
    return np.array(sorted(keep), dtype=np.int64)


def boundary_set(A: FloatArray) -> NDArray[np.int64]:
    """Indices ``i`` with ``A_i`` outside ``Cone(A without A_i)`` (eq. 34).

    Rows must have distinct directions (see :func:`unique_directions`).
    """
    K = A.shape[0]
    if K <= 2:
        return np.arange(K, dtype=np.int64)
    out = [i for i in range(K) if not in_cone(np.delete(A, i, axis=0), A[i])]
    return np.array(out, dtype=np.int64)


def covers_space(A: FloatArray) -> bool:
    """Whether ``Cone(rows of A)`` is all of ``R^n`` (the strong-deadlock test, Sec. IV-B).

    A finitely generated cone is a linear subspace iff it contains the negation of every
    generator; it is ``R^n`` iff that subspace also has full rank.
    """
    K, n = A.shape
    if K <= n or np.linalg.matrix_rank(A) < n:
        return False
    return all(in_cone(A, -A[i]) for i in range(K))


def ray_offset(v: FloatArray, q: FloatArray) -> FloatArray:
    """``P_v q - q`` with ``P_v q = (v^T q / ||v||^2) v``: from ``q`` to the line of ``v``.

    The paper writes the projection in eqs. (35), (40) as ``P_v``; Fig. 5 measures the
    distance from ``q2`` to the boundary generator ``v``, i.e. to the line it spans,
    which is what this returns.
    """
    vv = float(v @ v)
    if vv <= _EPS:
        return -q.copy()
    return (float(v @ q) / vv) * v - q


class Cone:
    """``Cone(rows of A)`` with its boundary set and whole-space test, computed once.

    In 2-D everything has a closed form from the generators' angles: sort them; if the
    largest circular gap between neighbours exceeds ``pi`` the cone is the sector that
    gap leaves (boundary: its two end generators), if every gap is below ``pi`` it is the
    whole plane, and a generator is a boundary (eq. 34) iff the two gaps beside it sum to
    at least ``pi``. Other dimensions, and the knife-edge case of a gap of exactly
    ``pi``, use :func:`nnls`.
    """

    __slots__ = ("A", "_ang_tol", "_covers", "_start", "_two_d", "_width", "boundary", "rows")

    def __init__(self, A: FloatArray, ang_tol: float = _ANG_TOL) -> None:
        planar = A.shape[1] == 2 and A.shape[0] > 0
        self._setup(A, A.tolist() if planar else None, ang_tol)

    @classmethod
    def planar(cls, rows: list[list[float]], ang_tol: float = _ANG_TOL) -> Cone:
        """``Cone`` of 2-D generators given as ``[x, y]`` pairs (the same cone as
        ``Cone(np.array(rows))``, without building the array first)."""
        cone = cls.__new__(cls)
        cone._setup(None, rows, ang_tol)
        return cone

    def _setup(self, A: FloatArray | None, rows: list[list[float]] | None,
               ang_tol: float) -> None:  # fmt: skip
        # ang_tol matches unique_directions: cos(angle) > 1 - 1e-9 counts as parallel
        self._two_d = False
        self._ang_tol = ang_tol
        self._start = 0.0
        self._width = 0.0
        self.rows: list[list[float]] = []
        """The generators as ``[x, y]`` pairs (2-D closed form only; empty otherwise)."""
        if rows:
            # scalar arithmetic: a robot has a handful of generators, where numpy's
            # per-call overhead would dominate
            two_pi = 2.0 * math.pi
            pairs = sorted((math.atan2(y, x), i) for i, (x, y) in enumerate(rows)
                           if x * x + y * y > _EPS * _EPS)
            kept: list[tuple[float, int]] = []
            for a_i, i in pairs:
                if not kept or a_i - kept[-1][0] > ang_tol:
                    kept.append((a_i, i))
            if len(kept) > 1 and kept[0][0] + two_pi - kept[-1][0] <= ang_tol:
                kept.pop()  # the same direction on both sides of -pi
            K = len(kept)
            if K:
                a = [k_[0] for k_ in kept]
                gaps = [a[i + 1] - a[i] for i in range(K - 1)] + [a[0] + two_pi - a[-1]]
                big = max(gaps)
                if abs(big - math.pi) > 1e-7:
                    self._two_d = True
                    self.rows = [rows[k_[1]] for k_ in kept]
                    self.A = np.array(self.rows, dtype=np.float64)
                    if big > math.pi:
                        j = gaps.index(big)
                        self._start = a[(j + 1) % K]
                        self._width = two_pi - big
                        self._covers = False
                        self.boundary = np.array(sorted({(j + 1) % K, j}), dtype=np.int64)
                    else:
                        self._covers = True
                        # the gap left if generator i were removed
                        self.boundary = np.array(
                            [i for i in range(K) if gaps[i - 1] + gaps[i] >= math.pi - 1e-12],
                            dtype=np.int64)
                    return
        if A is None:
            A = np.array(rows, dtype=np.float64).reshape(-1, 2)
        if A.shape[0]:
            A = A[np.einsum("ij,ij->i", A, A) > _EPS * _EPS]
        self.A = A[unique_directions(A)] if A.shape[0] else A
        self.boundary = boundary_set(self.A)
        self._covers = covers_space(self.A) if self.A.shape[0] else False

    @property
    def covers_space(self) -> bool:
        return self._covers

    def contains(self, b: FloatArray, rel_tol: float = 1e-7) -> bool:
        """Whether ``b`` lies in the cone."""
        if self._two_d:
            return self.contains_xy(float(b[0]), float(b[1]), rel_tol)
        nb = float(np.linalg.norm(b))
        if nb <= _EPS:
            return True
        if self.A.shape[0] == 0:
            return False
        return in_cone(self.A, b, rel_tol)

    def contains_xy(self, bx: float, by: float, rel_tol: float = 1e-7) -> bool:
        """:meth:`contains` for ``b = (bx, by)`` of a cone in the plane."""
        if not self._two_d:
            return self.contains(np.array([bx, by]), rel_tol)
        if math.sqrt(bx * bx + by * by) <= _EPS:
            return True
        if self._covers:
            return True
        d = (math.atan2(by, bx) - self._start) % (2 * math.pi)
        tol = max(rel_tol, self._ang_tol)  # merged near-parallel generators
        return d <= self._width + tol or d >= 2 * math.pi - tol

    def distance(self, b: FloatArray) -> float:
        """Distance from ``b`` to the cone."""
        if self._two_d:
            return self.distance_xy(float(b[0]), float(b[1]))
        if self.contains(b):
            return 0.0
        return distance_to_cone(self.A, b)

    def distance_xy(self, bx: float, by: float) -> float:
        """:meth:`distance` for ``b = (bx, by)`` of a cone in the plane: the distance to
        the nearest boundary ray (:func:`ray_offset` in scalars)."""
        if not self._two_d:
            return self.distance(np.array([bx, by]))
        if self.contains_xy(bx, by):
            return 0.0
        nb = math.sqrt(bx * bx + by * by)
        out = math.inf
        for i in self.boundary.tolist():
            vx, vy = self.rows[i]
            t = vx * bx + vy * by
            if t <= 0:
                out = min(out, nb)
                continue
            vv = vx * vx + vy * vy
            if vv <= _EPS:
                out = min(out, nb)
                continue
            f = t / vv
            ox, oy = f * vx - bx, f * vy - by
            out = min(out, math.sqrt(ox * ox + oy * oy))
        return out
