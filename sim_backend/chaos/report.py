"""What a chaos plan's run did: one report cell, from the recorder's log and the run.

Every figure about the robots comes from the sim backend's true poses in the log
(:mod:`sim_backend.fleet.fleet_metrics`), never from what agents claim:

- ``robots_at_goal``: robots whose task is done in the last frame;
- ``completion_time_s``: from the run's start to the first frame in which every robot
  not removed by the plan (``robots_removed``, agents killed for good) has its task done;
- ``collisions``, ``min_robot_gap_m``: as ``unjam run`` counts them;
- ``recovery_s``: from the end of the last fault to the moment every robot that can move
  (not removed, task not done) is moving toward its goal again, i.e. the start of the
  first :data:`PROGRESS_WINDOW_S` in which its distance to its goal fell by at least
  :data:`PROGRESS_M` (or its task is done); ``None`` without faults, or when some robot
  never moves toward its goal again before the run ends;
- ``stale_events`` / ``stall_events``: the agents' ``STALE_NEIGHBOUR`` and
  ``STALL_STARTED`` events;
- ``messages_received``: what the recorder says it received (its statistics file),
  ``messages_logged``: the unjam messages the log holds (a recorder that received
  something and lost it would show ``logged < received``);
- ``leftover_processes``, ``leftover_namespaces``: what of the run was still there
  after it ended (both must be 0).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.errors import LogError
from agent.wire.mcap_log import ENCODING, read_log
from agent.wire.messages import EventKind
from sim_backend.fleet.fleet_metrics import fleet_metrics, mocap_frames, task_done

from .plan import Plan

PROGRESS_WINDOW_S = 0.5
PROGRESS_M = 0.02
"""A robot moves toward its goal when its distance to it falls by this much [m] within
:data:`PROGRESS_WINDOW_S` (4 cm/s)."""


@dataclass(frozen=True, kw_only=True, slots=True)
class Cell:
    """One plan's run (see the module docstring); :meth:`to_json` its JSON object."""

    name: str
    faults: tuple[str, ...]
    robots: int
    robots_removed: int
    robots_at_goal: int
    completion_time_s: float | None
    collisions: int
    min_robot_gap_m: float | None
    recovery_s: float | None
    stale_events: int
    stall_events: int
    messages_received: int | None
    messages_logged: int
    leftover_processes: int
    leftover_namespaces: int
    reason: str = ""
    hosts: int = 0
    routers: str = ""
    transport: str = ""
    startup_s: float = 0.0
    mcap: str = ""
    exit_codes: dict[str, int | None] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["faults"] = list(self.faults)
        return out


def _round(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, digits)


def recovery_s(stamps_ns: np.ndarray, poses: np.ndarray, done: np.ndarray,
               goals: np.ndarray, movable: np.ndarray, end_ns: int) -> float | None:  # fmt: skip
    """[s] From ``end_ns`` until every robot of ``movable`` [N] not done at ``end_ns`` is
    moving toward its goal (``goals`` [N, 2]) in the frames ``stamps_ns`` [F] /
    ``poses`` [F, N, 3] (``done`` [F, N]); ``None`` if one never is."""
    after = stamps_ns >= end_ns
    if not after.any():
        return None
    first = int(np.argmax(after))
    distance = np.linalg.norm(poses[:, :, :2] - goals[None], axis=2)  # [F, N]
    window_ns = int(PROGRESS_WINDOW_S * 1e9)
    worst = 0.0
    for i in np.flatnonzero(movable):
        if done[first, i]:
            continue
        recovered = None
        for f in range(first, len(stamps_ns)):
            if done[f, i]:
                recovered = stamps_ns[f]
                break
            back = int(np.searchsorted(stamps_ns, stamps_ns[f] - window_ns, side="left"))
            if back >= first and distance[back, i] - distance[f, i] >= PROGRESS_M:
                recovered = stamps_ns[back]
                break
        if recovered is None:
            return None
        worst = max(worst, (int(recovered) - end_ns) / 1e9)
    return worst


