"""The fleet processes' subcommands: ``agent``, ``record``, ``view`` and ``router``, and
the flags every fleet command shares (:func:`add_fleet_args`, :func:`add_method_args`,
the argument types).

Each handler is a thin parser over a typed function of this package. Every command
takes the standard Zenoh connection flags (:func:`add_zenoh_args`); the simulated
world's commands (``sim-backend``, ``run``, ``bench fleet``) are in
:mod:`sim_backend.fleet.cli`.

``python -m agent.runtime.cli COMMAND ...`` runs these commands without loading the
rest of ``unjam`` (no pandas or matplotlib): the orchestrator starts its child
processes that way, so that each agent costs as little memory and start-up time as
possible.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.cli_format import run_commands
from agent.control.config import METHODS
from agent.errors import ConfigError
from agent.wire import keys

from .zenoh_config import FLEET_ZENOH_RUNTIME, LOOPBACK, add_zenoh_args, settings_from_args

if TYPE_CHECKING:
    from agent.wire.scene import LogScene


def positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def non_negative_int(text: str) -> int:
    if not text.isdecimal():
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= 0")
    return int(text)


def port(text: str) -> int:
    if not (text.isdecimal() and 0 < int(text) <= 65535):
        raise argparse.ArgumentTypeError(f"{text!r} is not a port from 1 to 65535")
    return int(text)


def fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 1)")
    return value


def add_method_args(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--shaping on|off`` and ``--method M``, either one; with neither the method is
    ``default`` (``None``: the scenario's). Read them with :func:`method_of`."""
    said = "the scenario's" if default is None else default
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--shaping", choices=("on", "off"), default=None,
                       help="CLF shaping module on (method shaping) or off (method off)")
    group.add_argument("--method", choices=METHODS, default=default,
                       help="deadlock method: shaping (Algorithm 1), cbf-cd (the consistent "
                            f"disturbance of eq. 25) or off (default: {said})")


def method_of(args: argparse.Namespace) -> str | None:
    """The method ``--shaping`` or ``--method`` asks for (``None``: the scenario's)."""
    if args.shaping is not None:
        return "shaping" if args.shaping == "on" else "off"
    method: str | None = args.method
    return method


def add_fleet_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fleet", default=keys.DEFAULT_FLEET,
                        help="fleet name, the key chunk every topic lives under")
    parser.add_argument("--log-level", default="WARNING",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="what the process logs to stderr")  # fmt: skip
    parser.add_argument("--secure", metavar="DIR", default=None, type=Path,
                        help="join over mutual TLS with this process's certificate in DIR "
                        "(unjam certs init); every endpoint is then tls/HOST:PORT")  # fmt: skip
    parser.add_argument("--credentials", metavar="FILE", default=None, type=Path,
                        help="authenticate with the user and password in FILE (one line "
                        "USER:PASSWORD) to a router that requires them; unjam run writes "
                        "one for each process it starts")  # fmt: skip
    add_zenoh_args(parser)


def setup_logging(args: argparse.Namespace) -> None:
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")  # fmt: skip


