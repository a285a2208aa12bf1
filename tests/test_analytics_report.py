"""Figures and reports: every plot opens with labelled axes; reports embed decodable PNGs."""

from __future__ import annotations

import base64
import io
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgba
from PIL import Image

from agent.cli import main
from analytics import plots
from analytics.analysis import Analysis, analyse
from analytics.export import write_states_log
from analytics.frames import MapInfo, Runs
from analytics.report import ReportOptions, build_report, heatmap_interval, write_report
from analytics.synthetic import synthetic_run


@pytest.fixture(scope="module")
def groups() -> dict[str, Runs]:
    out = {}
    for label, stalls in (("shaping on", 0.3), ("shaping off", 4.0)):
        parts, maps = [], {}
        for k in range(2):
            trial = f"{label.split()[1]}-{k}"
            states, world = synthetic_run(robots=4, duration_s=130.0, rate_hz=5.0, seed=k,
                                          trial=trial, stall_rate_per_min=stalls)
            parts.append(states)
            maps[trial] = world
        out[label] = Runs(states=pd.concat(parts, ignore_index=True), maps=maps)
    return out


@pytest.fixture(scope="module")
def analysis(groups: dict[str, Runs]) -> Analysis:
    return analyse(groups["shaping on"])


def _decodes(png: bytes) -> tuple[int, int]:
    with Image.open(io.BytesIO(png)) as image:
        image.load()
        assert image.format == "PNG"
        size: tuple[int, int] = image.size
    return size


def _labelled(fig: plots.Figure) -> None:
    visible = [ax for ax in fig.axes if ax.get_visible() and ax.get_label() != "<colorbar>"]
    assert visible
    for ax in visible:
        if ax.get_xlabel():
            assert re.search(r"\[(m|s)\]", ax.get_xlabel()), ax.get_xlabel()
    assert any(ax.get_ylabel() for ax in visible)
    width, height = _decodes(plots.figure_png(fig))
    assert width > 300 and height > 150


def test_congestion_bars_show_min_max_error_bars(analysis: Analysis) -> None:
    fig = plots.congestion_bars({"on": analysis.congestion})
    ax = fig.axes[0]
    assert ax.get_ylabel() == "congestion level [%]"
    assert ax.get_xlabel() == "time interval [s]"
    assert ax.get_legend() is not None
    bars = [p.get_height() for p in ax.patches]
    np.testing.assert_allclose(bars, 100 * analysis.congestion["mean"].to_numpy())
    _labelled(fig)


def test_heatmaps_draw_the_map_and_state_the_cap(analysis: Analysis,
                                                 groups: dict[str, Runs]) -> None:  # fmt: skip
    world = groups["shaping on"].map_for()
    fig = plots.occupancy_heatmaps(analysis.occupancy, world, cap=0.5)
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.get_xlabel() == "x [m]"]
    assert len(panels) == analysis.occupancy.intervals == 3
    assert all(len(ax.patches) >= 1 + len(world.obstacles.circles) for ax in panels)
    colorbar = [ax for ax in fig.axes if "capped at 50%" in ax.get_ylabel()]
    assert colorbar
    _labelled(fig)


def test_every_figure_opens_with_labelled_axes(groups: dict[str, Runs],
                                               analysis: Analysis) -> None:  # fmt: skip
    runs = groups["shaping on"]
    world = runs.map_for()
    for fig in (
        plots.task_counts(analysis.tasks),
        plots.trajectories(runs.states, world),
        plots.risk_timelines(runs.states),
        plots.shape_parameters(runs.states),
        plots.congestion_timeline({"on": analysis.levels}),
    ):
        _labelled(fig)
        assert any(ax.get_legend() is not None for ax in fig.axes) or fig.legends


def test_heatmap_interval_widens_to_keep_panels_few(groups: dict[str, Runs]) -> None:
    runs = groups["shaping on"]  # 130 s: three 60 s panels fit in 8
    assert heatmap_interval(runs, ReportOptions()) == 60.0
    assert heatmap_interval(runs, ReportOptions(max_heatmaps=2)) == 120.0


