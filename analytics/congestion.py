"""Congestion level of a fleet over time (Sec. VIII-A, Fig. 18).

A robot is *congested* at a time step when it is (almost) stopped but not at its goal:
``||v_i|| <= 0.05 m/s`` and ``||e_i|| > 0.1 m``. Its speed ``||v_i||`` is measured from
its positions, as its displacement over one second (``speed_window_s``): a logged
velocity is the command, and a robot stuck in a deadlock can chatter on the spot with
commands of half a metre per second. The fleet's *congestion level* at a
time step is the share of its robots that are congested; 1.0 (100%) is a system-wide
deadlock. Fig. 18 averages the level over 1-minute intervals for each trial and shows,
per interval, the mean across trials with the min-max range as error bars.

Levels here are shares in [0, 1]; plots show them in percent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from analytics.frames import GOAL_ERROR, ROBOT, T_S, TRIAL, VX, VY, X, Y, speed
from analytics.timebase import STEP, common_slots, measured_speed_at_most, sample_period

LEVEL = "level"
"""Share of congested robots [0, 1]."""
ROBOTS = "robots"
"""Robots with a sample at the time step."""
CONGESTED = "congested"
"""Congested robots at the time step."""
INTERVAL = "interval"
"""Interval index ``floor(t_s / interval_s)``."""
START_S = "start_s"
END_S = "end_s"


@dataclass(frozen=True, kw_only=True, slots=True)
class CongestionThresholds:
    """When a robot counts as congested (Sec. VIII-A).

    ``speed_max`` [m/s]: at or below this speed the robot is stopped;
    ``goal_error_min`` [m]: above this position error it has not reached its target;
    ``speed_window_s`` [s]: the speed is the displacement over this window
    (:func:`analytics.timebase.measured_speed`); ``None``: the logged (commanded)
    velocity.
    """

    speed_max: float = 0.05
    goal_error_min: float = 0.1
    speed_window_s: float | None = 1.0

    def __post_init__(self) -> None:
        if self.speed_max < 0 or self.goal_error_min < 0:
            raise ValueError("congestion thresholds must be non-negative")
        if self.speed_window_s is not None and not self.speed_window_s > 0:
            raise ValueError(f"speed_window_s must be positive or None, got "
                             f"{self.speed_window_s}")


DEFAULT_THRESHOLDS = CongestionThresholds()
_ROUNDING = 1e-9


def congested(
    states: pd.DataFrame, thresholds: CongestionThresholds = DEFAULT_THRESHOLDS
) -> NDArray[np.bool_]:
    """[N] whether each states row is congested: ``||v|| <= v_max`` and ``||e|| > e_min``.

    ``states`` sorted by trial, robot, time. Comparisons allow ``1e-9`` of rounding, so a
    speed of exactly ``v_max`` counts.
    """
    error = states[GOAL_ERROR].to_numpy(np.float64)
    window = thresholds.speed_window_s
    limit = thresholds.speed_max + _ROUNDING
    if window is None:
        stopped = speed(states) <= limit
    else:
        stopped = measured_speed_at_most(states, window, limit)
    return stopped & (error > thresholds.goal_error_min + _ROUNDING)


def congestion_levels(
    states: pd.DataFrame,
    *,
    thresholds: CongestionThresholds = DEFAULT_THRESHOLDS,
    step_s: float | None = None,
    flags: NDArray[np.bool_] | None = None,
) -> pd.DataFrame:
    """Congestion level per trial and common time step.

    ``states`` sorted by trial, robot, time. Robots are put on common steps of period
    ``step_s`` (default: the median sample period, see ``analytics.timebase``).
    ``flags``, if given, is ``congested(states, thresholds)``, computed once by a caller
    that needs it too; it is used when every row is on a step of its own (else the
    flags of the rows kept on the common steps are computed here).
    Returns columns ``trial, step, t_s, robots, congested, level`` sorted by trial, time.
    """
    step = sample_period(states) if step_s is None else step_s
    slots, keep = common_slots(states, step)
    if keep is None:
        trial = states[TRIAL]
        flagged = congested(states, thresholds) if flags is None else flags
    else:
        kept = states.loc[keep, [TRIAL, ROBOT, T_S, X, Y, VX, VY, GOAL_ERROR]]
        kept = kept.reset_index(drop=True)
        trial, slots = kept[TRIAL], slots[keep]
        flagged = congested(kept, thresholds)
    codes, trials = pd.factorize(trial, sort=True)
    group, first = _groups_of(codes.astype(np.int64), slots)
    robots = np.bincount(group, minlength=first.size)
    counted = np.bincount(group[flagged[codes >= 0]], minlength=first.size)
    out = pd.DataFrame({TRIAL: trials.take(codes[first]), STEP: slots[first]})
    out[T_S] = out[STEP].to_numpy(np.float64) * step
    out[ROBOTS] = robots.astype(np.int64)
    out[CONGESTED] = counted.astype(np.int64)
    out[LEVEL] = out[CONGESTED].to_numpy(np.float64) / out[ROBOTS].to_numpy(np.float64)
    return out


def _groups_of(
    codes: NDArray[np.int64], slots: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Rows with a trial (``codes >= 0``): each one's (trial, slot) group, numbered in
    trial then slot order, and one row of each group.

    A dense count over every (trial, slot) pair when there are not many more pairs
    than rows, else a sort."""
    named = np.flatnonzero(codes >= 0)
    if named.size < codes.size:
        codes, slots = codes[named], slots[named]
    if not codes.size:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    low = int(slots.min())
    span = int(slots.max()) - low + 1
    key = codes * span + (slots - low)
    size = (int(codes.max()) + 1) * span
    if size <= 4 * key.size + 65_536:
        seen = np.zeros(size, dtype=np.int64)
        seen[key] = 1
        number = np.cumsum(seen) - 1
        group = number[key]
        first = np.zeros(int(number[-1]) + 1, dtype=np.int64)
        first[group] = np.arange(key.size)
    else:
        _, index, group = np.unique(key, return_index=True, return_inverse=True)
        first = index.astype(np.int64)
    return group.astype(np.int64), named[first]


