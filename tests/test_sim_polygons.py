"""Fig. 12: heterogeneous polygonal robots among polygonal obstacles."""

from __future__ import annotations

import pytest

from agent.scenario import load_scenario
from sim_backend import compute_metrics, run


def test_polygon_robots_all_arrive_without_contact_with_shaping() -> None:
    m = compute_metrics(run(load_scenario("polygons").with_options(shaping=True)))
    assert m.success
    assert m.collisions == 0
    assert m.min_robot_gap_m is not None and m.min_robot_gap_m >= -1e-3
    assert m.min_obstacle_gap_m is not None and m.min_obstacle_gap_m >= -1e-3


@pytest.mark.slow
def test_polygon_robots_deadlock_without_shaping() -> None:
    m = compute_metrics(run(load_scenario("polygons").with_options(shaping=False)))
    assert not m.success
    assert m.collisions == 0
    assert m.risk_time_share["weak_deadlock"] > 0.1
