"""One robot's deadlock-aware controller: CLF-MCBF-QP (eq. 6) + detection + shaping.

Each cycle (Fig. 6): build the CBF rows from the observation, solve eq. (6) with the
current CLF shape, classify the deadlock risk from the active constraints (Sec. IV-B),
then let the CLF shaping module (Algorithm 1) update the shape. After a weak-deadlock
escape the QP is solved again with the new shape so the command of this very cycle
already leaves the deadlock region. With method ``cbf-cd`` (``config.disturbance``) no
shape changes: a weak deadlock switches on the consistent disturbance of eq. (25)
instead and the QP is solved again with it (:mod:`.disturbance`).

Supported models: ``n = 2`` single integrator ``p_dot = u``; ``n = 3`` holonomic base
``[p_dot, theta_dot] = [R(theta) u_xy, omega]`` with the input in the body frame. For
both ``f = 0`` and ``G = g g^T = I``. The CLF lives on the position coordinates (its
error ``e`` has ``k = 2`` entries); detection and shaping act on the projections of all
forces onto those coordinates, which is necessary for the full-state condition (8).

A disc robot in the plane among discs and the workspace bounds (``n = k = 2``, the
common case) takes :meth:`Controller._planar_cycle`, which builds the rows, the QP's data
and the detection in Python floats, where a handful of rows would cost more as arrays;
its arithmetic is the array code's, term for term, so its outputs are the same bit for
bit (``_PLANAR = False`` runs the array code, for the tests that compare the two).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from . import barriers, cone, disturbance, geometry, shaping
from .config import ControllerConfig
from .detection import Detection, classify, detect, lookahead_set, stabilizing_terms
from .qp import ClfMcbfQp, QpResult
from .shaping import (
    EscapeParams,
    P_of,
    canonical,
    cayley_step,
    escape,
    hat,
    max_shape_angle,
    rebound_rates,
    rotation_2d,
    so_basis,
    user_rotation,
    virtual_cbf_rates,
    virtual_cbf_rates_planar,
)
from .stall import StallMonitor, StallParams
from .types import (
    BarrierKind,
    BarrierRows,
    ControlOutput,
    Neighbours,
    Observation,
    Obstacles,
    Polygon,
    RiskLevel,
)

FloatArray = NDArray[np.float64]


def circle_polygon(cx: float, cy: float, r: float, sides: int = 12) -> Polygon:
    """A regular polygon circumscribing the circle (so avoiding it avoids the circle)."""
    ang = 2 * math.pi * (np.arange(sides) + 0.5) / sides
    R = r / math.cos(math.pi / sides)
    return Polygon(np.column_stack([cx + R * np.cos(ang), cy + R * np.sin(ang)]))


_PLANAR = True
"""Take :meth:`Controller._planar_cycle` where it applies (``False``: the array code, for
testing; the two give the same outputs bit for bit)."""

_NEG_WALL_NORMALS = np.negative(barriers.WALL_NORMALS).T.tolist()
"""The two columns of ``-grad_h`` of the four walls' rows (:func:`barriers.workspace_bounds`),
as the QP holds them."""

OVERLAP_SPEED_SHARE = 0.5
"""Share of the speed bound at which robots already overlapping are driven apart."""


def overlap_rhs(rhs: FloatArray, Lgh: FloatArray, h: FloatArray, speed: float) -> FloatArray:
    """The right-hand sides of eq. (6c), ``-L_g h u <= rhs``, with every row already
    violated (``h < 0``: bodies overlapping, as a rogue command or a collision leaves
    them) asking for no more than the speed bound allows.

    For ``h < 0``, ``alpha(h) > 0`` demands ``L_g h u >= -alpha(h)``: separation at a rate
    that grows with the overlap while ``|L_g h|`` (for a disc pair the centre distance)
    shrinks, so a deep overlap makes the QP infeasible and the robots stand still for
    good. Each such row instead demands ``L_g h u >= min(-alpha(h), c |L_g h| speed)``
    with ``c`` = :data:`OVERLAP_SPEED_SHARE` (``|.|`` over the translational inputs):
    the robot moves apart along ``grad h`` at ``c * speed`` or faster, which the speed
    bound allows, until ``h >= 0`` and eq. (6c) holds as written. Rows with ``h >= 0``
    are unchanged. [M] in, [M] out.
    """
    reach = OVERLAP_SPEED_SHARE * speed * np.linalg.norm(Lgh[:, :2], axis=1)
    return np.where(h < 0.0, np.maximum(rhs, -reach), rhs)


def _recovery_speed(config: ControllerConfig) -> float | None:
    """The translational speed every direction allows [m/s] (``None``: unbounded)."""
    bounds = [] if config.v_max is None else [config.v_max]
    if config.u_max is not None:
        bounds += list(config.u_max[:2])
    return min(bounds) if bounds else None


class Controller:
    """The controller object of one robot. ``step`` never raises."""

    def __init__(self, config: ControllerConfig, n: int = 2, k: int = 2) -> None:
        if n not in (2, 3):
            raise ValueError(f"state dimension n must be 2 or 3, got {n}")
        self.config = config
        self.n = n
        self.k = k
        self._qp = ClfMcbfQp(
            m=n,
            p=config.p,
            v_max=config.v_max,
            polygon_sides=config.speed_limit_polygon,
            u_max=config.u_max,
            active_tol=config.active_tol,
        )
        self._alpha = config.alpha_gain.as_array()
        self._alpha_l = self._alpha.tolist()
        self._rho_l = config.rho.as_array().tolist()
        self._planar = n == 2 and k == 2 and config.body.footprint is None
        """Whether a cycle among discs may take :meth:`_planar_cycle` (a disc robot in the
        plane, single integrator)."""
        self._recovery_speed = _recovery_speed(config)
        self._rho = config.rho.as_array()
        self._basis = so_basis(k)
        s_r = list(config.user_s) + [1.0] * (k - len(config.user_s))
        self.Q_r = user_rotation(k, config.user_theta)
        self.s_r = np.array(s_r[:k], dtype=float)
        self._prm = EscapeParams(
            D0=config.D0,
            mu=config.mu,
            zeta=config.zeta,
            overshoot=math.radians(config.escape_overshoot_deg),
            max_angle=max_shape_angle(config.s_min, config.s_max),
            s_min=config.s_min,
            s_max=config.s_max,
        )
        self._zero_k = np.zeros(k)
        self._zero_k.flags.writeable = False
        self._theta_r = config.user_theta
        self._s_r2 = (float(self.s_r[0]), float(self.s_r[-1]))
        self._Q_r_l = self.Q_r.tolist()
        self._user_P_is_I = k == 2 and P_of(self.Q_r, self.s_r).tolist() == [[1.0, 0.0],
                                                                             [0.0, 1.0]]
        """Whether the user's shape has ``P = I`` (then ``P e = e`` needs no product)."""
        fp = config.body.footprint
        self._footprint_R = geometry.bounding_radius(fp) if fp is not None else 0.0
        self._disc_kinds = np.array([BarrierKind.ROBOT, BarrierKind.OBSTACLE], dtype=np.int8)
        self._row_kinds = np.array([BarrierKind.ROBOT, BarrierKind.OBSTACLE, BarrierKind.BOUNDS],
                                   dtype=np.int8)  # fmt: skip
        self._kinds_cache: dict[tuple[int, ...], NDArray[np.int8]] = {}
        """Row kinds of ``K`` robots then ``C`` circles, per ``(K, C)``, and then the
        bounds' four, per ``(K, C, walls)`` (read-only)."""
        self._no_rows = BarrierRows.empty(n)
        self._empty_cone = cone.Cone(np.zeros((0, k)))
        self._eye2 = np.eye(2)
        self._eye2.flags.writeable = False
        self._P_cache: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self.stall = StallMonitor(StallParams(window_s=config.stall_window_s,
                                              margin_m=config.stall_margin_m))
        """Whether this robot makes progress on its task (:mod:`.stall`), on the
        controller's own clock ``time_s``."""
        self.phi_a = False
        """Whether this cycle's command carries the consistent disturbance (``phi_a`` of
        eq. 25; method ``cbf-cd`` only)."""
        self.time_s = 0.0
        self._static_only = False
        """Whether this cycle's lookahead set ``H_rho`` holds no robot row."""
        """Time the controller has been stepped [s] (the sum of the steps' ``dt``)."""
        self.reset()

    def _set_shape(self, Q: FloatArray, s: FloatArray) -> None:
        """The CLF shape ``(Q, S)`` (eq. 29), frozen: outputs share it instead of copying,
        and ``P`` is computed once per shape."""
        Q.flags.writeable = False
        s.flags.writeable = False
        self.Q, self.s = Q, s

    def reset(self) -> None:
        """Back to the user's CLF shape."""
        self._set_shape(self.Q_r.copy(), self.s_r.copy())
        self._user_shape = True
        self._hold = 0
        """Cycles for which a weak deadlock still keeps the last escape's shape while it
        moves the robot (``escape_hold_cycles``)."""

    # -- model -------------------------------------------------------------------------
    def _g(self, x: FloatArray) -> FloatArray:
        if self.n == 2:
            return self._eye2
        c, s = math.cos(float(x[2])), math.sin(float(x[2]))
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    # -- constraints -------------------------------------------------------------------
    def rows(self, obs: Observation) -> BarrierRows:
        """All CBF rows of this cycle (eq. 6c): robots, obstacles, links, bounds."""
        cfg, x, n = self.config, obs.x, self.n
        body = cfg.body
        parts: list[BarrierRows] = []
        nb = obs.neighbours
        ob = obs.obstacles
        if body.footprint is None:
            C = ob.circles.shape[0]
            if not ob.polygons and not obs.links.shape[0]:
                return self._disc_rows(x, nb, ob)
            if nb.count and C:  # one fused pass over robots and circles
                K = nb.count
                kinds = self._kinds_cache.get((K, C))
                if kinds is None:
                    kinds = self._kinds_cache[K, C] = np.repeat(self._disc_kinds, (K, C))
                    kinds.flags.writeable = False
                d = np.empty(K + C)
                d[:K] = nb.radii
                d[K:] = ob.circles[:, 2]
                d += body.radius
                parts.append(barriers.discs(
                    x, np.concatenate([nb.positions, ob.circles[:, :2]]), d, kinds))
            elif nb.count:
                parts.append(barriers.robot_discs(x, nb.positions, nb.radii + body.radius))
            elif C:
                parts.append(barriers.circle_obstacles(x, ob.circles, body.radius))
            if ob.polygons:
                parts.append(barriers.polygon_obstacles(x, ob.polygons, body.radius))
        else:
            if nb.count:
                others = []
                for j in range(nb.count):
                    fp = nb.footprints[j] if nb.footprints is not None else None
                    if fp is None:
                        px, py = nb.positions[j]
                        others.append(circle_polygon(float(px), float(py), float(nb.radii[j])))
                    else:
                        pose = np.array([*nb.positions[j], nb.headings[j]])
                        others.append(geometry.place(fp, pose))
                robots = barriers.polygon_robot(x, body.footprint, others, BarrierKind.ROBOT)
                if nb.margins is not None and nb.footprints is not None:
                    m = np.where([fp is not None for fp in nb.footprints], nb.margins, 0.0)
                    robots = BarrierRows(h=robots.h - m, grad_h=robots.grad_h, kind=robots.kind)
                parts.append(self._rotation_robust(robots))
            obstacles = [circle_polygon(float(c[0]), float(c[1]), float(c[2]))
                         for c in ob.circles] + list(ob.polygons)
            if obstacles:
                parts.append(self._rotation_robust(
                    barriers.polygon_robot(x, body.footprint, obstacles, BarrierKind.OBSTACLE)))
        if obs.links.shape[0]:
            parts.append(barriers.connectivity(x, obs.links, cfg.R_c))
        if ob.bounds is not None and self._near_walls(x, ob.bounds):
            parts.append(barriers.workspace_bounds(x, ob.bounds, body.radius))
        return BarrierRows.stack(parts, n)

    def _disc_rows(self, x: FloatArray, nb: Neighbours, ob: Obstacles) -> BarrierRows:
        """:meth:`rows` of a disc robot among discs (robots, circles) and the bounds alone:
        the rows of :meth:`_planar_rows` as arrays, in the order and with the values of
        :func:`barriers.discs` followed by :func:`barriers.workspace_bounds`."""
        Gx, Gy, h, _, K, C = self._planar_rows(float(x[0]), float(x[1]), nb, ob)
        M = len(h)
        if M == 0:
            return self._no_rows
        walls = M > K + C
        kinds = self._kinds_cache.get((K, C, walls))
        if kinds is None:
            kinds = np.repeat(self._row_kinds, (K, C, 4 if walls else 0))
            kinds.flags.writeable = False
            self._kinds_cache[K, C, walls] = kinds
        grad = np.zeros((M, self.n))
        grad[:, 0] = Gx
        grad[:, 1] = Gy
        np.negative(grad[:, :2], out=grad[:, :2])  # the QP's rows hold -grad_h
        return BarrierRows(h=np.array(h), grad_h=grad, kind=kinds)

    def _near_walls(self, x: FloatArray, bounds: tuple[float, float, float, float]) -> bool:
        """Whether a wall of ``bounds`` is within the sensing radius: walls are sensed like
        obstacles."""
        return self._near_walls_xy(float(x[0]), float(x[1]), bounds)

    def _near_walls_xy(self, px: float, py: float,
                       bounds: tuple[float, float, float, float]) -> bool:  # fmt: skip
        """:meth:`_near_walls` for the robot at ``(px, py)``."""
        x0, y0, x1, y1 = bounds
        return (min(px - x0, x1 - px, py - y0, y1 - py) - self.config.body.radius
                <= self.config.sensing_radius)  # fmt: skip

    def _rotation_robust(self, rows: BarrierRows) -> BarrierRows:
        """Polygon rows made safe for any turn rate (Sec. VIII-A footprints).

        The signed distance between polygons has kinks in the heading, where a numerical
        ``dh/dtheta`` flips sign from one cycle to the next and lets the robot buy
        clearance by turning while it drives in. Turning by ``omega`` moves no point of
        the footprint faster than ``R |omega|`` (``R`` its bounding radius), so
        ``dh/dt >= grad_p h . v - R |omega|``; each row becomes the pair
        ``grad_p h . v +- R omega >= -alpha(h)``, which together imply that bound.
        """
        if rows.count == 0 or self.n < 3:
            return rows
        g = np.repeat(rows.grad_h, 2, axis=0)
        g[0::2, 2] = self._footprint_R
        g[1::2, 2] = -self._footprint_R
        return BarrierRows(h=np.repeat(rows.h, 2), grad_h=g, kind=np.repeat(rows.kind, 2))

    # -- one cycle ---------------------------------------------------------------------
    def _P(self) -> FloatArray:
        """``P = Q S Q^T`` of the current shape (eq. 29), computed once per shape: ``Q``
        and ``s`` are only ever replaced, never changed in place."""
        cached = self._P_cache
        if cached is None or cached[0] is not self.Q or cached[1] is not self.s:
            cached = self._P_cache = (self.Q, self.s, P_of(self.Q, self.s))
        return cached[2]

    def _clf(self, e: FloatArray, g: FloatArray) -> tuple[FloatArray, float, FloatArray]:
        """``grad_V = P e`` (eq. 30), ``gamma(V)`` and ``L_g V`` of the current shape."""
        Pe = self._P() @ e
        gamma_V = self.config.gamma(0.5 * float(e @ Pe))
        if self.n == self.k:
            LgV = Pe if self.n == 2 else Pe @ g
        else:
            grad_V = np.zeros(self.n)
            grad_V[: self.k] = Pe
            LgV = grad_V @ g
        return Pe, gamma_V, LgV

    def _solve(self, obs: Observation, g: FloatArray, rows: BarrierRows, Lgh: FloatArray,
               rhs: FloatArray) -> tuple[QpResult, FloatArray, float]:
        Pe, gamma_V, LgV = self._clf(obs.e, g)
        res = self._qp.solve(LgV, gamma_V, Lgh, rhs, obs.u_bar)
        return res, Pe, gamma_V

    def step(self, obs: Observation, dt: float | None = None) -> ControlOutput:
        """Compute this cycle's command and diagnostics; ``dt`` [s] advances the shape."""
        t0 = time.perf_counter()
        dt = self.config.dt if dt is None else dt
        self.phi_a = False
        try:
            return self._step(obs, dt, t0)
        except Exception as exc:  # the control loop must never raise: stop safely
            return self._stop(f"controller error: {exc!r}", t0)
        finally:
            self.time_s += dt

    def _stop(self, why: str, t0: float) -> ControlOutput:
        """A safe stop (zero command) that says why."""
        return ControlOutput(
            u=np.zeros(self.n), success=False, status=why, delta=0.0,
            risk=RiskLevel.COMPLETELY_FREE, D=math.inf, Q=self.Q.copy(), s=self.s.copy(),
            active=np.zeros(0, dtype=np.int64), n_constraints=0, solve_time_s=0.0,
            cycle_time_s=time.perf_counter() - t0, stalled=self.stall.stalled,
            stall_s=self._stall_s(),
        )

    def _step(self, obs: Observation, dt: float, t0: float) -> ControlOutput:
        """Solve eq. (6), classify the risk (Sec. IV-B), then shape the CLF (Algorithm 1).

        In a weak deadlock the shape jumps to an escape (lines 3-16) and the QP is solved
        again with it. An escape leaves the cone of this cycle's active constraints; the
        new shape can make a constraint active that was not, and the next cycle's escape
        from that cone can turn back: robots then alternate between two shapes every
        cycle, their commands reversing (the discrete-time loop of an instantaneous
        rule). With ``escape_hold_cycles`` > 0, for that many cycles after an escape a
        weak deadlock keeps the escaped shape while the QP still moves the robot (faster
        than ``escape_stall_share * v_max``); a stalled robot escapes anew. The default,
        0, is Algorithm 1 as written: Table II's outcomes were measured with it, and a
        hold trades them for smoother motion (``bench/RESULTS.md``, Navigation).
        """
        cfg, k = self.config, self.k
        x, e = np.asarray(obs.x, dtype=float), np.asarray(obs.e, dtype=float)
        if x.shape != (self.n,) or e.shape != (k,):
            return self._stop(f"observation has x {x.shape}, e {e.shape}; want ({self.n},), "
                              f"({k},)", t0)
        xl, el = x.tolist(), e.tolist()
        if not math.isfinite(sum(xl) + sum(el)):
            return self._stop("non-finite state or task error", t0)
        ee = el[0] * el[0] + el[1] * el[1] if k == 2 else float(e @ e)
        err = math.sqrt(ee)
        was_acting = self._stall_s() >= cfg.stall_act_s
        self.stall.update(self.time_s, err if obs.progress_m is None else obs.progress_m,
                          obs.done or err <= cfg.detect_min_error)
        stall_s = self._stall_s()
        if cfg.shaping and stall_s >= cfg.stall_act_s and not was_acting:
            self.reset()  # the shapes of this episode did not help: start from the user's
        g = self._eye2 if self.n == 2 else self._g(x)
        ob = obs.obstacles
        det: Detection | None  # None: completely deadlock-free (Sec. IV-B, item 1)
        if (self._planar and _PLANAR and not ob.polygons and not obs.links.shape[0]
                and not cfg.disturbance):
            res, Pe, M, det, active = self._planar_cycle(obs, xl, e, el, ee)
            first = res
        else:
            rows = self.rows(obs)
            M = rows.count
            Lgh = rows.grad_h if self.n == 2 else rows.grad_h @ g  # integrator: g = I
            rhs = self._alpha[rows.kind] * rows.h
            if obs.planned:
                rhs *= cfg.planned_alpha_scale  # the plan orders the lane (ControllerConfig)
            if self._recovery_speed is not None and (rows.h < 0.0).any():
                rhs = overlap_rhs(rhs, Lgh, rows.h, self._recovery_speed)
            res, Pe, gamma_V = self._solve(obs, g, rows, Lgh, rhs)
            det = self._detect(obs, rows, res, Pe, gamma_V, g, e, ee)
            first = None
        solve_time = res.solve_time_s

        risk = RiskLevel.COMPLETELY_FREE if det is None else det.risk
        if cfg.shaping and obs.planned:
            if not self._user_shape:
                self.reset()  # the plan's vertices are reached with the user's shape
        elif cfg.shaping:
            held, self._hold = self._hold, max(self._hold - 1, 0)
            if risk == RiskLevel.WEAK_DEADLOCK and not (obs.routed and self._static_only):
                assert det is not None
                # a held shape that still moves the robot is kept; otherwise escape
                new = None if held > 0 and self._moving(res.u) else escape(det, e, self._prm)
                if new is not None:
                    self._set_shape(*canonical(new[0], new[1], self.Q_r, self.s_r))
                    self._user_shape = False
                    self._hold = cfg.escape_hold_cycles
                    _, gamma_V, LgV = self._clf(e, g)
                    res = self._qp.resolve_clf(LgV, gamma_V)  # same CBF rows, new shape
                    solve_time += res.solve_time_s
            elif risk != RiskLevel.STRONG_DEADLOCK:
                self._shape_step(det, e, dt)
        elif cfg.disturbance:
            res = self._disturb(obs, det or self._free(Pe), g, Lgh, rhs, res)
            solve_time += res.solve_time_s if self.phi_a else 0.0
        if res is not first:
            active = res.active.nonzero()[0]
        return ControlOutput(
            u=res.u, success=res.success, status=res.status, delta=res.delta, risk=risk,
            D=math.inf if det is None else det.D, Q=self.Q, s=self.s, active=active,
            n_constraints=M, solve_time_s=solve_time,
            cycle_time_s=time.perf_counter() - t0, stalled=self.stall.stalled, stall_s=stall_s,
        )

    def _planar_cycle(self, obs: Observation, xl: list[float], e: FloatArray,
                      el: list[float], ee: float,
                      ) -> tuple[QpResult, FloatArray, int, Detection | None,
                                 NDArray[np.int64]]:  # fmt: skip
        """Rows, QP and detection of a disc robot in the plane among discs (and the
        bounds), in floats: the same rows in the same order, the same arithmetic as
        :meth:`rows`, eq. (6) and :meth:`_detect`, without the arrays in between (the
        common case, every cycle). Returns the QP's answer, ``P e``, the number of CBF
        rows, the detection (``None``: completely free) and the QP's active rows."""
        cfg = self.config
        Gx, Gy, h, rhs, K, C = self._planar_rows(xl[0], xl[1], obs.neighbours, obs.obstacles)
        M = len(h)
        KC = K + C
        if obs.planned:
            scale = cfg.planned_alpha_scale  # the plan orders the lane (ControllerConfig)
            rhs = [v * scale for v in rhs]
        if self._recovery_speed is not None and M and min(h) < 0.0:
            share = OVERLAP_SPEED_SHARE * self._recovery_speed  # overlap_rhs in floats
            rhs = [max(r, -(share * math.sqrt(gx * gx + gy * gy))) if hv < 0.0 else r
                   for r, gx, gy, hv in zip(rhs, Gx, Gy, h, strict=True)]
        e0, e1 = el
        if (self._user_shape and self._user_P_is_I and (e0 or math.copysign(1.0, e0) > 0.0)
                and (e1 or math.copysign(1.0, e1) > 0.0)):  # no -0.0, which I @ e may turn +0.0
            Pe, Pel = e, el  # P = I: P e is e, entry for entry
        else:
            Pe = self._P() @ e
            Pel = Pe.tolist()
        V = 0.5 * (e0 * Pel[0] + e1 * Pel[1])
        gamma_V = cfg.gamma_gain * max(V, 0.0) ** cfg.gamma_power  # ControllerConfig.gamma
        res = self._qp.solve_planar(Pel, gamma_V, [Gx, Gy], rhs, obs.u_bar)
        active = res.active.nonzero()[0]
        # detection (Sec. IV-B), as _detect
        if not M or gamma_V <= 0.0 or ee <= cfg.detect_min_error ** 2:
            return res, Pe, M, None, active
        rhoR, rhoO, _, rhoB = self._rho_l
        idx = [i for i in active.tolist()
               if h[i] <= (rhoR if i < K else rhoO if i < KC else rhoB)]  # H_rho (eq. 24)
        if not idx:
            return res, Pe, M, None, active
        self._static_only = idx[0] >= K  # robot rows come first
        grad_H = [[-Gx[i], -Gy[i]] for i in idx]
        if obs.u_bar is None:  # f = 0 and no nominal input: q1 = 0 (eq. 32)
            q1 = self._zero_k
        else:
            f_gubar = (self._eye2 @ np.asarray(obs.u_bar, dtype=float))[:2]
            q1, _ = stabilizing_terms(Pe, f_gubar, None, cfg.p, gamma_V)
        return res, Pe, M, classify(cone.Cone.planar(grad_H), q1, Pe - q1, e), active

    def _planar_rows(self, px: float, py: float, nb: Neighbours, ob: Obstacles,
                     ) -> tuple[list[float], list[float], list[float], list[float], int,
                                int]:  # fmt: skip
        """The rows of :meth:`_disc_rows` for a robot at ``(px, py)`` in floats: the two
        columns of ``-grad_h`` [M] (the QP's rows ``-L_g h``, eq. 6c), ``h`` [M],
        ``alpha(h)`` [M], and the number of robot and circle rows (then come the four
        walls', if near)."""
        radius = self.config.body.radius
        Gx: list[float] = []
        Gy: list[float] = []
        h: list[float] = []
        rhs: list[float] = []
        aR, aO, _, aB = self._alpha_l
        positions = nb.positions.tolist()
        K = len(positions)
        if K:
            for (cx, cy), r in zip(positions, nb.radii.tolist(), strict=True):
                dx, dy = px - cx, py - cy
                r2 = dx * dx + dy * dy
                d = r + radius
                hv = (r2 - d * d) * 0.5
                h.append(hv)
                rhs.append(aR * hv)
                Gx.append(-dx if r2 else -1.0)  # on a centre: direction +x (_radial)
                Gy.append(-dy)
        circles = ob.circles.tolist()
        for cx, cy, r in circles:
            dx, dy = px - cx, py - cy
            r2 = dx * dx + dy * dy
            d = r + radius
            hv = (r2 - d * d) * 0.5
            h.append(hv)
            rhs.append(aO * hv)
            Gx.append(-dx if r2 else -1.0)
            Gy.append(-dy)
        if ob.bounds is not None:
            x0, y0, x1, y1 = ob.bounds
            if not (min(px - x0, x1 - px, py - y0, y1 - py) - radius
                    <= self.config.sensing_radius):  # fmt: skip
                return Gx, Gy, h, rhs, K, len(circles)  # no wall near (_near_walls)
            walls = [px - x0 - radius, py - y0 - radius, x1 - px - radius, y1 - py - radius]
            h += walls
            rhs += [aB * hv for hv in walls]
            Gx += _NEG_WALL_NORMALS[0]
            Gy += _NEG_WALL_NORMALS[1]
        return Gx, Gy, h, rhs, K, len(circles)

    def _disturb(self, obs: Observation, det: Detection, g: FloatArray, Lgh: FloatArray,
                 rhs: FloatArray, res: QpResult) -> QpResult:
        """Method ``cbf-cd``: eq. (25) solved again with ``u_bar + u_a`` when ``phi_a``
        (:mod:`.disturbance`); this cycle's CBF rows and CLF shape are unchanged."""
        cfg = self.config
        self.phi_a = disturbance.selection(det.risk, self.stall.stalled,
                                           on_stall=cfg.disturbance_on_stall)
        if not self.phi_a:
            return res
        u_a = disturbance.consistent_disturbance(obs.e, cfg.disturbance_speed)
        _, gamma_V, LgV = self._clf(np.asarray(obs.e, dtype=float), g)
        return self._qp.solve(LgV, gamma_V, Lgh, rhs,
                              disturbance.nominal_input(obs.u_bar, u_a, g))

    def _stall_s(self) -> float:
        """How long the robot has been stalled [s] (0 when it is not)."""
        started = self.stall.started_s
        return 0.0 if started is None else self.time_s - started

    def _moving(self, u: FloatArray) -> bool:
        """Whether the QP's answer ``u`` moves the robot faster than
        ``escape_stall_share * v_max`` (its translational part)."""
        vx, vy = float(u[0]), float(u[1])
        return math.sqrt(vx * vx + vy * vy) > self.config.escape_stall_share * self.config.v_max

    def _detect(self, obs: Observation, rows: BarrierRows, res: QpResult, Pe: FloatArray,
                gamma_V: float, g: FloatArray, e: FloatArray, ee: float) -> Detection:
        """Sec. IV-B for this cycle's QP answer ``res``; ``ee`` is ``e @ e``."""
        k = self.k
        if rows.count == 0 or gamma_V <= 0.0 or ee <= self.config.detect_min_error ** 2:
            return self._free(Pe)
        if not res.active.any():  # no active constraint, so none in H_rho (eq. 24)
            return self._free(Pe)
        idx = lookahead_set(rows.h, self._rho[rows.kind], res.active)
        if idx.shape[0] == 0:
            return self._free(Pe)
        self._static_only = not bool((rows.kind[idx] == BarrierKind.ROBOT).any())
        grad_H = rows.grad_h[idx, :k]
        if obs.u_bar is None:  # f = 0 and no nominal input: q1 = 0 (eq. 32)
            return detect(Pe, self._zero_k, grad_H, e)
        f_gubar = (g @ np.asarray(obs.u_bar, dtype=float))[:k]
        q1, _ = stabilizing_terms(Pe, f_gubar, None, self.config.p, gamma_V)
        return detect(Pe, q1, grad_H, e)

    def _free(self, Pe: FloatArray) -> Detection:
        """Completely deadlock-free: ``|H_rho| = 0`` (Sec. IV-B, item 1)."""
        return Detection(RiskLevel.COMPLETELY_FREE, math.inf, self._zero_k, Pe,
                         self._empty_cone.A, self._empty_cone.boundary, self._empty_cone)

    def _shape_step(self, det: Detection | None, e: FloatArray, dt: float) -> None:
        """Algorithm 1, lines 19-27: rebound, guarded by the virtual CBF when restricted
        (``det`` ``None``: completely free)."""
        cfg = self.config
        free = det is None or det.risk == RiskLevel.COMPLETELY_FREE
        if free and self._at_user_shape():
            return
        if free and self.k == 2:
            self._rebound_2d(dt)
            return
        assert det is not None
        if self.k == 2 and shaping._FAST_2D and _PLANAR:
            self._guarded_rebound_2d(det, e, dt)
            return
        omega, sdot = rebound_rates(self.Q, self.s, self.Q_r, self.s_r, cfg.k_rebound,
                                    self._basis)
        if det.risk == RiskLevel.RESTRICTED_FREE and float(np.linalg.norm(e)) > 1e-9:
            omega, sdot, _ = virtual_cbf_rates(det, self.Q, self.s, e, omega, sdot,
                                               D0=cfg.D0, beta=cfg.beta, basis=self._basis)
        z = np.concatenate([omega, sdot])
        nz = float(np.linalg.norm(z))
        if nz > cfg.max_shape_rate:
            z *= cfg.max_shape_rate / nz
        if not np.any(z):
            return
        nw = omega.shape[0]
        self._set_shape(cayley_step(self.Q, hat(z[:nw], self._basis, self.k), dt),
                        np.clip(self.s + dt * z[nw:], cfg.s_min, cfg.s_max))
        self._user_shape = False
        if free:
            self._snap_if_rebounded()

    def _guarded_rebound_2d(self, det: Detection, e: FloatArray, dt: float) -> None:
        """:meth:`_shape_step` of a 2-D shape that is not completely free, in floats: the
        rebound rates of :func:`shaping.rebound_rates`, guarded by the virtual CBF of
        eq. (43) when restricted, capped at ``max_shape_rate``, the same arithmetic in the
        same order (the rotation by ``Q R(omega dt)`` as :func:`shaping.cayley_step`)."""
        cfg = self.config
        kr = cfg.k_rebound
        (a00, a01), (a10, a11) = self.Q.tolist()
        (b00, _), (b10, _) = self._Q_r_l
        s0, s1 = self.s.tolist()
        r0, r1 = self._s_r2
        # the angle of Q^T Q_r (shaping._rotation_log_vec)
        om = kr * math.atan2(a01 * b00 + a11 * b10, a00 * b00 + a10 * b10)
        d1, d2 = -kr * (s0 - r0), -kr * (s1 - r1)
        if det.risk == RiskLevel.RESTRICTED_FREE:
            e0, e1 = e.tolist()
            if math.sqrt(e0 * e0 + e1 * e1) > 1e-9:
                om, d1, d2, _ = virtual_cbf_rates_planar(det, self.Q, self.s, e, om, d1, d2,
                                                         D0=cfg.D0, beta=cfg.beta)
        nz = math.sqrt(om * om + d1 * d1 + d2 * d2)
        if nz > cfg.max_shape_rate:
            f = cfg.max_shape_rate / nz
            om, d1, d2 = om * f, d1 * f, d2 * f
        if om == 0.0 and d1 == 0.0 and d2 == 0.0:
            return
        # hat(omega)[1, 0] is 0 + omega (so -0.0 turns +0.0, as in the array code)
        self._set_shape(self.Q @ rotation_2d((0.0 + om) * dt),
                        np.array([min(max(s0 + dt * d1, cfg.s_min), cfg.s_max),
                                  min(max(s1 + dt * d2, cfg.s_min), cfg.s_max)]))
        self._user_shape = False

    def _rebound_2d(self, dt: float) -> None:
        """The rebound of a 2-D shape ``(theta, s1, s2)`` in scalar arithmetic.

        Same law as :func:`shaping.rebound_rates` (rates ``k (ref - current)``, capped at
        ``max_shape_rate``), without array overhead: it runs on most free cycles.
        """
        cfg = self.config
        kr = cfg.k_rebound
        th = math.atan2(self.Q[1, 0], self.Q[0, 0])
        om = kr * math.remainder(self._theta_r - th, 2.0 * math.pi)
        s1, s2 = float(self.s[0]), float(self.s[1])
        d1, d2 = -kr * (s1 - self._s_r2[0]), -kr * (s2 - self._s_r2[1])
        nz = math.sqrt(om * om + d1 * d1 + d2 * d2)
        if nz == 0.0:
            return
        if nz > cfg.max_shape_rate:
            f = cfg.max_shape_rate / nz
            om, d1, d2 = om * f, d1 * f, d2 * f
        th += om * dt
        c, sn = math.cos(th), math.sin(th)
        self._set_shape(np.array([[c, -sn], [sn, c]]),
                        np.array([min(max(s1 + d1 * dt, cfg.s_min), cfg.s_max),
                                  min(max(s2 + d2 * dt, cfg.s_min), cfg.s_max)]))
        self._user_shape = False
        self._snap_if_rebounded()

    def _snap_if_rebounded(self) -> None:
        """Rebound complete (within 1e-3 in every shape entry): exactly the user's shape."""
        if self.k == 2:  # in floats
            (a00, a01), (a10, a11) = self.Q.tolist()
            (b00, b01), (b10, b11) = self._Q_r_l
            s0, s1 = self.s.tolist()
            if (max(abs(a00 - b00), abs(a01 - b01), abs(a10 - b10), abs(a11 - b11)) < 1e-3
                    and max(abs(s0 - self._s_r2[0]), abs(s1 - self._s_r2[1])) < 1e-3):
                self.reset()
            return
        if (float(np.abs(self.Q - self.Q_r).max()) < 1e-3
                and float(np.abs(self.s - self.s_r).max()) < 1e-3):
            self.reset()

    def _at_user_shape(self) -> bool:
        """Whether the shape is exactly the user's: a flag set by :meth:`reset` and cleared
        by every shape change (comparing arrays each cycle costs more)."""
        return self._user_shape
