"""Running percentiles of ages and latencies in constant memory (:class:`DurationHistogram`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class DurationHistogram:
    """Counts of durations [ms] in bins :data:`BIN_MS` wide up to :data:`LIMIT_MS`, and one
    bin above that: running percentiles over a whole run in constant memory.

    :meth:`add` is one integer increment (an agent adds a few ages every cycle); the
    percentiles come from the cumulative counts, exact to within a bin's width (numpy's
    linear interpolation between neighbouring ranks, each placed evenly inside its bin). Above
    the limit they interpolate up to the largest duration seen. Negative durations
    (clocks of two hosts a little apart) count as zero. :meth:`minus` gives the
    histogram of what was added after a :meth:`copy`, for windows inside a run.
    """

    BIN_MS = 0.5
    LIMIT_MS = 2000.0
    _BINS = int(LIMIT_MS / BIN_MS)
    _PER_MS = 1.0 / BIN_MS
    __slots__ = ("_bins", "counts", "max_ms", "total")

    def __init__(self) -> None:
        self.counts = np.zeros(self._BINS + 1, dtype=np.int64)
        self._bins = self.counts.data
        """The counts' buffer: :meth:`add` increments a plain int there (a numpy scalar
        round trip costs several times as much in a cycle that runs with cold caches)."""
        self.total = 0
        self.max_ms = 0.0

    def add(self, ms: float) -> None:
        if ms >= self.max_ms:
            self.max_ms = ms
        at = ms * self._PER_MS
        self._bins[self._BINS if at >= self._BINS else int(at) if at > 0 else 0] += 1
        self.total += 1

    def copy(self) -> DurationHistogram:
        other = DurationHistogram()
        other.counts[:] = self.counts
        other.total, other.max_ms = self.total, self.max_ms
        return other

    def minus(self, earlier: DurationHistogram) -> DurationHistogram:
        """What was added since ``earlier``, a :meth:`copy` of this histogram (its
        largest duration is known to within a bin, above the last bin as the whole
        histogram's largest)."""
        other = DurationHistogram()
        np.subtract(self.counts, earlier.counts, out=other.counts)
        other.total = self.total - earlier.total
        filled = np.flatnonzero(other.counts)
        top = (int(filled[-1]) + 1) * self.BIN_MS if filled.size else 0.0
        other.max_ms = min(self.max_ms, top) if top <= self.LIMIT_MS else self.max_ms
        return other

    def to_values(self, prefix: str) -> list[tuple[str, float]]:
        """The histogram as ``Metrics`` values: ``prefix/<bin's lower edge in ms>`` with its
        count, for the bins that are not empty, and ``prefix/max``."""
        filled = np.flatnonzero(self.counts)
        values = [(f"{prefix}/{b * self.BIN_MS:g}", float(self.counts[b])) for b in filled]
        return [*values, (f"{prefix}/max", self.max_ms)]

    @classmethod
    def from_values(cls, values: dict[str, float], prefix: str) -> DurationHistogram | None:
        """What :meth:`to_values` wrote under ``prefix``; ``None`` if there is none."""
        start = prefix + "/"
        if start + "max" not in values:
            return None
        h = cls()
        h.max_ms = values[start + "max"]
        for name, count in values.items():
            edge = name[len(start):]
            if name.startswith(start) and edge != "max":
                h.counts[min(round(float(edge) * cls._PER_MS), cls._BINS)] += int(count)
        h.total = int(h.counts.sum())
        return h

    def merge(self, other: DurationHistogram) -> None:
        """Add ``other``'s counts to these (the fleet's from its agents')."""
        self.counts += other.counts
        self.total += other.total
        self.max_ms = max(self.max_ms, other.max_ms)

    def percentiles(self, qs: Sequence[float]) -> list[float]:
        """The ``qs``-th percentiles [ms], NaN when empty."""
        if self.total == 0:
            return [math.nan] * len(qs)
        cum = np.cumsum(self.counts)

        def at(rank: int) -> float:
            """The ``rank``-th smallest duration (0-based), placed evenly inside its bin
            (the largest is known exactly)."""
            if rank >= self.total - 1:
                return self.max_ms
            b = int(np.searchsorted(cum, rank, side="right"))
            before = int(cum[b - 1]) if b else 0
            lo = b * self.BIN_MS
            width = self.BIN_MS if b < self._BINS else max(self.max_ms - lo, 0.0)
            return min(lo + (rank - before + 0.5) / int(self.counts[b]) * width, self.max_ms)

        out = []
        for q in qs:
            rank = q / 100.0 * (self.total - 1)  # numpy's linear method between neighbours
            below = math.floor(rank)
            low = at(below)
            out.append(low if rank == below else low + (rank - below) * (at(below + 1) - low))
        return out
