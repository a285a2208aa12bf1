"""The fleet benchmark's target and its search for the largest sustained size (no processes)."""

from __future__ import annotations

import math

import pytest

from agent.runtime.fleet_bench import (
    TARGET_AGE_P99_MS,
    TARGET_ON_TIME,
    FleetBenchResult,
    largest_sustained,
    sustained,
)


def _result(agents: int, on_time: float, p99_ms: float) -> FleetBenchResult:
    return FleetBenchResult(
        agents=agents, rate_hz=20.0, on_time_share=on_time, state_age_p50_ms=30.0,
        state_age_p99_ms=p99_ms, pose_age_p50_ms=20.0, pose_age_p99_ms=40.0,
        rss_mb_per_agent=60.0, cpu_cores=1.0, startup_s=1.0, agent_cpu_cores=0.5,
        agents_reporting=agents, duration_s=20.0, window="steady", whole_run={},
    )  # fmt: skip


def test_the_target_needs_both_the_on_time_share_and_the_age() -> None:
    assert sustained(_result(10, TARGET_ON_TIME, TARGET_AGE_P99_MS))
    assert not sustained(_result(10, 0.989, 50.0))
    assert not sustained(_result(10, 1.0, 100.5))
    assert not sustained(_result(10, math.nan, 50.0))  # an unmeasured run is not a pass
    assert not sustained(_result(10, 1.0, math.nan))


class Machine:
    """A machine that sustains ``capacity`` agents; records the sizes it was asked for."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.asked: list[int] = []

    def __call__(self, n: int) -> FleetBenchResult:
        self.asked.append(n)
        return _result(n, 1.0 if n <= self.capacity else 0.95, 60.0)


@pytest.mark.parametrize("capacity", [25, 26, 37, 48, 49])
def test_bisection_finds_the_largest_sustained_size_within_the_resolution(capacity: int) -> None:
    machine = Machine(capacity)
    measured = {n: machine(n) for n in (10, 25, 50)}
    machine.asked.clear()
    found = largest_sustained(measured, machine, resolution=2)
    assert found is not None and capacity - 2 <= found <= capacity
    assert sustained(measured[found]) and set(machine.asked) <= set(measured)
    assert len(machine.asked) <= 4  # log2(25 / 2) probes, not a sweep


def test_exact_resolution_and_the_edges_of_the_search() -> None:
    machine = Machine(33)
    measured = {n: machine(n) for n in (10, 50)}
    assert largest_sustained(measured, machine, resolution=1) == 33
    everything = {n: Machine(100)(n) for n in (10, 50)}
    assert largest_sustained(everything, Machine(100)) == 50  # not searched beyond the ask
    nothing = {n: Machine(5)(n) for n in (10, 50)}
    assert largest_sustained(nothing, Machine(5)) is None
