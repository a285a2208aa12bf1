"""Reading ``RobotState`` rows decoded in bulk (:func:`~agent.wire.messages.decode_batch`):
tidy columns, and which rows came from a control cycle."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .messages import RobotState
from .messages.fixed import HEADER_LAYOUT


def robot_state_columns(rows: NDArray[np.void]) -> dict[str, NDArray[Any]]:
    """Tidy columns of ``RobotState`` rows: header dropped, flags as bool, unused ``s_i`` NaN.

    Keys: the ``RobotState`` field names, with ``s`` spread over ``s0``, ``s1``, ``s2``
    and its length in ``s_count``.
    """
    columns: dict[str, NDArray[Any]] = {}
    k = rows["s_count"]
    for name, _ in RobotState.LAYOUT[len(HEADER_LAYOUT) :]:
        column = rows[name]
        if name in ("qp_success", "at_goal", "stalled"):
            column = column.astype(np.bool_)
        elif name in ("s0", "s1", "s2"):
            column = np.where(k > int(name[1]), column, np.nan)
        else:
            column = np.ascontiguousarray(column)
        columns[name] = column
    return columns


def ran_a_cycle(solve_time_us: NDArray[Any], cycle_time_us: NDArray[Any]) -> NDArray[np.bool_]:
    """Which ``RobotState`` rows came from a control cycle: one with ``solve_time_us ==
    cycle_time_us == 0`` ran no controller (a batch log's final state, a formation robot
    holding still until it hears its team)."""
    return np.asarray((solve_time_us != 0) | (cycle_time_us != 0))
