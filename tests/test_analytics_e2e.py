"""Reports from real runs: the batch simulator and a distributed run of the three-robot swap.

With shaping off the swap settles in a symmetric weak deadlock (Fig. 10 a), so the
report must show more congestion than with shaping on.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from analytics.analysis import analyse
from analytics.load import load_logs
from analytics.report import ReportOptions, build_report, group_label, write_report
from sim_backend.batch import simulate


def _report(tmp_path: Path, on: list[Path], off: list[Path], name: str) -> str:
    groups = {}
    for paths, fallback in ((on, "on"), (off, "off")):
        runs = load_logs(paths)
        groups[group_label(runs, fallback)] = runs
    assert list(groups) == ["shaping on", "shaping off"]
    report = build_report(groups, ReportOptions(title=name))
    congestion = report.summary.loc["congestion_mean"]
    assert congestion["shaping off"] > congestion["shaping on"] + 0.2
    assert report.summary.loc["congestion_max", "shaping off"] == 1.0  # system-wide deadlock
    assert report.summary.loc["success_rate", "shaping off"] == 0.0
    [html] = write_report(report, tmp_path / f"{name}.html", "html")
    text = html.read_text(encoding="utf-8")
    assert text.count("data:image/png;base64,") == len(report.figures)
    return text


def test_batch_swap3_report_shows_more_congestion_with_shaping_off(tmp_path: Path) -> None:
    on, off = tmp_path / "on.mcap", tmp_path / "off.mcap"
    simulate("swap3", shaping=True, out=on)
    simulate("swap3", shaping=False, steps=300, out=off)
    _report(tmp_path, [on], [off], "batch")
    # The log's own numbers agree with the simulator's: the weak deadlock dominates.
    shares = analyse(load_logs([off])).summary
    assert shares["share_weak_deadlock"] > 0.8


def _unjam_run(out: Path, shaping: str, duration: float) -> list[Path]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "agent.cli", "run", "swap3", "--shaping", shaping, "--out",
         str(out), "--agent-logs", "--quiet", "--json", "--duration", str(duration)],
        capture_output=True, text=True, timeout=300, env=env, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    text = result.stdout
    recorder = Path(json.loads(text[text.index("{") :])["mcap"])
    agents = sorted(recorder.parent.glob(f"{recorder.stem}-logs/agent-*.mcap"))
    assert len(agents) == 3
    return [recorder, *agents]


@pytest.mark.timeout(300)
def test_distributed_swap3_report_merges_recorder_and_agent_logs(tmp_path: Path) -> None:
    on = _unjam_run(tmp_path / "on", "on", 15.0)
    off = _unjam_run(tmp_path / "off", "off", 5.0)
    merged = load_logs(on)
    assert len(merged.trials) == 1
    assert merged.info[merged.trials[0]]["sources"] == "agent, recorder"
    # a state is identified by (robot, seq): two control cycles may use the same mocap
    # pose and so share its stamp, but each state appears once after the merge
    assert not merged.states.duplicated(["robot", "seq"]).any()
    _report(tmp_path, on, off, "distributed")
