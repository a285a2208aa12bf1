"""Known answers for the analytics metrics on small logs computed by hand (Sec. VIII-A)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from agent.control.types import Obstacles, Polygon
from agent.errors import LogError
from analytics.analysis import SUMMARY_METRICS, analyse
from analytics.compare import compare
from analytics.congestion import (
    CongestionThresholds,
    congestion_by_interval,
    congestion_by_trial_interval,
    congestion_levels,
)
from analytics.frames import MapInfo, Runs, empty_events, states_frame, validate_states
from analytics.navigation import (
    completion,
    compute_times,
    episodes,
    obstacle_clearances,
    path_lengths,
    polygon_distance,
    risk_shares,
    robot_clearances,
    task_counts,
)
from analytics.occupancy import occupancy
from analytics.synthetic import synthetic_run
from analytics.timebase import measured_speed


def _robot(robot: int, t: np.ndarray, **columns: object) -> pd.DataFrame:
    """One robot's samples at times ``t``; unless ``x``/``y`` are given, it moves at its
    logged velocity ``vx``, ``vy`` (default 0) from ``(robot, 0)``."""
    data: dict[str, object] = {"t_s": t, "robot": robot}
    data.update(columns)
    for pos, vel, start in (("x", "vx", float(robot)), ("y", "vy", 0.0)):
        if pos not in columns:
            v = np.broadcast_to(np.asarray(columns.get(vel, 0.0), dtype=float), t.shape)
            steps = np.diff(t, prepend=t[0]) * np.r_[0.0, v[:-1]]  # v held from each sample
            data[pos] = start + np.cumsum(steps)
    return pd.DataFrame(data, index=range(len(t)))


def _states(*parts: pd.DataFrame) -> pd.DataFrame:
    frame = pd.concat(parts, ignore_index=True)
    return states_frame({c: frame[c].to_numpy() for c in frame.columns})


# --- congestion ------------------------------------------------------------------------


def _four_robots(offset: float = 0.0) -> pd.DataFrame:
    t = np.arange(0.0, 10.0, 0.1)
    return _states(
        _robot(0, t, vx=0.2, goal_error=1.0),  # moving: free
        _robot(1, t + offset, goal_error=1.0),  # stopped away from its goal: congested
        _robot(2, t + offset, goal_error=0.05),  # stopped at its goal: not congested
        _robot(3, t, vx=0.03, vy=0.04, goal_error=1.0),  # speed exactly 0.05 m/s: congested
    )


def test_two_of_four_robots_stopped_away_from_goal_is_50_percent() -> None:
    levels = congestion_levels(_four_robots())
    assert len(levels) == 100
    assert (levels["robots"] == 4).all()
    np.testing.assert_allclose(levels["level"], 0.5)


def test_asynchronous_robots_are_compared_on_common_steps() -> None:
    levels = congestion_levels(_four_robots(offset=0.013), step_s=0.1)
    np.testing.assert_allclose(levels["level"], 0.5)


def test_congestion_thresholds_are_configurable() -> None:
    strict = CongestionThresholds(speed_max=0.01, goal_error_min=0.1)
    np.testing.assert_allclose(congestion_levels(_four_robots(), thresholds=strict)["level"], 0.25)
    loose = CongestionThresholds(speed_max=0.05, goal_error_min=0.01)
    np.testing.assert_allclose(congestion_levels(_four_robots(), thresholds=loose)["level"], 0.75)
    with pytest.raises(ValueError):
        CongestionThresholds(speed_max=-1.0)


def _trial(trial: str, congested_per_interval: list[int], robots: int = 4) -> pd.DataFrame:
    """``robots`` robots for one minute per entry; the first ``n`` of them are stalled."""
    t = np.arange(0.0, 60.0 * len(congested_per_interval), 0.5)
    interval = (t // 60).astype(int)
    parts = []
    for robot in range(robots):
        stalled = np.asarray(congested_per_interval)[interval] > robot
        parts.append(_robot(robot, t, vx=np.where(stalled, 0.0, 0.3), goal_error=1.0,
                            trial=trial))
    return _states(*parts)


def test_interval_aggregation_has_mean_min_max_across_trials() -> None:
    states = pd.concat([_trial("a", [1, 3]), _trial("b", [2, 1])], ignore_index=True)
    # robots stop or start at the full minute: by their logged velocities, each interval
    # holds whole shares (their measured speed, over a 1 s window, changes over a second)
    logged = CongestionThresholds(speed_window_s=None)
    levels = congestion_levels(validate_states(states), thresholds=logged)
    per_trial = congestion_by_trial_interval(levels)
    assert per_trial.set_index(["trial", "interval"])["level"].to_dict() == {
        ("a", 0): 0.25, ("a", 1): 0.75, ("b", 0): 0.5, ("b", 1): 0.25,
    }  # fmt: skip
    table = congestion_by_interval(levels)
    np.testing.assert_allclose(table["mean"], [0.375, 0.5])
    np.testing.assert_allclose(table["min"], [0.25, 0.25])
    np.testing.assert_allclose(table["max"], [0.5, 0.75])
    np.testing.assert_allclose(table["start_s"], [0.0, 60.0])
    assert table["trials"].tolist() == [2, 2]


def test_a_robot_chattering_on_the_spot_is_congested() -> None:
    """Stuck in a deadlock, a robot can command +-0.5 m/s in turn and not move: its
    speed is measured from its positions, so it counts as stopped."""
    t = np.arange(0.0, 10.0, 0.05)
    chatter = np.where(np.arange(t.size) % 2 == 0, 0.5, -0.5)
    states = _states(_robot(0, t, vy=chatter, goal_error=1.0),  # +-2.5 cm about y = 0
                     _robot(1, t, vx=0.3, goal_error=1.0))
    np.testing.assert_allclose(congestion_levels(states)["level"], 0.5)
    logged = CongestionThresholds(speed_window_s=None)
    np.testing.assert_allclose(congestion_levels(states, thresholds=logged)["level"], 0.0)


def test_measured_speed_is_each_robots_displacement_over_the_window() -> None:
    t = np.arange(0.0, 4.0, 0.1)
    states = _states(_robot(0, t, vx=0.3, vy=0.4),  # 0.5 m/s, to the ends of its samples
                     _robot(1, t, vx=0.0, x=np.where(t < 2.0, 0.0, 1.0)),  # jumps 1 m at 2 s
                     _robot(2, np.array([0.0, 5.0]), vx=0.2))  # samples 5 s apart
    v = measured_speed(states, 1.0)
    robot = states["robot"].to_numpy()
    np.testing.assert_allclose(v[robot == 0], 0.5)
    jump = v[robot == 1]
    off = np.abs(t - 1.95)  # windows well over the jump: 1 m in about 1 s; well off it: 0
    assert (jump[off < 0.4] > 0.9).all() and (jump[off > 0.6] == 0.0).all()
    np.testing.assert_allclose(v[robot == 2], 0.2)  # alone in its windows: the logged speed
    with pytest.raises(ValueError, match="window_s"):
        measured_speed(states, 0.0)
    with pytest.raises(ValueError, match="speed_window_s"):
        CongestionThresholds(speed_window_s=-1.0)


def test_interval_mean_averages_time_steps_within_the_interval() -> None:
    t = np.arange(0.0, 60.0, 1.0)
    late = t >= 30.0  # stalled in the second half only
    states = _states(_robot(0, t, vx=np.where(late, 0.0, 0.3), goal_error=1.0),
                     _robot(1, t, vx=0.3, goal_error=1.0))
    table = congestion_by_interval(congestion_levels(states), interval_s=60.0)
    np.testing.assert_allclose(table["mean"], [0.25])


# --- occupancy -------------------------------------------------------------------------

UNIT_MAP = MapInfo(bounds=(0.0, 1.0, 0.0, 1.0))


def test_robot_in_one_cell_for_half_the_interval_occupies_it_half() -> None:
    t = np.arange(0.0, 60.0, 0.5)
    first_half = t < 30.0
    x = np.where(first_half, 0.525, 0.225)  # centres of cells (10, 10) and (4, 4)
    states = _states(_robot(0, t, x=x, y=x, radius=0.0))
    grid = occupancy(states, map_info=UNIT_MAP, cell_m=0.05, interval_s=60.0,
                     footprint="centre")
    assert grid.share.shape == (1, 20, 20)
    assert grid.share[0, 10, 10] == pytest.approx(0.5)
    assert grid.share[0, 4, 4] == pytest.approx(0.5)
    assert grid.share.sum() == pytest.approx(1.0)
    # The disc footprint agrees on the cell under the centre, however small the robot.
    disc = occupancy(states, map_info=UNIT_MAP, cell_m=0.05, interval_s=60.0)
    assert disc.share[0, 10, 10] == pytest.approx(0.5)
    assert disc.share.sum() == pytest.approx(1.0)


def test_disc_footprint_covers_cells_whose_centre_is_inside() -> None:
    t = np.arange(0.0, 60.0, 1.0)
    # Radius 0.06 m at a cell centre: the 4 side neighbours (0.05 m) are in, diagonals
    # (0.0707 m) are out, so the robot occupies a plus of 5 cells.
    states = _states(_robot(0, t, x=0.525, y=0.525, radius=0.06))
    share = occupancy(states, map_info=UNIT_MAP, cell_m=0.05).share[0]
    expected = np.zeros((20, 20))
    expected[10, 9:12] = 1.0
    expected[9:12, 10] = 1.0
    np.testing.assert_allclose(share, expected, atol=1e-12)


def test_occupancy_is_per_interval_and_averaged_over_trials() -> None:
    t = np.arange(0.0, 120.0, 0.5)
    x = np.where(t < 60.0, 0.125, 0.875)
    a = _robot(0, t, x=x, y=0.125, trial="a")
    b = _robot(0, t, x=0.875, y=0.125, trial="b")
    grid = occupancy(_states(a, b), map_info=UNIT_MAP, interval_s=60.0, footprint="centre")
    assert grid.intervals == 2
    np.testing.assert_allclose(grid.starts_s, [0.0, 60.0])
    assert grid.trials.tolist() == [2, 2]
    assert grid.share[0][grid.cell_of(0.125, 0.125)] == pytest.approx(0.5)
    assert grid.share[0][grid.cell_of(0.875, 0.125)] == pytest.approx(0.5)
    assert grid.share[1][grid.cell_of(0.875, 0.125)] == pytest.approx(1.0)


def test_robots_logging_at_different_rates_weigh_the_same() -> None:
    fast = _robot(0, np.arange(0.0, 60.0, 0.05), x=0.125, y=0.125)
    slow = _robot(1, np.arange(0.0, 60.0, 1.0), x=0.875, y=0.875)
    grid = occupancy(_states(fast, slow), map_info=UNIT_MAP, footprint="centre")
    assert grid.share[0][grid.cell_of(0.125, 0.125)] == pytest.approx(1.0)
    assert grid.share[0][grid.cell_of(0.875, 0.875)] == pytest.approx(1.0)


# --- navigation ------------------------------------------------------------------------


def test_path_length_and_completion_time() -> None:
    t = np.arange(0.0, 31.0, 1.0)
    at_goal = ((t >= 10) & (t < 12)) | (t >= 20)
    walker = _robot(0, t, x=np.minimum(t, 20.0) * 0.15, at_goal=at_goal)
    lost = _robot(1, t, y=1.0, at_goal=(t >= 5) & (t < 8))
    states = _states(walker, lost)
    lengths = path_lengths(states).set_index("robot")["path_m"]
    assert lengths[0] == pytest.approx(3.0)
    assert lengths[1] == pytest.approx(0.0)
    done = completion(states).set_index("robot")
    assert done.loc[0, "reached"]
    assert done.loc[0, "completion_s"] == pytest.approx(20.0)
    assert not done.loc[1, "reached"]
    assert np.isnan(done.loc[1, "completion_s"])


def test_robot_clearance_is_minimum_disc_gap_at_common_steps() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    a = _robot(0, t, x=0.0, radius=0.2)
    b = _robot(1, t + 0.02, x=3.0 - 0.2 * t, radius=0.2)  # logs 0.02 s late; closest last
    c = _robot(0, t, x=0.0, radius=0.2, trial="alone")
    gaps = robot_clearances(_states(a, b, c), step_s=0.1).set_index(["trial", "robot"])
    closest = 3.0 - 0.2 * 9.9 - 0.4
    assert gaps.loc[("trial", 0), "min_robot_clearance_m"] == pytest.approx(closest)
    assert gaps.loc[("trial", 1), "min_robot_clearance_m"] == pytest.approx(closest)
    assert gaps.loc[("alone", 0), "min_robot_clearance_m"] == np.inf


def test_obstacle_clearance_to_circles_and_polygons() -> None:
    square = Polygon(vertices=np.array([[1.0, -1.0], [2.0, -1.0], [2.0, 1.0], [1.0, 1.0]]))
    world = MapInfo(bounds=(-5.0, 5.0, -5.0, 5.0),
                    obstacles=Obstacles(circles=np.array([[-3.0, 0.0, 0.5]]),
                                        polygons=(square,)))
    t = np.arange(3.0)
    states = _states(_robot(0, t, x=3.0, radius=0.1), _robot(1, t, x=-1.0, radius=0.2))
    gaps = obstacle_clearances(states, world).set_index("robot")["min_obstacle_clearance_m"]
    assert gaps[0] == pytest.approx(0.9)  # 1 m to the square's right edge, minus radius
    assert gaps[1] == pytest.approx(1.3)  # 2 m to the circle's centre - 0.5 - 0.2
    inside = polygon_distance(np.array([1.5, 1.2]), np.array([0.0, 0.5]), square.vertices)
    np.testing.assert_allclose(inside, [-0.5, -0.2])
    assert obstacle_clearances(states, None)["min_obstacle_clearance_m"].tolist() == [np.inf] * 2


def test_risk_shares_and_deadlock_episodes() -> None:
    risk = np.array([0, 0, 2, 2, 3, 0, 0, 2, 2, 1])
    t = np.arange(risk.size, dtype=float)
    x = np.arange(risk.size, dtype=float)
    states = _states(_robot(0, t, x=x, risk=risk))
    shares = risk_shares(states).iloc[0]
    assert (shares["completely_free"], shares["restricted_free"]) == (0.4, 0.1)
    assert (shares["weak_deadlock"], shares["strong_deadlock"]) == (0.4, 0.1)
    found = episodes(states, kind="deadlock")
    assert found[["start_s", "end_s", "duration_s"]].to_numpy().tolist() == [
        [2.0, 5.0, 3.0], [7.0, 9.0, 2.0],
    ]  # fmt: skip
    assert found["worst_risk"].tolist() == [3, 2]
    np.testing.assert_allclose(found["x"], [3.0, 7.5])
    assert len(episodes(states, kind="deadlock", min_duration_s=2.5)) == 1


def test_episode_running_to_the_end_of_the_log_ends_at_the_last_sample() -> None:
    t = np.arange(5.0)
    stalled = _robot(0, t, goal_error=1.0)  # congested throughout
    moving = _robot(1, t, vx=0.3, goal_error=1.0)
    found = episodes(_states(stalled, moving), kind="congestion")
    assert found[["robot", "start_s", "end_s"]].to_numpy().tolist() == [[0, 0.0, 4.0]]


def test_task_counts_from_counter_and_from_events() -> None:
    t = np.arange(5.0)
    counter = _states(_robot(0, t, tasks_done=np.array([0, 0, 1, 1, 2])))
    curve = task_counts(counter)
    assert curve[["t_s", "tasks"]].to_numpy().tolist() == [[0, 0], [2, 1], [4, 2], [4, 2]]
    events = pd.DataFrame({"trial": "trial", "t_s": [1.5, 3.5, 2.0], "robot": 0,
                           "kind": ["task_completed", "task_completed", "collision"],
                           "value": 0.0, "detail": ""})
    curve = task_counts(counter, events)
    assert curve[["t_s", "tasks"]].to_numpy().tolist() == [[0, 0], [1.5, 1], [3.5, 2], [4, 2]]


def test_compute_time_percentiles() -> None:
    t = np.arange(100.0)
    states = _states(_robot(0, t, solve_time_us=1000.0 * (t + 1), cycle_time_us=2000.0))
    row = compute_times(states).iloc[0]
    assert row["solve_mean_ms"] == pytest.approx(50.5)
    assert row["solve_p50_ms"] == pytest.approx(50.5)
    assert row["solve_p99_ms"] == pytest.approx(99.01)
    assert row["cycle_p99_ms"] == pytest.approx(2.0)


# --- tables and comparison -------------------------------------------------------------


def test_validate_states_names_the_problem() -> None:
    good = _states(_robot(0, np.arange(3.0)))
    with pytest.raises(LogError, match="missing columns"):
        validate_states(good.drop(columns=["risk"]), source="run.mcap")
    with pytest.raises(LogError, match=r"0\.\.3"):
        validate_states(good.assign(risk=5))
    assert validate_states(good.iloc[::-1])["t_s"].tolist() == [0.0, 1.0, 2.0]


def test_analyse_and_compare_two_groups() -> None:
    calm, world = synthetic_run(robots=3, duration_s=120.0, rate_hz=5.0, seed=1,
                                trial="on", stall_rate_per_min=0.0)
    jammed, _ = synthetic_run(robots=3, duration_s=120.0, rate_hz=5.0, seed=1,
                              trial="off", stall_rate_per_min=6.0)
    on = analyse(Runs(states=calm, events=empty_events(), maps={"on": world}))
    off = analyse(Runs(states=jammed, maps={"off": world}))
    assert on.summary["deadlock_episodes"] == 0
    assert off.summary["deadlock_episodes"] > 0
    table = compare({"shaping on": on, "shaping off": off})
    assert list(table.index) == list(SUMMARY_METRICS)
    assert list(table.columns) == ["label", "shaping on", "shaping off", "change"]
    assert table.loc["congestion_mean", "change"] > 0
    assert table.loc["trials", "shaping on"] == 1
    assert on.occupancy.share.shape[0] == 2


# --- Table II: success rate and completion time per trial -------------------------------


def _arrivals(trial: str, arrive_s: list[float | None]) -> pd.DataFrame:
    """One robot per entry, at its goal from ``arrive_s`` on (never: ``None``)."""
    t = np.arange(0.0, 40.5, 0.5)
    return pd.concat([_robot(k, t, trial=trial, at_goal=t >= (np.inf if a is None else a))
                      for k, a in enumerate(arrive_s)], ignore_index=True)


def test_success_rate_is_the_share_of_trials_where_every_robot_arrived() -> None:
    # trial a: done when its last robot arrives at 30 s; b: likewise at 20 s; c: one of
    # three robots never arrives; d: its logs hold two robots, but its scenario has three
    states = _states(_arrivals("a", [10.0, 30.0, 20.0]), _arrivals("b", [20.0, 5.0, 5.0]),
                     _arrivals("c", [1.0, 2.0, None]), _arrivals("d", [3.0, 4.0]))
    info = {"a": {"robots": "3"}, "b": {"robots": "3"}, "d": {"robots": "3"}}
    analysis = analyse(Runs(states=states, info=info))
    trials = analysis.trials.set_index("trial")
    assert trials["success"].tolist() == [1.0, 1.0, 0.0, 0.0]
    np.testing.assert_allclose(trials["completion_s"], [30.0, 20.0, np.nan, np.nan])
    np.testing.assert_allclose(trials["at_goal_share"], [1.0, 1.0, 2 / 3, 2 / 3])
    summary = analysis.summary
    assert summary["success_rate"] == pytest.approx(0.5)
    assert summary["at_goal_share"] == pytest.approx((1 + 1 + 2 / 3 + 2 / 3) / 4)
    assert summary["completion_mean_s"] == pytest.approx(25.0)  # successful trials only
    assert summary["completion_std_s"] == pytest.approx(5.0)
    assert analysis.robots.set_index(["trial", "robot"]).loc[("a", 0), "completion_s"] == 10.0


def test_no_successful_trial_has_no_completion_time() -> None:
    summary = analyse(Runs(states=_states(_arrivals("x", [1.0, None])))).summary
    assert summary["success_rate"] == 0.0
    assert np.isnan(summary["completion_mean_s"])


# --- clearances of polygonal robots ----------------------------------------------------

_SQUARE = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])  # bounding r 0.1414


def test_polygon_robots_clearances_use_their_footprints() -> None:
    t = np.arange(2.0)
    # robot 1 comes to 0.25 m of robot 0: the squares are 0.05 m apart, their bounding
    # discs would overlap by 0.033 m; robot 2 is a disc
    r = float(np.hypot(0.1, 0.1))
    states = _states(_robot(0, t, x=np.array([0.5, 0.85]), radius=r),
                     _robot(1, t, x=np.array([1.5, 0.6]), y=np.array([0.0, 0.0]), radius=r),
                     _robot(2, t, x=-2.3, radius=0.1))
    block = Polygon(vertices=np.array([[1.0, 0.3], [2.0, 0.3], [2.0, 1.0], [1.0, 1.0]]))
    world = MapInfo(bounds=(-5.0, 5.0, -5.0, 5.0), footprints={0: _SQUARE, 1: _SQUARE},
                    obstacles=Obstacles(circles=np.array([[-3.0, 0.0, 0.5]]),
                                        polygons=(block,)))
    robots = robot_clearances(states, step_s=1.0, maps={"trial": world}).set_index("robot")
    np.testing.assert_allclose(robots["min_robot_clearance_m"], [0.05, 0.05, 2.7 - 0.1])
    gaps = obstacle_clearances(states, world).set_index("robot")["min_obstacle_clearance_m"]
    assert gaps[0] == pytest.approx(np.hypot(1.0 - 0.95, 0.3 - 0.1))  # corner to corner
    assert gaps[1] == pytest.approx(0.3 - 0.1)  # its top edge below the block's
    assert gaps[2] == pytest.approx(0.7 - 0.5 - 0.1)  # a disc robot: unchanged
    # without footprints the bounding discs are used
    discs = robot_clearances(states, step_s=1.0).set_index("robot")
    assert discs.loc[0, "min_robot_clearance_m"] == pytest.approx(0.25 - 2 * r)
