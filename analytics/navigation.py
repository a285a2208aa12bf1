"""Navigation metrics per robot and per trial (Table II, Figs. 16 and 20).

All functions take a states table sorted by trial, robot, time (``validate_states``)
and return tidy DataFrames keyed by ``trial`` and ``robot``:

* ``completion`` — reached the goal (at it at the end of the log) and when it last
  arrived; a trial's ``T_f`` is its last robot's arrival (``analytics.analysis``);
* ``path_lengths`` — travelled distance ``L_t`` [m];
* ``compute_times`` — per-cycle QP solve and cycle time, mean / p50 / p99 [ms] (``T_c``);
* ``robot_clearances`` / ``obstacle_clearances`` — minimum surface-to-surface distances
  [m] (negative: overlap) between robots and from robots to obstacles: discs, or the
  robots' footprint polygons where the trial's map has them (computed with the
  clearance code of the simulator's metrics, :mod:`agent.scenario.clearance`, so that
  the report and ``unjam sim`` agree);
* ``risk_shares`` — share of samples in each risk level of Sec. IV-B;
* ``episodes`` — contiguous runs of weak/strong deadlock or congestion: when, where,
  how long;
* ``task_counts`` — cumulative completed tasks per robot over time (Fig. 16).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from agent.control.types import RiskLevel
from agent.scenario.clearance import Bodies, min_gaps_per_robot
from analytics.congestion import DEFAULT_THRESHOLDS, CongestionThresholds, congested
from analytics.frames import (
    AT_GOAL,
    CYCLE_TIME_US,
    HEADING,
    KIND,
    RADIUS,
    RISK,
    RISK_NAMES,
    ROBOT,
    SOLVE_TIME_US,
    T_S,
    TASK_COMPLETED,
    TASKS_DONE,
    TRIAL,
    MapInfo,
    X,
    Y,
)
from analytics.screen import SCREEN, norm_estimate
from analytics.timebase import common_slots, group_ids, group_starts

FloatArray = NDArray[np.float64]
EpisodeKind = Literal["deadlock", "congestion"]
Norm = Callable[[FloatArray, FloatArray], FloatArray]
"""Lengths of vectors ``(dx, dy)``: ``np.hypot``, or ``norm_estimate`` for an estimate."""

REACHED = "reached"
COMPLETION_S = "completion_s"
PATH_M = "path_m"
ROBOT_CLEARANCE_M = "min_robot_clearance_m"
OBSTACLE_CLEARANCE_M = "min_obstacle_clearance_m"
TASKS = "tasks"

_PAIR_BATCH = 4096
_PAIR_STEPS = 65_536
_POINT_BATCH = 131_072
_GAP_BATCH = 16_384
"""Points whose obstacle gaps are computed at a time (their temporaries stay in the cache)."""


def _groups(states: pd.DataFrame) -> tuple[NDArray[np.int64], pd.DataFrame]:
    """Group id of every row and the ``trial, robot`` key of each group."""
    starts = group_starts(states)
    gid = group_ids(starts)
    keys = states.loc[starts, [TRIAL, ROBOT]].reset_index(drop=True)
    return gid, keys


def completion(states: pd.DataFrame) -> pd.DataFrame:
    """Per robot: ``reached`` (at its goal at its last sample) and ``completion_s``.

    ``completion_s`` is the time [s] the robot last arrived at its goal, NaN if it ends
    the log away from it.
    """
    gid, keys = _groups(states)
    at_goal = states[AT_GOAL].to_numpy(bool)
    t = states[T_S].to_numpy(np.float64)
    n = len(keys)
    out = keys.copy()
    if n == 0:
        out[REACHED] = pd.Series([], dtype=bool)
        out[COMPLETION_S] = pd.Series([], dtype=np.float64)
        return out
    last = np.r_[np.flatnonzero(np.diff(gid)), len(gid) - 1]
    reached = at_goal[last]
    starts = group_starts(states)
    previous = np.r_[False, at_goal[:-1]]
    arrivals = np.flatnonzero(at_goal & (starts | ~previous))
    arrival_t = np.full(n, np.nan)
    arrival_t[gid[arrivals]] = t[arrivals]  # later arrivals overwrite earlier ones
    out[REACHED] = reached
    out[COMPLETION_S] = np.where(reached, arrival_t, np.nan)
    return out


def path_lengths(states: pd.DataFrame) -> pd.DataFrame:
    """Per robot: the length ``L_t`` [m] of the polyline through its logged positions."""
    gid, keys = _groups(states)
    x = states[X].to_numpy(np.float64)
    y = states[Y].to_numpy(np.float64)
    step = np.hypot(np.diff(x), np.diff(y)) if x.size > 1 else np.zeros(0)
    step = np.where(group_starts(states)[1:] | ~np.isfinite(step), 0.0, step)
    length = np.bincount(gid[1:], weights=step, minlength=len(keys)) if step.size else None
    return keys.assign(**{PATH_M: length if length is not None else np.zeros(len(keys))})


def compute_times(states: pd.DataFrame) -> pd.DataFrame:
    """Per trial: QP solve and whole-cycle compute time, mean / p50 / p99 [ms] (``T_c``)."""
    rows = []
    codes, trials = pd.factorize(states[TRIAL], sort=False)
    columns = {c: states[c].to_numpy(np.float64) for c in (SOLVE_TIME_US, CYCLE_TIME_US)}
    for code, trial in enumerate(trials):
        mine = np.flatnonzero(codes == code) if len(trials) > 1 or (codes < 0).any() else None
        row: dict[str, object] = {TRIAL: trial}
        for column, name in ((SOLVE_TIME_US, "solve"), (CYCLE_TIME_US, "cycle")):
            values = columns[column] if mine is None else columns[column][mine]
            ms = values[np.isfinite(values)] / 1000.0  # a finite time stays finite in ms
            # ``ms`` is this loop's own: the percentiles may sort it in place, after its mean
            stats = ((ms.mean(), *np.percentile(ms, [50, 99], overwrite_input=True))
                     if ms.size else (np.nan,) * 3)  # fmt: skip
            row |= {f"{name}_mean_ms": stats[0], f"{name}_p50_ms": stats[1],
                    f"{name}_p99_ms": stats[2]}
        rows.append(row)
    return pd.DataFrame(rows)


Maps = Mapping[str, MapInfo] | MapInfo | None
"""One map for all trials, one per trial label, or none."""


def _map_of(maps: Maps, trial: object) -> MapInfo | None:
    return maps if isinstance(maps, MapInfo) else (maps or {}).get(str(trial))


def _bodies(robots: NDArray[np.int64], radii: FloatArray, map_info: MapInfo | None) -> Bodies:
    """The bodies of ``robots``: discs of ``radii`` [m], or their footprints in the map."""
    footprints = {} if map_info is None else map_info.footprints
    return Bodies(radii=radii, footprints=tuple(footprints.get(int(r)) for r in robots))


def robot_clearances(states: pd.DataFrame, *, step_s: float | None = None,
                     maps: Maps = None) -> pd.DataFrame:
    """Per robot: minimum surface gap [m] to any other robot over common time steps.

    Discs: ``||p_i - p_j|| - r_i - r_j``; robots with a footprint in the trial's map
    (``maps``) are that polygon at the logged pose. Robots are compared at the common
    steps of ``analytics.timebase`` (period ``step_s``, default the median sample
    period). Robots alone in their trial get ``inf``.
    """
    slots, keep = common_slots(states, step_s)
    columns = [states[c].to_numpy(np.float64) for c in (X, Y, RADIUS, HEADING)]
    robot = states[ROBOT].to_numpy(np.int64)
    codes, trials = pd.factorize(states[TRIAL], sort=False)
    if keep is not None:
        columns = [c[keep] for c in columns]
        robot, slots, codes = robot[keep], slots[keep], codes[keep]
    out = []
    for code, trial in enumerate(trials):
        rows = np.flatnonzero(codes == code)
        whole = rows.size == codes.size
        robots, robot_index = _sorted_unique(robot if whole else robot[rows])
        steps, slot_index = _sorted_unique(slots if whole else slots[rows])
        # [x, y, radius, heading], each robots x steps: each robot's samples contiguous
        shape = (robots.size, steps.size)
        if whole and _fills_in_order(robot_index, slot_index, shape):
            grid = [c.reshape(shape) for c in columns]  # the columns are the grid already
        else:
            full = np.full((4, *shape), np.nan)
            for k, column in enumerate(columns):
                full[k, robot_index, slot_index] = column if whole else column[rows]
            grid = list(full)
        map_info = _map_of(maps, trial)
        if map_info is not None and any(int(r) in map_info.footprints for r in robots):
            radii = np.nanmax(grid[2], axis=1)
            positions = np.stack([grid[0].T, grid[1].T], axis=-1)
            best, _ = min_gaps_per_robot(positions, np.ascontiguousarray(grid[3].T),
                                         _bodies(robots, radii, map_info), chunk=_PAIR_BATCH)
            out.append(pd.DataFrame({TRIAL: trial, ROBOT: robots, ROBOT_CLEARANCE_M: best}))
            continue
        out.append(pd.DataFrame({TRIAL: trial, ROBOT: robots,
                                 ROBOT_CLEARANCE_M: _disc_clearances(grid[:3])}))  # fmt: skip
    if not out:
        return pd.DataFrame({TRIAL: [], ROBOT: [], ROBOT_CLEARANCE_M: []})
    return pd.concat(out, ignore_index=True)


def _fills_in_order(row: NDArray[np.int64], column: NDArray[np.int64],
                    shape: tuple[int, int]) -> bool:  # fmt: skip
    """Whether ``(row, column)`` are every cell of a ``shape`` grid, in C order."""
    if row.size != shape[0] * shape[1] or not row.size:
        return False
    cells = row * shape[1] + column
    return bool(cells[0] == 0) and bool((np.diff(cells) == 1).all())


def _sorted_unique(values: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``np.unique(values, return_inverse=True)``, without a sort for values already in
    order or spanning a range not much wider than their count."""
    if values.size == 0:
        return values.copy(), np.zeros(0, dtype=np.int64)
    step = np.diff(values)
    if bool((step >= 0).all()):
        starts = np.r_[True, step > 0]
        return values[starts], np.cumsum(starts, dtype=np.int64) - 1
    low = int(values.min())
    span = int(values.max()) - low + 1
    if span > 4 * values.size + 65_536:
        unique, inverse = np.unique(values, return_inverse=True)
        return unique, inverse.astype(np.int64)
    seen = np.zeros(span, dtype=bool)
    seen[values - low] = True
    number = np.cumsum(seen, dtype=np.int64) - 1
    return np.flatnonzero(seen) + low, number[values - low]


