"""Stalls: a robot that makes no progress on its task, whatever its risk level.

The four risk levels of Sec. IV-B say how close the safety forces are to cancelling the
stabilizing force in *this* cycle. They do not see a robot that never gets closer to its
goal while it moves: one that chatters between two shapes, or shuttles up and down a
corridor at full speed while *restricted free*. A stall names that directly:

    a robot whose task is not done and whose task error ``||e||`` has not fallen more
    than ``margin_m`` below its best value for ``window_s`` seconds is stalled,

where the best value is re-based each time the error improves on it by more than the
margin. With the defaults (5 cm in 5 s) a robot has to make 1 cm/s of net progress on
average; a robot that only creeps slower than that, or that moves without getting
closer, is stalled. The stall ends on the first cycle that improves on the best error by
more than the margin, or when the task is done.

A task error that jumps up by more than a robot can move in one cycle is a new goal (a
station tour's next station, a formation's new target): the monitor starts over.

This module is pure arithmetic on scalars (no numpy): it runs every control cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.errors import ConfigError


@dataclass(frozen=True, kw_only=True, slots=True)
class StallParams:
    """What counts as progress: ``margin_m`` [m] better than the best error within
    ``window_s`` [s]; ``jump_m`` [m] an increase of the error within one update that
    counts as a new goal (the monitor starts over)."""

    window_s: float = 5.0
    margin_m: float = 0.05
    jump_m: float = 0.5

    def __post_init__(self) -> None:
        for name in ("window_s", "margin_m", "jump_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(field=f"stall.{name}", problem="must be a number > 0")


class StallMonitor:
    """Online stall detection for one robot (the rule in the module docstring).

    Call :meth:`update` once per control cycle with the time [s], the task error norm
    [m] and whether the task counts as done; it returns whether the robot is stalled.
    ``started_s`` is when the current stall began (``None`` when not stalled) and
    ``last_progress_s`` when the error last improved by more than the margin.
    """

    __slots__ = ("_best", "_last_err", "last_progress_s", "params", "started_s")

    def __init__(self, params: StallParams | None = None) -> None:
        self.params = params or StallParams()
        self._best = math.inf
        self._last_err = math.inf
        self.last_progress_s = 0.0
        self.started_s: float | None = None

    @property
    def stalled(self) -> bool:
        return self.started_s is not None

    def reset(self, t_s: float) -> None:
        """Forget the past: progress is counted from ``t_s`` on."""
        self._best = math.inf
        self._last_err = math.inf
        self.last_progress_s = t_s
        self.started_s = None

    def update(self, t_s: float, error_m: float, done: bool) -> bool:
        """One cycle at time ``t_s`` [s] with task error ``error_m`` [m]."""
        prm = self.params
        if done or not math.isfinite(error_m):
            self.reset(t_s)
            return False
        if error_m > self._last_err + prm.jump_m:  # a new goal
            self.reset(t_s)
        self._last_err = error_m
        if error_m < self._best - prm.margin_m or self._best == math.inf:
            self._best = error_m
            self.last_progress_s = t_s
            self.started_s = None
        elif self.started_s is None and t_s - self.last_progress_s >= prm.window_s:
            self.started_s = t_s
        return self.started_s is not None

    @property
    def best_error_m(self) -> float:
        """The error that progress is measured against [m] (``inf`` before any update)."""
        return self._best
