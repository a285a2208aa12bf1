"""Task logic: navigation error and completion (eq. 45, Table II's 0.05 m)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.errors import ConfigError
from agent.tasks import GOAL_TOLERANCE_M, NavigationTask, Task


def test_navigation_error_is_position_minus_goal() -> None:
    task = NavigationTask(goal=(1.0, -2.0))
    status = task.evaluate(np.array([4.0, 2.0]), {})
    assert np.array_equal(status.e, [3.0, 4.0])
    assert status.error_norm == 5.0
    assert status.u_bar is None
    assert not status.done


def test_navigation_uses_only_the_position_of_a_pose_with_heading() -> None:
    status = NavigationTask(goal=(0.0, 0.0)).evaluate(np.array([0.01, 0.02, 2.5]), {})
    assert status.e.shape == (2,)
    assert status.done


@pytest.mark.parametrize(("offset", "done"), [(GOAL_TOLERANCE_M * 0.999, True),
                                             (GOAL_TOLERANCE_M * 1.001, False)])
def test_goal_is_reached_within_five_centimetres(offset: float, done: bool) -> None:
    assert GOAL_TOLERANCE_M == 0.05
    task = NavigationTask(goal=(2.0, 3.0))
    assert task.evaluate(np.array([2.0, 3.0 + offset]), {}).done is done


def test_navigation_has_no_peers_and_fits_the_task_protocol() -> None:
    task: Task = NavigationTask(goal=(0.0, 0.0))
    assert task.peers == ()


@pytest.mark.parametrize("bad", [{"goal": (0.0,)}, {"goal": (0.0, float("nan"))},
                                 {"goal": (0.0, 0.0), "tolerance": 0.0}])
def test_bad_navigation_tasks_fail_at_construction(bad: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        NavigationTask(**bad)  # type: ignore[arg-type]
