"""The fleet runtime's subcommands: ``agent``, ``sim-backend``, ``record``, ``router``, ``run``
and ``bench fleet``.

Each handler is a thin parser over a typed function of this package. Every command
takes the standard Zenoh connection flags (:func:`add_zenoh_args`).

``python -m agent.runtime.cli COMMAND ...`` runs these commands without loading the
rest of ``unjam`` (no pandas or matplotlib): the orchestrator starts its child
processes that way, so that each agent costs as little memory and start-up time as
possible.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agent.cli_format import Parser
from agent.errors import ConfigError, UnjamError
from agent.wire import keys

from .zenoh_config import FLEET_ZENOH_RUNTIME, add_zenoh_args, settings_from_args

DEFAULT_SCENARIO = "swap3"


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def _non_negative_int(text: str) -> int:
    if not text.isdecimal():
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= 0")
    return int(text)


def _port(text: str) -> int:
    if not (text.isdecimal() and 0 < int(text) <= 65535):
        raise argparse.ArgumentTypeError(f"{text!r} is not a port from 1 to 65535")
    return int(text)


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 1)")
    return value


def _on_off(text: str) -> bool:
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"{text!r} is not on or off")
    return text == "on"


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fleet", default=keys.DEFAULT_FLEET,
                        help="fleet name, the key chunk every topic lives under")
    parser.add_argument("--log-level", default="WARNING",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="what the process logs to stderr")  # fmt: skip
    add_zenoh_args(parser)


def _setup_logging(args: argparse.Namespace) -> None:
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")  # fmt: skip


def register(commands: Any, bench: Any) -> None:
    """Add this package's subcommands to ``commands`` and benchmarks to ``bench``."""
    agent = commands.add_parser(
        "agent", help="one robot's control loop as a fleet process",
        description="One robot: a control loop on its own clock at --rate that takes its "
        "latest motion-capture pose and its neighbours' latest states, runs the "
        "deadlock-aware controller, and publishes its velocity command, state and events. "
        "It never waits on the network. Runs until SIGINT/SIGTERM, then leaves cleanly.",
    )
    agent.add_argument("--id", type=int, required=True, dest="robot_id", help="robot id")
    agent.add_argument("--scenario", required=True, help="shipped name or TOML path")
    agent.add_argument("--rate", type=_positive, default=20.0, help="control rate [Hz]")
    agent.add_argument("--shaping", type=_on_off, default=None, metavar="on|off",
                       help="CLF shaping module (default: the scenario's)")
    agent.add_argument("--comm-radius", type=_positive, default=None,
                       help="range of the emulated radio [m] (default: the sensing reach "
                       "plus 0.6 m, at least 2)")
    agent.add_argument("--cell-size", type=_positive, default=None,
                       help="side of the spatial cells of state keys [m], fleet-wide "
                       "(default: half the default radio range, at least 1)")
    agent.add_argument("--phase-groups", type=_non_negative_int, default=4,
                       help="the loops of one host cycle in this many phases of the period, "
                            "by the robot's place in the scenario (their states then reach "
                            "each neighbour in bursts, "
                            "which costs Zenoh less CPU); 0: the phase of the agent's start")
    agent.add_argument("--stale-after", type=_positive, default=0.5,
                       help="age [s] of a neighbour's state (by its stamp) after which it "
                       "counts as a stationary obstacle")
    agent.add_argument("--margin", type=float, default=0.01,
                       help="added to each neighbour's radius for latency [m]")
    agent.add_argument("--loss", type=_fraction, default=0.0,
                       help="share of received messages dropped (seeded)")
    agent.add_argument("--delay-ms", type=_non_negative, default=0.0,
                       help="extra receive latency [ms]")
    agent.add_argument("--jitter-ms", type=_non_negative, default=0.0,
                       help="latency spread [ms]")
    agent.add_argument("--seed", type=int, default=0, help="seed of the link emulation")
    agent.add_argument("--log", default=None, metavar="FILE.mcap",
                       help="also write this agent's own MCAP log")
    agent.add_argument("--stats-out", default=None, metavar="FILE.json",
                       help="write the agent's last statistics, with its age histograms, "
                            "here when it stops (unjam run passes one per agent)")
    agent.add_argument("--robots", type=int, default=None,
                       help="only the first N robots of the scenario run (the fleet this "
                            "agent waits to see before its steady-state statistics)")  # fmt: skip
    _common(agent)
    agent.set_defaults(func=_agent)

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
    backend.add_argument("--physics-hz", type=_positive, default=100.0,
                         help="integration rate of the robots' models [Hz] (default: 100)")
    backend.add_argument("--mocap-hz", type=_positive, default=50.0,
                         help="rate of the motion-capture poses it publishes [Hz] "
                         "(default: 50)")
    backend.add_argument("--watchdog", type=_positive, default=0.3,
                         help="command age [s], since it arrived or since its stamp, after "
                              "which a robot is stopped")
    _common(backend)
    backend.set_defaults(func=_backend)

    record = commands.add_parser(
        "record", help="write everything the fleet publishes to MCAP",
        description="Subscribe to every topic of the fleet and write one MCAP log, one "
        "channel per topic, until SIGINT/SIGTERM. A log cut off by a crash stays readable "
        "up to its last complete chunk; an existing file at --out is moved aside first.",
    )
    record.add_argument("--out", required=True, type=Path, help="MCAP file to write")
    record.add_argument("--scenario", default=None, help="store this scenario's map in the log")
    record.add_argument("--robots", type=int, default=None,
                        help="only the first N robots of the scenario are in the map")
    _common(record)
    record.set_defaults(func=_record)

    router = commands.add_parser(
        "router", help="run a Zenoh router (no separate binary)",
        description="Run a Zenoh router in this process until SIGINT/SIGTERM. Fleet "
        "processes on other hosts join it as clients (--mode client --connect "
        "tcp/<this host>:<port>); give --listen tcp/0.0.0.0:7447 to accept them, since "
        "without --listen it listens on loopback only.",
    )
    router.add_argument("--port", type=_port, default=7447,
                        help="loopback port to listen on when no --listen is given")
    _common(router)
    router.set_defaults(func=_router)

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
    run.add_argument("--shaping", type=_on_off, default=True, metavar="on|off",
                     help="CLF shaping module (default: on)")
    run.add_argument("--duration", type=_positive, default=None,
                     help="give up after this many seconds (default: the scenario's steps*dt)")
    run.add_argument("--out", type=Path, default=Path("runs"), help="directory for the logs")
    run.add_argument("--rate", type=_positive, default=20.0, help="agents' control rate [Hz]")
    run.add_argument("--loss", type=_fraction, default=0.0,
                     help="emulated share of messages each agent loses")
    run.add_argument("--delay-ms", type=_non_negative, default=0.0,
                     help="emulated latency [ms]")
    run.add_argument("--jitter-ms", type=_non_negative, default=0.0,
                     help="emulated latency spread [ms]")
    run.add_argument("--mocap-hz", type=_positive, default=50.0,
                     help="rate of the sim backend's poses [Hz]")
    run.add_argument("--agent-logs", action="store_true", help="agents write their own MCAP")
    run.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                     help="use this Zenoh router instead of an embedded one (repeatable)")
    run.add_argument("--fleet", default=keys.DEFAULT_FLEET,
                     help="fleet name (distinct fleets can share one router)")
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
    fleet.add_argument("--duration", type=_positive, default=20.0, help="measured seconds")
    fleet.add_argument("--rate", type=_positive, default=20.0,
                       help="each agent's control rate [Hz]")
    fleet.add_argument("--mocap-hz", type=_positive, default=25.0,
                       help="rate of the sim backend's poses [Hz]")
    fleet.add_argument("--largest", action="store_true",
                       help="then bisect for the largest size that meets the target (>= 99%% "
                            "of cycles on time, p99 of the fleet's state ages <= 100 ms)")
    fleet.add_argument("--json", action="store_true",
                       help="print JSON: one object for one size, a list for several, "
                       "{runs, largest_sustained} with --largest")
    fleet.set_defaults(func=_bench_fleet)