def test_html_report_is_self_contained_with_decodable_images(
    tmp_path: Path, groups: dict[str, Runs]
) -> None:
    report = build_report(groups)
    assert list(report.summary.columns) == ["label", "shaping on", "shaping off", "change"]
    assert report.summary.loc["congestion_mean", "change"] > 0
    [path] = write_report(report, tmp_path / "report.html", "html")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    assert "<table>" in text and "congestion level" in text
    assert "src=\"http" not in text and "<link" not in text  # nothing fetched from elsewhere
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == len(report.figures) >= 7
    for data in images:
        _decodes(base64.b64decode(data))


def test_markdown_and_png_reports_write_files_next_to_the_output(
    tmp_path: Path, groups: dict[str, Runs]
) -> None:
    report = build_report({"shaping on": groups["shaping on"]})
    written = write_report(report, tmp_path / "out" / "fleet.md", "md")
    markdown = written[0].read_text(encoding="utf-8")
    assert written[0].name == "fleet.md"
    for png in written[1:]:
        assert png.parent == written[0].parent and png.name.startswith("fleet-")
        assert f"]({png.name})" in markdown
        _decodes(png.read_bytes())
    assert "| metric | shaping on |" in markdown
    pngs = write_report(report, tmp_path / "png" / "fleet.png", "png")
    assert [p.name for p in pngs] == [p.name for p in written[1:]]


