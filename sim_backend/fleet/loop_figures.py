"""A fleet's loop figures, pooled from its agents' last statistics
(:mod:`agent.runtime.loop_stats`): the on-time share over all cycles, state and pose age
percentiles over all ages.

``unjam run`` prints them in its summary, ``unjam bench fleet`` judges a fleet size by
them.
"""

from __future__ import annotations

import math

from agent.runtime.histogram import DurationHistogram
from agent.runtime.loop_stats import POSE_AGE_HISTOGRAM, STATE_AGE_HISTOGRAM


def mean_of(values: list[float]) -> float:
    """The mean of ``values`` that are not NaN (NaN if none is)."""
    clean = [v for v in values if not math.isnan(v)]
    return sum(clean) / len(clean) if clean else math.nan


def fleet_window(reports: list[dict[str, float]]) -> str:
    """The metrics prefix of the window the fleet's figures cover: ``"steady_"`` when every
    agent reached its steady state, else ``""`` (each agent's whole run)."""
    steady = bool(reports) and all(r.get("steady_cycles", math.nan) > 0 for r in reports)
    return "steady_" if steady else ""


def loop_figures(reports: list[dict[str, float]], prefix: str) -> dict[str, float]:
    """The fleet's loop figures from the agents' last statistics: ``prefix`` ``""`` for
    each agent's whole run, ``"steady_"`` for the steady state (see the module doc)."""

    def each(name: str) -> list[float]:
        return [r.get(prefix + name, math.nan) for r in reports]

    scheduled = sum(c + s for c, s in zip(each("cycles"), each("skipped"), strict=True)
                    if not math.isnan(c + s))  # fmt: skip
    on_time = sum(x for x in each("on_time") if not math.isnan(x))

    def worst(name: str) -> float:
        return max((x for x in each(name) if not math.isnan(x)), default=math.nan)

    state_ages, pose_ages, pooled = DurationHistogram(), DurationHistogram(), 0
    for r in reports:
        ages = DurationHistogram.from_values(r, prefix + STATE_AGE_HISTOGRAM)
        poses = DurationHistogram.from_values(r, prefix + POSE_AGE_HISTOGRAM)
        if ages is not None and poses is not None:
            state_ages.merge(ages)
            pose_ages.merge(poses)
            pooled += 1
    age_p50, age_p99 = state_ages.percentiles((50, 99))
    pose_p50, pose_p99 = pose_ages.percentiles((50, 99))
    return {
        "rate_hz": mean_of(each("rate_hz")),
        "on_time_share": on_time / scheduled if scheduled else math.nan,
        "state_age_p50_ms": age_p50,
        "state_age_p99_ms": age_p99,
        "state_age_worst_agent_p99_ms": worst("state_age_p99_ms"),
        "pose_age_p50_ms": pose_p50,
        "pose_age_p99_ms": pose_p99,
        "pose_age_worst_agent_p99_ms": worst("pose_age_p99_ms"),
        "agents_pooled": float(pooled),
        "agent_cpu_cores": sum(x for x in each("cpu_cores") if not math.isnan(x)),
    }
