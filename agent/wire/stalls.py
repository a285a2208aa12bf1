"""Stalls as intervals, from a log's ``STALL_STARTED`` and ``STALL_ENDED`` events.

A robot's controller names a stall (:mod:`agent.control.stall`) and its agent, or the
batch runner, marks its start and end with an event; a log reader turns those marks
back into intervals:

- a ``STALL_STARTED`` opens the robot's stall (one already open stays as it began);
- a ``STALL_ENDED`` closes it; one without an open stall (its start lost, or before the
  log began) closes the stall that its value, the stall's length [s], says it was;
- a stall still open at the end of the run lasts to the end;
- intervals are clipped to the run, ``[start_s, end_s]``.

``stalled_robot_s`` is the sum of the intervals' lengths, robot by robot (robot-seconds),
and ``longest_stall_s`` the longest single interval: the figures ``unjam sim`` computes
from its per-cycle flags (``sim_backend.metrics.stall_figures``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple


class StallMark(NamedTuple):
    """One stall event: ``robot``, time ``t_s`` [s], ``started`` (else it ended), and the
    event's ``value`` (the task error [m] at a start, the stall's length [s] at an end)."""

    robot: int
    t_s: float
    started: bool
    value: float


class Stall(NamedTuple):
    """One stall of ``robot`` from ``start_s`` to ``end_s`` [s]; ``open`` if it had not
    ended when the run did."""

    robot: int
    start_s: float
    end_s: float
    open: bool

    @property
    def length_s(self) -> float:
        return self.end_s - self.start_s


def stall_intervals(marks: Iterable[StallMark], *, start_s: float, end_s: float) -> list[Stall]:
    """The stalls the ``marks`` describe within the run ``[start_s, end_s]`` [s] (rules in
    the module docstring), ordered by robot and start."""
    opened: dict[int, float] = {}
    out: list[Stall] = []
    for mark in sorted(marks, key=lambda m: (m.robot, m.t_s, m.started)):  # ends first
        if mark.started:
            opened.setdefault(mark.robot, mark.t_s)
            continue
        began = opened.pop(mark.robot, mark.t_s - max(mark.value, 0.0))
        out.append(Stall(mark.robot, began, mark.t_s, False))
    out += [Stall(robot, began, max(end_s, began), True) for robot, began in opened.items()]
    clipped = [s._replace(start_s=max(s.start_s, start_s), end_s=min(s.end_s, end_s))
               for s in out]
    return sorted((s for s in clipped if s.end_s > s.start_s), key=lambda s: (s.robot, s.start_s))


def stall_totals(stalls: Iterable[Stall]) -> tuple[float, float]:
    """``(stalled_robot_s, longest_stall_s)`` [s] of ``stalls``."""
    lengths = [s.length_s for s in stalls]
    return float(sum(lengths)), max(lengths, default=0.0)
