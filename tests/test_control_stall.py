"""Stall detection (agent.control.stall) and its figures in the batch metrics."""

from __future__ import annotations

import numpy as np
import pytest

from agent.control.stall import StallMonitor, StallParams
from agent.errors import ConfigError
from sim_backend.metrics import stall_figures

DT = 0.1


def _feed(errors: list[float], done: list[bool] | None = None) -> list[bool]:
    mon = StallMonitor(StallParams(window_s=5.0, margin_m=0.05))
    done = done or [False] * len(errors)
    return [mon.update(k * DT, e, d) for k, (e, d) in enumerate(zip(errors, done, strict=True))]


def test_standing_still_is_a_stall_after_the_window() -> None:
    flags = _feed([2.0] * 100)
    assert not any(flags[:50])  # 0 .. 4.9 s
    assert all(flags[50:])  # from 5.0 s on


def test_steady_progress_is_no_stall() -> None:
    # 0.2 m/s towards the goal, far above the 1 cm/s the defaults ask for
    assert not any(_feed([5.0 - 0.02 * k for k in range(200)]))


def test_shuttling_at_full_speed_is_a_stall() -> None:
    # up and down a 2 m arm at 1 m/s: never better than the first approach
    t = np.arange(300) * DT
    err = 3.0 + np.abs((t % 4.0) - 2.0)
    flags = _feed(err.tolist())
    assert flags[-1]
    first = flags.index(True)
    assert 5.0 <= first * DT < 8.0


def test_progress_ends_a_stall() -> None:
    errors = [2.0] * 80 + [2.0 - 0.1 * k for k in range(1, 11)]
    flags = _feed(errors)
    assert flags[79]
    assert not flags[-1]


def test_done_is_never_stalled_and_a_new_goal_starts_over() -> None:
    errors = [0.04] * 100 + [3.0] * 40
    done = [True] * 100 + [False] * 40
    flags = _feed(errors, done)
    assert not any(flags)  # done, then a new goal only 4 s old


def test_bad_parameters_name_the_field() -> None:
    with pytest.raises(ConfigError, match="window_s"):
        StallParams(window_s=0.0)


def test_stall_figures_sum_and_longest_run() -> None:
    stalled = np.zeros((10, 2), dtype=bool)
    stalled[2:5, 0] = True  # 3 cycles
    stalled[6:7, 0] = True  # 1 cycle
    stalled[0:4, 1] = True  # 4 cycles
    total, longest = stall_figures(stalled, 0.5)
    assert total == pytest.approx(8 * 0.5)
    assert longest == pytest.approx(4 * 0.5)
    assert stall_figures(None, 0.1) == (0.0, 0.0)