def register(commands: Any, bench: Any) -> None:
    """Add ``agent``, ``record``, ``view`` and ``router`` to ``commands`` (this package has no
    benchmark for ``bench``)."""
    agent = commands.add_parser(
        "agent", help="one robot's control loop as a fleet process",
        description="One robot: a control loop on its own clock at --rate that takes its "
        "latest motion-capture pose and its neighbours' latest states, runs the "
        "deadlock-aware controller, and publishes its velocity command, state and events. "
        "It never waits on the network. Runs until SIGINT/SIGTERM, then leaves cleanly.",
    )
    agent.add_argument("--id", type=int, required=True, dest="robot_id", help="robot id")
    agent.add_argument("--scenario", required=True, help="shipped name or TOML path")
    agent.add_argument("--rate", type=positive, default=20.0, help="control rate [Hz]")
    add_method_args(agent)
    agent.add_argument("--comm-radius", type=positive, default=None,
                       help="range of the emulated radio [m] (default: the sensing reach "
                       "plus 0.6 m, at least 2)")
    agent.add_argument("--cell-size", type=positive, default=None,
                       help="side of the spatial cells of state keys [m], fleet-wide "
                       "(default: half the default radio range, at least 1)")
    agent.add_argument("--phase-groups", type=non_negative_int, default=4,
                       help="the loops of one host cycle in this many phases of the period, "
                            "by the robot's place in the scenario (their states then reach "
                            "each neighbour in bursts, "
                            "which costs Zenoh less CPU); 0: the phase of the agent's start")
    agent.add_argument("--stale-after", type=positive, default=0.5,
                       help="age [s] of a neighbour's state (by its stamp) after which it "
                       "counts as a stationary obstacle")
    agent.add_argument("--margin", type=float, default=0.01,
                       help="added to each neighbour's radius for latency [m]")
    agent.add_argument("--loss", type=fraction, default=0.0,
                       help="share of received messages dropped (seeded)")
    agent.add_argument("--delay-ms", type=non_negative, default=0.0,
                       help="extra receive latency [ms]")
    agent.add_argument("--jitter-ms", type=non_negative, default=0.0,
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
    add_fleet_args(agent)
    agent.set_defaults(func=_agent)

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
    record.add_argument("--stats-out", type=Path, default=None, metavar="FILE.json",
                        help="write how many messages were received and refused here, "
                             "every half second and when it stops")
    add_fleet_args(record)
    record.set_defaults(func=_record)

    view = commands.add_parser(
        "view", help="watch a running fleet live in Foxglove",
        description="Join a running fleet (local or remote: the Zenoh flags) as a "
        "subscriber and serve it over the Foxglove WebSocket protocol: the scene (robots "
        "coloured by risk level with heading, trail, stalled and dead marks; obstacles; "
        "goals and stations), each robot's status, the fleet's figures and the events. "
        "Open Foxglove, connect to ws://HOST:PORT, and load docs/foxglove/unjam-layout.json. "
        "Runs until SIGINT/SIGTERM; it drops frames, never the fleet's messages.",
    )
    view.add_argument("--ws", default=live_defaults(), metavar="HOST:PORT",
                      help="where to serve the Foxglove WebSocket protocol (default: "
                           "%(default)s, the Foxglove app's default)")
    view.add_argument("--hz", type=positive, default=15.0,
                      help="rate of the robots' scene and figures [Hz] (default: 15)")
    view.add_argument("--scenario", default=None,
                      help="draw this scenario's map (obstacles, goals, stations)")
    view.add_argument("--robots", type=int, default=None,
                      help="only the first N robots of the scenario are in the map")
    view.add_argument("--stats-out", default=None, metavar="FILE.json",
                      help="write what serving cost (frames, ticks missed, CPU) here when "
                           "it stops (unjam run --live passes one)")
    add_fleet_args(view)
    view.set_defaults(func=_view)

    router = commands.add_parser(
        "router", help="run a Zenoh router (no separate binary)",
        description="Run a Zenoh router in this process until SIGINT/SIGTERM. Fleet "
        "processes on other hosts join it as clients (--mode client --connect "
        "tcp/<this host>:<port>); give --listen tcp/0.0.0.0:7447 to accept them, since "
        "without --listen it listens on loopback only.",
    )
    router.add_argument("--port", type=port, default=7447,
                        help="loopback port to listen on when no --listen is given")
    add_fleet_args(router)
    router.set_defaults(func=_router)


def fleet_runtime() -> None:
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
    from agent.scenario import load_scenario

    from .agent_process import AgentOptions, run_agent
    from .certs import robot_who
    from .process_support import first_robots
    from .security import settings_for
    from .transport import LinkModel

    setup_logging(args)
    fleet_runtime()
    scenario = first_robots(load_scenario(args.scenario), args.robots)
    options = AgentOptions(robot_id=args.robot_id, fleet=args.fleet, rate_hz=args.rate,
                           comm_radius=args.comm_radius, cell_size=args.cell_size,
                           stale_after_s=args.stale_after, margin_m=args.margin,
                           method=method_of(args), phase_groups=args.phase_groups)  # fmt: skip
    link = LinkModel(loss=args.loss, delay_s=args.delay_ms / 1e3, jitter_s=args.jitter_ms / 1e3,
                     seed=args.seed)  # fmt: skip
    if args.log is not None:
        _keep_previous_log(args.log, "--log")
    return run_agent(scenario, options, settings_for(args, robot_who(args.robot_id)),
                     link=None if link.is_perfect else link, log_path=args.log,
                     stats_path=args.stats_out)  # fmt: skip


def live_defaults() -> str:
    """``HOST:PORT`` the live view serves on by default."""
    from .live import DEFAULT_HOST, DEFAULT_PORT

    return f"{DEFAULT_HOST}:{DEFAULT_PORT}"


def _scene_arg(args: argparse.Namespace) -> LogScene | None:
    """The map of ``--scenario`` (its first ``--robots``), if one is given."""
    if args.scenario is None:
        return None
    from agent.scenario import load_scenario

    from .process_support import first_robots, scene_of

    return scene_of(first_robots(load_scenario(args.scenario), args.robots))


def _view(args: argparse.Namespace) -> int:
    from .live import ViewOptions, parse_address, run_view
    from .security import settings_for

    setup_logging(args)
    fleet_runtime()
    host, ws_port = parse_address(args.ws)
    options = ViewOptions(host=host, port=ws_port, hz=args.hz, fleet=args.fleet)
    return run_view(options, settings_for(args, "viewer"), scene=_scene_arg(args),
                    stats_path=args.stats_out)


def _record(args: argparse.Namespace) -> int:
    from .recorder import run_recorder
    from .security import settings_for

    setup_logging(args)
    fleet_runtime()
    scene = _scene_arg(args)
    _keep_previous_log(args.out, "--out")
    return run_recorder(args.out, settings_for(args, "recorder"), fleet=args.fleet, scene=scene,
                        stats_path=args.stats_out)


def _router(args: argparse.Namespace) -> int:
    from .router import router_settings_of, run_router

    setup_logging(args)
    settings = settings_from_args(args)
    if args.secure is None:
        return run_router(router_settings_of(settings, args.port))
    from .security import secure_router_settings

    if not settings.listen:
        settings = dataclasses.replace(settings, listen=(f"tls/{LOOPBACK}:{args.port}",))
    return run_router(secure_router_settings(router_settings_of(settings), args.secure))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agent.runtime.cli``: only this package's commands (a light start-up)."""
    return run_commands(register, "unjam fleet runtime", argv)


if __name__ == "__main__":
    sys.exit(main())
