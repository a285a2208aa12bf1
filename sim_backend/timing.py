"""The controller's cost per cycle on this machine, in the Table II protocol.

:func:`controller_step_times` runs ``circle20`` (shaping on) in this one process, so on
one core, and times every ``Controller.step`` twice: wall clock (``perf_counter``, what
``cycle_time_us`` of ``unjam sim`` reports) and this thread's CPU time (``thread_time``),
which leaves out the time the process waited for a core. A cycle is everything the
controller does: CBF rows built, QP solved, detection and shaping.

A shared or virtual machine's speed can drift by tens of percent over minutes, so
``unjam bench fleet`` takes one trial of it (about 1.5 s) before each fleet run, and its
p50 says how fast the machine was then (``bench/controller_timing.py`` prints the same figures).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from agent.control.config import ControllerConfig
from agent.control.controller import Controller
from agent.control.types import ControlOutput, Observation
from agent.scenario import load_scenario

from .runner import ControllerLike, run

PROTOCOL_SCENARIO = "circle20"


class _TimedController:
    """A :class:`Controller` that appends the wall and CPU time [s] of every ``step``."""

    def __init__(self, config: ControllerConfig, n: int, wall: list[float],
                 cpu: list[float]) -> None:  # fmt: skip
        self._inner = Controller(config, n)
        self._wall = wall
        self._cpu = cpu

    def step(self, obs: Observation, dt: float | None = None) -> ControlOutput:
        w0, c0 = time.perf_counter(), time.thread_time()
        out = self._inner.step(obs, dt)
        c1, w1 = time.thread_time(), time.perf_counter()
        self._wall.append(w1 - w0)
        self._cpu.append(c1 - c0)
        return out

    def reset(self) -> None:
        self._inner.reset()


def controller_step_times(trials: int = 1) -> dict[str, Any]:
    """``{"trials", "cycles", "wall_us": {"p50", "p99"}, "cpu_us": {"p50", "p99"}}`` of
    every controller step over ``trials`` seeds (0, 1, ...) of ``circle20``."""
    if trials < 1:
        raise ValueError(f"trials must be >= 1, not {trials}")
    wall: list[float] = []
    cpu: list[float] = []

    def factory(config: ControllerConfig, n: int) -> ControllerLike:
        return _TimedController(config, n, wall, cpu)

    for seed in range(trials):
        run(load_scenario(PROTOCOL_SCENARIO, seed=seed), controller_factory=factory)
    wall_us = np.array(wall) * 1e6
    cpu_us = np.array(cpu) * 1e6

    def p50_p99(values: np.ndarray) -> dict[str, float]:
        p50, p99 = np.percentile(values, [50, 99])
        return {"p50": float(p50), "p99": float(p99)}

    return {"trials": trials, "cycles": int(wall_us.size), "wall_us": p50_p99(wall_us),
            "cpu_us": p50_p99(cpu_us)}  # fmt: skip


__all__ = ["PROTOCOL_SCENARIO", "controller_step_times"]
