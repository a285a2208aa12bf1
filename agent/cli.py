"""The ``unjam`` console script: one entry point, one subcommand per job.

Each package registers its own subcommands (``register(commands, bench)``); every
subcommand is a thin parser over a typed function that tests call directly.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from agent.cli_format import Parser
from agent.errors import UnjamError


def build_parser() -> argparse.ArgumentParser:
    # Imported here so that ``unjam --help`` stays the only place that loads them all.
    from agent.runtime import certs_cli, operator_cli
    from agent.runtime import cli as runtime_cli
    from analytics import cli as analytics_cli
    from sim_backend import cli as sim_cli
    from sim_backend.chaos import cli as chaos_cli
    from sim_backend.fleet import cli as fleet_cli
    from sim_backend.stress import cli as stress_cli

    parser = Parser(
        prog="unjam", description="Deadlock-aware multi-robot control: simulate, run, analyse."
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench_parser = commands.add_parser("bench", help="benchmarks that print their numbers")
    bench = bench_parser.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for module in (sim_cli, stress_cli, runtime_cli, certs_cli, operator_cli, fleet_cli,
                   chaos_cli, analytics_cli):  # chaos_cli after fleet_cli: it adds to 'run'
        module.register(commands, bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports numpy and more: Ctrl-C can come during them
        args = parser.parse_args(argv)
        code: int = args.func(args)
    except UnjamError as exc:
        print(f"unjam: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
