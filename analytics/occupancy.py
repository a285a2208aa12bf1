"""Occupancy heatmaps: the share of time each grid cell holds a robot (Sec. VIII-A, Fig. 17).

The workspace is divided into square cells (0.05 m in the paper). For each time interval
(1 min in the paper) and each cell, the *occupancy* is the share of the interval during
which some robot occupies the cell, summed over robots: a robot that sits still for half
of the interval contributes 0.5 to every cell it occupies.

Footprint. By default (``footprint="disc"``) a robot occupies every cell whose centre
lies inside its disc of radius ``radius``, plus the cell that holds its centre (so that a
robot smaller than a cell still shows). This reads as "the cell is occupied by a robot"
and makes a stopped robot look as big as it is. ``footprint="centre"`` counts only the
cell that holds the robot's centre, a density of positions like a trajectory histogram.
Both give the same answer for the cell under a robot's centre.

Time weighting. Each sample of a robot stands for an equal share of that robot's time
in the interval (1 / its sample count there), so robots logging at different rates are
weighted alike. Several trials are averaged per interval. Shares are clipped to 1,
which only matters when robot discs overlap (a collision).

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

_BATCH = 262_144


@dataclass(frozen=True, kw_only=True, slots=True)
class OccupancyGrid:
    """Occupancy per interval on a regular grid.

    ``share`` [K, H, W] in [0, 1]: interval ``k``, row ``j`` (y), column ``i`` (x);
    ``x_edges`` [W + 1], ``y_edges`` [H + 1] cell edges [m]; ``starts_s`` [K] interval
    start times [s]; ``trials`` [K] trials with data in each interval.
    """

    share: FloatArray
    x_edges: FloatArray
    y_edges: FloatArray
    starts_s: FloatArray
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
    """Occupancy share of every cell of ``map_info``'s bounds in every interval.

    ``states`` rows need ``trial, robot, t_s, x, y`` (and ``radius`` for discs); the map
    defaults to one around the data. Interval ``k`` covers ``[k, k + 1) * interval_s``.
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
    interval = np.floor(t / interval_s).astype(np.int64)
    intervals = int(interval[ok].max()) + 1 if ok.any() else 0
    trial_code = pd.factorize(states[TRIAL])[0].astype(np.int64)[ok]
    robot_code = pd.factorize(states[ROBOT])[0].astype(np.int64)[ok]
    samples = _Samples(x=px[ok], y=py[ok], radius=np.maximum(radius[ok], 0.0),
                       interval=interval[ok], weight=np.zeros(int(ok.sum())))
    trials = np.zeros(intervals, dtype=np.int64)
    if samples.x.size:
        robots = int(robot_code.max()) + 1
        key = (trial_code * robots + robot_code) * intervals + samples.interval
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
        samples.weight[:] = 1.0 / counts[inverse]
        pairs = np.unique(trial_code * intervals + samples.interval)
        trials = np.bincount(pairs % intervals, minlength=intervals).astype(np.int64)

    geometry = _Geometry(x0=x0, y0=y0, cell=cell_m, shape=(intervals, height, width))
    stamp = _stamp_centres if footprint == "centre" else _stamp_discs
    share = stamp(samples, geometry) / np.maximum(trials, 1)[:, None, None]
    np.clip(share, 0.0, 1.0, out=share)
    return OccupancyGrid(
        share=share,
        x_edges=x_edges,
        y_edges=y_edges,
        starts_s=interval_s * np.arange(intervals, dtype=np.float64),
        interval_s=interval_s,
        cell_m=cell_m,
        footprint=footprint,
        trials=trials,
    )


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
    ``lo`` and subtract it at ``hi + 1`` of a difference array, then sum along x.
    """
    intervals, height, width = grid.shape
    stride = width + 1
    total = intervals * height * stride
    diff = np.zeros(total, dtype=np.float64)
    if samples.x.size == 0:
        return diff.reshape(intervals, height, stride)[:, :, :width]
    x0, y0, cell = grid.x0, grid.y0, grid.cell
    reach = int(np.ceil(float(samples.radius.max()) / cell)) + 1
    offsets = np.arange(-reach, reach + 1, dtype=np.int64)
    centre_row = offsets[None, :] == 0
    for start in range(0, samples.x.size, _BATCH):
        sl = slice(start, start + _BATCH)
        x, y, r = samples.x[sl, None], samples.y[sl, None], samples.radius[sl, None]
        ic = np.floor((x - x0) / cell).astype(np.int64)
        j = np.floor((y - y0) / cell).astype(np.int64) + offsets[None, :]
        dy = y0 + (j + 0.5) * cell - y
        half_sq = r * r - dy * dy
        half = np.sqrt(np.maximum(half_sq, 0.0))
        lo = np.ceil((x - half - x0) / cell - 0.5).astype(np.int64)
        hi = np.floor((x + half - x0) / cell - 0.5).astype(np.int64)
        lo = np.maximum(np.where(centre_row, np.minimum(lo, ic), lo), 0)
        hi = np.minimum(np.where(centre_row, np.maximum(hi, ic), hi), width - 1)
        valid = ((half_sq >= 0) | centre_row) & (lo <= hi) & (j >= 0) & (j < height)
        base = (samples.interval[sl, None] * height + j) * stride
        w = np.broadcast_to(samples.weight[sl, None], valid.shape)[valid]
        diff += np.bincount((base + lo)[valid], weights=w, minlength=total)
        diff -= np.bincount((base + hi + 1)[valid], weights=w, minlength=total)
    filled = np.cumsum(diff.reshape(intervals, height, stride), axis=2)
    return np.ascontiguousarray(filled[:, :, :width])
