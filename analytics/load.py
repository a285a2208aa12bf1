"""Read unjam MCAP logs (``agent.wire.mcap_log`` layout) into the tidy tables of ``frames``.

``load_logs(paths)`` takes any mix of recorder logs, per-agent local logs and batch
simulator logs, of one or several runs, and returns one ``Runs``:

* every file is read with ``agent.wire.mcap_log.read_log``, which keeps what is intact
  in a truncated or corrupt file; what was lost is given as one ``LogDamagedWarning``
  per file and kept in ``Runs.warnings``. A file that is not MCAP raises ``LogError``.
* a file belongs to the trial named by its ``/run`` message (``RunInfo.run_id``), else
  by the ``run_id`` of its ``unjam.log`` metadata; a file naming neither (a robot's
  local log) joins the trial it shares state stamps or time with (``group_by_trial``).
  Files of one trial (a recorder log and the robots' local logs) are merged, and
  messages present in several of them are kept once: ``RobotState`` by (robot,
  ``stamp_ns``, ``seq``), events by (robot, ``stamp_ns``, kind, value). Such copies
  are the same message, byte for byte; two files whose states share a key but differ
  (two different runs under one run id) raise ``LogError`` naming both files, rather
  than splicing the runs into one trial.
* ``RobotState`` payloads are split from the read buffer straight into one array per
  field (``LogContents.columns``) and events are decoded in bulk
  (``LogContents.event_table``), never one Python object per message.
* time ``t_s`` is the message's ``stamp_ns`` (fleet clock) in seconds from the run's
  start: the ``RunInfo`` stamp if it lies at most ``RUN_START_SLACK_S`` before the first
  state, else the first state of the trial.
* the map is the ``unjam.scene`` metadata (``LogScene``), as a ``MapInfo`` (with the
  robots' footprints, if they are polygons).
* a state with ``solve_time_us == cycle_time_us == 0`` had no control cycle behind it
  (a batch log's final state, ``sim_backend.mcap_observer``): both times are NaN.

The CLF shape of a state has scales ``s = (s_1, s_2)`` (eq. 30; wire fields ``s0, s1``);
they become ``shape_s1`` and ``shape_s2``.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from agent.control.types import Obstacles, Polygon
from agent.errors import LogError
from agent.wire.mcap_log import LogContents, LogDamagedWarning, read_log
from agent.wire.messages import NO_ROBOT, EventKind, RobotState, VelocityCommand
from agent.wire.scene import LogScene
from agent.wire.state_rows import ran_a_cycle
from analytics.frames import (
    AT_GOAL,
    CYCLE_TIME_US,
    DETAIL,
    EVENT_COLUMNS,
    GOAL_ERROR,
    HEADING,
    KIND,
    OMEGA,
    RADIUS,
    RISK,
    ROBOT,
    SHAPE_S1,
    SHAPE_S2,
    SHAPE_THETA,
    SOLVE_TIME_US,
    STATE_COLUMNS,
    T_S,
    TASKS_DONE,
    TRIAL,
    VALUE,
    VX,
    VY,
    D,
    MapInfo,
    Runs,
    Station,
    X,
    Y,
    empty_events,
    validate_events,
    validate_states,
)
from analytics.timebase import sample_period

RUN_START_SLACK_S = 60.0
"""A ``RunInfo`` stamp this much before the first state still counts as the run's start."""

STAMP_NS = "stamp_ns"
"""Extra states/commands column: the message's fleet-clock stamp [ns]."""
SEQ = "seq"
"""Extra states column: the robot's cycle counter."""
OTHER = "other"
"""Extra events column: the other robot involved (-1 for none)."""

_WIRE_TO_STATES = {
    "robot_id": ROBOT, "x": X, "y": Y, "heading": HEADING, "vx": VX, "vy": VY,
    "goal_error": GOAL_ERROR, "risk": RISK, "D": D, "theta": SHAPE_THETA,
    "s0": SHAPE_S1, "s1": SHAPE_S2, "solve_time_us": SOLVE_TIME_US,
    "cycle_time_us": CYCLE_TIME_US, "tasks_done": TASKS_DONE, "at_goal": AT_GOAL,
    "radius": RADIUS, "omega": OMEGA, "qp_success": "qp_success",
    "n_constraints": "n_constraints", "seq": SEQ,
}  # fmt: skip
"""``robot_state_columns`` key -> states column (extra columns after ``STATE_COLUMNS``)."""


