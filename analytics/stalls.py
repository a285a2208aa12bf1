"""Stalls per robot, from the ``stall_started`` and ``stall_ended`` events of the logs.

A stall (:mod:`agent.control.stall`) is a robot that makes no progress on its task,
whatever its risk level: standing still, chattering or shuttling. Its controller names
it, and the agent (or the batch runner) marks its start and end with an event; the
intervals are paired as :mod:`agent.wire.stalls` says, within each trial from its start
(``t_s`` 0) to its last state. ``stalls(states, events)`` returns ``trial, robot,
start_s, end_s, duration_s, open`` (``open``: still stalled when the log ends), sorted by
trial, robot and start.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from agent.wire.stalls import StallMark, stall_intervals
from analytics.frames import KIND, ROBOT, T_S, TRIAL, VALUE

STALL_STARTED = "stall_started"
STALL_ENDED = "stall_ended"
START_S = "start_s"
END_S = "end_s"
DURATION_S = "duration_s"
OPEN = "open"
STALL_COLUMNS = (TRIAL, ROBOT, START_S, END_S, DURATION_S, OPEN)


def stalls(states: pd.DataFrame, events: pd.DataFrame | None) -> pd.DataFrame:
    """Every stall of every trial of ``states`` (module docstring)."""
    rows: list[tuple[str, int, float, float, float, bool]] = []
    marked = None
    if events is not None and len(events) and len(states):
        marked = events.loc[events[KIND].isin((STALL_STARTED, STALL_ENDED))]
    if marked is not None and len(marked):
        ends = states.groupby(TRIAL, observed=True, sort=False)[T_S].max()
        ends.index = ends.index.astype(str)
        for trial, part in marked.groupby(marked[TRIAL].astype(str), observed=True):
            if trial not in ends.index:
                continue
            marks = [StallMark(int(robot), float(t), kind == STALL_STARTED, float(value))
                     for robot, t, kind, value in part[[ROBOT, T_S, KIND, VALUE]].itertuples(
                         index=False)]  # fmt: skip
            for s in stall_intervals(marks, start_s=0.0, end_s=float(ends[trial])):
                rows.append((str(trial), s.robot, s.start_s, s.end_s, s.length_s, s.open))
    table = pd.DataFrame(rows, columns=list(STALL_COLUMNS))
    return table.astype({TRIAL: str, ROBOT: np.int64, START_S: np.float64, END_S: np.float64,
                         DURATION_S: np.float64, OPEN: bool})


def stall_figures(table: pd.DataFrame, trials: pd.Index) -> pd.DataFrame:
    """Per trial of ``trials``: ``stalled_robot_s`` (robot-seconds stalled) and
    ``longest_stall_s`` [s] of a :func:`stalls` table (0 for a trial without stalls)."""
    by_trial = table.groupby(TRIAL)[DURATION_S]
    return pd.DataFrame({
        "stalled_robot_s": by_trial.sum().reindex(trials, fill_value=0.0),
        "longest_stall_s": by_trial.max().reindex(trials, fill_value=0.0),
    }, index=trials)  # fmt: skip
