"""Reports: the summary table and every figure of one or two groups of runs.

``build_report({"shaping on": runs_a, "shaping off": runs_b})`` computes the metrics
(``analytics.analysis``) and draws the figures (``analytics.plots``) into a ``Report``;
``write_report(report, path, fmt)`` writes it as

* ``html`` — one self-contained file, PNG images embedded as base64 data URIs;
* ``md`` — a markdown file plus one PNG per figure next to it (``<stem>-<figure>.png``);
* ``png`` — the PNG files only, named the same way.

Heatmap intervals are the congestion interval (1 min), widened to whole multiples of it
when a run would need more than ``ReportOptions.max_heatmaps`` panels. Task counts
(Fig. 16) and the task rows of the summary appear only for runs with tasks
(``has_tasks``).
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analytics import plots
from analytics.analysis import Analysis, AnalysisOptions, analyse
from analytics.compare import LABEL, compare
from analytics.faults import fault_windows
from analytics.frames import RISK_NAMES, T_S, TRIAL, MapInfo, Runs
from analytics.occupancy import DISPLAY_CAP, occupancy

Format = Literal["html", "md", "png"]
FORMATS: tuple[Format, ...] = ("html", "md", "png")


@dataclass(frozen=True, kw_only=True, slots=True)
class ReportOptions:
    """``title``; ``cap`` heatmap display cap (Fig. 17: 0.5); ``max_heatmaps`` panels per
    group; ``episodes`` longest deadlock episodes listed; ``analysis`` metric options."""

    title: str = "unjam fleet report"
    cap: float = DISPLAY_CAP
    max_heatmaps: int = 8
    episodes: int = 15
    analysis: AnalysisOptions = field(default_factory=AnalysisOptions)

    def __post_init__(self) -> None:
        if not 0 < self.cap <= 1:
            raise ValueError(f"cap must be in (0, 1], got {self.cap}")
        if self.max_heatmaps < 1:
            raise ValueError("max_heatmaps must be at least 1")


@dataclass(frozen=True, kw_only=True, slots=True)
class ReportFigure:
    """One figure: a file-name-safe ``name``, a ``caption`` and its PNG bytes."""

    name: str
    caption: str
    png: bytes


@dataclass(frozen=True, kw_only=True, slots=True)
class Report:
    """What a report shows; ``write_report`` renders it."""

    title: str
    summary: pd.DataFrame
    episodes: pd.DataFrame
    figures: tuple[ReportFigure, ...]
    groups: Mapping[str, tuple[str, ...]]
    warnings: tuple[str, ...]


def heatmap_interval(runs: Runs, options: ReportOptions) -> float:
    """The occupancy interval [s]: the congestion interval times the smallest whole factor
    that keeps the panels per group at ``max_heatmaps`` or fewer."""
    base = options.analysis.heatmap_interval_s or options.analysis.interval_s
    end = float(runs.states[T_S].max()) if len(runs.states) else 0.0
    panels = max(1, math.floor(end / base) + 1)
    return base * math.ceil(panels / options.max_heatmaps)


TASK_METRICS = ("tasks_per_robot", "tasks_per_min")
"""Summary rows that only mean something for runs with tasks."""


def has_tasks(runs: Runs) -> bool:
    """Whether ``runs`` have tasks to count (Fig. 16): a trial's map has stations.

    Logs name no task kind, and task counts are no sign: navigation runs count a reached
    goal as one task (the batch log's ``tasks_done``, the agents' ``task_completed``
    event). Stations are logged only for workshop scenarios, by batch and distributed
    runs alike.
    """
    return any(world.stations for world in runs.maps.values())


def shared_map(runs: Runs) -> bool:
    """Whether every trial of ``runs`` has the same map (or none has one)."""
    worlds = [runs.maps.get(t) for t in runs.trials]
    first = worlds[0]
    return all(_same_map(w, first) for w in worlds[1:])


def _same_map(a: MapInfo | None, b: MapInfo | None) -> bool:
    if a is None or b is None:
        return a is b
    return (a.bounds == b.bounds and a.stations == b.stations
            and np.array_equal(a.obstacles.circles, b.obstacles.circles)
            and len(a.obstacles.polygons) == len(b.obstacles.polygons)
            and all(np.array_equal(p.vertices, q.vertices)
                    for p, q in zip(a.obstacles.polygons, b.obstacles.polygons, strict=True)))


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-") or "group"


def _figures(groups: Mapping[str, Analysis], runs: Mapping[str, Runs],
             options: ReportOptions) -> list[ReportFigure]:  # fmt: skip
    out: list[ReportFigure] = []

    def add(name: str, caption: str, fig: Figure) -> None:
        out.append(ReportFigure(name=name, caption=caption, png=plots.figure_png(fig)))

    add("congestion", "Mean congestion level per interval; error bars span the minimum to the "
        "maximum over trials (Fig. 18).",
        plots.congestion_bars({k: a.congestion for k, a in groups.items()}))
    add("congestion-timeline", "Congestion level per time step, one line per trial.",
        plots.congestion_timeline({k: a.levels for k, a in groups.items()}))
    for label, analysis in groups.items():
        group = runs[label]
        trial = group.trials[0]
        world = group.map_for(trial)
        slug = _slug(label)
        grid, over, which = analysis.occupancy, "averaged over trials", ""
        if not shared_map(group):
            grid = occupancy(group.states.loc[group.states[TRIAL].astype(str) == trial],
                             map_info=world, cell_m=grid.cell_m, interval_s=grid.interval_s,
                             footprint=grid.footprint)  # fmt: skip
            over = f"trial {trial} only (the trials' maps differ)"
            which = f", trial {trial}"
        add(f"{slug}-heatmaps", f"{label}: share of each interval's logged time that each "
            f"cell is occupied by a robot, {over}; colours capped at {100 * options.cap:g}% "
            "(Fig. 17).",
            plots.occupancy_heatmaps(grid, world, cap=options.cap,
                                     title=f"{label}: occupancy per "
                                     f"{grid.interval_s:g} s interval{which}"))
        if has_tasks(group):
            add(f"{slug}-tasks", f"{label}: completed tasks per robot over time, trial {trial} "
                "(Fig. 16).", plots.task_counts(analysis.tasks, trial=trial,
                                                 title=f"{label}: tasks per robot, trial {trial}"))
        add(f"{slug}-trajectories", f"{label}: robot paths coloured by speed, trial {trial}.",
            plots.trajectories(group.states, world, trial=trial,
                               title=f"{label}: trajectories, trial {trial}"))
        windows = fault_windows(group.events)
        injected = ("; dashed red: injected faults (F<n>: the plan's fault n, "
                    + ", ".join(f"F{f} {lab}" for f, lab in
                                windows.loc[windows[TRIAL].astype(str) == str(trial),
                                            ["fault", "label"]].itertuples(index=False))
                    + ")") if len(windows) else ""  # fmt: skip
        add(f"{slug}-risk", f"{label}: deadlock risk level per robot over time, trial {trial}; "
            f"hatched bands: the robot was stalled (no progress on its task){injected}.",
            plots.risk_timelines(group.states, trial=trial, stalls=analysis.stalls,
                                 faults=windows,
                                 title=f"{label}: risk levels and stalls, trial {trial}"))
        add(f"{slug}-shape", f"{label}: CLF shape parameters per robot, trial {trial} (Fig. 21).",
            plots.shape_parameters(group.states, trial=trial,
                                   title=f"{label}: CLF shape parameters, trial {trial}"))
    return out


def build_report(groups: Mapping[str, Runs], options: ReportOptions | None = None) -> Report:
    """Metrics and figures of each group of runs (one or more groups, labelled)."""
    options = options or ReportOptions()
    if not groups:
        raise ValueError("a report needs at least one group of runs")
    analyses: dict[str, Analysis] = {}
    for label, runs in groups.items():
        interval = heatmap_interval(runs, options)
        analyses[label] = analyse(runs, replace(options.analysis, heatmap_interval_s=interval))
    episodes = pd.concat(
        [a.deadlocks.assign(group=label) for label, a in analyses.items()], ignore_index=True
    )
    episodes = episodes.sort_values("duration_s", ascending=False).head(options.episodes)
    warnings = tuple(w for runs in groups.values() for w in runs.warnings)
    summary = compare(analyses)
    if not any(has_tasks(runs) for runs in groups.values()):
        summary = summary.drop(index=list(TASK_METRICS))
    return Report(
        title=options.title,
        summary=summary,
        episodes=episodes.reset_index(drop=True),
        figures=tuple(_figures(analyses, groups, options)),
        groups={label: runs.trials for label, runs in groups.items()},
        warnings=warnings,
    )


def _number(value: object) -> str:
    if isinstance(value, float | np.floating):
        number = float(value)
        if math.isnan(number):
            return "–"
        if math.isinf(number):
            return "∞" if number > 0 else "-∞"
        if number == 0 or 0.01 <= abs(number) < 1e5:
            return f"{number:.3g}" if abs(number) < 100 else f"{number:.1f}"
        return f"{number:.3g}"
    return str(value)


def _table_rows(report: Report) -> tuple[list[str], list[list[str]]]:
    table = report.summary
    header = ["metric", *[str(c) for c in table.columns if c != LABEL]]
    rows = [[str(table.loc[m, LABEL]), *[_number(table.loc[m, c]) for c in table.columns
                                          if c != LABEL]] for m in table.index]  # fmt: skip
    return header, rows


def _episode_rows(report: Report) -> tuple[list[str], list[list[str]]]:
    columns = ["group", TRIAL, "robot", "start_s", "duration_s", "x", "y", "worst_risk"]
    header = ["group", "trial", "robot", "start [s]", "duration [s]", "x [m]", "y [m]",
              "worst risk"]  # fmt: skip
    table = report.episodes[columns]
    rows = [[*map(_number, row[:-1]), RISK_NAMES[int(row[-1])].replace("_", " ")]
            for row in table.itertuples(index=False)]  # fmt: skip
    return header, rows


def _html_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    return "\n".join([line(header), line(["---"] * len(header)), *map(line, rows)])


_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
thead { background: #eee; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; }
figcaption { font-size: 0.9em; color: #555; }
.warning { background: #fff3cd; border: 1px solid #e0c060; padding: 0.5em 1em; }
"""


