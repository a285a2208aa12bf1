"""The paper's batch results through the simulator: Example 1, the three-robot swap and
the safety of the Table II protocol."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agent.cli import main
from agent.control.types import RiskLevel
from agent.scenario import load_scenario
from sim_backend import compute_metrics, run

CENTRES = np.array([[-1.5, 1.0], [-2.5, 0.5]])
CIRCLE20_SEED_1_PATH_M = 14.4707
"""Mean path [m] of circle20 seed 1, shaping on, as recorded (``unjam sim circle20 --seed
1 --json``, 2026-12-18, with the stall resolution and knots in gaps between round
obstacles after 10 s without progress; 29.8 s to complete, where it was 14.2110 m and
29.9 s before those knots). The 50 seeds
of Table II give the mean in ``bench/navigation-50.json``. The run is deterministic: a
path off by more than 5 cm is another trajectory."""


def _cli_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, object]:
    assert main(list(argv)) == 0
    data: dict[str, object] = json.loads(capsys.readouterr().out)
    return data


def _intersection_near(p: np.ndarray) -> np.ndarray:
    """The intersection of the two radius-0.8 circles closest to ``p``."""
    c1, c2 = CENTRES
    d = np.linalg.norm(c2 - c1)
    mid = (c1 + c2) / 2
    half = np.sqrt(0.8**2 - (d / 2) ** 2)
    normal = np.array([-(c2 - c1)[1], (c2 - c1)[0]]) / d
    points = [mid + half * normal, mid - half * normal]
    return min(points, key=lambda q: float(np.linalg.norm(q - p)))


def test_example1_shaping_off_settles_at_the_cbf_intersection(
        capsys: pytest.CaptureFixture[str]) -> None:
    data = _cli_json(capsys, "sim", "example1", "--shaping", "off", "--json")
    assert data["success"] is False and data["completion_time_s"] is None
    trace = run(load_scenario("example1").with_options(shaping=False))
    x = trace.positions[-1, 0]
    assert np.linalg.norm(x - _intersection_near(x)) < 5e-3  # Theorem 1 (ii)
    assert np.linalg.norm(trace.velocities[-1, 0]) < 1e-3  # an equilibrium...
    assert np.linalg.norm(x) > 2.0  # ...that is not the goal
    assert trace.risk[-1, 0] == RiskLevel.WEAK_DEADLOCK
    # Theorem 1 (i) with f = 0, u_bar = 0: grad V = P x is a conical combination of the
    # active barriers' gradients x - c_i
    grad_V = np.diag([1.0, 4.0]) @ x
    lam = np.linalg.solve((x - CENTRES).T, grad_V)
    assert np.all(lam > 0)
    assert data["min_obstacle_gap_m"] == pytest.approx(0.0, abs=1e-3)


def test_example1_shaping_on_reaches_the_origin(capsys: pytest.CaptureFixture[str]) -> None:
    data = _cli_json(capsys, "sim", "example1", "--shaping", "on", "--json")
    assert data["success"] is True
    assert isinstance(data["completion_time_s"], float) and data["completion_time_s"] < 15.0
    assert isinstance(data["min_obstacle_gap_m"], float) and data["min_obstacle_gap_m"] > -1e-3


def test_three_robot_swap_deadlocks_with_shaping_off() -> None:
    trace = run(load_scenario("swap3").with_options(shaping=False))
    m = compute_metrics(trace)
    assert not m.success and m.robots_at_goal == 0
    final = trace.positions[-1]
    assert np.all(np.linalg.norm(final, axis=1) < 0.5)  # stuck near the centre
    assert np.all(trace.goal_error[-1] > 1.5)
    assert np.all(np.linalg.norm(trace.velocities[-1], axis=1) < 1e-3)
    assert np.all(trace.risk[-1] == RiskLevel.WEAK_DEADLOCK)
    assert m.min_robot_gap_m is not None and m.min_robot_gap_m >= -1e-3
    assert m.collisions == 0


def test_three_robot_swap_completes_with_shaping_on() -> None:
    m = compute_metrics(run(load_scenario("swap3").with_options(shaping=True)))
    assert m.success and m.robots_at_goal == 3
    assert m.min_robot_gap_m is not None and m.min_robot_gap_m >= -1e-3
    assert m.collisions == 0
    assert m.risk_time_share[RiskLevel.WEAK_DEADLOCK.label] > 0  # it did meet the deadlock


def _assert_safe(m_json: dict[str, object]) -> None:
    gap_r, gap_o = m_json["min_robot_gap_m"], m_json["min_obstacle_gap_m"]
    assert isinstance(gap_r, float) and gap_r >= -1e-3  # distance >= 2 r - 1e-3
    assert isinstance(gap_o, float) and gap_o >= -1e-3  # penetration <= 1e-3
    assert m_json["collisions"] == 0


def test_circle20_is_safe_and_completes_with_shaping_on(
        capsys: pytest.CaptureFixture[str]) -> None:
    data = _cli_json(capsys, "sim", "circle20", "--seed", "1", "--json")
    _assert_safe(data)
    assert data["success"] is True
    assert data["path_length_m"] == pytest.approx(CIRCLE20_SEED_1_PATH_M, abs=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2, 3])
@pytest.mark.parametrize("shaping", ["on", "off"])
def test_circle20_is_safe_in_every_trial(capsys: pytest.CaptureFixture[str], seed: int,
                                         shaping: str) -> None:
    data = _cli_json(capsys, "sim", "circle20", "--seed", str(seed), "--shaping", shaping,
                     "--json")
    _assert_safe(data)
    if shaping == "off":  # the deadlocks show: not one trial of 50 succeeds without shaping
        assert data["success"] is False


@pytest.mark.slow
def test_table_ii_over_ten_seeds_meets_the_figures_the_readme_states(
        capsys: pytest.CaptureFixture[str]) -> None:
    """``unjam bench navigation --trials 10``: with shaping on every trial succeeds, the
    mean completion time is at most 31 s and the mean path at most 14.9 m (the paper's
    Table II: 100%, 33.07 s, 14.75 m); with shaping off none succeeds; no collision."""
    data = _cli_json(capsys, "bench", "navigation", "--trials", "10", "--json")
    on, off = data["shaping_on"], data["shaping_off"]
    assert isinstance(on, dict) and isinstance(off, dict)
    assert on["trials"] == 10 and on["success_rate"] == 1.0, on["failed_seeds"]
    assert on["completion_time_s"]["mean"] <= 31.0
    assert on["path_length_m"]["mean"] <= 14.9
    assert off["trials"] == 10 and off["success_rate"] == 0.0
    assert on["collisions"] == off["collisions"] == 0
