"""Per-cycle cost of the controller in the Table II protocol, wall clock and CPU.

    python bench/controller_timing.py [--trials 5] [--json]

Runs ``circle20`` (shaping on) in this one process, so on one core, and times every
``Controller.step`` twice: wall clock (``perf_counter``, what ``cycle_time_us`` of
``unjam sim`` reports) and this thread's CPU time (``thread_time``), which leaves out
the time the process waited for a core. On a shared machine the CPU time is the
faithful measure of what a cycle costs; both are printed. A cycle is everything the
controller does: CBF rows built, QP solved, detection and shaping.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any, ClassVar

import numpy as np

from agent.control.config import ControllerConfig
from agent.control.controller import Controller
from agent.control.types import ControlOutput, Observation
from sim_backend import load_scenario, run


class TimedController:
    """A :class:`Controller` that records the wall and CPU time of every ``step``."""

    wall: ClassVar[list[float]] = []
    cpu: ClassVar[list[float]] = []

    def __init__(self, config: ControllerConfig, n: int) -> None:
        self._inner = Controller(config, n)

    def step(self, obs: Observation, dt: float | None = None) -> ControlOutput:
        w0, c0 = time.perf_counter(), time.thread_time()
        out = self._inner.step(obs, dt)
        c1, w1 = time.thread_time(), time.perf_counter()
        TimedController.wall.append(w1 - w0)
        TimedController.cpu.append(c1 - c0)
        return out

    def reset(self) -> None:
        self._inner.reset()


def measure(trials: int) -> dict[str, Any]:
    TimedController.wall.clear()
    TimedController.cpu.clear()
    for seed in range(trials):
        run(load_scenario("circle20", seed=seed), controller_factory=TimedController)
    wall = np.array(TimedController.wall) * 1e6
    cpu = np.array(TimedController.cpu) * 1e6
    return {
        "trials": trials,
        "cycles": int(wall.size),
        "wall_us": {"p50": float(np.percentile(wall, 50)), "p99": float(np.percentile(wall, 99))},
        "cpu_us": {"p50": float(np.percentile(cpu, 50)), "p99": float(np.percentile(cpu, 99))},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = measure(args.trials)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{result['cycles']} cycles over {result['trials']} circle20 trials (shaping on)")
    for key, name in (("wall_us", "wall clock"), ("cpu_us", "thread CPU")):
        print(f"  {name:11s} p50 {result[key]['p50']:7.1f} us   p99 {result[key]['p99']:7.1f} us")


if __name__ == "__main__":
    main()
