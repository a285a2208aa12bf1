"""``unjam sim`` and ``unjam bench navigation``: output shapes (JSON fields are a contract)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.cli import main
from agent.control.types import RISK_LABELS
from sim_backend.cli import ProgressBar


def test_sim_prints_readable_metrics(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "swap3", "--steps", "20"]) == 0
    out = capsys.readouterr().out
    for label in ("success:", "completion time:", "path length:", "cycle time:",
                  "min robot gap:", "risk time share:"):
        assert label in out


def test_sim_json_has_the_contract_fields(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "run.mcap"
    assert main(["sim", "swap3", "--shaping", "off", "--steps", "30", "--seed", "3",
                 "--json", "--out", str(log)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"success", "completion_time_s", "path_length_m", "cycle_time_us",
            "min_robot_gap_m", "min_obstacle_gap_m", "risk_time_share"} <= set(data)
    assert set(data["cycle_time_us"]) >= {"p50", "p99"}
    assert list(data["risk_time_share"]) == list(RISK_LABELS)
    assert data["shaping"] is False and data["steps"] == 30 and data["seed"] == 3
    assert data["mcap"] == str(log) and log.stat().st_size > 0


def test_sim_accepts_a_path_and_reports_bad_files(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "mine.toml"
    bad.write_text("[world]\ndt = 0.1\nsteps = 5\n[[robots]]\nstart = [0, 0]\n")
    assert main(["sim", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "robots[0].goal" in err
    bad.write_text("[world]\ndt = 0.1\nsteps = 50\n[[robots]]\nstart = [0, 0]\ngoal = [1, 0]\n")
    assert main(["sim", str(bad), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["success"] is True


@pytest.mark.parametrize("workers", ["1", "2"])
def test_bench_navigation_json_has_the_contract_fields(
        workers: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "navigation", "--trials", "1", "--steps", "15", "--workers", workers,
                 "--json"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert "2/2" in captured.err  # the progress bar
    for setting in ("shaping_on", "shaping_off"):
        s = data[setting]
        assert {"trials", "success_rate", "completion_time_s", "path_length_m",
                "cycle_time_us", "min_robot_gap_m", "min_obstacle_gap_m"} <= set(s)
        assert s["trials"] == 1 and s["success_rate"] == 0.0
        assert s["completion_time_s"] is None  # no successful trial in 15 steps
        assert set(s["cycle_time_us"]) >= {"p50", "p99"}


def test_bench_navigation_prints_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "navigation", "--trials", "1", "--steps", "5", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "shaping on" in out and "shaping off" in out and "SR" in out


def test_progress_bar_redraws_one_line() -> None:
    import io

    buf = io.StringIO()
    bar = ProgressBar(buf, label="t", width=4)
    bar(1, 4)
    bar(4, 4)
    bar.close()
    assert buf.getvalue() == "\rt [#---] 1/4\rt [####] 4/4\n"
