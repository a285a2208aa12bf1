"""Common time steps for robots that were sampled asynchronously.

Robots of a distributed run log on their own clocks, so "the same time step" means the
same slot of a grid of period ``step_s``: a sample at ``t_s`` belongs to slot
``round(t_s / step_s)``, and a robot with several samples in one slot is represented by
the last one. Batch simulator logs, sampled on the grid already, pass through unchanged.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from analytics.frames import ROBOT, T_S, TRIAL, VX, VY, X, Y, speed
from analytics.screen import norm_estimate, unsure

STEP = "step"
"""Column added by ``on_common_steps``: the slot index ``round(t_s / step_s)`` (int)."""


def group_starts(states: pd.DataFrame, keys: tuple[str, ...] = (TRIAL, ROBOT)) -> NDArray[np.bool_]:
    """[N] True where a row starts a new ``keys`` group (rows sorted by ``keys``)."""
    n = len(states)
    starts = np.zeros(n, dtype=bool)
    if n == 0:
        return starts
    starts[0] = True
    for key in keys:
        col = states[key]
        values = col.cat.codes.to_numpy() if isinstance(col.dtype, pd.CategoricalDtype) else col
        arr = np.asarray(values)
        starts[1:] |= arr[1:] != arr[:-1]
    return starts


def sample_period(states: pd.DataFrame) -> float:
    """Median interval between consecutive samples of one robot [s] (0.05 if unknown).

    ``states`` must be sorted by trial, robot, time (``validate_states`` does that).
    """
    t = states[T_S].to_numpy(np.float64)
    if t.size < 2:
        return 0.05
    dt = np.diff(t)
    keep = ~group_starts(states)[1:] & (dt > 0)
    return float(np.median(dt[keep])) if keep.any() else 0.05


def step_index(t_s: NDArray[np.float64], step_s: float) -> NDArray[np.int64]:
    """Slot index ``round(t_s / step_s)`` of every time [s]."""
    return np.rint(t_s / step_s).astype(np.int64)


def on_common_steps(states: pd.DataFrame, step_s: float | None = None) -> pd.DataFrame:
    """One row per (trial, robot, slot): the robot's last sample in that slot.

    ``states`` sorted by trial, robot, time (as ``validate_states`` returns it); the
    result keeps that order and adds the int column ``STEP``. ``step_s`` defaults to
    ``sample_period(states)``.
    """
    slots, keep = common_slots(states, step_s)
    if keep is None:
        return states.assign(**{STEP: slots})
    return states.loc[keep].assign(**{STEP: slots[keep]}).reset_index(drop=True)


def common_slots(
    states: pd.DataFrame, step_s: float | None = None
) -> tuple[NDArray[np.int64], NDArray[np.bool_] | None]:
    """Every row's slot index and which rows ``on_common_steps`` keeps (``None``: all of
    them, each row alone in its robot's slot). ``states`` sorted by trial, robot, time."""
    step = sample_period(states) if step_s is None else step_s
    if step <= 0:
        raise ValueError(f"step_s must be positive, got {step}")
    slots = step_index(states[T_S].to_numpy(np.float64), step)
    keep = np.ones(len(states), dtype=bool)
    if len(states) > 1:
        keep[:-1] = group_starts(states)[1:] | (slots[1:] != slots[:-1])
    return slots, None if keep.all() else keep


def measured_speed(states: pd.DataFrame, window_s: float) -> NDArray[np.float64]:
    """[N] each row's speed [m/s] as the robot's displacement over a window of ``window_s``.

    For a sample at ``t``: the straight-line distance between the robot's first sample at
    or after ``t - window_s / 2`` and its last at or before ``t + window_s / 2``, over the
    time between them (the window is cut at the ends of the robot's samples). A robot
    that chatters on the spot has a high command and a speed near zero here. A row with
    no other sample of its robot within the window keeps its logged velocity
    (:func:`analytics.frames.speed`). ``states`` sorted by trial, robot, time.
    """
    n = len(states)
    if n == 0:
        _window(states, window_s)
        return np.zeros(0)
    dx, dy, span = _window(states, window_s)
    logged = speed(states)
    with np.errstate(divide="ignore", invalid="ignore"):
        moved = np.hypot(dx, dy) / span
    result: NDArray[np.float64] = np.where(span > 0, moved, logged)
    return result


def measured_speed_at_most(states: pd.DataFrame, window_s: float,
                           limit: float) -> NDArray[np.bool_]:  # fmt: skip
    """[N] ``measured_speed(states, window_s) <= limit``, the same answer, with the
    lengths' ``np.hypot`` computed only for the rows whose fast estimate lies near
    ``limit`` (:mod:`analytics.screen`)."""
    if len(states) == 0:
        _window(states, window_s)
        return np.zeros(0, dtype=bool)
    dx, dy, span = _window(states, window_s)
    vx = states[VX].to_numpy(np.float64)
    vy = states[VY].to_numpy(np.float64)
    moving = span > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        estimate = np.where(moving, norm_estimate(dx, dy) / span, norm_estimate(vx, vy))
        result: NDArray[np.bool_] = estimate <= limit
        rows = np.flatnonzero(unsure(estimate, limit))
        exact = np.where(moving[rows], np.hypot(dx[rows], dy[rows]) / span[rows],
                         np.hypot(vx[rows], vy[rows]))  # fmt: skip
    result[rows] = exact <= limit
    return result


def _window(states: pd.DataFrame, window_s: float) -> tuple[NDArray[np.float64],
                                                           NDArray[np.float64],
                                                           NDArray[np.float64]]:  # fmt: skip
    """Per row, the displacement ``dx, dy`` [m] and the time ``span`` [s] between the
    robot's first and last samples within ``window_s`` around it."""
    if not window_s > 0:
        raise ValueError(f"window_s must be positive, got {window_s}")
    t = states[T_S].to_numpy(np.float64)
    if t.size == 0:
        empty = np.zeros(0)
        return empty, empty, empty
    gid = np.cumsum(group_starts(states)) - 1
    # One sorted key for all robots: each robot's times on a stretch of their own.
    stride = float(t.max() - t.min()) + 2.0 * window_s + 1.0
    key = (t - t.min()) + gid * stride
    half = 0.5 * window_s
    lo = np.searchsorted(key, key - half, side="left")
    hi = np.searchsorted(key, key + half, side="right") - 1
    span = t[hi] - t[lo]
    x = states[X].to_numpy(np.float64)
    y = states[Y].to_numpy(np.float64)
    return x[hi] - x[lo], y[hi] - y[lo], span
