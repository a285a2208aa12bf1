"""Values exchanged between the controller and whoever runs it.

Everything here is plain data: frozen dataclasses over numpy arrays. Units are SI and
positions are in the world frame unless a field says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class RiskLevel(IntEnum):
    """The four deadlock risk levels of Sec. IV-B (Fig. 3)."""

    COMPLETELY_FREE = 0
    """``|H_rho| = 0``: no safety force is close enough to matter."""
    RESTRICTED_FREE = 1
    """``|H_rho| > 0`` and ``-F_V`` lies outside ``Cone(F_H_rho)``."""
    WEAK_DEADLOCK = 2
    """``-F_V`` inside the cone, the cone is not all of the space: escapable."""
    STRONG_DEADLOCK = 3
    """The cone covers the whole space: no stabilizing force can escape it."""

    @property
    def label(self) -> str:
        return _RISK_LABELS[self]


_RISK_LABELS = {
    RiskLevel.COMPLETELY_FREE: "completely_free",
    RiskLevel.RESTRICTED_FREE: "restricted_free",
    RiskLevel.WEAK_DEADLOCK: "weak_deadlock",
    RiskLevel.STRONG_DEADLOCK: "strong_deadlock",
}
RISK_LABELS: tuple[str, ...] = tuple(_RISK_LABELS[r] for r in RiskLevel)


class BarrierKind(IntEnum):
    """Constraint families; each may carry its own lookahead ``rho`` and ``alpha`` gain."""

    ROBOT = 0
    OBSTACLE = 1
    CONNECTIVITY = 2
    BOUNDS = 3


@dataclass(frozen=True, slots=True)
class BarrierRows:
    """A stack of ``M`` CBF constraints ``grad_h . (f + g u) + alpha(h) >= 0`` (eq. 6c).

    ``h`` [M], ``grad_h`` [M, n] gradients with respect to the robot's own state ``x``,
    ``kind`` [M] (``BarrierKind`` values). ``alpha`` is filled in by the controller from
    its configuration (extended class-K term per kind).
    """

    h: FloatArray
    grad_h: FloatArray
    kind: NDArray[np.int8]

    @property
    def count(self) -> int:
        return int(self.h.shape[0])

    @staticmethod
    def empty(n: int) -> BarrierRows:
        return BarrierRows(
            h=np.zeros(0), grad_h=np.zeros((0, n)), kind=np.zeros(0, dtype=np.int8)
        )

    @staticmethod
    def stack(rows: list[BarrierRows], n: int) -> BarrierRows:
        rows = [r for r in rows if r.count]
        if not rows:
            return BarrierRows.empty(n)
        if len(rows) == 1:
            return rows[0]
        return BarrierRows(
            h=np.concatenate([r.h for r in rows]),
            grad_h=np.concatenate([r.grad_h for r in rows], axis=0),
            kind=np.concatenate([r.kind for r in rows]),
        )


@dataclass(frozen=True, slots=True)
class Polygon:
    """A simple polygon, vertices [V, 2] counter-clockwise, in the frame named by its user."""

    vertices: FloatArray


@dataclass(frozen=True, slots=True)
class Obstacles:
    """Static obstacles in the world frame.

    ``circles`` [C, 3] rows ``(x, y, radius)``; ``polygons`` world-frame polygons;
    ``bounds`` the workspace rectangle, if the robot must stay inside one.
    """

    circles: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    polygons: tuple[Polygon, ...] = ()
    bounds: tuple[float, float, float, float] | None = None
    """Workspace rectangle ``(xmin, ymin, xmax, ymax)`` [m] the robot must stay inside."""


@dataclass(frozen=True, slots=True)
class Neighbours:
    """Other robots the controller must avoid (within sensing range).

    ``ids`` [K]; ``positions`` [K, 2] [m]; ``radii`` [K] disc radius [m] (for polygonal
    robots the radius of their bounding disc); ``headings`` [K] [rad];
    ``footprints``: body-frame polygons of the neighbours, or ``None`` for discs;
    ``margins`` [K] extra clearance [m] a polygonal robot keeps from each neighbour with a
    footprint (its barrier is the signed distance minus the margin); for a neighbour
    drawn as a disc the margin belongs in its radius.
    """

    ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    positions: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    radii: FloatArray = field(default_factory=lambda: np.zeros(0))
    headings: FloatArray = field(default_factory=lambda: np.zeros(0))
    footprints: tuple[Polygon | None, ...] | None = None
    margins: FloatArray | None = None

    @property
    def count(self) -> int:
        return int(self.positions.shape[0])


@dataclass(frozen=True, slots=True)
class Observation:
    """What one robot knows at the start of a control cycle.

    ``x`` own state [n]: ``[px, py]`` for the integrator or ``[px, py, theta]`` for the
    holonomic base. ``e`` the task's control error [k] in the position coordinates (the
    paper's ``x`` of eq. 29: ``p - p_d`` for navigation, eqs. 47-48 for formations,
    the stand-off error for the workshop). ``u_bar`` optional nominal input [m].
    ``links`` [L, 2] positions of graph neighbours whose distance must stay below the
    communication radius (connectivity CBFs, eq. 49b). ``done`` whether the task counts
    as done (the stall monitor then counts no stall); ``progress_m`` what the stall
    monitor watches when it is not ``||e||`` (a routed navigation's route length) [m];
    ``routed`` whether ``e`` aims at a route around the static obstacles (the controller
    then leaves deadlocks against walls alone: the route goes around them); ``planned``
    whether ``e`` aims at the next vertex of a joint plan of a knot of robots
    (:mod:`agent.knot`: the plan resolves the deadlock, so the controller shapes no CLF
    and keeps the user's shape).
    """

    x: FloatArray
    e: FloatArray
    neighbours: Neighbours = field(default_factory=Neighbours)
    obstacles: Obstacles = field(default_factory=Obstacles)
    u_bar: FloatArray | None = None
    links: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    done: bool = False
    progress_m: float | None = None
    routed: bool = False
    planned: bool = False


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One control cycle's command and diagnostics.

    ``u`` the command [m] (zero when the QP failed: a safe stop); ``success`` whether the
    QP solved and ``status`` why not; ``delta`` CLF slack (eq. 6b); ``risk`` the
    Sec. IV-B risk level; ``D`` signed distance of ``q2`` to the potential deadlock
    region (negative inside, eqs. 35 and 40; ``inf`` when no safety force is near);
    ``Q`` [k, k] and ``s`` [k] the CLF shape ``P = Q diag(s) Q^T`` used for the command;
    ``active`` indices of the active CBF rows; ``n_constraints`` CBF rows in the QP;
    ``solve_time_s`` the QP's time (PIQP, or its closed form when no row but the CLF's
    binds), ``cycle_time_s`` the whole step (rows built, QP, detection, shaping);
    ``stalled`` whether the robot makes no progress on its task (:mod:`.stall`) and
    ``stall_s`` for how long it has been stalled [s] (0 when not).
    """

    u: FloatArray
    success: bool
    status: str
    delta: float
    risk: RiskLevel
    D: float
    Q: FloatArray
    s: FloatArray
    active: NDArray[np.int64]
    n_constraints: int
    solve_time_s: float
    cycle_time_s: float
    stalled: bool = False
    stall_s: float = 0.0

    @property
    def theta(self) -> float:
        """Rotation angle of a 2-D CLF shape [rad] (``Q = R(theta)``)."""
        return math.atan2(self.Q[1, 0], self.Q[0, 0]) if self.Q.shape[0] >= 2 else 0.0