def _field_dtype(wire: str) -> np.dtype[Any]:
    """The dtype a ``RobotState`` field is read into: its states column's, else its own
    (flags as bool, the shape scales as float64)."""
    if wire in ("qp_success", "at_goal"):
        return np.dtype(np.bool_)
    named = STATE_COLUMNS.get(_WIRE_TO_STATES.get(wire, ""))
    return RobotState.DTYPE[wire] if named is None or wire in ("s0", "s1") else np.dtype(named)


_STATE_FIELDS: dict[str, np.dtype[Any]] = {
    wire: _field_dtype(wire) for wire in RobotState.DTYPE.names or ()
    if wire in _WIRE_TO_STATES or wire == "s_count"
}  # fmt: skip
"""``RobotState`` field -> dtype of its ``LogFile.states`` array: the fields of the
states table, and the count of the shape scales."""
_COPY_FIELDS: dict[str, np.dtype[Any]] = {
    wire: _field_dtype(wire) for wire in RobotState.DTYPE.names or ()
    if wire not in _STATE_FIELDS and wire not in ("magic", "version", "type")
}  # fmt: skip
"""The other fields, but the header (the same in every valid state), read when several
files are loaded: with them, two states of two files are the same bytes exactly when
their fields are the same bits, since each conversion keeps every value a valid state
can have (flags are 0 or 1, the risk at most 3)."""

@dataclass(frozen=True, kw_only=True, slots=True)
class LogFile:
    """What one file holds, before trials are merged.

    ``trial`` its run label (``labelled``: named by the file, else its file name);
    ``source`` the writer (``recorder``, ``agent``, ``batch``
    or ``unknown``); ``states`` its ``RobotState`` messages, one array per field
    (``_STATE_FIELDS``, and ``_COPY_FIELDS`` if it is read to be merged with other
    files), and ``stamps`` their publish times [ns]; ``run_start_ns`` the
    ``RunInfo`` stamp, if any; ``problems`` what the reader lost; ``rejected`` payloads
    that did not decode.
    """

    path: str
    trial: str
    labelled: bool
    source: str
    states: dict[str, NDArray[Any]]
    stamps: NDArray[np.int64]
    commands: dict[str, NDArray[np.generic]]
    events: pd.DataFrame
    scene: LogScene | None
    run_start_ns: int | None
    info: dict[str, str]
    problems: tuple[str, ...]
    rejected: int
    complete: bool

    @property
    def state_count(self) -> int:
        return int(self.stamps.size)


def _trial_of(contents: LogContents) -> tuple[str | None, int | None, dict[str, str]]:
    """Trial label (None if the file names none), ``RunInfo`` stamp [ns], description."""
    run = contents.run_info()
    if run is not None:
        info = {"scenario": run.scenario, "shaping": "on" if run.shaping else "off",
                "seed": str(run.seed), "robots": str(run.n_robots)}  # fmt: skip
        return run.run_id, run.stamp_ns, info
    return contents.source.get("run_id") or None, None, {}


_KIND_NAMES = np.array([""] * 256, dtype=object)
_KIND_NAMES[[int(k) for k in EventKind]] = [k.name.lower() for k in EventKind]
"""Event kind number -> its name in the events table."""


def _events_of(contents: LogContents, trial: str) -> pd.DataFrame:
    table = contents.event_table()
    if not table.kind.size:
        return empty_events()
    return pd.DataFrame(
        {
            TRIAL: trial,
            STAMP_NS: table.stamp_ns.astype(np.int64),
            ROBOT: np.where(table.robot_id == NO_ROBOT, -1, table.robot_id.astype(np.int64)),
            KIND: _KIND_NAMES[table.kind].tolist(),
            VALUE: table.value.astype(np.float64),
            DETAIL: table.detail,
            OTHER: np.where(table.other == NO_ROBOT, -1, table.other.astype(np.int64)),
        }
    )


