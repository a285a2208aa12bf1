"""``unjam report`` and ``unjam bench analytics``: thin parsers over typed functions."""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from analytics.occupancy import DISPLAY_CAP


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _checked(test: Callable[[float], bool], wanted: str) -> Callable[[str], float]:
    """An argparse ``type``: a finite float passing ``test``, else ``wanted`` in the error."""

    def parse(text: str) -> float:
        value = _number(text)
        if not test(value):
            raise argparse.ArgumentTypeError(f"must be {wanted}, got {text}")
        return value

    return parse


_positive = _checked(lambda v: v > 0, "positive")
_non_negative = _checked(lambda v: v >= 0, "zero or positive")
_share = _checked(lambda v: 0 < v <= 1, "a share in (0, 1]")


def register(commands: Any, bench: Any) -> None:
    """Add ``report`` to ``commands`` and ``analytics`` to ``bench``."""
    report = commands.add_parser(
        "report",
        help="summary table and figures of MCAP logs (HTML, markdown or PNG)",
        description="Load unjam MCAP logs (recorder, per-agent or batch; several trials) "
        "and write their congestion levels, occupancy heatmaps, task counts, trajectories, "
        "risk levels and CLF shape parameters, optionally against a second group.",
    )
    report.add_argument("logs", nargs="+", type=Path, metavar="LOGS", help="MCAP files")
    report.add_argument("--compare", nargs="+", type=Path, default=[], metavar="LOGS",
                        help="a second group of MCAP files to put side by side")
    report.add_argument("-o", "--output", type=Path, default=Path("report.html"),
                        help="output file (default: report.html)")
    report.add_argument("--format", choices=("html", "md", "png"), default=None,
                        help="html: one self-contained file; md: markdown + PNGs next to it; "
                        "png: PNGs only (default: from the output suffix, else html)")
    report.add_argument("--label", default=None, help="name of the first group")
    report.add_argument("--compare-label", default=None, help="name of the second group")
    report.add_argument("--title", default="unjam fleet report")
    report.add_argument("--interval", type=_positive, default=60.0, metavar="S",
                        help="congestion interval [s] (default 60, Fig. 18)")
    report.add_argument("--cell", type=_positive, default=0.05, metavar="M",
                        help="heatmap cell size [m] (default 0.05, Fig. 17)")
    report.add_argument("--cap", type=_share, default=DISPLAY_CAP,
                        help="heatmap display cap as a share (default 0.5)")
    report.add_argument("--speed-max", type=_non_negative, default=0.05, metavar="M_S",
                        help="congested at or below this speed [m/s] (default 0.05)")
    report.add_argument("--goal-error-min", type=_non_negative, default=0.1, metavar="M",
                        help="... and above this goal error [m] (default 0.1)")
    report.add_argument("--speed-window", type=_non_negative, default=1.0, metavar="S",
                        help="a robot's speed is its displacement over this window [s] "
                             "(default 1.0); 0: its logged (commanded) velocity")
    report.set_defaults(func=_report)

    bench_analytics = bench.add_parser(
        "analytics",
        help="load + every metric of a synthetic fleet log vs the fastest bare read",
        description="Write (once, cached) a synthetic fleet log with the real MCAP writer, "
        "then time every reader that reads its messages without decoding them (the "
        "fastest is the floor) and load + every metric.",
    )
    bench_analytics.add_argument("--robots", type=int, default=20)
    bench_analytics.add_argument("--minutes", type=float, default=60.0)
    bench_analytics.add_argument("--rate", type=float, default=20.0, metavar="HZ")
    bench_analytics.add_argument("--repeat", type=int, default=1,
                                 help="repeat the timings and keep the best (default 1)")
    bench_analytics.add_argument("--cache-dir", type=Path, default=None,
                                 help="where the generated log is kept (default: temp dir)")
    bench_analytics.add_argument("--json", action="store_true", help="print JSON")
    bench_analytics.set_defaults(func=_bench)


def _format(args: argparse.Namespace) -> str:
    if args.format:
        return str(args.format)
    suffix = args.output.suffix.lower()
    return {".md": "md", ".png": "png"}.get(suffix, "html")


@contextmanager
def _printed_warnings() -> Iterator[None]:
    """Print the warnings raised inside as ``unjam: warning: ...``, also when it raises
    (a log so damaged that nothing survives still says what was lost)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            for warning in caught:
                print(f"unjam: warning: {warning.message}", file=sys.stderr)


def _report(args: argparse.Namespace) -> int:
    from analytics.analysis import AnalysisOptions
    from analytics.congestion import CongestionThresholds
    from analytics.load import load_logs
    from analytics.report import ReportOptions, build_report, group_label, write_report

    options = ReportOptions(
        title=args.title,
        cap=args.cap,
        analysis=AnalysisOptions(
            interval_s=args.interval,
            cell_m=args.cell,
            thresholds=CongestionThresholds(speed_max=args.speed_max,
                                            goal_error_min=args.goal_error_min,
                                            speed_window_s=args.speed_window or None),
        ),
    )
    with _printed_warnings():
        first = load_logs(args.logs)
        second = load_logs(args.compare) if args.compare else None
    groups = {args.label or group_label(first, "runs"): first}
    if second is not None:
        label = args.compare_label or group_label(second, "compare")
        if label in groups:
            label = f"{label} (compare)"
        groups[label] = second
    written = write_report(build_report(groups, options), args.output, _format(args))  # type: ignore[arg-type]
    for path in written:
        print(path)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from analytics.benchmark import as_json, as_text, run_benchmark

    result = run_benchmark(robots=args.robots, minutes=args.minutes, rate_hz=args.rate,
                           repeat=args.repeat, cache_dir=args.cache_dir)  # fmt: skip
    print(as_json(result) if args.json else as_text(result))
    return 0