def _received(stats: Path) -> int | None:
    try:
        return int(json.loads(stats.read_text(encoding="utf-8"))["received"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def cell_of(plan: Plan, *, mcap: Path, stats: Path, reason: str, startup_s: float,
            start_ns: int | None, fault_times_ns: Sequence[tuple[int, int | None]],
            removed: set[int], leftovers: tuple[int, int],
            exit_codes: dict[str, int | None]) -> Cell:  # fmt: skip
    """The report cell of ``plan``'s run, whose recorder wrote ``mcap`` and ``stats``."""
    ids = [r.id for r in plan.scenario.robots]
    base: dict[str, Any] = dict(
        name=plan.name, faults=tuple(f.label() for f in plan.faults), robots=len(ids),
        robots_removed=len(removed), leftover_processes=leftovers[0],
        leftover_namespaces=leftovers[1], reason=reason, hosts=plan.topology.hosts,
        routers=plan.topology.routers, transport=plan.topology.transport,
        startup_s=round(startup_s, 2), mcap=str(mcap), exit_codes=exit_codes,
        messages_received=_received(stats))  # fmt: skip
    try:
        contents = read_log(mcap, warn=False)
        metrics = fleet_metrics(mcap, plan.scenario)
    except (LogError, OSError) as exc:
        return Cell(**base, robots_at_goal=0, completion_time_s=None, collisions=0,
                    min_robot_gap_m=None, recovery_s=None, stale_events=0, stall_events=0,
                    messages_logged=0, reason=f"{reason}; no log: {exc}")  # fmt: skip
    logged = sum(len(c) for c in contents.channels.values()
                 if c.channel.message_encoding == ENCODING)  # fmt: skip
    events = contents.event_table()
    stale = int(np.count_nonzero(events.kind == int(EventKind.STALE_NEIGHBOUR)))
    stalls = int(np.count_nonzero(events.kind == int(EventKind.STALL_STARTED)))
    stamps, poses = mocap_frames(contents, ids)
    at_goal, completion, recovery = 0, None, None
    if stamps.size:
        done = task_done(poses, ids, plan.scenario)
        movable = np.array([rid not in removed for rid in ids])
        at_goal = int(done[-1].sum())
        all_done = done[:, movable].all(axis=1)
        t0 = start_ns if start_ns is not None else int(stamps[0])
        if all_done.any():
            completion = (int(stamps[int(np.argmax(all_done))]) - t0) / 1e9
        ends = [e for _, e in fault_times_ns if e is not None]
        if ends:
            goals = np.array([r.goal for r in plan.scenario.robots], dtype=np.float64)
            recovery = recovery_s(stamps, poses, done, goals, movable, max(ends))
    return Cell(**base, robots_at_goal=at_goal, completion_time_s=_round(completion, 2),
                collisions=metrics.collisions, min_robot_gap_m=_round(metrics.min_robot_gap_m),
                recovery_s=_round(recovery, 2), stale_events=stale, stall_events=stalls,
                messages_logged=logged)  # fmt: skip


COLUMNS = ("name", "robots", "robots_removed", "robots_at_goal", "completion_time_s",
           "collisions", "min_robot_gap_m", "recovery_s", "stale_events", "stall_events",
           "messages_received", "messages_logged", "leftover_processes",
           "leftover_namespaces")  # fmt: skip
_HEADS = ("plan", "robots", "removed", "at goal", "done [s]", "collisions", "min gap [m]",
          "recovery [s]", "stale", "stalls", "received", "logged", "left procs", "left ns")


def format_table(cells: Sequence[Cell]) -> str:
    """The cells as a text table, then each cell's faults and how its run ended."""

    def text(v: object) -> str:
        if v is None:
            return "-"
        return f"{v:g}" if isinstance(v, float) else str(v)

    rows = [list(_HEADS)] + [[text(getattr(c, k)) for k in COLUMNS] for c in cells]
    widths = [max(len(r[j]) for r in rows) for j in range(len(_HEADS))]
    lines = ["  ".join(v.rjust(w) if j else v.ljust(w) for j, (v, w) in
                       enumerate(zip(r, widths, strict=True))) for r in rows]  # fmt: skip
    for c in cells:
        faults = "; ".join(c.faults) or "none"
        lines.append(f"{c.name}: {c.hosts} hosts ({c.routers}, {c.transport}); faults: "
                     f"{faults}; ended: {c.reason}")  # fmt: skip
    return "\n".join(lines)


__all__ = ["COLUMNS", "Cell", "cell_of", "format_table", "recovery_s"]
