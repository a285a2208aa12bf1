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

Before PIQP runs, the QP of (6a)-(6b) alone, which has a closed form, is solved: when its
solution satisfies every other row (6c, the speed polygon, the input box) with a margin,
it is the optimum of eq. (6) too (the KKT conditions hold with zero multipliers on those
rows), and PIQP is not needed: about half the cycles of the fleet benchmark's robots, a
quarter of circle20's (measured). Otherwise PIQP solves the whole problem.

The CBF rows are also kept as Python floats (by column): the closed form, the
finiteness check and the active set of PIQP's answer are worked out on them, a handful
of rows where array calls would cost more. :meth:`ClfMcbfQp.solve_planar` takes the
rows as floats already (the controller's planar cycle builds them so).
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
    ``active`` [M] which CBF rows hold with equality, ``status`` text, and the time of
    the solve (PIQP's, or the closed form's when it answered)."""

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
        closed_form: bool = True,
    ) -> None:
        self.m = m
        self.p = p
        self.active_tol = active_tol
        self.closed_form = closed_form
        """Whether :meth:`_clf_only` may answer before PIQP (``False``: PIQP every time)."""
        self._P = np.asfortranarray(np.diag(np.r_[np.ones(m), p]))
        if v_max is not None:
            ang = 2.0 * math.pi * np.arange(polygon_sides) / polygon_sides
            speed = np.zeros((polygon_sides, m + 1))
            speed[:, 0] = np.cos(ang)
            speed[:, 1] = np.sin(ang)
            self._speed_G = speed
            apothem = v_max * math.cos(math.pi / polygon_sides)
            self._speed_h = np.full(polygon_sides, apothem)
            inner = max(apothem - active_tol * max(1.0, apothem), 0.0)
            self._speed_r2: float | None = inner * inner
            """Squared radius of the disc in which every polygon row keeps its slack."""
        else:
            self._speed_r2 = None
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
        self._box = tuple(zip(lo[:m].tolist(), hi[:m].tolist(), strict=True)) if u_max else ()
        """The input box ``(lo, hi)`` per input, empty without one."""
        self._capacity = 0
        self._solver: piqp.DenseSolver | None = None
        self._fixed = 1 + self._speed_G.shape[0]
        self._rows_used = 0
        self._u_bar: FloatArray | None = None
        """This cycle's nominal input (``None``: zero); the linear cost is ``c = -u_bar``."""
        self._solver_c_zero = True
        """Whether the solver holds a zero linear cost."""
        self._cbf_G: list[list[float]] = [[] for _ in range(m)]
        self._cbf_h: list[float] = []
        """This cycle's CBF rows of ``G`` (``-L_g h_i``, without the slack's column) by
        column [m][M], and of ``h`` [M], as floats (what :meth:`_clf_only` and
        :meth:`_run` read)."""
        self._h0 = 0.0
        """``h[0]``, the CLF row's bound ``-(L_f V + gamma(V))``, as a float."""
        self._ensure(capacity)

    def _ensure(self, rows: int) -> None:
        if rows <= self._capacity and self._solver is not None:
            return
        cap = max(rows, 2 * self._capacity, 8)
        self._capacity = cap
        self._rows_used = 0
        self._solver_c_zero = True
        self._G = np.zeros((self._fixed + cap, self.m + 1), order="F")
        self._h = np.ones(self._fixed + cap)
        self._G[0, self.m] = -1.0  # the CLF row's slack: -delta (eq. 6b)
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
            cols = np.negative(Lgh).T.tolist() if M else [[] for _ in range(self.m)]
            return self._solve(LgV.tolist(), LfV_plus_gamma, cols, rhs.tolist(), M, t0, u_bar)
        except Exception as exc:  # PIQP raises on invalid data; the control loop must not
            return self._failed(f"solver error: {exc}", M, t0)

    def solve_planar(
        self,
        LgV: list[float],
        LfV_plus_gamma: float,
        G_cbf: list[list[float]],
        rhs: list[float],
        u_bar: FloatArray | None = None,
    ) -> QpResult:
        """:meth:`solve` with the data as floats: ``G_cbf`` [m][M] the columns of the rows
        ``-L_g h_i`` and ``rhs`` [M] (the control loop builds them so, where arrays would
        cost more)."""
        M = len(rhs)
        t0 = time.perf_counter()
        try:
            return self._solve(LgV, LfV_plus_gamma, G_cbf, rhs, M, t0, u_bar)
        except Exception as exc:  # PIQP raises on invalid data; the control loop must not
            return self._failed(f"solver error: {exc}", M, t0)

    def _solve(self, LgV: list[float], LfV_plus_gamma: float, G_cbf: list[list[float]],
               rhs: list[float], M: int, t0: float, u_bar: FloatArray | None) -> QpResult:
        """Store the QP's data (``G_cbf`` the columns of ``-L_g h``) and solve it."""
        if M > self._capacity:
            self._ensure(M)
        G, h, f = self._G, self._h, self._fixed
        for j, aj in enumerate(LgV):  # G[0, m] = -1 (the slack's column) since _ensure
            G[0, j] = aj
        h[0] = self._h0 = -LfV_plus_gamma
        if len(G_cbf) != self.m:  # (a column of another length fails as it is stored)
            raise ValueError(f"the CBF rows have {len(G_cbf)} columns, the input {self.m}")
        if M:
            for j, col in enumerate(G_cbf):
                G[f : f + M, j] = col
            h[f : f + M] = rhs
        if self._rows_used > M:  # clear rows the previous cycle used
            G[f + M : f + self._rows_used, :] = 0.0
            h[f + M : f + self._rows_used] = 1.0
        self._rows_used = M
        self._cbf_G, self._cbf_h = G_cbf, rhs
        # one sum: a NaN or inf anywhere in the new data makes it non-finite (the rest of
        # G and h, the speed polygon's rows and the unused ones, is finite)
        check = sum(map(sum, G_cbf)) + sum(rhs) + sum(LgV) + LfV_plus_gamma
        if u_bar is not None:
            check += float(np.sum(u_bar))
        if not math.isfinite(check):
            return self._failed("non-finite constraint data", M, t0)
        self._u_bar = None if u_bar is None else np.asarray(u_bar, dtype=float)
        if self._u_bar is not None and self._u_bar.shape != (self.m,):
            return self._failed(f"u_bar has shape {self._u_bar.shape}, want ({self.m},)",
                                M, t0)  # fmt: skip
        return self._clf_only(LgV, M, t0) or self._run(M, t0)

    def resolve_clf(self, LgV: FloatArray, LfV_plus_gamma: float) -> QpResult:
        """Solve again with a new CLF row (6b) and this cycle's CBF rows and ``u_bar``
        unchanged: the second solve of a cycle whose CLF shape jumped (Algorithm 1)."""
        M = self._rows_used
        t0 = time.perf_counter()
        a = LgV.tolist()
        if self._solver is None or not math.isfinite(sum(a) + LfV_plus_gamma):
            return self._failed("non-finite constraint data", M, t0)
        self._G[0, : self.m] = a
        self._h[0] = self._h0 = -LfV_plus_gamma
        return self._clf_only(a, M, t0) or self._run(M, t0)

    def _clf_only(self, a: list[float], M: int, t0: float) -> QpResult | None:
        """The optimum of eq. (6) when no row but the CLF's (6b) binds, else ``None``.

        Without the other rows, (6a)-(6b) with ``a = L_g V``, ``b = L_f V + gamma(V)``
        has the closed form ``u = u_bar - lambda a``, ``delta = lambda / p``, with
        ``lambda = max(0, a.u_bar + b) / (|a|^2 + 1/p)`` (stationarity and
        complementarity). When that point leaves every other row and the input box a
        slack above the activity tolerance of :meth:`_run`, it satisfies the KKT
        conditions of the whole problem with zero multipliers on those rows, so it is its
        optimum (the problem is strictly convex), and PIQP, which would return the same
        point within its tolerance, is not run.
        """
        if not self.closed_form:
            return None
        m = self.m
        # in floats: a few rows of two or three entries cost less than array calls
        u_bar = [0.0] * m if self._u_bar is None else self._u_bar.tolist()
        tol = self.active_tol
        lam = 0.0
        if m == 2:  # the sums below, written out (a zero's sign cannot change a test)
            a0, a1 = a
            q = a0 * u_bar[0] + a1 * u_bar[1] - self._h0
            u = u_bar
            if q > 0.0:
                lam = q / (a0 * a0 + a1 * a1 + 1.0 / self.p)
                u = [u_bar[0] - lam * a0, u_bar[1] - lam * a1]
            u0, u1 = u
            if self._speed_r2 is not None and u0 * u0 + u1 * u1 >= self._speed_r2:
                return None
            for uj, (lo, hi) in zip(u, self._box, strict=False):  # no box: nothing to check
                if hi - uj <= tol * max(1.0, hi) or uj - lo <= tol * max(1.0, -lo):
                    return None
            gx, gy = self._cbf_G
            for g0, g1, hr in zip(gx, gy, self._cbf_h, strict=True):
                # tol * max(1, |hr|)
                if hr - (g0 * u0 + g1 * u1) <= tol * (hr if hr > 1.0 else -hr if hr < -1.0
                                                      else 1.0):  # fmt: skip
                    return None
        else:
            q = sum(ai * ui for ai, ui in zip(a, u_bar, strict=True)) - self._h0
            u = u_bar
            if q > 0.0:
                lam = q / (sum(ai * ai for ai in a) + 1.0 / self.p)
                u = [ui - lam * ai for ai, ui in zip(a, u_bar, strict=True)]
            # the speed polygon: a disc inside it, its rows' slack short of the tolerance
            if self._speed_r2 is not None and u[0] * u[0] + u[1] * u[1] >= self._speed_r2:
                return None
            for uj, (lo, hi) in zip(u, self._box, strict=False):  # no box: nothing to check
                if hi - uj <= tol * max(1.0, hi) or uj - lo <= tol * max(1.0, -lo):
                    return None
            for row, hr in zip(zip(*self._cbf_G, strict=True), self._cbf_h, strict=True):
                slack = hr - sum(gi * ui for gi, ui in zip(row, u, strict=True))
                if slack <= tol * max(1.0, abs(hr)):
                    return None
        return QpResult(u=np.array(u), delta=lam / self.p, success=True, status="solved",
                        lambda_clf=lam, lambda_cbf=np.zeros(M), active=np.zeros(M, dtype=bool),
                        solve_time_s=time.perf_counter() - t0)  # fmt: skip

    def _run(self, M: int, t0: float) -> QpResult:
        """Solve what the rows hold with PIQP, with this cycle's linear cost."""
        assert self._solver is not None
        try:
            if self._u_bar is not None:
                c = np.zeros(self.m + 1)
                c[: self.m] = -self._u_bar
                self._solver.update(c=c, G=self._G, h_u=self._h)
                self._solver_c_zero = False
            elif not self._solver_c_zero:
                self._solver.update(c=np.zeros(self.m + 1), G=self._G, h_u=self._h)
                self._solver_c_zero = True
            else:
                self._solver.update(G=self._G, h_u=self._h)
            status = self._solver.solve()
        except Exception as exc:  # PIQP raises on invalid data; the control loop must not
            return self._failed(f"solver error: {exc}", M, t0)
        elapsed = time.perf_counter() - t0
        if status != piqp.PIQP_SOLVED:
            return self._failed(str(status).split(".")[-1].lower(), M, t0, elapsed)
        res = self._solver.result
        z = res.x
        y = res.z_u  # a new array: its rows' part is this result's own
        zl = z.tolist()
        if M:
            f = self._fixed
            lam = y[f : f + M]
            lam_l = lam.tolist()
            tol = self.active_tol
            # slack = h - G z per row; a CBF row's slack column holds 0, which adds a zero
            if self.m == 2:
                z0, z1 = zl[0], zl[1]
                gx, gy = self._cbf_G
                active_l = [lr > tol or hr - (g0 * z0 + g1 * z1)
                            <= tol * (hr if hr > 1.0 else -hr if hr < -1.0 else 1.0)
                            for g0, g1, hr, lr in zip(gx, gy, self._cbf_h, lam_l,
                                                      strict=True)]  # fmt: skip
            else:
                active_l = []
                for row, hr, lr in zip(zip(*self._cbf_G, strict=True), self._cbf_h, lam_l,
                                       strict=True):  # fmt: skip
                    Gz = 0.0
                    for gi, zi in zip(row, zl, strict=False):
                        Gz += gi * zi
                    active_l.append(hr - Gz <= tol * max(1.0, abs(hr)) or lr > tol)
            active = np.array(active_l)
        else:
            lam, active = _NO_ROWS, _NO_ACTIVE
        return QpResult(u=z[: self.m], delta=zl[self.m], success=True,
                        status="solved", lambda_clf=float(y[0]), lambda_cbf=lam, active=active,
                        solve_time_s=elapsed)  # fmt: skip

    def _failed(self, why: str, M: int, t0: float, elapsed: float | None = None) -> QpResult:
        """A safe stop that says why. With no solution ``u*`` there is no active set, so
        every row is reported active: detection then takes every constraint within its
        lookahead ``rho`` (eq. 24 without the activity test). That is the cautious
        reading: a robot stopped among near constraints is reported as the deadlock it
        most likely is (with shaping off, PIQP runs out of iterations on ~1-6% of the
        cycles of deadlocked circle20 fleets), not as completely free."""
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
