"""Running percentiles in constant memory: the histogram against numpy on the samples."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from agent.runtime.histogram import DurationHistogram

W = DurationHistogram.BIN_MS
durations = st.lists(st.floats(min_value=0.0, max_value=DurationHistogram.LIMIT_MS - 1e-9),
                     min_size=1, max_size=300)  # fmt: skip
QS = (0, 1, 25, 50, 90, 99, 100)


def _filled(values: list[float]) -> DurationHistogram:
    h = DurationHistogram()
    for v in values:
        h.add(v)
    return h


@given(durations)
def test_percentiles_are_numpys_to_within_a_bin(values: list[float]) -> None:
    got = _filled(values).percentiles(QS)
    want = np.percentile(values, QS)
    assert np.all(np.abs(np.array(got) - want) <= W + 1e-9), (got, want)


@given(durations, durations)
def test_a_window_holds_only_what_came_after_its_copy(before: list[float],
                                                      after: list[float]) -> None:  # fmt: skip
    h = _filled(before)
    start = h.copy()
    for v in after:
        h.add(v)
    window = h.minus(start)
    assert window.total == len(after)
    assert np.array_equal(window.counts, _filled(after).counts)
    assert np.all(np.abs(np.array(window.percentiles(QS)) - np.percentile(after, QS)) <= W + 1e-9)
    assert h.total == len(before) + len(after)  # the copy left the original alone


def test_empty_overflow_and_negative() -> None:
    h = DurationHistogram()
    assert all(math.isnan(p) for p in h.percentiles((50, 99)))
    h.add(-3.0)  # a clock a little behind another host's: counted as zero
    assert h.percentiles((50,)) == [0.0]
    for v in (3000.0, 5000.0):  # beyond the last bin: up to the largest seen, never past it
        h.add(v)
    p50, p100 = h.percentiles((50, 100))
    assert DurationHistogram.LIMIT_MS <= p50 <= 5000.0 and p100 == 5000.0
    assert h.total == 3
    h.add(math.inf)  # never an age, but no reason to raise either: the last bin
    assert h.total == 4 and h.counts[-1] == 3 and h.percentiles((100,)) == [math.inf]
