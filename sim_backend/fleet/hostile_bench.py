"""``unjam bench hostile``: a fleet run clean, then with a hostile client on its router.

Runs a scenario (circle20 by default) as ``unjam run`` does, over the default embedded
router, three times: clean; with the hostile client of :mod:`sim_backend.fleet.hostile`
(1 MB reliable ``BLOCK`` puts on state keys at 1 Hz, 5,000 junk messages a second
cycling over every key kind) as a stranger (``hostile``: the router, which
authenticates, should refuse it); and with the same client holding one robot's
credentials (``compromised``: a buggy or compromised robot, whose junk the router lets
through only on that robot's own keys, where the fleet's bounds and admission checks
take it; with ``own_keys``, ``--own-keys``, it sends its whole load on those keys). The
client starts once every agent is alive. Each run's figures
(:func:`run_figures`), from its recorder's log and its agents' statistics:

- ``states_per_s`` robot states logged per second between the run's start and its end
  (the last robot's arrival, or the duration);
- ``on_time_share`` of the agents' control cycles (steady state, as ``unjam run`` says);
- ``watchdog_stops`` the backend's ``WATCHDOG_STOP`` events during the run;
- ``collisions``, ``robots_at_goal`` and ``completion_time_s`` the run's metrics
  (ground truth: the backend's poses and its collision events);
- ``client`` what the hostile client reported (:class:`~sim_backend.fleet.hostile.Sent`:
  whether it connected, refusals, messages sent), ``None`` in the clean run.

Targets for each hostile run: states per second within 5% of the clean run's, on time
>= 99%, no watchdog stop, no collision, every robot at its goal, completion within 10%
of the clean run's.
"""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from agent.runtime.certs import robot_who
from agent.wire.mcap_log import read_log
from agent.wire.messages import EventKind, RobotState

from .hostile import HostileLoad
from .loop_figures import fleet_window, loop_figures
from .orchestrator import RunOptions, RunResult, run_fleet


@dataclass(frozen=True, kw_only=True, slots=True)
class RunFigures:
    """One run's figures (see the module docstring)."""

    states_per_s: float
    on_time_share: float
    watchdog_stops: int
    collisions: int
    robots_at_goal: int
    completion_time_s: float | None
    client: dict[str, object] | None = None


COMPROMISED_ROBOT = 0
"""The robot whose credentials the client holds in the ``compromised`` run."""
MODES: dict[str, str | None] = {"hostile": None, "compromised": robot_who(COMPROMISED_ROBOT)}
"""The hostile runs: whose credentials the client holds (``None``: a stranger's)."""


def run_figures(result: RunResult, client: dict[str, object] | None = None) -> RunFigures:
    """The figures of a recorded run (``client``: what its hostile client reported)."""
    contents = read_log(result.mcap, warn=False)
    run = contents.run_info()
    events = [e for _, e in contents.events()]
    t0 = run.stamp_ns if run is not None else min((e.stamp_ns for e in events), default=0)
    ends = [e.stamp_ns for e in events if e.kind == EventKind.RUN_ENDED]
    t1 = ends[0] if ends else max((e.stamp_ns for e in events), default=t0)
    stamps = contents.table(RobotState).rows["stamp_ns"]
    within = int(np.count_nonzero((stamps >= t0) & (stamps <= t1)))
    span_s = (t1 - t0) / 1e9
    stops = sum(1 for e in events if e.kind == EventKind.WATCHDOG_STOP and t0 <= e.stamp_ns <= t1)
    reports = list(result.agent_metrics.values())
    loops = loop_figures(reports, fleet_window(reports))
    m = result.metrics
    return RunFigures(
        states_per_s=within / span_s if span_s > 0 else 0.0,
        on_time_share=loops["on_time_share"],
        watchdog_stops=stops,
        collisions=m.collisions if m is not None else -1,
        robots_at_goal=m.robots_at_goal if m is not None else 0,
        completion_time_s=m.completion_time_s if m is not None else None,
        client=client,
    )


def _client_report(path: Path) -> dict[str, object]:
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return {"error": f"no report from the hostile client ({exc})"}
    return report if isinstance(report, dict) else {"error": "not a JSON object"}


