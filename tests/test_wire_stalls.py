"""Stall intervals from stall events (agent.wire.stalls)."""

from __future__ import annotations

import pytest

from agent.wire.stalls import Stall, StallMark, stall_intervals, stall_totals


def test_starts_and_ends_pair_up_per_robot() -> None:
    marks = [StallMark(1, 4.0, False, 3.0), StallMark(0, 2.0, True, 1.5),
             StallMark(1, 1.0, True, 2.0), StallMark(0, 6.0, False, 4.0)]  # fmt: skip
    assert stall_intervals(marks, start_s=0.0, end_s=10.0) == [
        Stall(0, 2.0, 6.0, False), Stall(1, 1.0, 4.0, False)]


def test_a_second_start_keeps_the_first_and_an_open_stall_lasts_to_the_end() -> None:
    marks = [StallMark(3, 1.0, True, 2.0), StallMark(3, 2.0, True, 2.0)]
    (stall,) = stall_intervals(marks, start_s=0.0, end_s=9.0)
    assert stall == Stall(3, 1.0, 9.0, True) and stall.length_s == 8.0


def test_an_end_without_its_start_lasted_its_value_and_intervals_are_clipped() -> None:
    marks = [StallMark(0, 3.0, False, 5.0), StallMark(1, 12.0, True, 1.0),
             StallMark(2, 8.0, True, 1.0)]  # fmt: skip
    stalls = stall_intervals(marks, start_s=0.0, end_s=10.0)
    assert stalls == [Stall(0, 0.0, 3.0, False), Stall(2, 8.0, 10.0, True)]
    assert stall_totals(stalls) == pytest.approx((5.0, 3.0))


def test_an_end_and_a_new_start_at_one_instant_are_two_stalls() -> None:
    marks = [StallMark(0, 1.0, True, 1.0), StallMark(0, 2.0, True, 1.0),
             StallMark(0, 2.0, False, 1.0)]  # fmt: skip
    assert stall_intervals(marks, start_s=0.0, end_s=5.0) == [
        Stall(0, 1.0, 2.0, False), Stall(0, 2.0, 5.0, True)]
    assert stall_totals([]) == (0.0, 0.0)
