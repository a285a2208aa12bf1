"""Groups of runs side by side, e.g. CLF shaping on vs off (Sec. VIII-A, Table II).

``compare({"shaping on": a, "shaping off": b})`` gives one row per summary metric
(``analytics.analysis.SUMMARY_METRICS``) and one column per group; with exactly two
groups a ``change`` column holds second minus first.
"""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd

from analytics.analysis import SUMMARY_METRICS, Analysis

METRIC = "metric"
LABEL = "label"
CHANGE = "change"


def compare(groups: Mapping[str, Analysis]) -> pd.DataFrame:
    """Summary metrics of each group side by side (index: metric names)."""
    if not groups:
        raise ValueError("compare needs at least one group")
    table = pd.DataFrame({name: analysis.summary for name, analysis in groups.items()})
    table = table.reindex(list(SUMMARY_METRICS))
    table.insert(0, LABEL, [SUMMARY_METRICS[m] for m in table.index])
    names = list(groups)
    if len(names) == 2:
        table[CHANGE] = table[names[1]] - table[names[0]]
    table.index.name = METRIC
    return table


def congestion_side_by_side(groups: Mapping[str, Analysis]) -> pd.DataFrame:
    """Fig. 18 tables of several groups in one: ``group`` column added, rows stacked."""
    parts = [a.congestion.assign(group=name) for name, a in groups.items()]
    return pd.concat(parts, ignore_index=True)
