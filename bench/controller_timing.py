"""Per-cycle cost of the controller in the Table II protocol, wall clock and CPU.

    python bench/controller_timing.py [--trials 5] [--json]

Prints :func:`sim_backend.timing.controller_step_times` (``circle20`` with shaping on,
one process, every ``Controller.step`` timed). On a shared machine the CPU time is the
faithful measure of what a cycle costs; both are printed.
"""

from __future__ import annotations

import argparse
import json

from sim_backend.timing import controller_step_times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = controller_step_times(args.trials)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{result['cycles']} cycles over {result['trials']} circle20 trials (shaping on)")
    for key, name in (("wall_us", "wall clock"), ("cpu_us", "thread CPU")):
        print(f"  {name:11s} p50 {result[key]['p50']:7.1f} us   p99 {result[key]['p99']:7.1f} us")


if __name__ == "__main__":
    main()
