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

_BLOCK = 65_536
"""Rows of a windowed speed computed at a time."""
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


def group_ids(starts: NDArray[np.bool_]) -> NDArray[np.int64]:
    """[N] each row's group number, ``np.cumsum(starts) - 1`` for ``starts`` of
    :func:`group_starts`: filled group by group when the groups are few."""
    first = np.flatnonzero(starts)
    if first.size > 256 or first.size == 0 or first[0] != 0:
        return np.cumsum(starts) - 1
    ids = np.empty(starts.size, dtype=np.int64)
    for k, (lo, hi) in enumerate(zip(first.tolist(), [*first[1:].tolist(), starts.size],
                                     strict=True)):  # fmt: skip
        ids[lo:hi] = k
    return ids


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
    ``limit`` (:mod:`analytics.screen`), ``_BLOCK`` rows at a time (their temporaries
    stay in the cache)."""
    if len(states) == 0:
        _window(states, window_s)
        return np.zeros(0, dtype=bool)
    t, key = _window_key(states, window_s)
    half = 0.5 * window_s
    x = states[X].to_numpy(np.float64)
    y = states[Y].to_numpy(np.float64)
    vx = states[VX].to_numpy(np.float64)
    vy = states[VY].to_numpy(np.float64)
    result = np.empty(t.size, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for start in range(0, t.size, _BLOCK):
            rows = slice(start, start + _BLOCK)
            lo = np.searchsorted(key, key[rows] - half, side="left")
            hi = np.searchsorted(key, key[rows] + half, side="right") - 1
            span = t[hi] - t[lo]
            dx, dy = x[hi] - x[lo], y[hi] - y[lo]
            wx, wy = vx[rows], vy[rows]
            moving = span > 0
            estimate = np.where(moving, norm_estimate(dx, dy) / span, norm_estimate(wx, wy))
            part = estimate <= limit
            near = np.flatnonzero(unsure(estimate, limit))
            exact = np.where(moving[near], np.hypot(dx[near], dy[near]) / span[near],
                             np.hypot(wx[near], wy[near]))  # fmt: skip
            part[near] = exact <= limit
            result[rows] = part
    return result


def _window_key(states: pd.DataFrame,
                window_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:  # fmt: skip
    """The times [s] and one sorted key for all robots' times, each robot's on a stretch
    of its own, on which a window of ``window_s`` around a row is a ``searchsorted``."""
    if not window_s > 0:
        raise ValueError(f"window_s must be positive, got {window_s}")
    t = states[T_S].to_numpy(np.float64)
    if t.size == 0:
        return t, np.zeros(0)
    gid = group_ids(group_starts(states))
    stride = float(t.max() - t.min()) + 2.0 * window_s + 1.0
    key = (t - t.min()) + gid * stride
    return t, key


def _window(states: pd.DataFrame, window_s: float) -> tuple[NDArray[np.float64],
                                                           NDArray[np.float64],
                                                           NDArray[np.float64]]:  # fmt: skip
    """Per row, the displacement ``dx, dy`` [m] and the time ``span`` [s] between the
    robot's first and last samples within ``window_s`` around it."""
    t, key = _window_key(states, window_s)
    if t.size == 0:
        empty = np.zeros(0)
        return empty, empty, empty
    half = 0.5 * window_s
    lo = np.searchsorted(key, key - half, side="left")
    hi = np.searchsorted(key, key + half, side="right") - 1
    span = t[hi] - t[lo]
    x = states[X].to_numpy(np.float64)
    y = states[Y].to_numpy(np.float64)
    return x[hi] - x[lo], y[hi] - y[lo], span
