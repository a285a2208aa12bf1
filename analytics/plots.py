"""Figures of the metrics (matplotlib Agg, no pyplot state: each function returns a ``Figure``).

Each function draws one kind of figure of the paper from the tidy tables of
``analytics.analysis``: congestion bars (Fig. 18), occupancy heatmaps (Fig. 17), task
counts (Fig. 16), trajectories coloured by speed, risk-level timelines and CLF shape
parameters (Fig. 21). Axes are in metres and seconds; maps show their obstacles and
stations; colour bars state their units and caps.

``figure_png(fig)`` renders a figure to PNG bytes (Agg).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from matplotlib.patches import Polygon as PolygonPatch
from matplotlib.ticker import MaxNLocator
from numpy.typing import NDArray

from analytics.frames import (
    RISK,
    RISK_NAMES,
    ROBOT,
    SHAPE_S1,
    SHAPE_S2,
    SHAPE_THETA,
    T_S,
    TRIAL,
    VX,
    VY,
    MapInfo,
    X,
    Y,
)
from analytics.navigation import TASKS
from analytics.occupancy import DISPLAY_CAP, SHARE_LABEL, OccupancyGrid
from analytics.timebase import sample_period

RISK_COLOURS = ("#d9f0d3", "#fee08b", "#fc8d59", "#b2182b")
"""Completely free, restricted free, weak deadlock, strong deadlock."""
GROUP_COLOURS = ("#2166ac", "#b2182b", "#1b7837", "#762a83")
MAX_POINTS_PER_ROBOT = 4000
"""Line plots decimate longer series to about this many points per robot."""


def figure_png(fig: Figure, *, dpi: int = 110) -> bytes:
    """The figure as PNG bytes."""
    buffer = io.BytesIO()
    FigureCanvasAgg(fig)
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    return buffer.getvalue()


def _one_trial(states: pd.DataFrame, trial: str | None) -> tuple[pd.DataFrame, str]:
    labels = states[TRIAL].astype(str)
    chosen = str(labels.iloc[0]) if trial is None and len(states) else str(trial)
    return states.loc[labels == chosen], chosen


def _decimate(part: pd.DataFrame, limit: int = MAX_POINTS_PER_ROBOT) -> pd.DataFrame:
    stride = max(1, int(np.ceil(len(part) / limit)))
    return part.iloc[::stride] if stride > 1 else part


_LINE_STYLES = ("-", "--", "-.", ":")


def robot_styles(robots: int) -> list[dict[str, object]]:
    """Line ``color`` and ``linestyle`` per robot, distinct for up to 80 robots: tab10
    for 10 or fewer, else tab20 with a new line style for every 20 robots."""
    palette = colormaps["tab10" if robots <= 10 else "tab20"]
    size = 10 if robots <= 10 else 20
    return [{"color": palette(i % size), "linestyle": _LINE_STYLES[(i // size) % 4]}
            for i in range(robots)]  # fmt: skip


def _robot_legend(ax: Axes, robots: int) -> None:
    """A legend of robots: inside for a few, outside on the right for many."""
    if robots <= 6:
        ax.legend(fontsize=7, loc="upper left")
    else:
        ax.legend(fontsize=7, ncol=int(np.ceil(robots / 12)), loc="upper left",
                  bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def draw_map(ax: Axes, map_info: MapInfo) -> None:
    """Bounds, obstacles (grey) and stations with stand-off circles (magenta) on ``ax``."""
    x0, x1, y0, y1 = map_info.bounds
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="black", lw=1.0))
    for x, y, r in map_info.obstacles.circles:
        ax.add_patch(Circle((x, y), r, fc="0.55", ec="0.25", lw=0.8, zorder=3))
    for polygon in map_info.obstacles.polygons:
        ax.add_patch(PolygonPatch(polygon.vertices, closed=True, fc="0.55", ec="0.25", lw=0.8,
                                  zorder=3))
    for station in map_info.stations:
        ax.add_patch(Circle((station.x, station.y), station.radius, fill=False, ec="magenta",
                            lw=1.2, ls="--", zorder=4))
        ax.text(station.x, station.y + station.radius, station.name, ha="center", va="bottom",
                color="magenta", fontsize=9, fontweight="bold", zorder=5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def congestion_bars(groups: Mapping[str, pd.DataFrame], *, title: str = "") -> Figure:
    """Fig. 18: mean congestion level per interval, error bars from min to max over trials.

    ``groups`` label -> ``analytics.congestion.congestion_by_interval`` table.
    """
    fig = Figure(figsize=(7.5, 3.6))
    ax = fig.add_subplot()
    intervals = sorted({int(i) for table in groups.values() for i in table["interval"]})
    width = 0.8 / max(len(groups), 1)
    spans: dict[int, tuple[float, float]] = {}
    for k, (label, table) in enumerate(groups.items()):
        table = table.set_index("interval").reindex(intervals)
        starts, ends = table["start_s"].to_numpy(np.float64), table["end_s"].to_numpy(np.float64)
        for i, start, end in zip(intervals, starts, ends, strict=True):
            if np.isfinite(start):
                spans[i] = (float(start), float(end))
        mean = 100 * table["mean"].to_numpy(np.float64)
        low = np.maximum(mean - 100 * table["min"].to_numpy(np.float64), 0.0)
        high = np.maximum(100 * table["max"].to_numpy(np.float64) - mean, 0.0)
        positions = np.arange(len(intervals)) + (k - (len(groups) - 1) / 2) * width
        ax.bar(positions, mean, width=width, color=GROUP_COLOURS[k % len(GROUP_COLOURS)],
               label=label, yerr=np.vstack([low, high]), capsize=3, ecolor="black",
               error_kw={"lw": 0.9})
    ax.set_xticks(np.arange(len(intervals)))
    ax.set_xticklabels([f"{spans[i][0]:g}–{spans[i][1]:g}" for i in intervals],
                       rotation=45 if len(intervals) > 8 else 0, fontsize=8)
    ax.set_xlabel("time interval [s]")
    ax.set_ylabel("congestion level [%]")
    ax.set_ylim(0, 128)  # headroom above 100% for the legend
    ax.set_yticks(np.arange(0, 101, 20))
    ax.grid(axis="y", alpha=0.3)
    ax.legend(title="bars: mean; error bars: min–max over trials", fontsize=8,
              title_fontsize=8, loc="upper center", ncol=max(len(groups), 1))
    ax.set_title(title or "Congestion level per interval (Fig. 18)")
    return fig


def occupancy_heatmaps(
    grid: OccupancyGrid,
    map_info: MapInfo,
    *,
    cap: float = DISPLAY_CAP,
    columns: int = 4,
    title: str = "",
) -> Figure:
    """Fig. 17: one occupancy heatmap per interval over the map, colours capped at ``cap``.

    Shares are of each interval's logged time (``analytics.occupancy``); a partial last
    interval is titled with the time it was logged to.
    """
    if not 0 < cap <= 1:
        raise ValueError(f"cap must be in (0, 1], got {cap}")
    panels = max(grid.intervals, 1)
    cols = min(columns, panels)
    rows = int(np.ceil(panels / cols))
    aspect = map_info.height / map_info.width
    fig = Figure(figsize=(3.3 * cols + 1.2, 3.3 * rows * aspect + 0.9), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    mesh = None
    for k, ax in enumerate(axes.flat):
        if k >= grid.intervals:
            ax.set_visible(False)
            continue
        mesh = ax.pcolormesh(grid.x_edges, grid.y_edges, 100 * grid.share[k], cmap="Blues",
                             vmin=0.0, vmax=100 * cap, shading="flat", rasterized=True)
        draw_map(ax, map_info)
        ax.set_title(_interval_title(grid, k), fontsize=9)
    if mesh is not None:
        bar = fig.colorbar(mesh, ax=axes, extend="max" if cap < 1 else "neither", shrink=0.9)
        bar.set_label(f"occupancy [{SHARE_LABEL}],\ncapped at {100 * cap:g}%")
    fig.suptitle(title or f"Occupancy per {grid.interval_s:g} s interval, "
                 f"{grid.cell_m:g} m cells (Fig. 17)")
    return fig


def _interval_title(grid: OccupancyGrid, k: int) -> str:
    start, end = float(grid.starts_s[k]), float(grid.ends_s[k])
    full = start + grid.interval_s
    if end < full - 1e-3 * grid.interval_s:
        return f"{start:g}–{round(end, 1):g} s (end of log)"
    return f"{start:g}–{full:g} s"


def task_counts(curves: pd.DataFrame, *, trial: str | None = None, title: str = "") -> Figure:
    """Fig. 16: cumulative completed tasks per robot over time (one trial)."""
    part, chosen = _one_trial(curves, trial)
    fig = Figure(figsize=(7.0, 3.6))
    ax = fig.add_subplot()
    styles = robot_styles(part[ROBOT].nunique())
    for style, (robot, robot_part) in zip(styles, part.groupby(ROBOT, sort=True), strict=True):
        ax.step(robot_part[T_S], robot_part[TASKS], where="post", label=f"robot {robot}",
                **style)  # type: ignore[arg-type]
    ax.set_xlabel("time [s]")
    ax.set_ylabel("completed tasks")
    top = int(part[TASKS].max()) if len(part) else 0
    ax.set_ylim(-0.05 * max(top, 1), max(top, 1) * 1.05)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    _robot_legend(ax, part[ROBOT].nunique())
    ax.set_title(title or f"Tasks completed per robot, trial {chosen} (Fig. 16)")
    return fig


def trajectories(
    states: pd.DataFrame, map_info: MapInfo, *, trial: str | None = None, title: str = ""
) -> Figure:
    """Paths of every robot of one trial over the map, coloured by speed [m/s]."""
    part, chosen = _one_trial(states, trial)
    aspect = map_info.height / map_info.width
    fig = Figure(figsize=(6.5, max(3.0, 5.5 * aspect)), layout="constrained")
    ax = fig.add_subplot()
    segments = []
    speeds = []
    for _, robot_part in part.groupby(ROBOT, sort=True):
        robot_part = _decimate(robot_part)
        xy = robot_part[[X, Y]].to_numpy(np.float64)
        if len(xy) < 2:
            continue
        segments.append(np.stack([xy[:-1], xy[1:]], axis=1))
        speeds.append(np.hypot(robot_part[VX].to_numpy(), robot_part[VY].to_numpy())[:-1])
        ax.plot(*xy[0], marker="o", ms=4, color="black", zorder=6)
        ax.plot(*xy[-1], marker="s", ms=4, color="black", mfc="white", zorder=6)
    draw_map(ax, map_info)
    if segments:
        lines = LineCollection(list(np.concatenate(segments)), cmap="viridis", linewidths=1.3,
                               zorder=5)
        lines.set_array(np.concatenate(speeds))
        ax.add_collection(lines)
        bar = fig.colorbar(lines, ax=ax, shrink=0.85)
        bar.set_label("speed [m/s]")
    ax.plot([], [], marker="o", ls="", color="black", label="start")
    ax.plot([], [], marker="s", ls="", color="black", mfc="white", label="end")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title or f"Trajectories coloured by speed, trial {chosen}")
    return fig


def risk_timelines(
    states: pd.DataFrame, *, trial: str | None = None, bins: int = 1500, title: str = "",
    stalls: pd.DataFrame | None = None, faults: pd.DataFrame | None = None,
) -> Figure:
    """Risk level of every robot of one trial over time (worst level per time bin), and
    its stalls as hatched, outlined bands over the level.

    The time axis has ``min(bins, sample steps)`` bins, so every bin holds a sample of a
    robot logging at the common rate; a bin without one (jitter of a distributed log)
    takes the robot's level from the bin before, for up to two sample periods. Longer
    gaps, and time before a robot's first or after its last sample, stay white.
    ``stalls`` is an ``analytics.stalls.stalls`` table (its rows of this trial are drawn);
    ``faults`` an ``analytics.faults.fault_windows`` table, whose windows of this trial are
    outlined across every robot and numbered as in the plan (a window with no end runs
    to the end of the axis; one of no length, a kill, is a line).
    """
    part, chosen = _one_trial(states, trial)
    robots = np.unique(part[ROBOT].to_numpy())
    t = part[T_S].to_numpy(np.float64)
    period = sample_period(part)
    t0, t1 = (float(t.min()), float(t.max()) + period) if t.size else (0.0, 1.0)
    t1 = max(t1, t0 + 1e-9)
    bins = max(1, min(bins, round((t1 - t0) / period)))
    column = np.clip(((t - t0) / (t1 - t0) * bins).astype(np.int64), 0, bins - 1)
    row = np.searchsorted(robots, part[ROBOT].to_numpy())
    image = np.full((robots.size, bins), -1, dtype=np.int64)
    np.maximum.at(image, (row, column), part[RISK].to_numpy(np.int64))
    _fill_forward(image, reach=max(1, int(np.ceil(2 * period / ((t1 - t0) / bins)))))
    fig = Figure(figsize=(7.5, 1.6 + 0.28 * max(robots.size, 2)), layout="constrained")
    ax = fig.add_subplot()
    cmap = ListedColormap(["white", *RISK_COLOURS])
    norm = BoundaryNorm(np.arange(-1.5, len(RISK_NAMES)), cmap.N)
    ax.imshow(image, aspect="auto", cmap=cmap, norm=norm, interpolation="nearest",
              extent=(t0, t1, robots.size - 0.5, -0.5))
    ax.set_yticks(np.arange(robots.size))
    ax.set_yticklabels([str(r) for r in robots], fontsize=7)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("robot")
    handles = [Rectangle((0, 0), 1, 1, fc=c, ec="0.5") for c in ("white", *RISK_COLOURS)]
    names = ["no sample", *[n.replace("_", " ") for n in RISK_NAMES]]
    if stalls is not None:
        mine = stalls.loc[stalls[TRIAL].astype(str) == str(chosen)]
        for robot, start, end in mine[[ROBOT, "start_s", "end_s"]].itertuples(index=False):
            k = int(np.searchsorted(robots, robot))
            if k < robots.size and robots[k] == robot:
                ax.add_patch(_stall_band(start, k - 0.32, end - start, 0.64))
        handles.append(_stall_band(0.0, 0.0, 1.0, 1.0))
        names.append("stalled")
    if faults is not None:
        mine = faults.loc[faults[TRIAL].astype(str) == str(chosen)]
        for fault, start, end in mine[["fault", "start_s", "end_s"]].itertuples(index=False):
            stop = t1 if np.isnan(end) else float(end)
            ax.add_patch(_fault_band(float(start), -0.5, max(stop - start, 0.0), robots.size))
            ax.text(float(start), -0.5, f"F{fault}", fontsize=7, va="bottom", ha="left",
                    color=FAULT_COLOUR)  # fmt: skip
        if len(mine):
            handles.append(_fault_band(0.0, 0.0, 1.0, 1.0))
            names.append("fault (F<n>: plan's fault n)")
    fig.legend(handles, names, fontsize=7, ncol=len(names), loc="outside lower center")
    ax.set_title(title or f"Deadlock risk level per robot, trial {chosen} (Sec. IV-B)")
    return fig


FAULT_COLOUR = "#d62728"


def _fault_band(x: float, y: float, width: float, height: float) -> Rectangle:
    """An injected fault's window on a timeline: a red outline over every robot."""
    return Rectangle((x, y), width, height, fill=False, edgecolor=FAULT_COLOUR, linewidth=1.4,
                     linestyle="--")