def read_file(path: str | Path, *, to_merge: bool = True) -> LogFile:
    """One log file's contents as columns; ``LogError`` if it is not an MCAP log.
    ``to_merge``: with every field of its states (``_COPY_FIELDS``), to tell copies of a
    state in several files apart from different states."""
    name = str(path)
    contents = read_log(name, warn=False)
    label, run_start, info = _trial_of(contents)
    trial = label or Path(name).stem
    table = contents.columns(RobotState, _STATE_FIELDS | _COPY_FIELDS if to_merge
                             else _STATE_FIELDS)  # fmt: skip
    cmd = contents.table(VelocityCommand)
    commands: dict[str, NDArray[np.generic]] = {
        ROBOT: cmd.rows["robot_id"].astype(np.int64), STAMP_NS: cmd.publish_time_ns,
        VX: cmd.rows["vx"].copy(), VY: cmd.rows["vy"].copy(), OMEGA: cmd.rows["omega"].copy(),
    }  # fmt: skip
    return LogFile(
        path=name,
        trial=trial,
        labelled=label is not None,
        source=contents.source.get("source", "unknown"),
        states=table.columns,
        stamps=table.publish_time_ns,
        commands=commands,
        events=_events_of(contents, trial),
        scene=contents.scene,
        run_start_ns=run_start,
        info=info,
        problems=contents.problems,
        rejected=table.rejected + cmd.rejected,
        complete=contents.complete,
    )


def map_info(scene: LogScene, states: pd.DataFrame | None = None) -> MapInfo:
    """The ``MapInfo`` of a log's scene (bounds from the data if the scene has none)."""
    obstacles = Obstacles(
        circles=np.array(scene.circles, dtype=np.float64).reshape(-1, 3),
        polygons=tuple(Polygon(vertices=np.array(p, dtype=np.float64)) for p in scene.polygons),
    )
    stations = tuple(Station(name=s.name, x=s.x, y=s.y, radius=s.radius) for s in scene.stations)
    footprints = {r.id: np.array(r.footprint, dtype=np.float64) for r in scene.robots
                  if r.footprint is not None}
    if scene.bounds is not None:
        xmin, ymin, xmax, ymax = scene.bounds
        bounds = (xmin, xmax, ymin, ymax)
    else:
        xs = [c[0] - c[2] for c in scene.circles] + [c[0] + c[2] for c in scene.circles]
        ys = [c[1] - c[2] for c in scene.circles] + [c[1] + c[2] for c in scene.circles]
        for poly in scene.polygons:
            xs += [p[0] for p in poly]
            ys += [p[1] for p in poly]
        for s in scene.stations:
            xs += [s.x - s.radius, s.x + s.radius]
            ys += [s.y - s.radius, s.y + s.radius]
        if states is not None and len(states):
            around = MapInfo.around(states).bounds
            xs += [around[0], around[1]]
            ys += [around[2], around[3]]
        if not xs:
            return MapInfo(bounds=(0.0, 1.0, 0.0, 1.0), obstacles=obstacles, stations=stations,
                           footprints=footprints)
        pad = 0.25
        bounds = (min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad)
    return MapInfo(bounds=bounds, obstacles=obstacles, stations=stations, footprints=footprints)


def _concat(parts: Sequence[dict[str, NDArray[np.generic]]]) -> dict[str, NDArray[np.generic]]:
    keys = parts[0].keys()
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}


def _unique_rows(*keys: NDArray[np.generic]) -> NDArray[np.int64]:
    """Indices of the first occurrence of each distinct key tuple, in input order."""
    order = np.lexsort(keys[::-1])
    sorted_keys = [k[order] for k in keys]
    first = np.ones(order.size, dtype=bool)
    if order.size > 1:
        same = np.ones(order.size - 1, dtype=bool)
        for k in sorted_keys:
            same &= k[1:] == k[:-1]
        first[1:] = ~same
    return np.sort(order[first])


