"""Analytics benchmark script: the same as ``unjam bench analytics`` (see analytics.benchmark).

    python bench/analytics_bench.py [--robots 20] [--minutes 60] [--rate 20] [--json]
"""

from __future__ import annotations

import argparse

from analytics.benchmark import as_json, as_text, run_benchmark


def main(robots: int, minutes: float, rate_hz: float, repeat: int, json_out: bool) -> None:
    result = run_benchmark(robots=robots, minutes=minutes, rate_hz=rate_hz, repeat=repeat)
    print(as_json(result) if json_out else as_text(result))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    main(args.robots, args.minutes, args.rate, args.repeat, args.json)
