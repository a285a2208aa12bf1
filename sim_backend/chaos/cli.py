"""``unjam chaos PLAN.toml`` / ``unjam chaos --matrix``, and ``unjam run --hosts N``.

Thin parsers over :func:`~sim_backend.chaos.runner.run_plan`. ``--hosts`` joins ``unjam
run`` here (registered after :mod:`sim_backend.fleet.cli`), which then runs the scenario
through the same runner with a plan of no faults.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agent.runtime.cli import positive, setup_logging


def register(commands: Any, bench: Any) -> None:
    """Add ``chaos`` to ``commands`` and ``--hosts``/``--host-routers`` to ``run``."""
    del bench
    chaos = commands.add_parser(
        "chaos", help="run a fleet on network-namespace hosts under injected faults",
        description="Run a chaos plan (TOML: scenario, topology, faults) on test hosts made "
        "of Linux network namespaces: a hub (router, sim backend, recorder) and agent "
        "hosts, with packet loss and partitions (nftables), latency, jitter, bandwidth "
        "limits and connection resets (Toxiproxy), SIGSTOP/SIGKILL/restart of agents, the "
        "backend, routers or the recorder, and clock offsets (libfaketime); print what "
        "the fleet did. Needs root. Exit status 0 when every run ended without failure "
        "and left nothing behind, 1 otherwise, 2 for a bad plan or without root.",
    )
    chaos.add_argument("plan", nargs="*", help="plan files (TOML) or shipped plan names")
    chaos.add_argument("--matrix", action="store_true", help="run every shipped plan")
    chaos.add_argument("--list", action="store_true", help="list the shipped plans")
    chaos.add_argument("--robots", type=int, default=None,
                       help="only the first N robots of each plan's scenario")
    chaos.add_argument("--out", type=Path, default=Path("runs"),
                       help=f"directory for the logs and the report so far ({REPORT_FILE})")
    chaos.add_argument("--rate", type=positive, default=20.0, help="agents' control rate [Hz]")
    chaos.add_argument("--json", action="store_true", help='print {"cells": [...]}')
    chaos.add_argument("--log-level", default="WARNING",
                       choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    chaos.set_defaults(func=_chaos)

    run = commands.choices.get("run")
    if run is not None:
        run.add_argument("--hosts", type=int, default=None, metavar="N",
                         help="place the fleet on N test hosts (network namespaces; needs "
                         "root) around a hub holding the router, backend and recorder; "
                         "prints the chaos report's figures")
        run.add_argument("--host-routers", choices=("mesh", "clients"), default="mesh",
                         help="with --hosts: each agent host's own router meshed to the "
                         "hub's, or the agents clients of the hub's router")
        run.set_defaults(func=_or_on_hosts(run.get_default("func")))


def _or_on_hosts(plain: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        if args.hosts is None:
            return int(plain(args))
        return _run_on_hosts(args)

    return run


def _print(cells: list[Any], as_json: bool) -> None:
    from .report import format_table

    if as_json:
        print(json.dumps({"cells": [c.to_json() for c in cells]}, indent=2))
    else:
        print(format_table(cells))


REPORT_FILE = "chaos-report.json"
"""Where ``unjam chaos`` keeps the report so far, in its ``--out`` directory."""


def _write(path: Path, cells: list[Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"cells": [c.to_json() for c in cells]}, indent=2) + "\n",
                   encoding="utf-8")
    tmp.replace(path)


def _ok(cells: list[Any]) -> int:
    bad = [c for c in cells if c.reason.startswith("failed") or c.leftover_processes
           or c.leftover_namespaces]  # fmt: skip
    return 1 if bad else 0


def _run_on_hosts(args: argparse.Namespace) -> int:
    """``unjam run SCENARIO --hosts N``: a plan of no faults."""
    import dataclasses

    from agent.errors import ConfigError
    from agent.runtime.cli import method_of
    from agent.scenario import resolve

    from .plan import parse_plan
    from .runner import ChaosOptions, run_plan

    setup_logging(args)
    if args.hosts < 1:
        raise ConfigError(field="--hosts", problem=f"{args.hosts} must be >= 1")
    path = resolve(args.scenario)
    data: dict[str, Any] = {"scenario": str(path),
                            "topology": {"hosts": args.hosts, "routers": args.host_routers}}
    if args.duration is not None:
        data["duration_s"] = args.duration
    try:
        plan = parse_plan(data, path=path, robots=args.robots)
    except ConfigError as exc:
        if exc.field.startswith("topology.hosts"):
            raise ConfigError(field="--hosts", problem=exc.problem) from None
        raise
    plan = dataclasses.replace(plan, scenario=plan.scenario.with_options(method=method_of(args)))
    options = ChaosOptions(out_dir=args.out, rate_hz=args.rate, mocap_hz=args.mocap_hz,
                           fleet=args.fleet, progress=not args.quiet)  # fmt: skip
    cells = [run_plan(plan, options)]
    _print(cells, args.json)
    return _ok(cells)


def _chaos(args: argparse.Namespace) -> int:
    from agent.errors import ConfigError

    from .plan import load_plan, shipped_plans
    from .runner import ChaosOptions, run_plan

    setup_logging(args)
    if args.list:
        for path in shipped_plans():
            print(f"{path.stem}: {load_plan(path).description}")
        return 0
    names = [*args.plan, *([str(p) for p in shipped_plans()] if args.matrix else [])]
    if not names:
        raise ConfigError(field="plan", problem="give a plan file, or --matrix")
    plans = [load_plan(n, robots=args.robots) for n in names]  # every plan checked first
    options = ChaosOptions(out_dir=args.out, rate_hz=args.rate, progress=not args.json)
    cells = []
    report = args.out / REPORT_FILE
    for plan in plans:
        cells.append(run_plan(plan, options))
        _write(report, cells)  # after each cell: an interrupted matrix keeps what ran
        if not args.json:
            print(f"{plan.name}: {cells[-1].reason}", flush=True)
        if cells[-1].reason == "interrupted":  # Ctrl-C ends the matrix, not only a cell
            break
    _print(cells, args.json)
    return _ok(cells)


__all__ = ["register"]