def _min_gap(dx: FloatArray, dy: FloatArray, offset: FloatArray, scale: float) -> float:
    """``np.fmin.reduce(np.hypot(dx, dy) - offset)`` (NaN if every term is NaN), the same
    bits, with ``hypot`` computed only for the terms whose fast estimate
    (``norm_estimate``) lies within ``SCREEN`` of the smallest estimate; ``scale`` bounds
    ``|offset|``."""
    estimate = norm_estimate(dx, dy)
    estimate -= offset
    low = float(np.fmin.reduce(estimate)) if estimate.size else math.nan
    if math.isnan(low):
        return math.nan
    limit = low + SCREEN * (1.0 + abs(low) + scale)
    if math.isfinite(limit):
        near = np.flatnonzero(estimate <= limit)
        dx, dy, offset = dx[near], dy[near], offset[near]
    return float(np.fmin.reduce(np.hypot(dx, dy) - offset))


def _disc_clearances(grid: Sequence[FloatArray]) -> FloatArray:
    """Per robot, the smallest ``||p_i - p_j|| - r_i - r_j`` over steps and other robots
    (``inf`` if none), from ``grid``: x, y, r, each [robots, steps] (NaN: no sample).
    Each unordered pair is computed once, over each robot's contiguous samples; a gap
    is symmetric in ``i, j``."""
    x, y, r = grid
    robots = x.shape[0]
    best = np.full(robots, np.inf)
    if robots < 2:
        return best
    scale = 2.0 * float(np.fmax.reduce(np.abs(r), axis=None))
    for i in range(robots - 1):
        for j in range(i + 1, robots):
            gap = math.inf
            for lo in range(0, x.shape[1], _PAIR_STEPS):
                sl = slice(lo, lo + _PAIR_STEPS)
                found = _min_gap(x[i, sl] - x[j, sl], y[i, sl] - y[j, sl],
                                 r[i, sl] + r[j, sl], scale)  # fmt: skip
                gap = gap if math.isnan(found) else min(gap, found)
            best[i] = min(best[i], gap)
            best[j] = min(best[j], gap)
    return best