def _trial_start(files: Sequence[LogFile], stamps: NDArray[np.int64]) -> int:
    first = int(stamps.min()) if stamps.size else 0
    starts = [f.run_start_ns for f in files if f.run_start_ns is not None]
    if starts:
        run = min(starts)
        if 0 <= first - run <= RUN_START_SLACK_S * 1e9 or not stamps.size:
            return run
    return first


def _state_columns(
    fields: dict[str, NDArray[Any]], index: NDArray[np.int64] | None
) -> dict[str, NDArray[Any]]:
    """States columns of the ``RobotState`` fields (``LogFile.states``) at ``index``
    (all, in order, if ``index`` is None: the fields' own arrays, the shape scales
    changed in place), each in its ``STATE_COLUMNS`` dtype.

    As ``agent.wire.state_rows.robot_state_columns``: flags are bool and shape scales
    beyond the message's ``s_count`` are NaN.
    """
    def pick(values: NDArray[Any]) -> NDArray[Any]:
        return values if index is None else values[index]

    count = pick(fields["s_count"])
    out: dict[str, NDArray[Any]] = {}
    for wire, column in _WIRE_TO_STATES.items():
        out[column] = pick(fields[wire])
        if wire in ("s0", "s1"):
            np.copyto(out[column], np.nan, where=count <= int(wire[1]))
    no_cycle = ~ran_a_cycle(out[SOLVE_TIME_US], out[CYCLE_TIME_US])
    if no_cycle.any():
        for column in (SOLVE_TIME_US, CYCLE_TIME_US):
            out[column] = np.where(no_cycle, np.nan, out[column])
    return out


def _order(robot: NDArray[Any], stamps: NDArray[np.int64],
           keep: NDArray[np.int64]) -> NDArray[np.int64] | None:  # fmt: skip
    """``keep`` sorted by robot, then stamp (stable); None if that is all rows in order."""
    r, t = robot[keep], stamps[keep]
    identity = keep.size == robot.size and bool((np.diff(keep) == 1).all())
    if r.size < 2:
        return None if identity else keep
    step = np.diff(r.astype(np.int64))
    if bool(((step > 0) | ((step == 0) & (np.diff(t) >= 0))).all()):
        return None if identity else keep
    return keep[np.lexsort((t, r))]


def _check_copies(files: Sequence[LogFile], fields: dict[str, NDArray[Any]],
                  stamps: NDArray[np.int64]) -> None:  # fmt: skip
    """``LogError`` if a copy of a state differs from the first state under its key
    (robot, ``stamp_ns``, ``seq``; the one ``_unique_rows`` keeps) in any field, bit for
    bit: the files hold different runs."""
    robot, seq = fields["robot_id"], fields["seq"]
    order = np.lexsort((seq, stamps, robot))  # stable: input order
    same_key = np.ones(max(order.size - 1, 0), dtype=bool)
    for key in (robot, stamps, seq):
        same_key &= key[order][1:] == key[order][:-1]
    if not same_key.any():
        return
    first = np.maximum.accumulate(np.where(np.r_[True, ~same_key], np.arange(order.size), 0))
    different = np.zeros(order.size, dtype=bool)
    for values in fields.values():
        bits = values.view(f"u{values.dtype.itemsize}")[order]
        different |= bits != bits[first]
    differ = np.flatnonzero(different)
    if not differ.size:
        return
    owner = np.repeat(np.arange(len(files)), [f.stamps.size for f in files])
    a, b = order[first[differ[0]]], order[differ[0]]
    fa, fb = files[int(owner[a])].path, files[int(owner[b])].path
    raise LogError(
        path=f"{fa} and {fb}",
        problem=f"both claim trial {files[0].trial!r}, but {differ.size} robot states with "
        f"the same robot, stamp and seq differ between them (first: robot "
        f"{int(robot[b])}, seq {int(seq[b])}): they are different runs "
        "under one run id; load them separately",
    )