def congestion_by_trial_interval(levels: pd.DataFrame, *, interval_s: float = 60.0) -> pd.DataFrame:
    """Mean congestion level of each trial in each interval of ``interval_s`` seconds.

    ``levels`` as from ``congestion_levels``. Returns ``trial, interval, start_s, end_s,
    level``; interval ``k`` holds the time steps with ``k * interval_s <= t_s <
    (k + 1) * interval_s``.
    """
    if interval_s <= 0:
        raise ValueError(f"interval_s must be positive, got {interval_s}")
    index = np.floor(levels[T_S].to_numpy(np.float64) / interval_s).astype(np.int64)
    table = pd.DataFrame({TRIAL: levels[TRIAL], INTERVAL: index, LEVEL: levels[LEVEL]})
    out = table.groupby([TRIAL, INTERVAL], sort=True, observed=True)[LEVEL].mean().reset_index()
    out[START_S] = out[INTERVAL].to_numpy(np.float64) * interval_s
    out[END_S] = out[START_S] + interval_s
    return out[[TRIAL, INTERVAL, START_S, END_S, LEVEL]]


def congestion_by_interval(levels: pd.DataFrame, *, interval_s: float = 60.0) -> pd.DataFrame:
    """Fig. 18: per interval, the mean, min and max over trials of each trial's mean level.

    Returns ``interval, start_s, end_s, mean, min, max, trials`` (``trials``: how many
    trials have data in the interval).
    """
    per_trial = congestion_by_trial_interval(levels, interval_s=interval_s)
    grouped = per_trial.groupby([INTERVAL, START_S, END_S], sort=True)[LEVEL]
    out = grouped.agg(["mean", "min", "max", "size"]).reset_index()
    return out.rename(columns={"size": "trials"})
