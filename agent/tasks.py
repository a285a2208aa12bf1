"""Task logic: what a robot's CLF drives to zero.

The controller only sees a task through two numbers per cycle: the control error ``e``
(the paper's ``x`` of eq. 29, so ``V = 0.5 e^T P e``) and an optional nominal input
``u_bar`` (eq. 6a). A task turns a robot's own state, plus the positions of the robots
its error depends on, into those two and says whether it is done.

Navigation (Sec. VI-B, eq. 45) is ``e = p - p_goal``, done within 0.05 m. The other
tasks of the paper fit the same shape:

- leader-follower formation (Sec. VI-C): ``e`` from eqs. 47-48 over the graph
  neighbours named by :attr:`Task.peers`, whose positions the caller passes in;
- workstation visits (Sec. VIII-A): the stand-off error
  ``e = (||p - p_k|| - R_k) * unit(p - p_k)`` with a heading ``u_bar``; a tour over
  stations is a stateful task that moves on to the next station when a visit is done.

Tasks are pure functions of their inputs except for such explicit sequencing; the
caller evaluates a task exactly once per control cycle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agent.errors import ConfigError

FloatArray = NDArray[np.float64]

GOAL_TOLERANCE_M = 0.05
"""Navigation success radius [m] (Table II protocol: within 0.05 m of the goal)."""


@dataclass(frozen=True, slots=True)
class TaskStatus:
    """One evaluation of a task.

    ``e`` control error [k] in the robot's position coordinates [m; world frame];
    ``u_bar`` nominal input [m] in the robot's input coordinates, or ``None`` for none
    (eq. 6a with ``u_bar = 0``); ``done`` whether the task's completion test holds.
    """

    e: FloatArray
    u_bar: FloatArray | None
    done: bool

    @property
    def error_norm(self) -> float:
        """``||e||`` [m]."""
        return float(np.linalg.norm(self.e))


class Task(Protocol):
    """What one robot is trying to do."""

    @property
    def peers(self) -> tuple[int, ...]:
        """Ids of the robots whose positions the error depends on (graph neighbours)."""
        ...

    def evaluate(self, x: FloatArray, peer_positions: Mapping[int, FloatArray]) -> TaskStatus:
        """Control error, nominal input and completion for own state ``x`` [n].

        ``peer_positions`` maps each id in :attr:`peers` to that robot's position [2].
        """
        ...


@dataclass(frozen=True, kw_only=True, slots=True)
class NavigationTask:
    """Go to ``goal`` [m; world frame]: ``e = p - p_goal`` (eq. 45), no nominal input.

    Done when ``||p - p_goal|| <= tolerance`` [m].
    """

    goal: tuple[float, float]
    tolerance: float = GOAL_TOLERANCE_M

    def __post_init__(self) -> None:
        if len(self.goal) != 2 or not all(math.isfinite(g) for g in self.goal):
            raise ConfigError(field="goal", problem="must be two finite numbers [x, y]")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ConfigError(field="tolerance", problem="must be > 0")

    @property
    def peers(self) -> tuple[int, ...]:
        return ()

    def evaluate(
        self, x: FloatArray, peer_positions: Mapping[int, FloatArray] | None = None
    ) -> TaskStatus:
        e = np.asarray(x[:2], dtype=np.float64) - np.asarray(self.goal, dtype=np.float64)
        return TaskStatus(e=e, u_bar=None, done=bool(np.hypot(e[0], e[1]) <= self.tolerance))
