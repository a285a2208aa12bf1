"""Conical hulls of force vectors: membership, distance, boundary set, whole-space test.

``Cone(T) = {sum_i lambda_i tau_i | lambda_i >= 0}`` (Notation, Sec. III). All functions
take the generators as the rows of ``A`` [K, n] and work for any dimension ``n``. They
rest on one exact small solver, non-negative least squares (Lawson-Hanson active set),
which for the handful of generators a robot sees converges in a few iterations.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_EPS = 1e-12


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


def contained_in_halfspace(A: FloatArray) -> bool:
    """Whether some ``n_c != 0`` has ``n_c^T a >= 0`` for every generator (weak-deadlock test)."""
    return not covers_space(A)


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
