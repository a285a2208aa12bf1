"""Per-call time of the barrier builders (prints microseconds; not a test).

    python bench/barriers_timing.py [--repeat N] [--json]

The reference load is the one the controller meets in the Table II benchmark: a robot
with 30 disc neighbours and 20 circular obstacles, plus bounds; polygon rows are timed
for a few representative sizes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from agent.control import barriers, geometry
from agent.control.types import BarrierKind, BarrierRows, Polygon


def _time_us(fn: Callable[[], object], repeat: int) -> dict[str, float]:
    for _ in range(min(200, repeat)):
        fn()
    samples = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        samples[i] = time.perf_counter_ns() - t0
    return {"p50": float(np.percentile(samples, 50)) / 1e3,
            "p99": float(np.percentile(samples, 99)) / 1e3}


def _regular(cx: float, cy: float, *, r: float, k: int, phase: float = 0.0) -> Polygon:
    a = phase + 2 * np.pi * np.arange(k) / k
    return Polygon(vertices=np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)]))


def main(repeat: int, as_json: bool) -> dict[str, dict[str, float]]:
    rng = np.random.default_rng(0)
    x2 = np.array([0.1, -0.2])
    x3 = np.array([0.1, -0.2, 0.3])
    robots = rng.uniform(-3, 3, size=(30, 2))
    circles = np.column_stack([rng.uniform(-4, 4, size=(20, 2)), np.full(20, 0.4)])
    links = rng.uniform(-1, 1, size=(4, 2))
    bounds = (-10.0, -10.0, 10.0, 10.0)
    boxes = [_regular(*rng.uniform(-3, 3, size=2), r=0.5, k=4, phase=0.3) for _ in range(5)]
    ell = Polygon(vertices=np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2.0]]) + 2.5)
    polygons = [*boxes, ell]
    packed = geometry.pack(polygons)
    pieces = geometry.split_convex(polygons)
    footprint = Polygon(vertices=np.array([[-0.3, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.3, 0.2]]))
    neighbours = [geometry.place(footprint, np.array([*rng.uniform(-2, 2, 2), 0.5]))
                  for _ in range(5)]

    def navigation_rows() -> BarrierRows:
        return BarrierRows.stack([
            barriers.robot_discs(x2, robots, 0.4),
            barriers.circle_obstacles(x2, circles, 0.2),
            barriers.workspace_bounds(x2, bounds, 0.2),
        ], 2)

    cases: dict[str, Callable[[], object]] = {
        "robot_discs (K=30)": lambda: barriers.robot_discs(x2, robots, 0.4),
        "circle_obstacles (C=20)": lambda: barriers.circle_obstacles(x2, circles, 0.2),
        "workspace_bounds": lambda: barriers.workspace_bounds(x2, bounds, 0.2),
        "connectivity (L=4)": lambda: barriers.connectivity(x2, links, 1.2),
        "navigation rows (30 robots + 20 circles + bounds, stacked)": navigation_rows,
        "polygon_obstacles (6 polygons, 30 edges)": lambda: barriers.polygon_obstacles(
            x2, polygons, 0.2),
        "polygon_obstacles (pre-packed)": lambda: barriers.polygon_obstacles(x2, packed, 0.2),
        "polygon_robot (rect vs 6 obstacles incl. L)": lambda: barriers.polygon_robot(
            x3, footprint, polygons, BarrierKind.OBSTACLE),
        "polygon_robot (same, obstacles pre-split)": lambda: barriers.polygon_robot(
            x3, footprint, pieces, BarrierKind.OBSTACLE),
        "polygon_robot (rect vs 5 rect robots)": lambda: barriers.polygon_robot(
            x3, footprint, neighbours, BarrierKind.ROBOT, margin=0.05),
    }
    results = {name: _time_us(fn, repeat) for name, fn in cases.items()}
    if as_json:
        print(json.dumps(results, indent=2))
    else:
        width = max(len(k) for k in results)
        print(f"{'call':<{width}}  {'p50 us':>8}  {'p99 us':>8}")
        for name, r in results.items():
            print(f"{name:<{width}}  {r['p50']:8.1f}  {r['p99']:8.1f}")
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    main(args.repeat, args.json)
