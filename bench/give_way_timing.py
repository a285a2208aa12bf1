"""What an agent's stall resolution costs per cycle (prints milliseconds; not a test).

    python bench/give_way_timing.py [--scenario circle20] [--repeat N] [--json]

One agent's :class:`~agent.runtime.give_way.GiveWay` (robot 1 of the scenario) with
robot 0 stalled in its way, 0.1 m from its body and on its route:

- ``free``: an update in which the robot is not stalled (the right of way only checks
  its state);
- ``first_yield``: the update in which it first yields to robot 0, building robot 0's
  route (one Dijkstra over the static map) and its refuge (another), and
  ``first_yield_cycle`` what the control cycle of that update waits for it (at most
  ``agent.runtime.give_way.WAIT_S``: the update goes on on the worker thread);
- ``yield``: a later start of a yield to robot 0, its route kept (the refuge only);
- ``yielding``: an update while it yields (the other robot's remaining route and the
  refuge's carrot);
- ``all_routes``: what building every other robot's route when the agent starts would
  cost instead.

Each figure is the median of ``--repeat`` fresh agents.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from agent.runtime.give_way import GiveWay
from agent.scenario import load_scenario
from agent.tasks import RoutedNavigationTask
from agent.yielding import Peer


def main(scenario_name: str, repeat: int, as_json: bool) -> dict[str, float]:
    scenario = load_scenario(scenario_name)
    me, other = scenario.robots[1], scenario.robots[0]
    x = np.array(me.start, dtype=float)
    gx, gy = other.goal
    d = math.hypot(x[0] - gx, x[1] - gy)
    gap = me.radius + other.radius + 0.1
    blocker = Peer(id=other.id, p=(x[0] + gap * (x[0] - gx) / d, x[1] + gap * (x[1] - gy) / d),
                   radius=other.radius, rank=float(other.id), stalled=True)

    def fresh() -> GiveWay:
        task = scenario.task(me.id)
        assert isinstance(task, RoutedNavigationTask)
        way = GiveWay.of(scenario, me.id, task)
        assert way is not None
        return way

    out: dict[str, list[float]] = {"free": [], "first_yield": [], "first_yield_cycle": [],
                                   "yield": [], "yielding": []}

    def timed(name: str, way: GiveWay, t_s: float, stalled: bool) -> None:
        t0 = time.perf_counter()
        way.apply(t_s, x, status, stalled, [blocker])
        cycle = time.perf_counter() - t0
        way.settle()
        out[name].append(time.perf_counter() - t0)
        if name == "first_yield":
            out["first_yield_cycle"].append(cycle)

    for _ in range(repeat):
        way = fresh()
        status = way.task.evaluate(x)
        timed("free", way, 0.0, False)
        timed("first_yield", way, 0.05, True)
        assert way.right_of_way.yielding_to == other.id
        timed("yielding", way, 0.10, True)
        again = fresh()
        again.route_of(other.id)  # robot 0's route kept from an earlier yield
        timed("yield", again, 0.05, True)
        way.close()
        again.close()
    t0 = time.perf_counter()
    for r in scenario.robots:
        if r.id != me.id:
            scenario.task(r.id)
    figures = {name: 1e3 * float(np.median(v)) for name, v in out.items()}
    figures["all_routes"] = 1e3 * (time.perf_counter() - t0)
    if as_json:
        print(json.dumps({"scenario": scenario_name, "ms": figures}, indent=2))
    else:
        for name, ms in figures.items():
            print(f"{scenario_name} {name:12s} {ms:8.2f} ms")
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="circle20")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    main(args.scenario, args.repeat, args.json)
