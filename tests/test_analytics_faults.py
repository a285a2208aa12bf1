"""Fault windows of a chaos run: paired from the log's events, drawn on the risk timelines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analytics import plots
from analytics.export import write_states_log
from analytics.faults import fault_windows
from analytics.frames import MapInfo, states_frame
from analytics.load import load_logs
from analytics.report import build_report


def _states(t: np.ndarray, robots: int = 3) -> pd.DataFrame:
    parts = [pd.DataFrame({"t_s": t, "robot": r, "x": float(r), "y": 0.0, "risk": 0,
                           "goal_error": 1.0, "vx": 0.0, "vy": 0.0, "heading": 0.0,
                           "radius": 0.2}) for r in range(robots)]  # fmt: skip
    frame = pd.concat(parts, ignore_index=True)
    return states_frame({c: frame[c].to_numpy() for c in frame.columns})


def test_fault_windows_are_logged_paired_and_drawn(tmp_path: Path) -> None:
    events = pd.DataFrame({
        "trial": "chaos", "t_s": [1.0, 2.0, 4.0, 6.0, 7.5], "robot": [-1, 0, -1, 0, -1],
        "kind": ["fault_started", "fault_started", "fault_ended", "fault_ended",
                 "fault_started"],
        "value": [0.0, 1.0, 0.0, 1.0, 2.0],
        "detail": ["partition host:1 @1-4s", "pause robot:0 @2-6s", "partition host:1 @1-4s",
                   "pause robot:0 @2-6s", "kill robot:2 @7.5s"],
    })  # fmt: skip
    path = tmp_path / "chaos.mcap"
    write_states_log(path, _states(0.05 * np.arange(200)), events=events,
                     map_info=MapInfo(bounds=(-1, 4, -1, 1)), run_id="chaos")  # fmt: skip
    runs = load_logs([path])
    windows = fault_windows(runs.events)
    assert windows["fault"].tolist() == [0, 1, 2]
    assert windows["start_s"].tolist() == pytest.approx([1.0, 2.0, 7.5])
    assert windows["end_s"].tolist()[:2] == pytest.approx([4.0, 6.0])
    assert np.isnan(windows["end_s"].iloc[2])  # a kill: over at once, no end logged
    assert windows["label"].iloc[1] == "pause robot:0 @2-6s"
    fig = plots.risk_timelines(runs.states, faults=windows)
    bands = [p for p in fig.axes[0].patches if p.get_linestyle() == "--"]
    assert [(round(b.get_x(), 2), round(b.get_width(), 2)) for b in bands][:2] == [
        (1.0, 3.0), (2.0, 4.0)]
    assert len(bands) == 3
    report = build_report({"run": runs})
    caption = next(f.caption for f in report.figures if f.name.endswith("risk"))
    assert "F1 pause robot:0 @2-6s" in caption


def test_a_log_without_fault_events_has_no_fault_windows(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    write_states_log(path, _states(0.05 * np.arange(100)),
                     map_info=MapInfo(bounds=(-1, 4, -1, 1)), run_id="plain")  # fmt: skip
    runs = load_logs([path])
    assert fault_windows(runs.events).empty
    fig = plots.risk_timelines(runs.states, faults=fault_windows(runs.events))
    assert not [p for p in fig.axes[0].patches if p.get_linestyle() == "--"]
