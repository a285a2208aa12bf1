"""Trajectory picture of one scenario run in the batch simulator (``docs/tasks/*.png``).

    python bench/trajectory_figure.py junction4 --shaping on -o docs/tasks/junction4-shaping-on.png

Runs the scenario (a shipped name or a TOML path) as ``unjam sim`` does, draws every
robot's path over the map coloured by speed (``analytics.plots.trajectories``), writes
the PNG and prints the run's metrics. No MCAP log is involved.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agent.scenario import load_scenario
from analytics import plots
from analytics.frames import MapInfo
from sim_backend.cli import format_run
from sim_backend.metrics import compute_metrics
from sim_backend.runner import run
from sim_backend.workshop_bench import trace_states


def main(scenario: str, shaping: bool, out: Path, seed: int | None) -> None:
    sc = load_scenario(scenario, seed=seed).with_options(shaping=shaping)
    trace = run(sc)
    label = f"{sc.name}, shaping {'on' if shaping else 'off'}"
    states = trace_states(trace, label)
    if sc.world.bounds is None:
        map_info = MapInfo.around(states)
    else:
        (x0, y0), (x1, y1) = sc.world.bounds
        map_info = MapInfo(bounds=(x0, x1, y0, y1), obstacles=sc.obstacles())
    fig = plots.trajectories(states, map_info, title=f"{label}: trajectories")
    out.write_bytes(plots.figure_png(fig))
    print(format_run(compute_metrics(trace)))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument("--shaping", choices=("on", "off"), required=True)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("-o", "--out", type=Path, required=True)
    args = parser.parse_args()
    main(args.scenario, args.shaping == "on", args.out, args.seed)