def _fleet_runtime() -> None:
    """Zenoh on one thread in this process (:data:`FLEET_ZENOH_RUNTIME`) unless
    ``$ZENOH_RUNTIME`` says otherwise: an agent, the backend or a recorder started on its
    own runs as it does in ``unjam run``, which tests and measures that runtime. Not for
    ``unjam router``, whose default threads forward big reliable messages without stalling."""
    os.environ.setdefault("ZENOH_RUNTIME", FLEET_ZENOH_RUNTIME)


def _keep_previous_log(path: str | Path, flag: str) -> None:
    from agent.wire.mcap_log import set_aside

    try:
        kept = set_aside(path)
    except OSError as exc:
        raise ConfigError(field=flag, problem=f"cannot move the previous log out of the "
                          f"way: {exc.strerror or exc}", path=str(path)) from None  # fmt: skip
    if kept is not None:
        logging.getLogger("unjam").warning("%s existed: kept it as %s", path, kept)


def _agent(args: argparse.Namespace) -> int:
    from sim_backend.scenario import load_scenario

    from .agent_process import AgentOptions, run_agent
    from .process_support import first_robots
    from .transport import LinkModel

    _setup_logging(args)
    _fleet_runtime()
    scenario = first_robots(load_scenario(args.scenario), args.robots)
    options = AgentOptions(robot_id=args.robot_id, fleet=args.fleet, rate_hz=args.rate,
                           comm_radius=args.comm_radius, cell_size=args.cell_size,
                           stale_after_s=args.stale_after, margin_m=args.margin,
                           shaping=args.shaping, phase_groups=args.phase_groups)  # fmt: skip
    link = LinkModel(loss=args.loss, delay_s=args.delay_ms / 1e3, jitter_s=args.jitter_ms / 1e3,
                     seed=args.seed)  # fmt: skip
    if args.log is not None:
        _keep_previous_log(args.log, "--log")
    return run_agent(scenario, options, settings_from_args(args),
                     link=None if link.is_perfect else link, log_path=args.log,
                     stats_path=args.stats_out)  # fmt: skip