def test_unjam_report_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    world = MapInfo(bounds=(0.0, 6.0, 0.0, 4.0))
    for name, stalls, shaping in (("a", 0.0, True), ("b", 6.0, False)):
        states, _ = synthetic_run(robots=3, duration_s=40.0, rate_hz=5.0, seed=1, trial=name,
                                  stall_rate_per_min=stalls)
        write_states_log(tmp_path / f"{name}.mcap", states, map_info=world, shaping=shaping,
                         scene_hz=0)
    out = tmp_path / "r.html"
    code = main(["report", str(tmp_path / "a.mcap"), "--compare", str(tmp_path / "b.mcap"),
                 "-o", str(out), "--interval", "20"])  # fmt: skip
    assert code == 0
    assert capsys.readouterr().out.strip() == str(out)
    text = out.read_text(encoding="utf-8")
    assert "shaping on" in text and "shaping off" in text
    data = (tmp_path / "b.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    assert main(["report", str(tmp_path / "cut.mcap"), "-o", str(out)]) == 0
    assert "warning:" in capsys.readouterr().err
    assert "Damaged log:" in out.read_text(encoding="utf-8")
    assert main(["report", str(tmp_path / "missing.mcap"), "-o", str(out)]) == 2
    notes = tmp_path / "notes.mcap"
    notes.write_text("hello")
    assert main(["report", str(notes), "-o", str(out)]) == 2
    assert "not an MCAP" in capsys.readouterr().err


def test_bench_analytics_emits_the_promised_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["bench", "analytics", "--json", "--robots", "2", "--minutes", "0.2", "--rate", "10",
            "--cache-dir", str(tmp_path)]  # fmt: skip
    assert main(args) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("messages", "analytics_s", "bare_read_s", "floor_s", "ratio", "peak_rss_mb"):
        assert result[key] > 0, key
    reads = result["reads_s"]
    assert set(reads) == {"mcap iter_messages", "mcap StreamReader", "unjam read_log"}
    assert result["floor_s"] == min(reads.values()) == reads[result["floor_reader"]]
    assert result["ratio"] == pytest.approx(result["analytics_s"] / result["floor_s"])
    assert result["state_messages"] == 2 * 120
    assert result["messages"] > result["state_messages"]  # run info, scene, task events
    assert len(list(tmp_path.glob("*.mcap"))) == 1  # cached for the next run


def test_heatmaps_of_trials_with_different_maps_show_one_trial(groups: dict[str, Runs]) -> None:
    runs = groups["shaping on"]
    assert "averaged over trials" in build_report({"a": runs}).figures[2].caption
    first, second = runs.trials
    moved = MapInfo(bounds=(0.0, 6.0, 0.0, 4.0))
    mixed = Runs(states=runs.states, maps={first: runs.maps[first], second: moved})
    caption = build_report({"a": mixed}).figures[2].caption
    assert f"trial {first} only" in caption


# --- review fixes: readable risk timelines, task figures only with tasks, option errors ----


def _risk_states(t: np.ndarray, robots: int = 3) -> pd.DataFrame:
    from analytics.frames import states_frame

    parts = [pd.DataFrame({"t_s": t, "robot": r, "x": float(r), "y": 0.0,
                           "risk": (t > 3.0 + r).astype(int) * 2}) for r in range(robots)]
    frame = pd.concat(parts, ignore_index=True)
    return states_frame({c: frame[c].to_numpy() for c in frame.columns})


def _risk_image(fig: plots.Figure) -> np.ndarray:
    return np.asarray(fig.axes[0].images[0].get_array())


@pytest.mark.parametrize("samples", [122, 1000])
def test_risk_timeline_has_no_empty_bins_while_robots_log(samples: int) -> None:
    t = 0.05 * np.arange(samples)
    image = _risk_image(plots.risk_timelines(_risk_states(t)))
    assert (image >= 0).all()  # no white 'no sample' stripes
    assert image.shape[1] <= samples
    assert set(np.unique(image)) == {0, 2}  # both levels still show


def test_risk_timeline_bridges_jitter_but_shows_a_real_gap() -> None:
    rng = np.random.default_rng(0)
    t = 0.05 * np.arange(600) + rng.uniform(-0.02, 0.02, 600)
    t = np.sort(np.r_[t[t < 10.0], t[t > 20.0]])  # 10 s with no samples
    image = _risk_image(plots.risk_timelines(_risk_states(t)))
    bins = image.shape[1]
    span = t.max() + 0.05 - t.min()
    column = ((np.array([5.0, 15.0, 25.0]) - t.min()) / span * bins).astype(int)
    assert (image[:, column[0]] >= 0).all() and (image[:, column[2]] >= 0).all()
    assert (image[:, column[1]] == -1).all()
    inside = image[:, : int((10.0 - 0.2 - t.min()) / span * bins)]
    assert (inside >= 0).all()  # jitter leaves no holes


@pytest.mark.parametrize("robots", [2, 3, 12])
def test_risk_legend_clears_the_time_label(robots: int) -> None:
    fig = plots.risk_timelines(_risk_states(0.05 * np.arange(200), robots=robots))
    plots.figure_png(fig)  # lays the figure out
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    legend = (fig.legends or [fig.axes[0].get_legend()])[0].get_window_extent(renderer)
    x_axis = fig.axes[0].xaxis.get_tightbbox(renderer)  # tick labels and 'time [s]'
    assert x_axis is not None and not legend.overlaps(x_axis)


def test_task_figures_and_rows_only_for_runs_with_tasks(groups: dict[str, Runs]) -> None:
    with_tasks = build_report({"a": groups["shaping on"]})  # synthetic: stations and tasks
    assert any(f.name.endswith("-tasks") for f in with_tasks.figures)
    assert {"tasks_per_robot", "tasks_per_min"} <= set(with_tasks.summary.index)
    runs = groups["shaping on"]
    bare = {t: MapInfo(bounds=runs.maps[t].bounds) for t in runs.trials}  # no stations
    no_tasks = build_report({"a": Runs(states=runs.states, maps=bare)})
    assert not any(f.name.endswith("-tasks") for f in no_tasks.figures)
    assert not {"tasks_per_robot", "tasks_per_min"} & set(no_tasks.summary.index)


def test_task_axis_has_integer_ticks_with_zero_tasks() -> None:
    curves = pd.DataFrame({"trial": "t", "robot": [0, 0, 1, 1], "t_s": [0.0, 30.0, 0.0, 30.0],
                           "tasks": 0})  # fmt: skip
    fig = plots.task_counts(curves)
    plots.figure_png(fig)
    ax = fig.axes[0]
    low, high = ax.get_ylim()
    ticks = [v for v in ax.get_yticks() if low <= v <= high]
    assert ticks and all(float(v).is_integer() for v in ticks)


def test_many_robots_get_distinct_line_styles() -> None:
    t = np.arange(0.0, 5.0, 0.5)
    fig = plots.shape_parameters(_risk_states(t, robots=25))
    lines = fig.axes[0].get_lines()
    assert len(lines) == 25
    styles = {(tuple(np.round(to_rgba(line.get_color()), 3)), line.get_linestyle())
              for line in lines}
    assert len(styles) == 25


def test_heatmap_colour_bar_says_what_the_share_is_of() -> None:
    from analytics.occupancy import occupancy

    states = _risk_states(0.05 * np.arange(800))  # a 40 s run
    world = MapInfo(bounds=(-1.0, 3.0, -1.0, 1.0))
    fig = plots.occupancy_heatmaps(occupancy(states, map_info=world), world, cap=0.5)
    [bar] = [ax for ax in fig.axes if "capped at 50%" in ax.get_ylabel()]
    assert "logged time" in bar.get_ylabel()
    [panel] = [ax for ax in fig.axes if ax.get_xlabel() == "x [m]"]
    assert panel.get_title() == "0–40 s (end of log)"


@pytest.mark.parametrize(("option", "value"), [
    ("--cap", "0"), ("--cap", "1.5"), ("--interval", "0"), ("--cell", "0"),
    ("--speed-max", "-1"), ("--goal-error-min", "-0.1"), ("--cap", "nan"), ("--cell", "x"),
    ("--speed-window", "-1"),
])  # fmt: skip
def test_bad_report_options_are_usage_errors(
    option: str, value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["report", str(tmp_path / "any.mcap"), option, value, "-o", str(tmp_path / "r")])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {option}:" in err and "Traceback" not in err


def test_truncation_warning_is_printed_when_nothing_survives(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    states, world = synthetic_run(robots=2, duration_s=5.0, rate_hz=5.0, seed=0, trial="x")
    write_states_log(tmp_path / "x.mcap", states, map_info=world, scene_hz=0)
    (tmp_path / "tiny.mcap").write_bytes((tmp_path / "x.mcap").read_bytes()[:100])
    assert main(["report", str(tmp_path / "tiny.mcap"), "-o", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "unjam: warning:" in err and "truncated" in err
    assert "unjam: error:" in err


def test_stalls_logged_as_events_show_on_the_risk_timeline_and_in_the_summary(
        tmp_path: Path) -> None:  # fmt: skip
    """Robot 1 stalls from 2 s to 5 s and robot 2 from 7 s to the end of the 10 s log; the
    report reads them back from the log's events."""
    from analytics.load import load_logs

    states = _risk_states(0.05 * np.arange(200)).assign(goal_error=1.0, vx=0.0, vy=0.0,
                                                         heading=0.0, radius=0.2)
    events = pd.DataFrame({
        "trial": "stalls", "t_s": [2.0, 5.0, 7.0], "robot": [1, 1, 2],
        "kind": ["stall_started", "stall_ended", "stall_started"], "value": [1.5, 3.0, 0.8],
        "detail": "",
    })  # fmt: skip
    path = tmp_path / "stalls.mcap"
    write_states_log(path, states, events=events, map_info=MapInfo(bounds=(-1, 4, -1, 1)),
                     run_id="stalls")  # fmt: skip
    runs = load_logs([path])
    result = analyse(runs)
    table = result.stalls
    assert table["robot"].tolist() == [1, 2] and table["open"].tolist() == [False, True]
    assert table["start_s"].tolist() == pytest.approx([2.0, 7.0])
    assert table["end_s"].tolist() == pytest.approx([5.0, 9.95])  # the last state at 9.95 s
    trial = result.trials.iloc[0]
    assert trial["stalled_robot_s"] == pytest.approx(3.0 + 2.95)
    assert result.summary["longest_stall_s"] == pytest.approx(3.0)
    fig = plots.risk_timelines(runs.states, stalls=table)
    bands = [p for p in fig.axes[0].patches if p.get_hatch()]
    assert [(round(b.get_x(), 2), round(b.get_width(), 2)) for b in bands] == [(2.0, 3.0),
                                                                            (7.0, 2.95)]
    assert [round(b.get_y() + b.get_height() / 2) for b in bands] == [1, 2]  # their robots' rows
    report = build_report({"run": runs})
    labels = report.summary["label"].tolist()
    assert "time stalled [robot-s] (mean per trial)" in labels
    assert "hatched bands" in next(f.caption for f in report.figures if f.name.endswith("risk"))


def test_a_log_without_stall_events_has_no_stall_bands(groups: dict[str, Runs]) -> None:
    result = analyse(groups["shaping on"])
    assert result.stalls.empty and (result.trials["stalled_robot_s"] == 0.0).all()
    fig = plots.risk_timelines(groups["shaping on"].states, stalls=result.stalls)
    assert not [p for p in fig.axes[0].patches if p.get_hatch()]
