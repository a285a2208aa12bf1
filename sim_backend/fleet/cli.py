"""The world's fleet subcommands: ``sim-backend``, ``run``, ``bench fleet`` and ``bench hostile``.

Each handler is a thin parser over a typed function
(:func:`~sim_backend.backend_process.run_backend`,
:func:`~sim_backend.fleet.orchestrator.run_fleet`,
:func:`~sim_backend.fleet.fleet_bench.bench_fleet`); the flags they share with the
robot's commands come from :mod:`agent.runtime.cli`.

``python -m sim_backend.fleet.cli COMMAND ...`` runs these commands without loading the
log analysis (no pandas or matplotlib): ``unjam run`` starts its sim backend that way.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agent.cli_format import run_commands
from agent.runtime.cli import (
    add_fleet_args,
    add_method_args,
    fleet_runtime,
    fraction,
    live_defaults,
    method_of,
    non_negative,
    positive,
    setup_logging,
)
from agent.wire import keys

DEFAULT_SCENARIO = "swap3"


def register(commands: Any, bench: Any) -> None:
    """Add ``sim-backend`` and ``run`` to ``commands`` and ``fleet`` to ``bench``."""
    backend = commands.add_parser(
        "sim-backend", help="simulated wheels and motion capture for a fleet",
        description="Integrate every robot's model at --physics-hz from its latest "
        "velocity command (input limits, tracking lag and noise as the scenario says), "
        "publish motion-capture poses at --mocap-hz, stop a robot whose command is older "
        "than --watchdog, and report collisions. Runs until SIGINT/SIGTERM.",
    )
    backend.add_argument("--scenario", required=True, help="shipped name or TOML path")
    backend.add_argument("--robots", type=int, default=None,
                         help="simulate only the first N robots of the scenario")
    backend.add_argument("--physics-hz", type=positive, default=100.0,
                         help="integration rate of the robots' models [Hz] (default: 100)")
    backend.add_argument("--mocap-hz", type=positive, default=50.0,
                         help="rate of the motion-capture poses it publishes [Hz] "
                         "(default: 50)")
    backend.add_argument("--watchdog", type=positive, default=0.3,
                         help="command age [s], since it arrived or since its stamp, after "
                              "which a robot is stopped")
    add_fleet_args(backend)
    backend.set_defaults(func=_backend)

    run = commands.add_parser(
        "run", help="run a scenario as a fleet of processes over Zenoh on this machine",
        description="Start an embedded Zenoh router on loopback, the sim backend, the "
        "recorder and one agent process per robot; stop when the task is done (every robot "
        "at its goal; a station tour never ends) or the duration ends; print the run's "
        "metrics. Exit status 0 when every process shut down cleanly, whether or not the "
        "task succeeded (see 'success') and also after an interruption; 1 when the run "
        "failed to start or a process did not stop cleanly; 2 for a bad option or "
        "scenario.",
    )
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"shipped name or TOML path (default: {DEFAULT_SCENARIO})")
    run.add_argument("--robots", type=int, default=None,
                     help="run only the first N robots of the scenario")
    add_method_args(run, default="shaping")
    run.add_argument("--duration", type=positive, default=None,
                     help="give up after this many seconds (default: the scenario's steps*dt)")
    run.add_argument("--out", type=Path, default=Path("runs"), help="directory for the logs")
    run.add_argument("--rate", type=positive, default=20.0, help="agents' control rate [Hz]")
    run.add_argument("--loss", type=fraction, default=0.0,
                     help="emulated share of messages each agent loses")
    run.add_argument("--delay-ms", type=non_negative, default=0.0,
                     help="emulated latency [ms]")
    run.add_argument("--jitter-ms", type=non_negative, default=0.0,
                     help="emulated latency spread [ms]")
    run.add_argument("--mocap-hz", type=positive, default=50.0,
                     help="rate of the sim backend's poses [Hz]")
    run.add_argument("--agent-logs", action="store_true", help="agents write their own MCAP")
    run.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                     help="use this Zenoh router instead of an embedded one (repeatable)")
    run.add_argument("--fleet", default=keys.DEFAULT_FLEET,
                     help="fleet name (distinct fleets can share one router)")
    run.add_argument("--live", nargs="?", const=live_defaults(), default=None,
                     metavar="HOST:PORT",
                     help="serve the run live to Foxglove over WebSocket (default address: "
                          f"{live_defaults()}); see 'unjam view'")
    run.add_argument("--secure", nargs="?", const="", default=None, metavar="DIR",
                     help="secure mode: every process over mutual TLS with its certificate "
                     "in DIR, the embedded router with access control by certificate; "
                     "without DIR, certificates made for the run in its -logs directory")
    run.add_argument("--json", action="store_true", help="print the metrics as JSON")
    run.add_argument("--quiet", action="store_true", help="no live progress line")
    run.add_argument("--log-level", default="WARNING",
                     choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                     help="what the orchestrator logs to stderr (each child's log is in "
                     "the run's -logs directory)")  # fmt: skip
    run.set_defaults(func=_run)

    fleet = bench.add_parser(
        "fleet", help="N agent processes on this machine: rate, ages, CPU",
        description="Run N agent processes (and the sim backend) on this machine and "
        "report the achieved control rate, the share of cycles on time, the ages of the "
        "neighbour states used, CPU and memory per agent and the start-up time. Target: "
        ">= 99% of cycles on time and a p99 state age <= 100 ms.",
    )
    fleet.add_argument("--agents", type=int, nargs="+", default=[10],
                       help="fleet sizes to measure (each one a separate run)")
    fleet.add_argument("--duration", type=positive, default=20.0, help="measured seconds")
    fleet.add_argument("--rate", type=positive, default=20.0,
                       help="each agent's control rate [Hz]")
    fleet.add_argument("--mocap-hz", type=positive, default=25.0,
                       help="rate of the sim backend's poses [Hz]")
    fleet.add_argument("--live", action="store_true",
                       help="also serve the live view to one Foxglove WebSocket client and "
                            "measure it: scene rate at the client (target >= 10 Hz), the "
                            "view's CPU, frames skipped")
    fleet.add_argument("--largest", action="store_true",
                       help="then bisect for the largest size that meets the target (>= 99%% "
                            "of cycles on time, p99 of the fleet's state ages <= 100 ms)")
    fleet.add_argument("--secure", action="store_true",
                       help="secure mode (mutual TLS, access control by certificate), "
                       "certificates made for each run")
    fleet.add_argument("--json", action="store_true",
                       help="print JSON: one object for one size, a list for several, "
                       "{runs, largest_sustained} with --largest")
    fleet.set_defaults(func=_bench_fleet)

    hostile = bench.add_parser(
        "hostile", help="a fleet run clean and with a hostile client on its router",
        description="Run SCENARIO (circle20) over the default embedded router clean, then "
        "with a hostile client that sends 1 MB reliable puts at 1 Hz and junk on every key "
        "kind: as a stranger (hostile; the router, which authenticates, refuses it) and "
        "with one robot's credentials (compromised). Print each run's states per second, "
        "on-time share, watchdog stops, collisions, robots at goal, completion time and "
        "what the client reported. Targets for each hostile run: states per second within "
        "5%% of clean, on time >= 99%%, no watchdog stop, no collision, all robots at goal, "
        "completion within 10%% of clean.",
    )
    hostile.add_argument("scenario", nargs="?", default="circle20")
    hostile.add_argument("--big-bytes", type=int, default=1_000_000,
                         help="size of each large put [bytes]")
    hostile.add_argument("--big-hz", type=positive, default=1.0, help="large puts per second")
    hostile.add_argument("--junk-per-s", type=positive, default=5_000.0,
                         help="junk messages per second, over every key kind")
    hostile.add_argument("--modes", nargs="+", choices=("hostile", "compromised"),
                         default=["hostile", "compromised"],
                         help="the hostile runs after the clean one (default: both)")
    hostile.add_argument("--own-keys", action="store_true",
                         help="the compromised robot sends all its load on its own keys "
                         "(which the router lets through), not on every robot's")
    hostile.add_argument("--json", action="store_true",
                         help='print {"clean": R, "hostile": R, "compromised": R}')
    hostile.set_defaults(func=_bench_hostile)


def _backend(args: argparse.Namespace) -> int:
    from agent.runtime.process_support import first_robots
    from agent.runtime.security import settings_for
    from agent.scenario import load_scenario
    from sim_backend.backend_process import BackendOptions, run_backend

    setup_logging(args)
    fleet_runtime()
    options = BackendOptions(fleet=args.fleet, physics_hz=args.physics_hz,
                             mocap_hz=args.mocap_hz, watchdog_s=args.watchdog)  # fmt: skip
    scenario = first_robots(load_scenario(args.scenario), args.robots)
    return run_backend(scenario, options, settings_for(args, "backend"))


def _run(args: argparse.Namespace) -> int:
    from .orchestrator import FRESH_CERTS, RunOptions, format_summary, run_fleet

    setup_logging(args)
    options = RunOptions(scenario=args.scenario, robots=args.robots,
                         method=method_of(args),
                         duration_s=args.duration, out_dir=args.out, rate_hz=args.rate,
                         loss=args.loss, delay_s=args.delay_ms / 1e3,
                         jitter_s=args.jitter_ms / 1e3,
                         agent_logs=args.agent_logs, progress=not args.quiet,
                         mocap_hz=args.mocap_hz, connect=tuple(args.connect),
                         fleet=args.fleet, live=args.live,
                         secure=None if args.secure is None else
                         Path(args.secure) if args.secure else FRESH_CERTS)  # fmt: skip
    result = run_fleet(options)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(format_summary(result))
    return 0 if result.ok else 1


def _bench_fleet(args: argparse.Namespace) -> int:
    from .fleet_bench import FleetBenchResult, bench_fleet, format_result, largest_sustained

    setup_logging(argparse.Namespace(log_level="WARNING"))

    def measure(n: int) -> FleetBenchResult:
        result = bench_fleet(n, duration_s=args.duration, rate_hz=args.rate,
                             mocap_hz=args.mocap_hz, live=args.live,
                             secure=args.secure)  # fmt: skip
        if not args.json:
            print(format_result(result), flush=True)
        return result

    measured = {n: measure(n) for n in args.agents}
    largest = largest_sustained(measured, measure) if args.largest else None
    runs = [measured[n].to_json() for n in sorted(measured)]
    if args.json:
        out: object = runs[0] if len(runs) == 1 else runs
        if args.largest:
            out = {"runs": runs, "largest_sustained": largest}
        print(json.dumps(out, indent=2))
    elif args.largest:
        sizes = ", ".join(map(str, sorted(measured)))
        found = "none" if largest is None else f"{largest} agents"
        print(f"largest size sustained: {found} (sizes run: {sizes})")
    return 0



def _bench_hostile(args: argparse.Namespace) -> int:
    from .hostile import HostileLoad
    from .hostile_bench import bench_hostile, format_figures, to_json

    setup_logging(argparse.Namespace(log_level="ERROR"))
    load = HostileLoad(big_bytes=args.big_bytes, big_hz=args.big_hz,
                       junk_per_s=args.junk_per_s)  # fmt: skip
    figures = bench_hostile(args.scenario, load=load, modes=tuple(dict.fromkeys(args.modes)),
                            own_keys=args.own_keys)  # fmt: skip
    print(json.dumps(to_json(figures), indent=2) if args.json else format_figures(figures))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim_backend.fleet.cli``: only these commands (a light start-up)."""
    return run_commands(register, "unjam simulated fleet", argv, bench=True)


if __name__ == "__main__":
    sys.exit(main())
