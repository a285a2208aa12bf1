"""Metrics known answers on hand-made trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.control.types import RISK_LABELS, RiskLevel
from agent.scenario import Scenario, parse_scenario
from sim_backend.metrics import (
    Percentiles,
    clearances,
    compute_metrics,
    path_lengths,
    risk_time_share,
)
from sim_backend.runner import Trace

TWO_DISCS = """
name = "hand"
[world]
dt = 0.5
steps = 100
[[obstacles.circle]]
center = [0.0, 5.0]
radius = 1.0
[[robots]]
radius = 0.2
start = [-2.0, 0.0]
goal = [2.0, 0.0]
[[robots]]
radius = 0.3
start = [2.0, 0.0]
goal = [-2.0, 0.0]
"""


def _trace(sc: Scenario, poses: np.ndarray, *, risk: np.ndarray | None = None,
           completion: int | None = None, cycle_s: np.ndarray | None = None) -> Trace:
    T = poses.shape[0] - 1
    N = poses.shape[1]
    goals = np.array([r.goal for r in sc.robots])
    err = np.linalg.norm(poses[:, :, :2] - goals[None], axis=2)
    return Trace(
        scenario=sc, dt=sc.world.dt, ids=np.arange(N), poses=poses,
        velocities=np.zeros((T, N, 2)), commands=np.zeros((T, N, 2)), goal_error=err,
        done=err <= 0.05, risk=np.zeros((T, N), np.int8) if risk is None else risk,
        D=np.zeros((T, N)), shape_theta=np.zeros((T, N)), shape_s=np.ones((T, N, 2)),
        delta=np.zeros((T, N)),
        cycle_time_s=np.full((T, N), 1e-4) if cycle_s is None else cycle_s,
        solve_time_s=np.zeros((T, N)), qp_success=np.ones((T, N), bool),
        n_constraints=np.zeros((T, N), np.int32), completion_step=completion, events=(),
    )


def test_path_lengths_of_polylines() -> None:
    P = np.array([[[0, 0], [1, 1]], [[3, 4], [1, 1]], [[3, 4], [1, 2]]], dtype=float)
    assert np.allclose(path_lengths(P), [5.0, 1.0])


def test_gaps_collisions_and_completion_of_two_discs() -> None:
    sc = parse_scenario(TWO_DISCS)
    # they approach, overlap for two states (0.1 m, then 0.05 m deep), part, overlap again,
    # and end at their goals; robot 0 also grazes the obstacle once (0.02 m deep)
    xs = [(-2.0, 2.0), (-0.3, 0.3), (-0.2, 0.2), (-0.225, 0.225), (-1.0, 1.0),
          (-0.24, 0.24), (2.0, -2.0)]
    poses = np.array([[[a, 0.0], [b, 0.0]] for a, b in xs])
    poses[4, 0] = [0.0, 5.0 - 1.0 - 0.2 + 0.02]  # into the obstacle by 0.02 m
    tr = _trace(sc, poses, completion=6)
    c = clearances(tr)
    assert c.min_robot_gap_m == pytest.approx(0.4 - 0.5)
    assert c.robot_collisions == 2  # two onsets, not four overlapping states
    assert c.min_obstacle_gap_m == pytest.approx(-0.02)
    assert c.obstacle_collisions == 1
    m = compute_metrics(tr)
    assert m.success and m.completion_time_s == pytest.approx(3.0)
    assert m.collisions == 3
    assert m.robots_at_goal == 2
    j = m.to_json()
    for key in ("success", "completion_time_s", "path_length_m", "cycle_time_us",
                "min_robot_gap_m", "min_obstacle_gap_m", "risk_time_share"):
        assert key in j
    assert set(j["cycle_time_us"]) >= {"p50", "p99"}
    assert set(j["risk_time_share"]) == set(RISK_LABELS)


def test_an_unfinished_run_has_no_completion_time() -> None:
    sc = parse_scenario(TWO_DISCS)
    poses = np.array([[[-2.0, 0.0], [2.0, 0.0]], [[-1.0, 0.0], [1.0, 0.0]]])
    m = compute_metrics(_trace(sc, poses))
    assert not m.success and m.completion_time_s is None
    assert m.to_json()["completion_time_s"] is None
    assert m.path_length_m == pytest.approx(1.0)


def test_risk_time_share_counts_robot_cycles() -> None:
    risk = np.array([[0, 2], [1, 2], [2, 3], [0, 0]], dtype=np.int8)
    share = risk_time_share(risk)
    assert list(share) == list(RISK_LABELS)
    assert share[RiskLevel.COMPLETELY_FREE.label] == pytest.approx(3 / 8)
    assert share[RiskLevel.RESTRICTED_FREE.label] == pytest.approx(1 / 8)
    assert share[RiskLevel.WEAK_DEADLOCK.label] == pytest.approx(3 / 8)
    assert share[RiskLevel.STRONG_DEADLOCK.label] == pytest.approx(1 / 8)
    assert sum(share.values()) == pytest.approx(1.0)


def test_cycle_time_percentiles_are_in_microseconds() -> None:
    p = Percentiles.of_seconds(np.arange(1, 101) * 1e-6)
    assert p.p50 == pytest.approx(50.5)
    assert p.p99 == pytest.approx(99.01)
    assert p.mean == pytest.approx(50.5)


POLYGONS = """
[world]
dt = 0.1
steps = 10
[model]
kind = "holonomic"
[[obstacles.polygon]]
vertices = [[2.0, -1.0], [4.0, -1.0], [4.0, 1.0], [2.0, 1.0]]
[[robots]]
footprint = [[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]
start = [0.0, 0.0]
goal = [0.0, 3.0]
[[robots]]
radius = 0.25
start = [0.0, -3.0]
goal = [0.0, -4.0]
"""


def test_polygon_clearances_are_exact_surface_to_surface() -> None:
    sc = parse_scenario(POLYGONS)
    # a unit square robot: at heading 0 its right face is 1.0 m from the obstacle's left
    # face; turned 45 degrees its corner reaches sqrt(0.5) from its centre
    poses = np.array([
        [[0.0, 0.0, 0.0], [0.0, -3.0, 0.0]],
        [[0.0, 0.0, math.pi / 4], [0.0, -3.0, 0.0]],
        [[1.4, 0.0, math.pi / 4], [0.0, -3.0, 0.0]],  # corner 0.107 m deep in the obstacle
        [[0.0, -2.0, 0.0], [0.0, -3.0, 0.0]],  # square above the disc
    ])
    tr = _trace(sc, poses)
    c = clearances(tr)
    assert c.min_obstacle_gap_m == pytest.approx(2.0 - (1.4 + math.sqrt(0.5)))
    assert c.obstacle_collisions == 1
    # robot-robot: square's bottom face at y = -2.5, disc top at y = -2.75
    assert c.min_robot_gap_m == pytest.approx(0.25)
    assert c.robot_collisions == 0