def polygon_distance(px: FloatArray, py: FloatArray, vertices: FloatArray) -> FloatArray:
    """Signed distance [N] from points to a simple polygon [V, 2] (negative inside)."""
    return _polygon_distance(px, py, vertices, np.hypot)


def _polygon_distance(
    px: FloatArray, py: FloatArray, vertices: FloatArray, norm: Norm
) -> FloatArray:
    """:func:`polygon_distance` with the lengths of ``norm`` (``np.hypot``, or
    ``norm_estimate`` for an estimate)."""
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    ex, ey = (b - a)[:, 0], (b - a)[:, 1]
    wx = px[:, None] - a[None, :, 0]
    wy = py[:, None] - a[None, :, 1]
    length_sq = np.maximum(ex * ex + ey * ey, 1e-300)
    s = np.clip((wx * ex + wy * ey) / length_sq, 0.0, 1.0)
    dist = norm(wx - s * ex, wy - s * ey).min(axis=1)
    # Crossing-number test for inside.
    ay, by = a[None, :, 1], b[None, :, 1]
    straddles = (ay > py[:, None]) != (by > py[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[None, :, 0] + (py[:, None] - ay) * ex / (by - ay)
    inside = (np.count_nonzero(straddles & (px[:, None] < x_cross), axis=1) % 2) == 1
    result: FloatArray = np.where(inside, -dist, dist)
    return result


def _obstacle_gap(
    px: FloatArray, py: FloatArray, radius: FloatArray, map_info: MapInfo,
    norm: Norm = np.hypot,
) -> FloatArray:
    """Each point's disc's gap [m] to the nearest obstacle, with the lengths of ``norm``."""
    gap = np.full(px.size, np.inf)
    circles = map_info.obstacles.circles
    for lo in range(0, px.size, _GAP_BATCH):
        sl = slice(lo, lo + _GAP_BATCH)
        if circles.shape[0]:
            d = norm(px[sl, None] - circles[None, :, 0], py[sl, None] - circles[None, :, 1])
            gap[sl] = np.minimum(gap[sl], (d - circles[None, :, 2]).min(axis=1))
        for polygon in map_info.obstacles.polygons:
            gap[sl] = np.minimum(gap[sl], _polygon_distance(px[sl], py[sl], polygon.vertices,
                                                            norm))  # fmt: skip
    return gap - radius


def _least_obstacle_gaps(px: FloatArray, py: FloatArray, radius: FloatArray, map_info: MapInfo,
                         starts: NDArray[np.int64]) -> FloatArray:  # fmt: skip
    """Per run of rows beginning at ``starts``: the smallest ``_obstacle_gap`` (NaN counts
    as ``inf``), the same bits as computing it for every row, with ``hypot`` only for
    the rows whose fast estimate (``norm_estimate``) lies within ``SCREEN`` of their run's
    smallest estimate."""
    estimate = _obstacle_gap(px, py, radius, map_info, norm_estimate)
    estimate[np.isnan(estimate)] = np.inf
    low = np.minimum.reduceat(estimate, starts)
    circles = map_info.obstacles.circles
    scale = float(np.abs(circles[:, 2]).max()) if circles.shape[0] else 0.0
    scale += float(np.fmax.reduce(np.abs(radius))) if radius.size else 0.0
    limit = low + SCREEN * (1.0 + np.abs(low) + scale)
    sizes = np.diff(np.r_[starts, px.size])
    run = np.repeat(np.arange(starts.size), sizes)
    limit = np.where(np.isfinite(limit), limit, np.inf)  # unbounded: every row of the run
    near = np.flatnonzero(estimate <= limit[run])
    exact = _obstacle_gap(px[near], py[near], radius[near], map_info)
    best = np.full(starts.size, np.inf)
    np.minimum.at(best, run[near], np.where(np.isnan(exact), np.inf, exact))
    return best


def obstacle_clearances(states: pd.DataFrame, maps: Maps) -> pd.DataFrame:
    """Per robot: minimum distance [m] from its body to any obstacle of its trial's map.

    ``maps`` one map for all trials or one per trial label; ``inf`` without obstacles.
    The body is the robot's disc, or its footprint polygon if the map has one.
    """
    _, keys = _groups(states)
    px = states[X].to_numpy(np.float64)
    py = states[Y].to_numpy(np.float64)
    radius = states[RADIUS].to_numpy(np.float64)
    starts = np.flatnonzero(group_starts(states))
    ends = np.r_[starts[1:], len(states)]
    codes, labels = pd.factorize(keys[TRIAL])
    best = np.full(len(keys), np.inf)
    polygonal = np.zeros(len(keys), dtype=bool)
    for code, label in enumerate(labels):
        trial = str(label)
        map_info = _map_of(maps, trial)
        if map_info is None:
            continue
        groups = np.flatnonzero(codes == code)
        sizes = ends[groups] - starts[groups]
        if bool((np.diff(groups) == 1).all()):  # sorted by trial: one run of rows
            rows: slice | NDArray[np.int64] = slice(int(starts[groups[0]]), int(ends[groups[-1]]))
        else:
            rows = np.concatenate([np.arange(starts[g], ends[g]) for g in groups.tolist()])
        first = np.r_[0, np.cumsum(sizes)[:-1]]
        best[groups] = _least_obstacle_gaps(px[rows], py[rows], radius[rows], map_info, first)
        if map_info.footprints:
            robots = keys[ROBOT].iloc[groups]
            polygonal[groups] = robots.isin(list(map_info.footprints)).to_numpy()
    heading = states[HEADING].to_numpy(np.float64)
    for g in np.flatnonzero(polygonal):  # footprint robots: exact polygon gaps
        map_info = _map_of(maps, keys[TRIAL].iloc[g])
        assert map_info is not None
        mine = slice(starts[g], ends[g])
        robot = np.array([keys[ROBOT].iloc[g]], dtype=np.int64)
        _, exact = min_gaps_per_robot(
            np.stack([px[mine], py[mine]], axis=-1)[:, None, :], heading[mine, None],
            _bodies(robot, np.array([np.nanmax(radius[mine])]), map_info),
            circles=map_info.obstacles.circles,
            polygons=[p.vertices for p in map_info.obstacles.polygons], chunk=_POINT_BATCH)
        best[g] = exact[0]
    return keys.assign(**{OBSTACLE_CLEARANCE_M: best})


def risk_shares(states: pd.DataFrame) -> pd.DataFrame:
    """Per robot: share of its samples in each risk level (columns ``RISK_NAMES``)."""
    gid, keys = _groups(states)
    levels = len(RISK_NAMES)
    risk = states[RISK].to_numpy(np.int64)
    counts = np.bincount(gid * levels + risk, minlength=len(keys) * levels)
    counts = counts.reshape(len(keys), levels).astype(np.float64)
    shares = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1.0)
    return keys.assign(**{name: shares[:, k] for k, name in enumerate(RISK_NAMES)})


def episodes(
    states: pd.DataFrame,
    *,
    kind: EpisodeKind = "deadlock",
    thresholds: CongestionThresholds = DEFAULT_THRESHOLDS,
    min_duration_s: float = 0.0,
    flags: NDArray[np.bool_] | None = None,
) -> pd.DataFrame:
    """Contiguous runs, per robot, of deadlock (risk weak or strong) or of congestion.

    Returns ``trial, robot, kind, start_s, end_s, duration_s, x, y, worst_risk``: the run
    starts at its first flagged sample and ends at the next unflagged sample of the robot
    (or its last sample, if the log ends first); ``x, y`` is the mean position [m] and
    ``worst_risk`` the highest risk level during the run. Runs shorter than
    ``min_duration_s`` are dropped. ``flags``, for ``kind="congestion"``, is
    ``congested(states, thresholds)`` if the caller has it already.
    """
    if kind == "deadlock":
        flag = states[RISK].to_numpy(np.int64) >= int(RiskLevel.WEAK_DEADLOCK)
    elif kind == "congestion":
        flag = congested(states, thresholds) if flags is None else flags
    else:
        raise ValueError(f"kind must be 'deadlock' or 'congestion', got {kind!r}")
    starts = group_starts(states)
    n = len(states)
    next_start = np.r_[starts[1:], True] if n else starts
    previous = np.r_[False, flag[:-1]] if n else flag
    following = np.r_[flag[1:], False] if n else flag
    first = np.flatnonzero(flag & (starts | ~previous))
    last = np.flatnonzero(flag & (next_start | ~following))
    t = states[T_S].to_numpy(np.float64)
    # The run ends when the robot is next seen unflagged; at the end of the log, at its last sample.
    end_index = np.where(next_start[last], last, last + 1)
    start_s = t[first]
    end_s = t[end_index] if n else t[:0]
    counts = last - first + 1
    out = {}
    for column in (X, Y):
        csum = np.r_[0.0, np.cumsum(states[column].to_numpy(np.float64))]
        out[column] = (csum[last + 1] - csum[first]) / np.maximum(counts, 1)
    flagged = np.flatnonzero(flag)
    segment = np.searchsorted(flagged, first)  # where each run starts among the flagged
    risk = states[RISK].to_numpy(np.int64)[flagged]
    worst = np.maximum.reduceat(risk, segment) if first.size else risk[:0]
    table = pd.DataFrame(
        {
            TRIAL: states[TRIAL].to_numpy()[first],
            ROBOT: states[ROBOT].to_numpy()[first],
            KIND: kind,
            "start_s": start_s,
            "end_s": end_s,
            "duration_s": end_s - start_s,
            X: out[X],
            Y: out[Y],
            "worst_risk": worst.astype(np.int64),
        }
    )
    return table.loc[table["duration_s"] >= min_duration_s].reset_index(drop=True)


def task_counts(states: pd.DataFrame, events: pd.DataFrame | None = None) -> pd.DataFrame:
    """Cumulative completed tasks per robot over time (Fig. 16): ``trial, robot, t_s, tasks``.

    A trial's tasks come from its ``task_completed`` events if it has any, else from
    increments of the ``tasks_done`` column. Each robot's curve starts at 0 at its first
    sample and ends at its last sample, so step plots span the whole run.
    """
    gid, keys = _groups(states)
    if len(keys) == 0:
        return pd.DataFrame({TRIAL: [], ROBOT: [], T_S: [], TASKS: []})
    t = states[T_S].to_numpy(np.float64)
    starts = group_starts(states)
    last = np.r_[np.flatnonzero(np.diff(gid)), len(gid) - 1]
    begin = keys.assign(**{T_S: t[starts]})
    begin[TASKS] = 0
    frames = [begin]

    from_events = pd.Series(dtype=object)
    if events is not None and not events.empty:
        done = events.loc[events[KIND] == TASK_COMPLETED, [TRIAL, ROBOT, T_S]]
        done = done.sort_values([TRIAL, ROBOT, T_S], kind="stable")
        from_events = done[TRIAL].astype(str).drop_duplicates()
        done = done.assign(**{TASKS: done.groupby([TRIAL, ROBOT], observed=True).cumcount() + 1})
        frames.append(done)
    event_trials = set(from_events.tolist())

    tasks_done = states[TASKS_DONE].to_numpy(np.int64)
    increased = np.r_[False, (np.diff(tasks_done) > 0) & ~starts[1:]]
    codes, labels = pd.factorize(states[TRIAL])
    by_events = np.array([str(t) in event_trials for t in labels] + [False], dtype=bool)
    increased &= ~by_events[codes]  # code -1 (no trial): the appended False
    frames.append(
        pd.DataFrame(
            {
                TRIAL: states[TRIAL].to_numpy()[increased],
                ROBOT: states[ROBOT].to_numpy()[increased],
                T_S: t[increased],
                TASKS: tasks_done[increased] - tasks_done[np.flatnonzero(starts)[gid[increased]]],
            }
        )
    )
    curve = pd.concat(frames, ignore_index=True)
    curve[TRIAL] = curve[TRIAL].astype(str)
    curve = curve.sort_values([TRIAL, ROBOT, T_S, TASKS], kind="stable")
    final = curve.groupby([TRIAL, ROBOT], sort=False)[TASKS].max().reset_index()
    end = keys.assign(**{T_S: t[last]})
    end[TRIAL] = end[TRIAL].astype(str)
    end = end.merge(final, on=[TRIAL, ROBOT], how="left")
    curve = pd.concat([curve, end], ignore_index=True)
    curve[TASKS] = curve[TASKS].astype(np.int64)
    return curve.sort_values([TRIAL, ROBOT, T_S, TASKS], kind="stable").reset_index(drop=True)
