"""Write tidy tables back as an unjam MCAP log (the inverse of ``analytics.load``).

For benchmarks, tests and for turning tables produced elsewhere into logs that the
report and Foxglove read. Messages go through the real ``agent.wire.mcap_log.LogWriter``
in time order; ``t_s`` becomes ``stamp_ns`` and log time on a clock that starts at
``start_ns``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from agent.control.types import RiskLevel
from agent.wire.mcap_log import LogWriter
from agent.wire.messages import NO_ROBOT, Event, EventKind, RobotState, RunInfo
from agent.wire.scene import LogScene, SceneRobot
from agent.wire.scene import Station as SceneStation
from analytics import frames as f
from analytics.load import SEQ


def scene_of(map_info: f.MapInfo, states: pd.DataFrame | None = None) -> LogScene:
    """The ``LogScene`` of a map (robots and their radii taken from ``states``)."""
    x0, x1, y0, y1 = map_info.bounds
    robots: tuple[SceneRobot, ...] = ()
    if states is not None and len(states):
        first = states.drop_duplicates(f.ROBOT)
        robots = tuple(
            SceneRobot(id=int(r), radius=max(float(radius), 1e-3), start=(float(x), float(y)))
            for r, radius, x, y in first[[f.ROBOT, f.RADIUS, f.X, f.Y]].itertuples(index=False)
        )
    return LogScene(
        bounds=(x0, y0, x1, y1),
        circles=tuple((float(x), float(y), float(r)) for x, y, r in map_info.obstacles.circles),
        polygons=tuple(tuple((float(px), float(py)) for px, py in p.vertices)
                       for p in map_info.obstacles.polygons),
        robots=robots,
        stations=tuple(SceneStation(name=s.name, x=s.x, y=s.y, radius=s.radius)
                       for s in map_info.stations),
    )  # fmt: skip


def _number(value: float, default: float) -> float:
    """``value``, or ``default`` where it is NaN (unknown); the wire has no NaN there."""
    return default if math.isnan(value) else value


def _event_kind(name: str) -> EventKind:
    try:
        return EventKind[name.upper()]
    except KeyError:
        raise ValueError(f"event kind {name!r} has no wire EventKind") from None


def write_states_log(
    path: str | Path,
    states: pd.DataFrame,
    *,
    events: pd.DataFrame | None = None,
    map_info: f.MapInfo | None = None,
    run_id: str | None = None,
    shaping: bool = True,
    source: str = "batch",
    robot_id: int | None = None,
    start_ns: int = 0,
    scene_hz: float = 5.0,
    name_run: bool = True,
) -> int:
    """Write one trial's ``states`` (and ``events``) to ``path``; returns messages written.

    ``run_id`` (default: the trial label) goes into a ``/run`` message, so that loading
    the file gives the same trial (``name_run=False`` leaves it out, as a robot's local
    log does); ``robot_id`` marks a per-agent local log. The cycle
    counter ``seq`` is the ``seq`` column if there is one, else the row's rank among its
    robot's rows. Unknown
    (NaN) ``D`` is written as ``inf`` and unknown compute times as 0; ``goal_error`` must
    be known.
    """
    trials = pd.unique(states[f.TRIAL].astype(str))
    if len(trials) != 1:
        raise ValueError(f"write_states_log takes one trial, got {len(trials)}")
    label = run_id or str(trials[0])
    robots = int(states[f.ROBOT].nunique())
    run = RunInfo(stamp_ns=start_ns, run_id=label, scenario="table", n_robots=robots,
                  shaping=shaping)  # fmt: skip
    scene = scene_of(map_info, states) if map_info is not None else None
    table = states.sort_values([f.T_S, f.ROBOT], kind="stable")
    stamps = (start_ns + np.rint(table[f.T_S].to_numpy(np.float64) * 1e9)).astype(np.int64)
    rows = table.to_dict("list")
    queue: list[tuple[int, int, RobotState | Event]] = []
    levels = list(RiskLevel)
    if SEQ in table.columns:
        seq = table[SEQ].to_numpy(np.int64).tolist()
    else:
        seq = table.groupby(f.ROBOT, sort=False).cumcount().to_numpy(np.int64).tolist()
    for k, stamp in enumerate(stamps.tolist()):
        robot = int(rows[f.ROBOT][k])
        state = RobotState(
            robot_id=robot, stamp_ns=stamp, seq=seq[k], x=rows[f.X][k], y=rows[f.Y][k],
            heading=rows[f.HEADING][k], vx=rows[f.VX][k], vy=rows[f.VY][k], omega=0.0,
            goal_error=rows[f.GOAL_ERROR][k], risk=levels[int(rows[f.RISK][k])],
            D=_number(rows[f.D][k], math.inf), theta=rows[f.SHAPE_THETA][k],
            s=(rows[f.SHAPE_S1][k], rows[f.SHAPE_S2][k]),
            solve_time_us=int(_number(rows[f.SOLVE_TIME_US][k], 0.0)),
            cycle_time_us=int(_number(rows[f.CYCLE_TIME_US][k], 0.0)), n_constraints=0,
            qp_success=True,
            tasks_done=int(rows[f.TASKS_DONE][k]), at_goal=bool(rows[f.AT_GOAL][k]),
            radius=rows[f.RADIUS][k],
            rank=RobotState.own_rank(robot, False, bool(rows[f.AT_GOAL][k])), stalled=False,
        )  # fmt: skip
        queue.append((stamp, 0, state))
    if events is not None:
        for t, robot, kind, value, detail in events[
            [f.T_S, f.ROBOT, f.KIND, f.VALUE, f.DETAIL]
        ].itertuples(index=False):
            stamp = start_ns + round(float(t) * 1e9)
            event = Event(robot_id=NO_ROBOT if robot < 0 else int(robot), stamp_ns=stamp,
                          kind=_event_kind(str(kind)), value=float(value),
                          detail=str(detail))  # fmt: skip
            queue.append((stamp, 1, event))
    queue.sort(key=lambda item: (item[0], item[1]))
    with LogWriter(path, source=source, robot_id=robot_id, scene=scene,
                   run=run if name_run else None,
                   flush_interval_s=None, scene_hz=scene_hz) as log:  # fmt: skip
        for stamp, _, message in queue:
            log.write(message, log_time_ns=stamp)
        return log.messages_written
