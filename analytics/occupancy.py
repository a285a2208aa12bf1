"""Occupancy heatmaps: the share of time each grid cell holds a robot (Sec. VIII-A, Fig. 17).

The workspace is divided into square cells (0.05 m in the paper). For each time interval
(1 min in the paper) and each cell, the *occupancy* is the share of the interval's logged
time during which some robot occupies the cell, summed over robots: a robot that sits
still for half of the interval contributes 0.5 to every cell it occupies.

Footprint. By default (``footprint="disc"``) a robot occupies every cell whose centre
lies inside its disc of radius ``radius``, plus the cell that holds its centre (so that a
robot smaller than a cell still shows). This reads as "the cell is occupied by a robot"
and makes a stopped robot look as big as it is. ``footprint="centre"`` counts only the
cell that holds the robot's centre, a density of positions like a trajectory histogram.
Both give the same answer for the cell under a robot's centre.

Time weighting. A sample stands for the time until its robot's next sample (a
zero-order hold). When the next sample is more than ``MAX_HOLD`` of that robot's median
sample periods away, the log has a gap (lost messages of a distributed run): the sample
holds one period and the rest of the gap counts as time where the robot was *not* seen,
instead of stretching its other samples. A robot's last sample holds one
median period, but not past the end of its interval (so a run of ``n`` samples of
period ``dt`` spans ``n * dt``, and a run that ends a hair before a boundary does not
open a sliver of an interval), and nothing if it lies on a boundary (a batch log ends
with the state after the last step, at the run's end: that opens no interval of its
own). Held time that crosses an interval boundary is split between the intervals.

Denominator. The share is the occupied time over the interval's *logged time*: the
part of ``[k, k + 1) * interval_s`` that the trial's log spans (its first sample to the
end of the time its last sample holds). A full interval's logged time is
``interval_s``. The last interval of a run that ends mid-interval is divided by the
time actually logged (a 40 s run with 60 s intervals: by 40 s, so a robot parked for the
whole run shows 100%), which keeps its panel comparable with full ones; dividing by the
full ``interval_s`` instead would fade a partial panel by the share that is missing.
``OccupancyGrid.ends_s`` says where each interval's logged time ends, and the plots
title a partial panel with it. Several trials are pooled: occupied time summed over
trials over logged time summed over trials (the mean over trials when they cover the
interval alike). Shares are clipped to 1, which only matters when robot discs overlap
(a collision).

Computation is vectorised: each sample adds one run of cells per covered row to a
difference array (``np.bincount``), and a cumulative sum along x fills the runs. Memory
is ``intervals * rows * columns * 8`` bytes; time is linear in the number of samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from analytics.frames import RADIUS, ROBOT, T_S, TRIAL, MapInfo, X, Y

FloatArray = NDArray[np.float64]
Footprint = Literal["disc", "centre"]

DISPLAY_CAP = 0.5
"""The paper caps the displayed occupancy at 50% to tell low shares apart (Fig. 17)."""
MAX_HOLD = 2.0
GAP_MIN_S = 0.5
"""[s] Nor is a step shorter than this a gap, whatever the median period: a loop slowed
down by a loaded host (20 Hz, then 8 Hz) loses no time it was seen (an agent's states
turn stale after 0.5 s)."""
"""Samples further apart than this many median sample periods of their robot bound a gap."""
SHARE_LABEL = "% of the interval's logged time"
"""What an occupancy share is a share of, in words (for colour bars)."""
_EPS_S = 1e-9

_BATCH = 262_144
_BLOCK = 16_384


@dataclass(frozen=True, kw_only=True, slots=True)
class OccupancyGrid:
    """Occupancy per interval on a regular grid.

    ``share`` [K, H, W] in [0, 1]: interval ``k``, row ``j`` (y), column ``i`` (x), the
    occupied share of the interval's logged time; ``x_edges`` [W + 1], ``y_edges``
    [H + 1] cell edges [m]; ``starts_s`` [K] interval start times [s]; ``ends_s`` [K]
    where the logged time of each interval ends (``starts_s + interval_s`` but for a
    run's last, partial interval) [s]; ``logged_s`` [K] logged time summed over trials
    [s]; ``trials`` [K] trials with data in each interval.
    """

    share: FloatArray
    x_edges: FloatArray
    y_edges: FloatArray
    starts_s: FloatArray
    ends_s: FloatArray
    logged_s: FloatArray
    interval_s: float
    cell_m: float
    footprint: Footprint
    trials: NDArray[np.int64]

    @property
    def intervals(self) -> int:
        return int(self.share.shape[0])

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """``(row, column)`` of the cell holding the point ``(x, y)`` [m]."""
        i = int(np.floor((x - self.x_edges[0]) / self.cell_m))
        j = int(np.floor((y - self.y_edges[0]) / self.cell_m))
        return j, i


def occupancy(
    states: pd.DataFrame,
    *,
    map_info: MapInfo | None = None,
    cell_m: float = 0.05,
    interval_s: float = 60.0,
    footprint: Footprint = "disc",
) -> OccupancyGrid:
    """Occupied share of the logged time of every cell of ``map_info``'s bounds, per interval.

    ``states`` rows need ``trial, robot, t_s, x, y`` (and ``radius`` for discs); the map
    defaults to one around the data. Interval ``k`` covers ``[k, k + 1) * interval_s``;
    see the module docstring for how samples are weighted and what the share is of.
    """
    if cell_m <= 0 or interval_s <= 0:
        raise ValueError("cell_m and interval_s must be positive")
    bounds = (map_info or MapInfo.around(states)).bounds
    x0, y0 = bounds[0], bounds[2]
    width = int(np.ceil((bounds[1] - x0) / cell_m - 1e-9))
    height = int(np.ceil((bounds[3] - y0) / cell_m - 1e-9))
    x_edges = x0 + cell_m * np.arange(width + 1, dtype=np.float64)
    y_edges = y0 + cell_m * np.arange(height + 1, dtype=np.float64)

    px = states[X].to_numpy(np.float64)
    py = states[Y].to_numpy(np.float64)
    t = states[T_S].to_numpy(np.float64)
    ok = np.isfinite(px) & np.isfinite(py) & np.isfinite(t)
    if footprint == "disc":
        radius = states[RADIUS].to_numpy(np.float64)
        ok &= np.isfinite(radius)
    elif footprint == "centre":
        radius = np.zeros(len(states))
    else:
        raise ValueError(f"footprint must be 'disc' or 'centre', got {footprint!r}")
    if not ok.all():
        px, py, t, radius = px[ok], py[ok], t[ok], radius[ok]
    trial_code = pd.factorize(states[TRIAL])[0].astype(np.int64)[ok]
    robot_code = _robot_codes(states[ROBOT].to_numpy(np.int64))[ok]
    held = _hold(trial_code, robot_code, t, interval_s)
    pieces = _split(held.begin, held.end, interval_s)
    intervals = int(pieces.interval.max()) + 1 if pieces.interval.size else 0
    samples = _Samples(x=px[pieces.sample], y=py[pieces.sample],
                       radius=np.maximum(radius, 0.0)[pieces.sample],
                       interval=pieces.interval, weight=pieces.duration)  # fmt: skip

    starts = interval_s * np.arange(intervals, dtype=np.float64)
    # Logged time of each trial in each interval: the overlap of its span with it.
    span_lo = np.maximum(held.trial_begin[:, None], starts[None, :])
    span_hi = np.minimum(held.trial_end[:, None], starts[None, :] + interval_s)
    logged = np.maximum(span_hi - span_lo, 0.0)
    logged[logged <= _EPS_S] = 0.0
    logged_s = logged.sum(axis=0) if logged.size else np.zeros(intervals)
    trials = (logged > 0).sum(axis=0).astype(np.int64) if logged.size else np.zeros(
        intervals, dtype=np.int64)
    ends = np.minimum(starts + interval_s, float(held.trial_end.max()) if intervals else 0.0)

    geometry = _Geometry(x0=x0, y0=y0, cell=cell_m, shape=(intervals, height, width))
    stamp = _stamp_centres if footprint == "centre" else _stamp_discs
    share = stamp(samples, geometry) / np.maximum(logged_s, _EPS_S)[:, None, None]
    np.clip(share, 0.0, 1.0, out=share)
    return OccupancyGrid(
        share=share,
        x_edges=x_edges,
        y_edges=y_edges,
        starts_s=starts,
        ends_s=ends,
        logged_s=logged_s,
        interval_s=interval_s,
        cell_m=cell_m,
        footprint=footprint,
        trials=trials,
    )


def _robot_codes(robot: NDArray[np.int64]) -> NDArray[np.int64]:
    """Small non-negative numbers, one per robot id (ids minus the smallest when they
    span a range not much wider than the rows, else numbered by first appearance)."""
    if robot.size == 0:
        return robot
    low = int(robot.min())
    if int(robot.max()) - low <= 4 * robot.size + 65_536:
        return robot - low
    return pd.factorize(robot)[0].astype(np.int64)


class _Held(NamedTuple):
    """Per sample the held time ``[begin, end)`` [s]; per trial code its logged span [s]."""

    begin: FloatArray
    end: FloatArray
    trial_begin: FloatArray
    trial_end: FloatArray


def _hold(
    trial: NDArray[np.int64], robot: NDArray[np.int64], t: FloatArray, interval_s: float
) -> _Held:
    """How long each sample holds its robot's position (zero-order hold, capped).

    A sample holds until the robot's next sample if that comes within ``MAX_HOLD``
    median periods of the robot, else (a gap) for one period; its last sample holds one
    period, cut at the end of its interval (a robot with one sample holds nothing). A
    trial spans its samples' held time.
    """
    n = t.size
    if n == 0:
        empty = np.zeros(0)
        return _Held(begin=empty, end=empty, trial_begin=empty, trial_end=empty)
    robots = int(robot.max()) + 1
    key = trial * robots + robot
    order = np.lexsort((t, key)) if _unsorted(key, t) else None
    ts = t if order is None else t[order]
    if order is not None:
        key = key[order]
    last = np.ones(n, dtype=bool)
    np.not_equal(key[1:], key[:-1], out=last[:-1])
    ends = np.flatnonzero(last)  # each robot's last sample
    dt = np.empty(n)
    np.subtract(ts[1:], ts[:-1], out=dt[:-1])
    dt[ends] = np.nan
    usable = dt > 0
    usable[ends] = False
    by_key = np.zeros(int(key.max()) + 1)
    steps, owner = dt[usable], key[usable]  # ``owner`` sorted: one run per robot
    if owner.size:
        first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        for lo, hi in zip(first.tolist(), [*first[1:].tolist(), owner.size], strict=True):
            by_key[owner[lo]] = np.median(steps[lo:hi])
    del steps, owner, usable
    period_s = by_key[key]
    limit = period_s * MAX_HOLD
    np.maximum(limit, GAP_MIN_S, out=limit)
    gap = dt > limit  # a slower loop is no gap
    gap[ends] = True
    hold = dt
    np.copyto(hold, period_s, where=gap)  # a gap, or the end
    at_end = ts[ends]
    boundary = (np.floor(at_end / interval_s) + 1.0) * interval_s
    held = np.minimum(hold[ends], boundary - at_end)
    # A last sample right on a boundary (a batch log's final state, at the end of the run)
    # would open an interval of one period: it holds nothing.
    held[np.abs(at_end - (boundary - interval_s)) <= _EPS_S] = 0.0
    hold[ends] = held
    if order is None:
        begin, end = ts, ts + hold
    else:
        begin = np.empty(n)
        end = np.empty(n)
        begin[order] = ts
        end[order] = ts + hold
    trials = int(trial.max()) + 1
    trial_begin = np.full(trials, np.inf)
    trial_end = np.full(trials, -np.inf)
    np.minimum.at(trial_begin, trial, begin)
    np.maximum.at(trial_end, trial, end)
    return _Held(begin=begin, end=end, trial_begin=trial_begin, trial_end=trial_end)


def _unsorted(key: NDArray[np.int64], t: FloatArray) -> bool:
    step = np.diff(key)
    return bool((step < 0).any() or ((step == 0) & (np.diff(t) < 0)).any())


class _Pieces(NamedTuple):
    """Held time cut at interval boundaries: source sample, interval, duration [s]."""

    sample: NDArray[np.int64]
    interval: NDArray[np.int64]
    duration: FloatArray


def _split(begin: FloatArray, end: FloatArray, interval_s: float) -> _Pieces:
    """Each ``[begin, end)`` cut into one piece per interval it overlaps (slivers under
    1 ns, from rounding, are dropped)."""
    samples: list[NDArray[np.int64]] = []
    intervals: list[NDArray[np.int64]] = []
    durations: list[FloatArray] = []
    index = np.arange(begin.size, dtype=np.int64)
    lo = begin
    while index.size:
        k = np.floor(lo / interval_s).astype(np.int64)
        boundary = np.asarray((k + 1) * interval_s, dtype=np.float64)
        hi = np.minimum(end[index], boundary)
        keep = hi - lo > _EPS_S
        samples.append(index[keep])
        intervals.append(k[keep])
        durations.append((hi - lo)[keep])
        more = end[index] - boundary > _EPS_S
        index, lo = index[more], boundary[more]
    return _Pieces(sample=np.concatenate(samples) if samples else index,
                   interval=np.concatenate(intervals) if intervals else index,
                   duration=np.concatenate(durations) if durations else np.zeros(0))


class _Samples(NamedTuple):
    """Robot positions [m], disc radii [m], interval index and time weight, one per sample."""

    x: FloatArray
    y: FloatArray
    radius: FloatArray
    interval: NDArray[np.int64]
    weight: FloatArray


class _Geometry(NamedTuple):
    """Grid origin [m], cell size [m] and ``(intervals, rows, columns)``."""

    x0: float
    y0: float
    cell: float
    shape: tuple[int, int, int]


def _stamp_centres(samples: _Samples, grid: _Geometry) -> FloatArray:
    """Each sample's weight on the cell that holds its centre."""
    intervals, height, width = grid.shape
    i = np.floor((samples.x - grid.x0) / grid.cell).astype(np.int64)
    j = np.floor((samples.y - grid.y0) / grid.cell).astype(np.int64)
    inside = (i >= 0) & (i < width) & (j >= 0) & (j < height)
    flat = (samples.interval[inside] * height + j[inside]) * width + i[inside]
    counts = np.bincount(flat, weights=samples.weight[inside], minlength=intervals * height * width)
    return np.asarray(counts, dtype=np.float64).reshape(grid.shape)


def _stamp_discs(samples: _Samples, grid: _Geometry) -> FloatArray:
    """Each sample's weight on the cells with centre inside its disc (or holding its centre).

    Per covered row, the covered columns form one run ``lo..hi``: add the weight at
    ``lo`` and subtract it at ``hi + 1`` of a difference array, then sum along x. The
    runs are found in blocks of ``_BLOCK`` samples (their temporaries stay in the
    cache) and added to the difference array ``_BATCH`` samples at a time, in sample
    order.
    """
    intervals, height, width = grid.shape
    stride = width + 1
    total = intervals * height * stride
    diff = np.zeros(total, dtype=np.float64)
    if samples.x.size == 0:
        return diff.reshape(intervals, height, stride)[:, :, :width]
    offsets = _row_offsets(samples, grid)
    for start in range(0, samples.x.size, _BATCH):
        runs = [_runs(samples, grid, offsets, lo, min(lo + _BLOCK, start + _BATCH))
                for lo in range(start, min(start + _BATCH, samples.x.size), _BLOCK)]
        begin, end, weight = (np.concatenate(part) for part in zip(*runs, strict=True))
        diff += np.bincount(begin, weights=weight, minlength=total)
        diff -= np.bincount(end, weights=weight, minlength=total)
    filled = np.cumsum(diff.reshape(intervals, height, stride), axis=2)
    return np.ascontiguousarray(filled[:, :, :width])


def _row_offsets(samples: _Samples, grid: _Geometry) -> NDArray[np.int64]:
    """The rows, relative to a disc's centre row, that some disc of ``samples`` can meet.

    Row offset ``k`` from the centre's row is at least ``(|k| - 0.5)`` cells from the
    centre, so no row beyond ``r / cell + 0.5`` can meet a disc of radius ``r``; the
    rows kept allow a margin far above the rounding of the positions.
    """
    radius = float(samples.radius.max())
    size = max(abs(grid.y0), float(np.abs(samples.y).max())) if samples.y.size else 0.0
    margin = 1e-9 * (1.0 + radius + size + grid.cell)
    reach = int(np.ceil(radius / grid.cell + 0.5))
    offsets = np.arange(-reach, reach + 1, dtype=np.int64)
    return offsets[(np.abs(offsets) - 0.5) * grid.cell <= radius + margin]


def _runs(samples: _Samples, grid: _Geometry, offsets: NDArray[np.int64], start: int,
          stop: int) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:  # fmt: skip
    """Samples ``start:stop``: where each covered run of cells starts and where the cell
    after it lies in the flat difference array, and the sample's weight, in sample
    order, then row order."""
    _, height, width = grid.shape
    stride = width + 1
    x0, y0, cell = grid.x0, grid.y0, grid.cell
    sl = slice(start, stop)
    x, y, r = samples.x[sl, None], samples.y[sl, None], samples.radius[sl, None]
    ic = np.floor((x - x0) / cell).astype(np.int64)
    j = np.floor((y - y0) / cell).astype(np.int64) + offsets[None, :]
    dy = (j + 0.5) * cell
    if y0 != 0.0:  # adding 0.0 changes no value that follows
        dy += y0
    dy -= y
    half_sq = r * r - dy * dy
    half = np.sqrt(np.maximum(half_sq, 0.0))
    left = x - half
    right = np.add(x, half, out=half)
    if x0 != 0.0:
        left -= x0
        right -= x0
    left /= cell
    left -= 0.5
    right /= cell
    right -= 0.5
    lo = np.ceil(left, out=left).astype(np.int64)
    hi = np.floor(right, out=right).astype(np.int64)
    centre = np.flatnonzero(offsets == 0)
    lo[:, centre] = np.minimum(lo[:, centre], ic)
    hi[:, centre] = np.maximum(hi[:, centre], ic)
    np.maximum(lo, 0, out=lo)
    np.minimum(hi, width - 1, out=hi)
    valid = half_sq >= 0
    valid[:, centre] = True
    valid &= lo <= hi
    if j.size and not (int(j[:, 0].min()) >= 0 and int(j[:, -1].max()) < height):
        valid &= (j >= 0) & (j < height)  # some row off the grid
    base = (samples.interval[sl, None] * height + j) * stride
    base = base[valid]
    weight = np.broadcast_to(samples.weight[sl, None], valid.shape)[valid]
    return base + lo[valid], base + hi[valid] + 1, weight