def bench_hostile(scenario: str = "circle20", *, load: HostileLoad | None = None,
                  modes: Sequence[str] = tuple(MODES), own_keys: bool = False,
                  python: str = sys.executable) -> dict[str, RunFigures]:  # fmt: skip
    """``{"clean": ..., "hostile": ..., "compromised": ...}``: the scenario run clean and
    in each of ``modes`` (module docstring); with ``own_keys`` the compromised robot
    sends everything on its own keys, where the router lets it through."""
    load = HostileLoad() if load is None else load
    out: dict[str, RunFigures] = {}
    with tempfile.TemporaryDirectory(prefix="unjam-hostile-") as tmp:
        for name in ("clean", *modes):
            report = Path(tmp) / f"{name}-client.json"
            hostile = (python, "-m", "sim_backend.fleet.hostile", "--fleet", load.fleet,
                       "--robots", str(len(load.robot_ids)), "--big-bytes", str(load.big_bytes),
                       "--big-hz", f"{load.big_hz:g}", "--junk-per-s", f"{load.junk_per_s:g}",
                       "--out", str(report),
                       *(["--only-robot", str(COMPROMISED_ROBOT)]
                         if name == "compromised" and own_keys else []))  # fmt: skip
            options = RunOptions(scenario=scenario, out_dir=Path(tmp) / name, progress=False,
                                 fleet=load.fleet, python=python,
                                 companion=() if name == "clean" else hostile,
                                 companion_as=MODES.get(name))  # fmt: skip
            result = run_fleet(options)
            out[name] = run_figures(result, None if name == "clean" else _client_report(report))
    return out


def verdict(figures: dict[str, RunFigures],
            mode: str = "hostile") -> list[tuple[str, bool, str]]:  # fmt: skip
    """Each target of the hostile run ``mode``: ``(target, met, measured)``."""
    clean, hostile = figures["clean"], figures[mode]
    rate = hostile.states_per_s / clean.states_per_s if clean.states_per_s else 0.0
    done = hostile.completion_time_s is not None  # the first frame with every task done
    slower = (hostile.completion_time_s / clean.completion_time_s
              if hostile.completion_time_s and clean.completion_time_s else float("nan"))
    return [
        ("states per second within 5% of the clean run", abs(rate - 1) <= 0.05,
         f"{rate:.1%} of clean"),
        ("on time >= 99%", hostile.on_time_share >= 0.99, f"{hostile.on_time_share:.1%}"),
        ("no watchdog stop", hostile.watchdog_stops == 0, str(hostile.watchdog_stops)),
        ("no collision", hostile.collisions == 0, str(hostile.collisions)),
        ("all robots at goal", done, str(hostile.robots_at_goal)),
        ("completion within 10% of the clean run", slower <= 1.10, f"{slower:.1%} of clean"),
    ]  # fmt: skip


def to_json(figures: dict[str, RunFigures]) -> dict[str, dict[str, object]]:
    return {name: asdict(f) for name, f in figures.items()}


def _client_line(client: dict[str, object]) -> str:
    if not client.get("connected"):
        return (f"  client refused {client.get('refused', 0)} times, never connected "
                f"({client.get('error', '')})")  # fmt: skip
    return (f"  client connected (refused {client.get('refused', 0)} times first), sent "
            f"{client.get('big', 0)} large puts, {client.get('junk', 0)} junk messages over "
            f"{client.get('keys', 0)} keys")


def format_figures(figures: dict[str, RunFigures]) -> str:
    lines = []
    for name, f in figures.items():
        done = "-" if f.completion_time_s is None else f"{f.completion_time_s:.2f} s"
        lines.append(f"{name:11s} states {f.states_per_s:6.1f}/s  on time "
                     f"{f.on_time_share:.1%}  watchdog stops {f.watchdog_stops}  collisions "
                     f"{f.collisions}  at goal {f.robots_at_goal}  completion {done}")  # fmt: skip
        if name == "clean":
            continue
        if f.client is not None:
            lines.append(_client_line(f.client))
        for target, met, measured in verdict(figures, name):
            lines.append(f"  {'met ' if met else 'MISSED'} {target}: {measured}")
    return "\n".join(lines)


__all__ = ["COMPROMISED_ROBOT", "MODES", "RunFigures", "bench_hostile", "format_figures",
           "run_figures", "to_json", "verdict"]
