"""The CLF-MCBF-QP of eq. (6), solved with PIQP.

Decision ``z = (u, delta)`` with ``u`` [m]:

    min 1/2 ||u - u_bar||^2 + 1/2 p delta^2                         (6a)
    s.t. L_f V + L_g V u + gamma(V) <= delta                        (6b)
         L_f h_i + L_g h_i u + alpha_i(h_i) >= 0,  i in [M]         (6c)
         speed polygon ||u_xy|| <= v_max (inscribed regular polygon), |u_j| <= u_max_j

The solver object is kept between cycles: the number of inequality rows is padded to a
capacity (unused rows read ``0 <= 1``) so that PIQP's ``update`` applies; the capacity
grows, and the solver is set up again, only when a cycle needs more rows. The result is a
value; a failed solve is reported, never raised.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import piqp
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
_BIG = 1e30
_NO_ROWS = np.zeros(0)
_NO_ROWS.flags.writeable = False
_NO_ACTIVE = np.zeros(0, dtype=bool)
_NO_ACTIVE.flags.writeable = False


@dataclass(frozen=True, slots=True)
class QpResult:
    """Outcome of one solve: ``u`` [m] (zeros when not ``success``), CLF slack ``delta``,
    ``lambda_clf`` and ``lambda_cbf`` [M] KKT multipliers of (6b)/(6c) (eq. 9),
    ``active`` [M] which CBF rows hold with equality, ``status`` text and PIQP time."""

    u: FloatArray
    delta: float
    success: bool
    status: str
    lambda_clf: float
    lambda_cbf: FloatArray
    active: NDArray[np.bool_]
    solve_time_s: float


class ClfMcbfQp:
    """A reusable PIQP dense solver for eq. (6) with ``m`` inputs.

    The speed bound ``||u_xy|| <= v_max`` is the regular polygon of ``polygon_sides``
    sides inscribed in the circle.
    """

    def __init__(
        self,
        m: int,
        p: float,
        *,
        v_max: float | None,
        u_max: tuple[float, ...] | None = None,
        polygon_sides: int = 16,
        active_tol: float = 1e-3,
        capacity: int = 8,
    ) -> None:
        self.m = m
        self.p = p
        self.active_tol = active_tol
        self._P = np.asfortranarray(np.diag(np.r_[np.ones(m), p]))
        if v_max is not None:
            ang = 2.0 * math.pi * np.arange(polygon_sides) / polygon_sides
            speed = np.zeros((polygon_sides, m + 1))
            speed[:, 0] = np.cos(ang)
            speed[:, 1] = np.sin(ang)
            self._speed_G = speed
            self._speed_h = np.full(polygon_sides, v_max * math.cos(math.pi / polygon_sides))
        else:
            self._speed_G = np.zeros((0, m + 1))
            self._speed_h = np.zeros(0)
        lo = np.full(m + 1, -_BIG)
        hi = np.full(m + 1, _BIG)
        if u_max is not None:
            if len(u_max) != m:
                raise ValueError(f"u_max has {len(u_max)} entries, the input has {m}")
            hi[:m] = np.asarray(u_max, dtype=float)
            lo[:m] = -hi[:m]
        self._x_l = lo
        self._x_u = hi
        self._capacity = 0
        self._solver: piqp.DenseSolver | None = None
        self._fixed = 1 + self._speed_G.shape[0]
        self._rows_used = 0
        self._c_set = False
        self._ensure(capacity)

    def _ensure(self, rows: int) -> None:
        if rows <= self._capacity and self._solver is not None:
            return
        cap = max(rows, 2 * self._capacity, 8)
        self._capacity = cap
        self._rows_used = 0
        self._c_set = False
        self._G = np.zeros((self._fixed + cap, self.m + 1), order="F")
        self._h = np.ones(self._fixed + cap)
        self._G[1 : self._fixed] = self._speed_G
        self._h[1 : self._fixed] = self._speed_h
        solver = piqp.DenseSolver()
        solver.settings.verbose = False
        solver.settings.compute_timings = False
        solver.settings.max_iter = 100
        solver.setup(self._P, np.zeros(self.m + 1), None, None, self._G, None, self._h,
                     self._x_l, self._x_u)
        self._solver = solver

    def solve(
        self,
        LgV: FloatArray,
        LfV_plus_gamma: float,
        Lgh: FloatArray,
        rhs: FloatArray,
        u_bar: FloatArray | None = None,
    ) -> QpResult:
        """Solve eq. (6) for one cycle.

        ``LgV`` [m] and ``LfV_plus_gamma = L_f V + gamma(V)`` define (6b); ``Lgh`` [M, m]
        and ``rhs = L_f h + alpha(h)`` [M] define (6c) as ``-Lgh u <= rhs``.
        """
        M = Lgh.shape[0]
        t0 = time.perf_counter()
        try:
            self._ensure(M)
            assert self._solver is not None
            G, h, f = self._G, self._h, self._fixed
            G[0, : self.m] = LgV
            G[0, self.m] = -1.0
            h[0] = -LfV_plus_gamma
            G[f : f + M, : self.m] = -Lgh
            h[f : f + M] = rhs
            if self._rows_used > M:  # clear rows the previous cycle used
                G[f + M : f + self._rows_used, :] = 0.0
                h[f + M : f + self._rows_used] = 1.0
            self._rows_used = M
            # one sum each: a NaN or inf anywhere in the new data makes it non-finite
            check = float(G.sum()) + float(h.sum())
            if u_bar is not None:
                check += float(np.sum(u_bar))
            if not math.isfinite(check):
                return self._failed("non-finite constraint data", M, t0)
            c = None
            if u_bar is not None or self._c_set:
                c = np.zeros(self.m + 1)
                if u_bar is not None:
                    c[: self.m] = -u_bar
                self._c_set = u_bar is not None
        except Exception as exc:  # PIQP raises on invalid data; the control loop must not
            return self._failed(f"solver error: {exc}", M, t0)
        return self._run(c, M, t0)

    def resolve_clf(self, LgV: FloatArray, LfV_plus_gamma: float) -> QpResult:
        """Solve again with a new CLF row (6b) and this cycle's CBF rows and ``u_bar``
        unchanged: the second solve of a cycle whose CLF shape jumped (Algorithm 1)."""
        M = self._rows_used
        t0 = time.perf_counter()
        if self._solver is None or not math.isfinite(float(LgV.sum()) + LfV_plus_gamma):
            return self._failed("non-finite constraint data", M, t0)
        self._G[0, : self.m] = LgV
        self._h[0] = -LfV_plus_gamma
        return self._run(None, M, t0)

    def _run(self, c: FloatArray | None, M: int, t0: float) -> QpResult:
        """Solve what the rows hold (``c``: also a new linear cost)."""
        assert self._solver is not None
        G, h, f = self._G, self._h, self._fixed
        try:
            if c is not None:
                self._solver.update(c=c, G=G, h_u=h)
            else:
                self._solver.update(G=G, h_u=h)
            status = self._solver.solve()
        except Exception as exc:  # PIQP raises on invalid data; the control loop must not
            return self._failed(f"solver error: {exc}", M, t0)
        elapsed = time.perf_counter() - t0
        if status != piqp.PIQP_SOLVED:
            return self._failed(str(status).split(".")[-1].lower(), M, t0, elapsed)
        res = self._solver.result
        z = np.asarray(res.x)
        y = np.asarray(res.z_u)
        if M:
            hr = h[f : f + M]
            lam = y[f : f + M].copy()
            slack = hr - G[f : f + M] @ z
            tol = self.active_tol
            active = (slack <= tol * np.maximum(1.0, np.abs(hr))) | (lam > tol)
        else:
            lam, active = _NO_ROWS, _NO_ACTIVE
        return QpResult(u=z[: self.m].copy(), delta=float(z[self.m]), success=True,
                        status="solved", lambda_clf=float(y[0]), lambda_cbf=lam, active=active,
                        solve_time_s=elapsed)  # fmt: skip

    def _failed(self, why: str, M: int, t0: float, elapsed: float | None = None) -> QpResult:
        return QpResult(
            u=np.zeros(self.m),
            delta=0.0,
            success=False,
            status=why,
            lambda_clf=0.0,
            lambda_cbf=np.zeros(M),
            active=np.ones(M, dtype=bool),
            solve_time_s=time.perf_counter() - t0 if elapsed is None else elapsed,
        )