def _merge_trial(trial: str, files: Sequence[LogFile]) -> tuple[pd.DataFrame, pd.DataFrame,
                                                                 pd.DataFrame, int]:  # fmt: skip
    """States, commands and events of one trial's files, merged, deduplicated, sorted.
    The states frame takes over the arrays of a single file's states in order, without a
    copy (``_state_columns``)."""
    fields = _concat([f.states for f in files]) if len(files) > 1 else files[0].states
    stamps = np.concatenate([f.stamps for f in files]) if len(files) > 1 else files[0].stamps
    commands = _concat([f.commands for f in files])
    dropped = 0
    robot = fields["robot_id"]
    if len(files) > 1:
        keep = _unique_rows(robot, stamps, fields["seq"])
        dropped = stamps.size - keep.size
        if dropped:
            _check_copies(files, fields, stamps)
        keep_cmd = _unique_rows(commands[ROBOT], commands[STAMP_NS])
        commands = {k: v[keep_cmd] for k, v in commands.items()}
    else:
        keep = np.arange(stamps.size)
    t0 = _trial_start(files, stamps)
    index = _order(robot, stamps, keep)
    sorted_stamps = stamps if index is None else stamps[index]
    columns: dict[str, Any] = dict(_state_columns(fields, index))
    columns[TRIAL] = pd.Categorical.from_codes(np.zeros(sorted_stamps.size, np.int8),
                                               pd.Index([trial]))  # fmt: skip
    columns[T_S] = (sorted_stamps - t0) * 1e-9
    columns[STAMP_NS] = sorted_stamps
    order = [*STATE_COLUMNS, *[c for c in columns if c not in STATE_COLUMNS]]
    frame = pd.DataFrame({c: columns[c] for c in order}, copy=False)

    cmd_order = np.lexsort((commands[STAMP_NS], commands[ROBOT]))
    cmd = pd.DataFrame({k: v[cmd_order] for k, v in commands.items()})
    cmd.insert(0, TRIAL, trial)
    cmd.insert(1, T_S, (cmd[STAMP_NS].to_numpy(np.int64) - t0) * 1e-9)

    events = pd.concat([f.events for f in files if not f.events.empty] or [empty_events()],
                       ignore_index=True)
    if not events.empty:
        events = events.drop_duplicates([ROBOT, STAMP_NS, KIND, VALUE])
        events[T_S] = (events[STAMP_NS].to_numpy(np.int64) - t0) * 1e-9
        events = events[[*EVENT_COLUMNS, *[c for c in events.columns if c not in EVENT_COLUMNS]]]
    return frame, cmd, events, dropped


def _largest_gap(states: pd.DataFrame) -> tuple[float, float] | None:
    """The longest stretch [s] without any robot state, if over 10 sample periods."""
    t = np.unique(states[T_S].to_numpy(np.float64))
    if t.size < 3:
        return None
    step = np.diff(t)
    k = int(np.argmax(step))
    return (float(t[k]), float(t[k + 1])) if step[k] > 10 * sample_period(states) else None


def _describe(file: LogFile, frame: pd.DataFrame | None) -> str:
    lost = "; ".join(file.problems)
    if file.rejected:
        lost += f"; {file.rejected} payloads did not decode and were dropped"
    if file.state_count and frame is not None and len(frame):
        kept = (f"kept {file.state_count} robot states of trial {file.trial!r} up to "
                f"t = {frame[T_S].max():.1f} s")  # fmt: skip
        gap = _largest_gap(frame)
        if gap is not None:
            kept += f", with no states from t = {gap[0]:.1f} s to {gap[1]:.1f} s"
    else:
        kept = "kept no robot states"
    return f"{file.path}: {lost.strip('; ')}; {kept}"


def _span(file: LogFile) -> tuple[int, int] | None:
    return (int(file.stamps.min()), int(file.stamps.max())) if file.state_count else None


def _overlap(a: tuple[int, int] | None, b: tuple[int, int] | None) -> int:
    return -1 if a is None or b is None else min(a[1], b[1]) - max(a[0], b[0])


