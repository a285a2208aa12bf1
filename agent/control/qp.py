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


SPEED_ROWS = 4
"""Sides of the speed polygon given to PIQP each cycle: the four nearest the expected
direction of ``u`` (see :class:`ClfMcbfQp`)."""


class ClfMcbfQp:
    """A reusable PIQP dense solver for eq. (6) with ``m`` inputs.

    The speed bound ``||u_xy|| <= v_max`` is a regular polygon of ``polygon_sides``
    sides inscribed in the circle. Only ``speed_rows`` of them (``None``: all) go to
    PIQP each cycle, the ones nearest the direction of the previous command: a QP over
    fewer rows is faster, and its optimum is the optimum of the full problem whenever it
    satisfies every side (the reduced feasible set contains the full one), which is
    checked. If it does not, the sides are re-centred on the new solution and it is
    solved again; after :data:`MAX_RECENTRES` the full polygon is used.
    """

    MAX_RECENTRES = 2

    def __init__(
        self,
        m: int,
        p: float,
        *,
        v_max: float | None,
        u_max: tuple[float, ...] | None = None,
        polygon_sides: int = 16,
        speed_rows: int | None = SPEED_ROWS,
        active_tol: float = 1e-3,
        capacity: int = 8,
    ) -> None:
        self.m = m
        self.p = p
        self.active_tol = active_tol
        self._args = (m, p, v_max, u_max, polygon_sides, active_tol)
        self._P = np.asfortranarray(np.diag(np.r_[np.ones(m), p]))
        self._sides = polygon_sides if v_max is not None else 0
        self._step = 2.0 * math.pi / polygon_sides
        self._side_h = v_max * math.cos(math.pi / polygon_sides) if v_max is not None else 0.0
        ang = self._step * np.arange(self._sides)
        self._normals = np.column_stack([np.cos(ang), np.sin(ang)])
        self._k = self._sides if speed_rows is None else min(speed_rows, self._sides)
        self._first_side: int | None = None  # index of the first side in the PIQP rows
        self._last_u = np.zeros(2)
        self._full: ClfMcbfQp | None = None
        self.recentres = 0
        """Cycles that needed a second solve for the speed polygon (statistics)."""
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
        self._fixed = 1 + self._k
        self._rows_used = 0
        self._c_set = False
        self._c_now: FloatArray | None = None
        """The linear cost ``c = (-u_bar, 0)`` of the last solve (``None``: zero)."""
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
        self._first_side = None
        self._set_sides(math.atan2(*self._last_u[::-1]))
        solver = piqp.DenseSolver()
        solver.settings.verbose = False
        solver.settings.compute_timings = False
        solver.settings.max_iter = 100
        # Three well-scaled variables: Ruiz scaling buys nothing and costs ~15% of a solve
        # (the solutions agree to 1e-9 m without it).
        solver.settings.preconditioner_iter = 0
        solver.setup(self._P, np.zeros(self.m + 1), None, None, self._G, None, self._h,
                     self._x_l, self._x_u)
        self._solver = solver

    def _set_sides(self, angle: float) -> None:
        """Put the ``speed_rows`` sides nearest direction ``angle`` into the rows."""
        if self._k == 0:
            return
        if self._k == self._sides:
            first = 0
        else:  # sides j-1 .. j+2 around the angle, which lies between sides j and j+1
            first = (math.floor(angle / self._step) - (self._k - 1) // 2) % self._sides
        if first == self._first_side:
            return
        self._first_side = first
        idx = (first + np.arange(self._k)) % self._sides
        self._G[1 : self._fixed, :2] = self._normals[idx]
        self._h[1 : self._fixed] = self._side_h

    def _speed_ok(self, u: FloatArray) -> bool:
        """Whether ``u`` satisfies every side of the speed polygon."""
        ux, uy = float(u[0]), float(u[1])
        limit = self._side_h * (1.0 + 1e-7) + 1e-9
        if self._k == self._sides or ux * ux + uy * uy <= limit * limit:
            return True  # inside the inscribed circle, or every side was in the QP
        return bool(np.max(self._normals @ u[:2]) <= limit)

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
            self._c_now = c if u_bar is not None else None
        except Exception as exc:  # PIQP raises on invalid data; the control loop must not
            return self._failed(f"solver error: {exc}", M, t0)
        return self._run(c, M, t0, u_bar)

    def resolve_clf(self, LgV: FloatArray, LfV_plus_gamma: float) -> QpResult:
        """Solve again with a new CLF row (6b) and this cycle's CBF rows and ``u_bar``
        unchanged: the second solve of a cycle whose CLF shape jumped (Algorithm 1)."""
        M = self._rows_used
        t0 = time.perf_counter()
        if self._solver is None or not math.isfinite(float(LgV.sum()) + LfV_plus_gamma):
            return self._failed("non-finite constraint data", M, t0)
        self._G[0, : self.m] = LgV
        self._h[0] = -LfV_plus_gamma
        c = self._c_now
        u_bar = None if c is None else -c[: self.m]
        return self._run(None, M, t0, u_bar)

    def _run(self, c: FloatArray | None, M: int, t0: float, u_bar: FloatArray | None) -> QpResult:
        """Solve what the rows hold (``c``: also a new linear cost), re-centring the speed
        sides while the solution violates one; then the full polygon."""
        assert self._solver is not None
        G, h, f = self._G, self._h, self._fixed
        try:
            for attempt in range(self.MAX_RECENTRES + 1):
                if attempt == 0 and c is not None:
                    self._solver.update(c=c, G=G, h_u=h)
                else:
                    self._solver.update(G=G, h_u=h)
                status = self._solver.solve()
                if status != piqp.PIQP_SOLVED:
                    break
                z = np.asarray(self._solver.result.x)
                if self._k == 0 or self._speed_ok(z):
                    break
                if attempt == self.MAX_RECENTRES:
                    return self._solve_full(G[0, : self.m].copy(), -float(h[0]),
                                            -G[f : f + M, : self.m], h[f : f + M].copy(),
                                            u_bar, t0)  # fmt: skip
                self.recentres += attempt == 0
                self._set_sides(math.atan2(float(z[1]), float(z[0])))
        except Exception as exc:  # PIQP raises on invalid data; the control loop must not
            return self._failed(f"solver error: {exc}", M, t0)
        elapsed = time.perf_counter() - t0
        if status != piqp.PIQP_SOLVED:
            return self._failed(str(status).split(".")[-1].lower(), M, t0, elapsed)
        self._last_u[:] = z[:2]
        self._set_sides(math.atan2(float(z[1]), float(z[0])))  # next cycle's guess
        return self._result(z, np.asarray(self._solver.result.z_u), G, h, f, M, elapsed)

    def _result(self, z: FloatArray, y: FloatArray, G: FloatArray, h: FloatArray, f: int,
                M: int, elapsed: float) -> QpResult:  # fmt: skip
        hr = h[f : f + M]
        lam = y[f : f + M].copy()
        slack = hr - G[f : f + M] @ z
        active = (slack <= self.active_tol * np.maximum(1.0, np.abs(hr))) | (lam > self.active_tol)
        return QpResult(u=z[: self.m].copy(), delta=float(z[self.m]), success=True,
                        status="solved", lambda_clf=float(y[0]), lambda_cbf=lam, active=active,
                        solve_time_s=elapsed)  # fmt: skip

    def _solve_full(self, LgV: FloatArray, LfV_plus_gamma: float, Lgh: FloatArray,
                    rhs: FloatArray, u_bar: FloatArray | None, t0: float) -> QpResult:  # fmt: skip
        """The same QP with every side of the speed polygon (rarely needed)."""
        if self._full is None:
            m, p, v_max, u_max, sides, tol = self._args
            self._full = ClfMcbfQp(m, p, v_max=v_max, u_max=u_max, polygon_sides=sides,
                                   speed_rows=None, active_tol=tol)  # fmt: skip
        res = self._full.solve(LgV, LfV_plus_gamma, Lgh, rhs, u_bar)
        if res.success:
            self._last_u[:] = res.u[:2]
            self._set_sides(math.atan2(float(res.u[1]), float(res.u[0])))
        return QpResult(u=res.u, delta=res.delta, success=res.success, status=res.status,
                        lambda_clf=res.lambda_clf, lambda_cbf=res.lambda_cbf, active=res.active,
                        solve_time_s=time.perf_counter() - t0)  # fmt: skip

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
