"""Occupancy heatmaps weigh each sample by the time it stands for (Sec. VIII-A, Fig. 17).

Known answers computed by hand: a share is occupied time over the interval's logged time,
so robots that leave the log early, gaps in a robot's log, held time that crosses an
interval boundary and a run that ends mid-interval all have exact values.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analytics.frames import MapInfo, states_frame
from analytics.occupancy import occupancy

UNIT_MAP = MapInfo(bounds=(0.0, 1.0, 0.0, 1.0))
A, B, C = (0.125, 0.125), (0.875, 0.875), (0.525, 0.525)  # cell centres of 0.05 m cells


def _robot(robot: int, t: np.ndarray, x: object, y: object, trial: str = "t") -> pd.DataFrame:
    return pd.DataFrame({"trial": trial, "t_s": t, "robot": robot, "x": x, "y": y},
                        index=range(len(t)))  # fmt: skip


def _grid(*parts: pd.DataFrame, interval_s: float = 60.0) -> object:
    frame = pd.concat(parts, ignore_index=True)
    states = states_frame({c: frame[c].to_numpy() for c in frame.columns})
    return occupancy(states, map_info=UNIT_MAP, interval_s=interval_s, footprint="centre")


def test_a_run_that_ends_mid_interval_is_a_share_of_its_logged_time() -> None:
    # 800 samples of 0.05 s (a 40 s run, as `unjam sim swap3`), 60 s intervals: the
    # robot parked at A the whole time fills the 40 s that were logged.
    t = 0.05 * np.arange(800)
    x = np.where(t < 10.0, B[0], A[0])
    grid = occupancy(states_frame({"t_s": t, "robot": 0, "x": x, "y": x}),
                     map_info=UNIT_MAP, interval_s=60.0, footprint="centre")  # fmt: skip
    assert grid.intervals == 1
    assert grid.ends_s.tolist() == pytest.approx([40.0])
    assert grid.logged_s.tolist() == pytest.approx([40.0])
    assert grid.share[0][grid.cell_of(*A)] == pytest.approx(30.0 / 40.0)
    assert grid.share[0][grid.cell_of(*B)] == pytest.approx(10.0 / 40.0)


def test_a_robot_that_leaves_the_log_early_counts_only_while_logged() -> None:
    whole = _robot(0, np.arange(0.0, 60.0, 0.5), *A)
    half = _robot(1, np.arange(0.0, 30.0, 0.5), *B)  # its log stops at 30 s
    grid = _grid(whole, half)
    assert grid.share[0][grid.cell_of(*A)] == pytest.approx(1.0)
    assert grid.share[0][grid.cell_of(*B)] == pytest.approx(0.5)


def test_a_gap_in_a_robots_log_is_time_it_was_not_seen() -> None:
    # At A for 0-20 s, nothing logged 20-50 s, at B for 50-60 s; a second robot logs
    # the whole minute, so the interval's logged time is 60 s.
    t = np.r_[np.arange(0.0, 20.0, 0.5), np.arange(50.0, 60.0, 0.5)]
    at_a = t < 20.0
    gappy = _robot(0, t, np.where(at_a, A[0], B[0]), np.where(at_a, A[1], B[1]))
    steady = _robot(1, np.arange(0.0, 60.0, 0.5), *C)
    grid = _grid(gappy, steady)
    assert grid.logged_s.tolist() == pytest.approx([60.0])
    assert grid.share[0][grid.cell_of(*A)] == pytest.approx(20.0 / 60.0)
    assert grid.share[0][grid.cell_of(*B)] == pytest.approx(10.0 / 60.0)
    assert grid.share[0][grid.cell_of(*C)] == pytest.approx(1.0)


def test_held_time_across_an_interval_boundary_is_split() -> None:
    # Samples every 0.7 s from 0 to 119.7 s: at A up to 58.8 s, at C at 59.5 s (held to
    # the next sample at 60.2 s: 0.5 s before the boundary, 0.2 s after), then at B. The
    # last sample holds 0.3 s, to the end of its interval.
    t = 0.7 * np.arange(172)
    where = np.where(t < 59.0, 0, np.where(t < 60.0, 2, 1))
    cells = np.array([A, B, C])[where]
    grid = _grid(_robot(0, t, cells[:, 0], cells[:, 1]))
    assert grid.intervals == 2
    assert grid.ends_s.tolist() == pytest.approx([60.0, 120.0])
    assert grid.share[0][grid.cell_of(*A)] == pytest.approx(59.5 / 60.0)
    assert grid.share[0][grid.cell_of(*C)] == pytest.approx(0.5 / 60.0)
    assert grid.share[1][grid.cell_of(*C)] == pytest.approx(0.2 / 60.0)
    assert grid.share[1][grid.cell_of(*B)] == pytest.approx(59.8 / 60.0)


def test_trials_of_different_length_are_pooled_by_logged_time() -> None:
    long = _robot(0, np.arange(0.0, 60.0, 0.5), *A, trial="long")
    short = _robot(0, np.arange(0.0, 30.0, 0.5), *B, trial="short")
    grid = _grid(long, short)
    assert grid.trials.tolist() == [2]
    assert grid.logged_s.tolist() == pytest.approx([90.0])
    assert grid.share[0][grid.cell_of(*A)] == pytest.approx(60.0 / 90.0)
    assert grid.share[0][grid.cell_of(*B)] == pytest.approx(30.0 / 90.0)


def test_row_order_does_not_matter() -> None:
    t = np.arange(0.0, 60.0, 0.5)
    frame = pd.concat([_robot(0, t, np.where(t < 15.0, A[0], B[0]), A[1]),
                       _robot(1, t, *C)], ignore_index=True)  # fmt: skip
    shuffled = frame.sample(frac=1.0, random_state=3)
    raw = occupancy(shuffled.assign(radius=0.0), map_info=UNIT_MAP, footprint="centre")
    assert raw.share[0][raw.cell_of(A[0], A[1])] == pytest.approx(0.25)
    assert raw.share[0][raw.cell_of(B[0], A[1])] == pytest.approx(0.75)
    assert raw.share[0][raw.cell_of(*C)] == pytest.approx(1.0)


def test_a_batch_logs_final_state_on_a_boundary_opens_no_interval() -> None:
    # A 60 s batch run at 0.05 s logs 1200 cycles and then the state after the last
    # step, at 60.0 s: one interval, fully logged, not a second one of a period.
    t = 0.05 * np.arange(1201)
    grid = occupancy(states_frame({"t_s": t, "robot": 0, "x": A[0], "y": A[1]}),
                     map_info=UNIT_MAP, interval_s=60.0, footprint="centre")  # fmt: skip
    assert grid.intervals == 1
    assert grid.logged_s.tolist() == pytest.approx([60.0])
    assert grid.share[0][grid.cell_of(*A)] == pytest.approx(1.0)


def test_a_loop_that_slows_down_is_not_a_gap() -> None:
    # Parked for 120 s, its loop at 20 Hz for the first minute and 8 Hz for the second (a
    # loaded host): every sample arrived, so the robot was seen the whole time.
    t = np.r_[np.arange(0.0, 60.0, 0.05), np.arange(60.0, 120.0, 0.125)]
    grid = occupancy(states_frame({"t_s": t, "robot": 0, "x": A[0], "y": A[1]}),
                     map_info=UNIT_MAP, interval_s=60.0, footprint="centre")  # fmt: skip
    assert [float(share[grid.cell_of(*A)]) for share in grid.share] == pytest.approx(
        [1.0, 1.0], abs=1e-9)