def _groups_text(report: Report) -> list[str]:
    return [f"{label}: {len(trials)} trial(s) — {', '.join(trials)}"
            for label, trials in report.groups.items()]  # fmt: skip


def render_html(report: Report) -> str:
    """The report as one self-contained HTML document."""
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(report.title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(report.title)}</h1>",
        "<ul>" + "".join(f"<li>{html.escape(g)}</li>" for g in _groups_text(report)) + "</ul>",
    ]  # fmt: skip
    for warning in report.warnings:
        parts.append(f'<p class="warning">Damaged log: {html.escape(warning)}</p>')
    parts += ["<h2>Summary</h2>", _html_table(*_table_rows(report))]
    if len(report.episodes):
        parts += ["<h2>Longest deadlock episodes</h2>", _html_table(*_episode_rows(report))]
    parts.append("<h2>Figures</h2>")
    for figure in report.figures:
        data = base64.b64encode(figure.png).decode("ascii")
        parts.append(
            f'<figure id="{figure.name}"><img alt="{html.escape(figure.caption)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{html.escape(figure.caption)}'
            "</figcaption></figure>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def figure_paths(report: Report, out: Path) -> list[Path]:
    """Where ``md`` and ``png`` put each figure: ``<stem>-<name>.png`` next to ``out``."""
    return [out.with_name(f"{out.stem}-{figure.name}.png") for figure in report.figures]


def render_markdown(report: Report, out: Path) -> str:
    """The report as markdown, linking the PNGs of ``figure_paths(report, out)``."""
    lines = [f"# {report.title}", "", *[f"- {g}" for g in _groups_text(report)], ""]
    lines += [f"> **Damaged log:** {w}" for w in report.warnings]
    lines += ["", "## Summary", "", _md_table(*_table_rows(report)), ""]
    if len(report.episodes):
        lines += ["## Longest deadlock episodes", "", _md_table(*_episode_rows(report)), ""]
    lines += ["## Figures", ""]
    for figure, path in zip(report.figures, figure_paths(report, out), strict=True):
        lines += [f"![{figure.caption}]({path.name})", "", f"*{figure.caption}*", ""]
    return "\n".join(lines)


def write_report(report: Report, out: str | Path, fmt: Format = "html") -> list[Path]:
    """Write ``report`` to ``out`` in ``fmt``; returns every file written."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "html":
        path.write_text(render_html(report), encoding="utf-8")
        return [path]
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    written = []
    for figure, target in zip(report.figures, figure_paths(report, path), strict=True):
        target.write_bytes(figure.png)
        written.append(target)
    if fmt == "md":
        path.write_text(render_markdown(report, path), encoding="utf-8")
        written.insert(0, path)
    return written


def group_label(runs: Runs, fallback: str) -> str:
    """``shaping on``/``shaping off`` when every trial of ``runs`` says so, else ``fallback``."""
    shaping = runs.describe("shaping")
    return f"shaping {shaping}" if shaping else fallback
