"""Fleet log analytics: where and when the fleet jams (Sec. VIII-A), and reports.

Public API (imported lazily, so ``import analytics`` stays cheap for the CLI)::

    load_logs(paths) -> Runs                  analytics.load: MCAP logs -> tidy tables
    Runs, MapInfo, Station, states_frame      analytics.frames: the tables and the map
    analyse(runs, options) -> Analysis        analytics.analysis: every metric at once
    AnalysisOptions, CongestionThresholds
    congestion_levels, congestion_by_interval analytics.congestion (Fig. 18)
    OccupancyGrid                             analytics.occupancy (Fig. 17)
    analytics.occupancy.occupancy(states) -> OccupancyGrid
    analytics.compare.compare({label: Analysis}) -> DataFrame (Table II side by side)
    build_report, write_report, ReportOptions analytics.report (HTML / markdown / PNG)
    write_states_log                          analytics.export: tidy tables -> MCAP

``occupancy`` and ``compare`` are both module and function names, so they are reached
through their modules. Per-robot metrics (completion, path length, clearances, risk
shares, deadlock episodes, task counts) are in ``analytics.navigation``; figures in
``analytics.plots``.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "load_logs": "analytics.load",
    "Runs": "analytics.frames",
    "MapInfo": "analytics.frames",
    "Station": "analytics.frames",
    "states_frame": "analytics.frames",
    "validate_states": "analytics.frames",
    "analyse": "analytics.analysis",
    "Analysis": "analytics.analysis",
    "AnalysisOptions": "analytics.analysis",
    "CongestionThresholds": "analytics.congestion",
    "congestion_levels": "analytics.congestion",
    "congestion_by_interval": "analytics.congestion",
    "OccupancyGrid": "analytics.occupancy",
    "build_report": "analytics.report",
    "write_report": "analytics.report",
    "ReportOptions": "analytics.report",
    "write_states_log": "analytics.export",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'analytics' has no attribute {name!r}")
    return getattr(import_module(module), name)