def _backend(args: argparse.Namespace) -> int:
    from sim_backend.scenario import load_scenario

    from .backend_process import BackendOptions, run_backend
    from .process_support import first_robots

    _setup_logging(args)
    _fleet_runtime()
    options = BackendOptions(fleet=args.fleet, physics_hz=args.physics_hz,
                             mocap_hz=args.mocap_hz, watchdog_s=args.watchdog)  # fmt: skip
    scenario = first_robots(load_scenario(args.scenario), args.robots)
    return run_backend(scenario, options, settings_from_args(args))


def _record(args: argparse.Namespace) -> int:
    from .recorder import run_recorder

    _setup_logging(args)
    _fleet_runtime()
    scene = None
    if args.scenario is not None:
        from sim_backend.scenario import load_scenario

        from .process_support import first_robots, scene_of

        scene = scene_of(first_robots(load_scenario(args.scenario), args.robots))
    _keep_previous_log(args.out, "--out")
    return run_recorder(args.out, settings_from_args(args), fleet=args.fleet, scene=scene)


def _router(args: argparse.Namespace) -> int:
    from .router import router_settings_of, run_router

    _setup_logging(args)
    return run_router(router_settings_of(settings_from_args(args), args.port))


def _run(args: argparse.Namespace) -> int:
    from .orchestrator import RunOptions, format_summary, run_fleet

    _setup_logging(args)
    options = RunOptions(scenario=args.scenario, robots=args.robots, shaping=args.shaping,
                         duration_s=args.duration, out_dir=args.out, rate_hz=args.rate,
                         loss=args.loss, delay_s=args.delay_ms / 1e3,
                         jitter_s=args.jitter_ms / 1e3,
                         agent_logs=args.agent_logs, progress=not args.quiet,
                         mocap_hz=args.mocap_hz, connect=tuple(args.connect),
                         fleet=args.fleet)  # fmt: skip
    result = run_fleet(options)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(format_summary(result))
    return 0 if result.ok else 1


def _bench_fleet(args: argparse.Namespace) -> int:
    from .fleet_bench import FleetBenchResult, bench_fleet, format_result, largest_sustained

    _setup_logging(argparse.Namespace(log_level="WARNING"))

    def measure(n: int) -> FleetBenchResult:
        result = bench_fleet(n, duration_s=args.duration, rate_hz=args.rate,
                             mocap_hz=args.mocap_hz)  # fmt: skip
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


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agent.runtime.cli``: only this package's commands (a light start-up)."""
    parser = Parser(prog="unjam", description="unjam fleet runtime")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = commands.add_parser("bench").add_subparsers(dest="bench", required=True)
    register(commands, bench)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UnjamError as exc:
        parser.exit(2, f"unjam: error: {exc}\n")


if __name__ == "__main__":
    sys.exit(main())
