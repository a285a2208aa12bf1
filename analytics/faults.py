"""Fault windows, from the ``fault_started`` and ``fault_ended`` events of a chaos run.

``unjam chaos`` announces each fault it injects on the bus as it begins and as it ends
(``detail`` what and where, ``value`` its number in the plan), and the recorder logs
both. ``fault_windows(events)`` pairs them per trial and fault number into ``trial,
fault, label, start_s, end_s`` (``end_s`` NaN: the log holds no end, e.g. a kill, which
is over at once, or a run stopped during the fault), sorted by trial and start.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from analytics.frames import DETAIL, KIND, T_S, TRIAL, VALUE

FAULT_STARTED = "fault_started"
FAULT_ENDED = "fault_ended"
FAULT_COLUMNS = (TRIAL, "fault", "label", "start_s", "end_s")


def fault_windows(events: pd.DataFrame | None) -> pd.DataFrame:
    """Every fault window of every trial of ``events`` (module docstring)."""
    rows: list[tuple[str, int, str, float, float]] = []
    if events is not None and len(events):
        marked = events.loc[events[KIND].isin((FAULT_STARTED, FAULT_ENDED))]
        for (trial, _), part in marked.groupby([marked[TRIAL].astype(str),
                                                    marked[VALUE].astype(int)]):  # fmt: skip
            part = part.sort_values(T_S)
            starts = part.loc[part[KIND] == FAULT_STARTED]
            ends = part.loc[part[KIND] == FAULT_ENDED]
            if starts.empty:
                continue
            start = float(starts[T_S].iloc[0])
            later = ends.loc[ends[T_S] >= start, T_S]
            end = float(later.iloc[0]) if len(later) else float("nan")
            number = int(starts[VALUE].iloc[0])
            rows.append((str(trial), number, str(starts[DETAIL].iloc[0]), start, end))
    frame = pd.DataFrame(rows, columns=list(FAULT_COLUMNS))
    frame["start_s"] = frame["start_s"].astype(np.float64)
    frame["end_s"] = frame["end_s"].astype(np.float64)
    return frame.sort_values([TRIAL, "start_s"], ignore_index=True)


__all__ = ["FAULT_COLUMNS", "FAULT_ENDED", "FAULT_STARTED", "fault_windows"]
