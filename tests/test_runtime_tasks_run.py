"""The formation and workshop tasks as fleets of processes over Zenoh (slow).

Each agent computes its formation error from its graph neighbours' states received
over Zenoh, and runs its station tour inside its own process.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.wire.mcap_log import read_log
from agent.wire.messages import EventKind
from sim_backend.fleet.orchestrator import RunOptions, run_fleet


@pytest.mark.slow
def test_formation_obstacle_over_processes_arrives_connected(tmp_path: Path) -> None:
    result = run_fleet(RunOptions(scenario="formation-obstacle", out_dir=tmp_path,
                                  progress=False, duration_s=120.0))
    m = result.metrics
    assert result.clean and m is not None
    assert result.reason == "completed" and m.success and m.robots_at_goal == 4
    assert m.min_connectivity_h is not None and m.min_connectivity_h >= 0.0
    assert m.collisions == 0


@pytest.mark.slow
def test_workshop_over_processes_counts_station_visits(tmp_path: Path) -> None:
    result = run_fleet(RunOptions(scenario="workshop", out_dir=tmp_path, progress=False,
                                  duration_s=30.0))
    m = result.metrics
    assert result.clean and m is not None and result.reason == "duration"
    assert len(m.tasks_done_per_robot) == 6 and min(m.tasks_done_per_robot) >= 1
    contents = read_log(str(result.mcap))
    visits = [e for _, e in contents.events() if e.kind == EventKind.TASK_COMPLETED]
    assert len(visits) == sum(m.tasks_done_per_robot)
    assert contents.scene is not None and len(contents.scene.stations) == 4
