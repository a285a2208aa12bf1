"""Loading unjam MCAP logs: round trip, merged per-agent logs, damaged and foreign files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from agent.errors import LogError
from agent.wire.mcap_log import LogDamagedWarning, LogWriter
from agent.wire.messages import RunInfo
from analytics.analysis import analyse
from analytics.export import write_states_log
from analytics.frames import STATE_COLUMNS
from analytics.load import load_logs
from analytics.navigation import task_counts
from analytics.synthetic import factory_map, synthetic_run


@pytest.fixture(scope="module")
def run() -> pd.DataFrame:
    states, _ = synthetic_run(robots=3, duration_s=30.0, rate_hz=10.0, seed=4, trial="r1")
    return states


def _events(states: pd.DataFrame) -> pd.DataFrame:
    done = states["tasks_done"].to_numpy()
    new = np.r_[False, (np.diff(done) > 0) & (np.diff(states["robot"].to_numpy()) == 0)]
    rows = states.loc[new, ["trial", "t_s", "robot", "tasks_done"]]
    return rows.rename(columns={"tasks_done": "value"}).assign(kind="task_completed", detail="")


def test_round_trip_keeps_every_column(tmp_path: Path, run: pd.DataFrame) -> None:
    path = tmp_path / "r1.mcap"
    world = factory_map()
    write_states_log(path, run, events=_events(run), map_info=world, shaping=False)
    loaded = load_logs([path])
    assert loaded.trials == ("r1",)
    assert loaded.warnings == ()
    for column, dtype in STATE_COLUMNS.items():
        got, want = loaded.states[column], run[column]
        if dtype == "str":
            assert got.astype(str).tolist() == want.astype(str).tolist()
        elif column in ("solve_time_us", "cycle_time_us"):
            np.testing.assert_array_equal(got.to_numpy(), np.floor(want.to_numpy()))
        elif column == "t_s":
            np.testing.assert_allclose(got.to_numpy(), want.to_numpy(), atol=1e-9)
        else:
            np.testing.assert_array_equal(got.to_numpy(), want.to_numpy(), err_msg=column)
    assert loaded.info["r1"]["shaping"] == "off"
    assert loaded.describe("shaping") == "off"
    world_back = loaded.maps["r1"]
    assert world_back.bounds == world.bounds
    np.testing.assert_allclose(world_back.obstacles.circles, world.obstacles.circles)
    assert [s.name for s in world_back.stations] == ["A", "B", "C", "D"]
    # Tasks come from the task_completed events and agree with the counter.
    assert (loaded.events["kind"] == "task_completed").sum() == len(_events(run))
    from_events = task_counts(loaded.states, loaded.events).groupby("robot")["tasks"].max()
    from_counter = task_counts(run).groupby("robot")["tasks"].max()
    assert from_events.tolist() == from_counter.tolist()


def test_recorder_and_agent_logs_of_one_run_merge_without_duplicates(
    tmp_path: Path, run: pd.DataFrame
) -> None:
    # The recorder missed the middle ten seconds; each robot's local log has its own states.
    run = run.assign(seq=run.groupby("robot").cumcount())
    gap = (run["t_s"] >= 10.0) & (run["t_s"] < 20.0)
    write_states_log(tmp_path / "recorder.mcap", run.loc[~gap], source="recorder")
    for robot in range(3):
        mine = run.loc[run["robot"] == robot]
        write_states_log(tmp_path / f"agent{robot}.mcap", mine, source="agent", robot_id=robot,
                         run_id="r1")
    loaded = load_logs(sorted(tmp_path.glob("*.mcap")))
    assert loaded.trials == ("r1",)
    assert len(loaded.states) == len(run)
    assert not loaded.states.duplicated(["robot", "t_s"]).any()
    np.testing.assert_allclose(loaded.states["x"], run["x"])
    assert loaded.info["r1"]["sources"] == "agent, recorder"


def test_local_logs_that_name_no_run_join_the_run_they_overlap(
    tmp_path: Path, run: pd.DataFrame
) -> None:
    other, _ = synthetic_run(robots=3, duration_s=30.0, rate_hz=10.0, seed=5, trial="r2")
    write_states_log(tmp_path / "r1.mcap", run, source="recorder", start_ns=10**12)
    write_states_log(tmp_path / "r2.mcap", other, source="recorder", start_ns=2 * 10**12)
    for name, table, start in (("r1", run, 10**12), ("r2", other, 2 * 10**12)):
        for robot in (0, 2):
            mine = table.loc[table["robot"] == robot]
            write_states_log(tmp_path / f"{name}-agent{robot}.mcap", mine, source="agent",
                             robot_id=robot, start_ns=start, name_run=False)
    loaded = load_logs(sorted(tmp_path.glob("*.mcap")))
    assert loaded.trials == ("r1", "r2")
    assert loaded.info["r1"]["sources"] == "agent, recorder"
    assert loaded.info["r1"]["duplicates_dropped"] == str(2 * 300)
    assert len(loaded.states) == len(run) + len(other)
    # Without the recorder, a run's local logs still form one trial, named after
    # their folder.
    alone = tmp_path / "run-logs"
    alone.mkdir()
    for robot in (0, 1):
        write_states_log(alone / f"agent-{robot}.mcap", run.loc[run["robot"] == robot],
                         source="agent", robot_id=robot, start_ns=10**12, name_run=False)
    merged = load_logs(sorted(alone.glob("*.mcap")))
    assert merged.trials == ("run-logs",)
    assert len(merged.states) == 2 * 300


def test_several_trials_load_side_by_side(tmp_path: Path) -> None:
    for k in range(3):
        states, world = synthetic_run(robots=2, duration_s=20.0, rate_hz=5.0, seed=k,
                                      trial=f"trial-{k}")
        write_states_log(tmp_path / f"t{k}.mcap", states, map_info=world, scene_hz=0)
    loaded = load_logs([tmp_path / f"t{k}.mcap" for k in range(3)])
    assert loaded.trials == ("trial-0", "trial-1", "trial-2")
    assert len(loaded.states) == 3 * 2 * 100
    assert set(loaded.maps) == {"trial-0", "trial-1", "trial-2"}
    analysis = analyse(loaded)
    assert analysis.summary["trials"] == 3
    assert analysis.congestion["trials"].tolist() == [3]


def _long_log(tmp_path: Path) -> tuple[Path, int]:
    states, world = synthetic_run(robots=4, duration_s=120.0, rate_hz=20.0, seed=2, trial="long")
    path = tmp_path / "long.mcap"
    write_states_log(path, states, map_info=world, scene_hz=0)
    return path, len(states)


def test_truncated_log_keeps_what_is_intact_and_warns(tmp_path: Path) -> None:
    path, total = _long_log(tmp_path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    with pytest.warns(LogDamagedWarning, match=r"truncated.*kept \d+ robot states"):
        loaded = load_logs([cut])
    assert 0.4 * total < len(loaded.states) < 0.7 * total
    assert loaded.warnings and "cut.mcap" in loaded.warnings[0]
    assert loaded.states["t_s"].max() < 0.7 * 120.0


def test_corrupt_chunk_is_skipped_with_a_warning(tmp_path: Path) -> None:
    path, total = _long_log(tmp_path)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.warns(LogDamagedWarning, match="bad.mcap"):
        loaded = load_logs([bad])
    assert 0.8 * total < len(loaded.states) < total
    assert loaded.warnings


def test_foreign_and_empty_files_are_log_errors(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    with pytest.raises(LogError, match="not an MCAP"):
        load_logs([text])
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError):
        load_logs([empty])
    with pytest.raises(LogError):
        load_logs([])


def test_log_without_robot_states_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "quiet.mcap"
    run = RunInfo(stamp_ns=0, run_id="quiet", scenario="none", n_robots=0, shaping=True)
    with LogWriter(path, source="recorder", run=run, scene_hz=0):
        pass
    with pytest.raises(LogError, match="no robot states"):
        load_logs([path])


def test_two_runs_under_one_run_id_are_refused_naming_both_files(
    tmp_path: Path, run: pd.DataFrame
) -> None:
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    write_states_log(first, run, run_id="same")
    write_states_log(second, run.assign(x=run["x"] + 0.5), run_id="same")
    with pytest.raises(LogError, match="different runs") as error:
        load_logs([first, second])
    assert str(first) in str(error.value) and str(second) in str(error.value)
    # identical copies of one run still merge into one trial
    write_states_log(tmp_path / "copy.mcap", run, run_id="same")
    merged = load_logs([first, tmp_path / "copy.mcap"])
    assert merged.trials == ("same",) and len(merged.states) == len(run)


def test_batch_logs_give_the_sims_success_and_completion_time(tmp_path: Path) -> None:
    from sim_backend.batch import simulate

    on = [simulate("swap3", shaping=True, out=tmp_path / f"on{k}.mcap") for k in range(2)]
    off = simulate("swap3", shaping=False, steps=60, out=tmp_path / "off.mcap")
    runs = load_logs(sorted(tmp_path.glob("on*.mcap")))
    assert len(runs.trials) == 2  # two runs of one scenario, seed and shaping: two trials
    analysis = analyse(runs)
    assert analysis.summary["success_rate"] == 1.0
    assert analysis.summary["at_goal_share"] == 1.0
    assert on[0].completion_time_s is not None
    assert analysis.summary["completion_mean_s"] == pytest.approx(on[0].completion_time_s)
    np.testing.assert_allclose(analysis.trials["completion_s"],
                               [m.completion_time_s for m in on])
    # the final state (no control cycle behind it) has no compute time
    last = runs.states.groupby(["trial", "robot"], observed=True).tail(1)
    assert last["at_goal"].all() and last["cycle_time_us"].isna().all()
    stuck = analyse(load_logs([tmp_path / "off.mcap"])).summary
    assert not off.success and stuck["success_rate"] == 0.0
    assert stuck["at_goal_share"] == pytest.approx(off.robots_at_goal / 3)


def test_polygon_robots_batch_log_clearances_agree_with_the_sim(tmp_path: Path) -> None:
    from sim_backend.batch import simulate

    metrics = simulate("polygons", steps=120, out=tmp_path / "polygons.mcap")
    summary = analyse(load_logs([tmp_path / "polygons.mcap"])).summary
    assert metrics.min_robot_gap_m is not None and metrics.min_obstacle_gap_m is not None
    assert summary["min_robot_clearance_m"] == pytest.approx(metrics.min_robot_gap_m, abs=1e-9)
    assert summary["min_obstacle_clearance_m"] == pytest.approx(metrics.min_obstacle_gap_m,
                                                                abs=1e-9)
