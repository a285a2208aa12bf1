"""The timing of an agent's control loop: cycles on time, skipped slots, the ages of what
each cycle used, over the whole run and over the fleet's steady state.

An agent publishes these figures in its ``Metrics`` (names below) and writes them, with
the age histograms, to its stats file when it stops; ``unjam run`` and ``unjam bench
fleet`` pool them over the fleet (:mod:`sim_backend.fleet.loop_figures`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .histogram import DurationHistogram

STATE_AGE_HISTOGRAM = "state_age_hist_ms"
"""Metrics name prefix of an agent's neighbour-state age histogram (final statistics)."""
POSE_AGE_HISTOGRAM = "pose_age_hist_ms"
"""Metrics name prefix of an agent's own-pose age histogram (final statistics)."""
LOOP_FIGURES = ("cycles", "on_time", "skipped", "rate_hz", "on_time_share",
                "state_age_p50_ms", "state_age_p99_ms", "state_samples", "pose_age_p50_ms",
                "pose_age_p99_ms", "cpu_cores", "elapsed_s")  # fmt: skip
"""The names of one window's figures (prefixed ``steady_`` for the steady state)."""


@dataclass(slots=True)
class LoopStats:
    """Timing of the control loop since ``started_s``: cycles run, on time, skipped periods.

    ``cpu_at_start`` the process's CPU time [s] then; ``ages_before`` and
    ``pose_ages_before`` copies of the agent's neighbour-state and own-pose age
    histograms then (the window's ages are the ones added after; ``None``: all of them).
    """

    cycles: int = 0
    on_time: int = 0
    skipped: int = 0
    started_s: float = 0.0
    cpu_at_start: float = 0.0
    ages_before: DurationHistogram | None = None
    pose_ages_before: DurationHistogram | None = None

    @property
    def on_time_share(self) -> float:
        scheduled = self.cycles + self.skipped
        return self.on_time / scheduled if scheduled else math.nan

    def count(self, on_time: bool, skipped: int) -> None:
        """One cycle run, and the slots it overran."""
        self.cycles += 1
        self.on_time += on_time
        self.skipped += skipped


class LoopStatistics:
    """The loop's two windows and the age histograms behind them.

    ``stats`` covers the loop since the agent started; ``steady`` since it first saw
    every robot of the scenario alive (the fleet's steady state, without the start-up of
    the others, which on one machine competes with the running loops for the CPU;
    ``None`` until then). ``ages`` holds the age [ms] of every neighbour state a cycle
    used (stamp to use), ``pose_ages`` the age of the own motion-capture pose when a
    cycle used it (the measurement behind the state it publishes).
    """

    __slots__ = ("_last_cycle_ns", "ages", "pose_ages", "stats", "steady")

    def __init__(self) -> None:
        self.stats = LoopStats()
        self.steady: LoopStats | None = None
        self.ages = DurationHistogram()
        self.pose_ages = DurationHistogram()
        self._last_cycle_ns: int | None = None

    def dt(self, now: int, period_s: float) -> float:
        """The time step [s] of a cycle starting at ``now`` [ns]: since the last cycle,
        within 1 ms and five periods (``period_s`` for the first)."""
        dt = period_s
        if self._last_cycle_ns is not None:
            dt = min(max((now - self._last_cycle_ns) / 1e9, 1e-3), 5 * period_s)
        self._last_cycle_ns = now
        return dt

    def begin(self, now_s: float, cpu_s: float) -> None:
        """The whole-run window starts now."""
        self.stats.started_s, self.stats.cpu_at_start = now_s, cpu_s

    def begin_steady(self, now_s: float, cpu_s: float) -> None:
        """The steady-state window starts now (once: later calls change nothing)."""
        if self.steady is None:
            self.steady = LoopStats(started_s=now_s, cpu_at_start=cpu_s,
                                    ages_before=self.ages.copy(),
                                    pose_ages_before=self.pose_ages.copy())  # fmt: skip

    def count(self, on_time: bool, skipped: int) -> None:
        """One cycle, in every window that has begun."""
        self.stats.count(on_time, skipped)
        if self.steady is not None:
            self.steady.count(on_time, skipped)

    def values(self, now_s: float, cpu_s: float, *,
               histograms: bool) -> list[tuple[str, float]]:  # fmt: skip
        """Both windows' figures as ``Metrics`` values (the steady ones NaN until it
        began), with their age histograms if ``histograms``."""
        return [*self._window(self.stats, "", now_s, cpu_s, histograms),
                *self._window(self.steady, "steady_", now_s, cpu_s, histograms)]

    def _windowed(self, stats: LoopStats) -> tuple[DurationHistogram, DurationHistogram]:
        """The neighbour-state and own-pose ages taken in the window of ``stats``."""
        ages, pose_ages = self.ages, self.pose_ages
        if stats.ages_before is not None:
            ages = ages.minus(stats.ages_before)
        if stats.pose_ages_before is not None:
            pose_ages = pose_ages.minus(stats.pose_ages_before)
        return ages, pose_ages

    def _window(self, stats: LoopStats | None, prefix: str, now_s: float, cpu_s: float,
                histograms: bool) -> list[tuple[str, float]]:  # fmt: skip
        if stats is None:
            return [(prefix + name, math.nan) for name in LOOP_FIGURES]
        elapsed = max(now_s - stats.started_s, 1e-9)
        ages, pose_ages = self._windowed(stats)
        age_p50, age_p99 = ages.percentiles((50, 99))
        pose_p50, pose_p99 = pose_ages.percentiles((50, 99))
        values = (float(stats.cycles), float(stats.on_time), float(stats.skipped),
                  stats.cycles / elapsed, stats.on_time_share, age_p50, age_p99,
                  float(ages.total), pose_p50, pose_p99, (cpu_s - stats.cpu_at_start) / elapsed,
                  elapsed)  # fmt: skip
        out = [(prefix + name, value) for name, value in zip(LOOP_FIGURES, values, strict=True)]
        if histograms:
            out += ages.to_values(prefix + STATE_AGE_HISTOGRAM)
            out += pose_ages.to_values(prefix + POSE_AGE_HISTOGRAM)
        return out


__all__ = ["LOOP_FIGURES", "POSE_AGE_HISTOGRAM", "STATE_AGE_HISTOGRAM", "LoopStatistics",
           "LoopStats"]
