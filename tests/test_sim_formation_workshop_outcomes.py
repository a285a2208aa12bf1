"""Outcomes of the formation and workshop tasks, shaping off vs on (slow).

Formations (Sec. VI-C, Fig. 11, Fig. 19-20): with shaping off the team stops short of
its targets (one robot's weak deadlock, then the team); with shaping on every robot
reaches its target, the connectivity CBFs stay nonnegative and nothing collides.
Workshop (Sec. VIII-A, Fig. 16, 18): over a 5-minute trial, without shaping the fleet
reaches system-wide deadlock; with shaping congestion stays low every minute and every
robot keeps completing tasks.
"""

from __future__ import annotations

import numpy as np
import pytest

from agent.scenario import load_scenario
from sim_backend import compute_metrics, run
from sim_backend.workshop_bench import run_workshop_trial

FORMATIONS = ("formation-obstacle", "formation-corridor", "formation-transition")


@pytest.mark.slow
@pytest.mark.parametrize("name", FORMATIONS)
def test_formation_is_stuck_without_shaping(name: str) -> None:
    trace = run(load_scenario(name).with_options(shaping=False))
    m = compute_metrics(trace)
    assert not m.success and m.robots_at_goal == 0
    assert m.collisions == 0
    # stuck: over the last 10 s no robot got any closer to its target
    goals = np.array([r.goal for r in trace.scenario.robots])
    last = round(10.0 / trace.dt)
    dist = np.linalg.norm(trace.positions - goals[None], axis=2)
    assert float(dist[-1].min()) > 0.3
    assert float((dist[-last] - dist[-1]).max()) < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("name", FORMATIONS)
def test_formation_arrives_with_shaping(name: str) -> None:
    m = compute_metrics(run(load_scenario(name).with_options(shaping=True)))
    assert m.success and m.robots_at_goal == len(load_scenario(name).robots)
    assert m.min_connectivity_h is not None and m.min_connectivity_h >= 0.0
    assert m.collisions == 0 and m.qp_failures == 0


@pytest.mark.slow
def test_workshop_deadlocks_without_shaping_and_keeps_working_with_it() -> None:
    # seed 2 deadlocks early without shaping (48 s when measured; 7 of the seeds 0-9
    # reach it within 5 minutes, see docs/tasks/workshop-bench.json)
    off = run_workshop_trial("workshop", 2, False, 2.0)
    on = run_workshop_trial("workshop", 2, True, 5.0)
    assert off.system_deadlock
    assert not on.system_deadlock
    per_minute = on.levels[: on.levels.size // 5 * 5].reshape(5, -1).mean(axis=1)
    assert float(per_minute.max()) < 0.2
    assert min(on.tasks_per_robot) > 2 * max(off.tasks_per_robot)
    assert min(on.tasks_per_robot) >= 20
    assert on.collisions == 0 and off.collisions == 0