def group_by_trial(files: Sequence[LogFile]) -> dict[str, list[LogFile]]:
    """Files by trial. A file that names its run joins that trial. One that does not (a
    robot's local log) joins the named trial sharing most of its state stamps, else the
    one whose time span overlaps its own most; unnamed files left over that overlap in
    time form one trial, named after their folder."""
    groups: dict[str, list[LogFile]] = {}
    for f in files:
        if f.labelled:
            groups.setdefault(f.trial, []).append(f)
    named = {t: np.concatenate([f.stamps for f in g]) for t, g in groups.items()}
    spans = {t: (int(v.min()), int(v.max())) if v.size else None for t, v in named.items()}
    leftover: list[LogFile] = []
    for f in files:
        if f.labelled:
            continue
        shared = {t: int(np.isin(f.stamps, v).sum()) for t, v in named.items()}
        overlap = {t: _overlap(_span(f), span) for t, span in spans.items()}
        best = max(groups, key=lambda t: (shared[t], overlap[t]), default=None)
        if best is not None and (shared[best] > 0 or overlap[best] >= 0):
            groups[best].append(f)
        else:
            leftover.append(f)
    clusters: list[list[LogFile]] = []
    for f in sorted(leftover, key=lambda f: _span(f) or (0, 0)):
        last = clusters[-1] if clusters else None
        if last and f.state_count and _overlap(_span(f), _span(last[-1])) >= 0:
            last.append(f)
        else:
            clusters.append([f])
    for cluster in clusters:
        folders = {Path(f.path).parent.name for f in cluster}
        label = folders.pop() if len(cluster) > 1 and len(folders) == 1 else cluster[0].trial
        while label in groups:
            label += "+"
        groups[label] = cluster
    return groups


def load_logs(paths: Iterable[str | Path], *, warn: bool = True) -> Runs:
    """Every trial in ``paths`` as one ``Runs`` (see the module docstring).

    Raises ``LogError`` if a file is not MCAP or no file holds any robot state; damaged
    files give what is intact, one ``LogDamagedWarning`` each (unless ``warn=False``)
    and a line in ``Runs.warnings``.
    """
    paths = list(paths)
    files = [read_file(p, to_merge=len(paths) > 1) for p in paths]
    if not files:
        raise LogError(path="", problem="no log files given")
    by_trial = group_by_trial(files)
    state_frames, command_frames, event_frames = [], [], []
    maps: dict[str, MapInfo] = {}
    info: dict[str, dict[str, str]] = {}
    notes: list[str] = []
    for trial, group in by_trial.items():
        with_states = [f for f in group if f.state_count]
        info[trial] = {k: v for f in group for k, v in f.info.items()}
        info[trial]["sources"] = ", ".join(sorted({f.source for f in group}))
        frame = None
        if with_states:
            frame, commands, events, dropped = _merge_trial(trial, with_states)
            info[trial]["duplicates_dropped"] = str(dropped)
            state_frames.append(frame)
            command_frames.append(commands)
            event_frames.append(events)
            scene = next((f.scene for f in group if f.scene is not None), None)
            if scene is not None:
                maps[trial] = map_info(scene, frame)
        for f in group:
            if f.problems or f.rejected:
                notes.append(_describe(f, frame))
                if warn:
                    warnings.warn(LogDamagedWarning(notes[-1]), stacklevel=2)
            elif not f.state_count:
                notes.append(f"{f.path}: no robot states")
    if not state_frames:
        raise LogError(path=", ".join(f.path for f in files), problem="no robot states in any log")
    trials = [t for t, group in by_trial.items() if any(f.state_count for f in group)]
    states = _stack_states(state_frames, trials)
    events = pd.concat(event_frames, ignore_index=True) if event_frames else empty_events()
    return Runs(
        states=validate_states(states, source="logs"),
        events=validate_events(events, source="logs") if len(events) else empty_events(),
        commands=pd.concat(command_frames, ignore_index=True),
        maps=maps,
        info=info,
        warnings=tuple(notes),
    )


def _stack_states(frames: Sequence[pd.DataFrame], trials: Sequence[str]) -> pd.DataFrame:
    """Trial frames one after the other, ``trial`` a categorical in that order."""
    if len(frames) == 1:
        return frames[0]
    codes = np.concatenate([np.full(len(f), k, dtype=np.int32) for k, f in enumerate(frames)])
    stacked = pd.concat([f.drop(columns=[TRIAL]) for f in frames], ignore_index=True)
    stacked.insert(0, TRIAL, pd.Series(pd.Categorical.from_codes(codes, pd.Index(list(trials)))))
    return stacked