def _stall_band(x: float, y: float, width: float, height: float) -> Rectangle:
    """A stall's band on a risk timeline: hatched and outlined, the level showing through."""
    return Rectangle((x, y), width, height, fill=False, hatch="////", edgecolor="0.15",
                     linewidth=0.8)


def _fill_forward(image: NDArray[np.int64], *, reach: int) -> None:
    """Fill runs of at most ``reach`` empty (-1) cells of each row, between two filled
    cells, with the value before them (in place)."""
    cols = image.shape[1]
    filled = image >= 0
    index = np.where(filled, np.arange(cols)[None, :], -1)
    last = np.maximum.accumulate(index, axis=1)
    following = np.where(filled, np.arange(cols)[None, :], cols)
    after = np.minimum.accumulate(following[:, ::-1], axis=1)[:, ::-1]
    gap = ~filled & (last >= 0) & (after < cols) & (after - last - 1 <= reach)
    r, c = np.nonzero(gap)
    image[r, c] = image[r, last[r, c]]


def shape_parameters(
    states: pd.DataFrame, *, trial: str | None = None, robots: Sequence[int] | None = None,
    title: str = "",
) -> Figure:
    """Fig. 21: CLF shape rotation ``theta`` [rad] and scales ``s1``, ``s2`` over time."""
    part, chosen = _one_trial(states, trial)
    if robots is not None:
        part = part.loc[part[ROBOT].isin(list(robots))]
    fig = Figure(figsize=(7.5, 6.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    labels = (("θ [rad]", SHAPE_THETA), ("s1 [-]", SHAPE_S1), ("s2 [-]", SHAPE_S2))
    styles = robot_styles(part[ROBOT].nunique())
    for style, (robot, robot_part) in zip(styles, part.groupby(ROBOT, sort=True), strict=True):
        robot_part = _decimate(robot_part)
        for ax, (_, column) in zip(axes, labels, strict=True):
            ax.plot(robot_part[T_S], robot_part[column], lw=1.0, label=f"robot {robot}",
                    **style)  # type: ignore[arg-type]
    for ax, (label, column) in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        values = part[column].to_numpy(np.float64)
        if values.size and np.nanmin(values) == np.nanmax(values):
            ax.text(0.5, 0.62, f"{label.split()[0]} = {values[0]:g} for every robot throughout",
                    transform=ax.transAxes, ha="center", fontsize=9, color="0.3")
    axes[-1].set_xlabel("time [s]")
    _robot_legend(axes[0], part[ROBOT].nunique())
    fig.suptitle(title or f"CLF shape parameters per robot, trial {chosen} (Fig. 21)")
    return fig


def congestion_timeline(levels: Mapping[str, pd.DataFrame], *, title: str = "") -> Figure:
    """Congestion level per time step, one line per trial of each group."""
    fig = Figure(figsize=(7.5, 3.2), layout="constrained")
    ax = fig.add_subplot()
    for k, (label, table) in enumerate(levels.items()):
        colour = GROUP_COLOURS[k % len(GROUP_COLOURS)]
        for n, (_, part) in enumerate(table.groupby(TRIAL, sort=False, observed=True)):
            part = _decimate(part, 3000)
            ax.plot(part[T_S], 100 * part["level"], color=colour, lw=0.8, alpha=0.7,
                    label=label if n == 0 else None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("congestion level [%]")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "Congestion level over time (one line per trial)")
    return fig
