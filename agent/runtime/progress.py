"""How far a robot is with its task, and the events its changes raise: risk levels
(Sec. IV-B), goal reached, tasks completed, QP failures, stalls
(:mod:`agent.control.stall`)."""

from __future__ import annotations

import math

from agent.control.types import ControlOutput, RiskLevel
from agent.tasks import TaskStatus, tasks_counted
from agent.wire.messages import Event, EventKind


class TaskProgress:
    """The latest task status (``error`` [m], ``at_goal``, ``tasks_done``) and what the
    previous cycle reported, to raise an event on each change; ``stalled_since_ns``
    when the current stall began (``None`` when the robot is not stalled)."""

    __slots__ = ("_at_goal_said", "_qp_ok", "_risk", "_tasks_said", "at_goal", "error",
                 "robot_id", "stalled_since_ns", "tasks_done")  # fmt: skip

    def __init__(self, robot_id: int) -> None:
        self.robot_id = robot_id
        self.error = 0.0
        self.at_goal = False
        self.tasks_done = 0
        self._risk = RiskLevel.COMPLETELY_FREE
        self._at_goal_said = False
        self._tasks_said = 0
        self._qp_ok = True
        self.stalled_since_ns: int | None = None

    def update(self, status: TaskStatus) -> None:
        """The task's status in this cycle."""
        self.at_goal = status.done
        self.error = status.error_norm
        self.tasks_done = status.tasks_done

    @property
    def tasks_counted(self) -> int:
        """Tasks completed, as the robot's state reports them (:func:`tasks_counted`)."""
        return tasks_counted(self.tasks_done, self.at_goal)

    def transitions(self, out: ControlOutput, now: int) -> list[Event]:
        """Events for risk-level changes (Sec. IV-B), goal reached, QP failure, a stall
        begun (``value`` the task error [m]) or ended (``value`` its length [s])."""
        events = []

        def event(kind: EventKind, value: float = 0.0, detail: str = "") -> None:
            events.append(Event(robot_id=self.robot_id, stamp_ns=now, kind=kind, value=value,
                                detail=detail[:200]))  # fmt: skip

        old, new = self._risk, out.risk
        if new != old:
            D = out.D if math.isfinite(out.D) else 0.0
            if new == RiskLevel.STRONG_DEADLOCK:
                event(EventKind.ENTERED_STRONG_DEADLOCK, D)
            elif new == RiskLevel.WEAK_DEADLOCK and old < RiskLevel.WEAK_DEADLOCK:
                event(EventKind.ENTERED_WEAK_DEADLOCK, D)
            elif new < RiskLevel.WEAK_DEADLOCK <= old:
                event(EventKind.LEFT_DEADLOCK)
            self._risk = new
        if self.at_goal and not self._at_goal_said:
            event(EventKind.GOAL_REACHED, self.error)
            event(EventKind.TASK_COMPLETED, 1.0)
        if self.tasks_done > self._tasks_said:  # a station tour's visit (Sec. VIII-A)
            event(EventKind.TASK_COMPLETED, float(self.tasks_done))
        self._tasks_said = self.tasks_done
        self._at_goal_said = self.at_goal
        if not out.success and self._qp_ok:
            event(EventKind.QP_FAILED, detail=out.status)
        self._qp_ok = out.success
        since = self.stalled_since_ns
        if out.stalled and since is None:
            self.stalled_since_ns = now
            event(EventKind.STALL_STARTED, self.error)
        elif not out.stalled and since is not None:
            self.stalled_since_ns = None
            event(EventKind.STALL_ENDED, (now - since) / 1e9)
        return events
