"""The tidy tables every analytics function works on, defined once.

Three tables and one value:

* **states** — one row per robot per control cycle (``STATE_COLUMNS``): where the robot
  was, how fast it moved, how far from its goal, which deadlock risk level of Sec. IV-B
  its controller reported, the CLF shape parameters ``(theta, s1, s2)`` of eq. (36) and
  the shaping measure ``D``, and how long the cycle took.
* **events** — one row per discrete happening (``EVENT_COLUMNS``): ``kind`` is a short
  string such as ``"task_completed"``, ``value`` a number, ``detail`` free text.
* **tasks** — derived, never logged: cumulative completed tasks per robot over time
  (Fig. 16), see ``analytics.navigation.task_counts``.
* ``MapInfo`` — the workspace: bounds, circular and polygonal obstacles, stations with
  their stand-off circles (Sec. VIII-A, Fig. 14).

Times are seconds from the start of the run (``t_s``), lengths metres, angles radians,
speeds metres per second. A *trial* is one run; several trials may share one table.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from agent.control.types import RISK_LABELS, Obstacles
from agent.errors import LogError

FloatArray = NDArray[np.float64]

TRIAL = "trial"
"""Run label (str); unique per run, shared by all its robots."""
T_S = "t_s"
"""Time since the start of the run [s]."""
ROBOT = "robot"
"""Robot id (int)."""
X = "x"
"""Position [m; world frame]."""
Y = "y"
HEADING = "heading"
"""Heading angle ``theta_i`` [rad]."""
VX = "vx"
"""Velocity [m/s; world frame]."""
VY = "vy"
GOAL_ERROR = "goal_error"
"""Norm of the position error ``||e_i||`` to the current goal or stand-off circle [m]."""
RISK = "risk"
"""Deadlock risk level, ``agent.control.types.RiskLevel`` value 0..3 (Sec. IV-B)."""
D = "D"
"""Shaping measure ``D`` of the CLF-shaping module (eq. 43) [-]."""
SHAPE_THETA = "shape_theta"
"""CLF shape rotation angle ``theta`` (eq. 36) [rad]."""
SHAPE_S1 = "shape_s1"
"""CLF shape scaling factor ``s1`` (eq. 36) [-]."""
SHAPE_S2 = "shape_s2"
"""CLF shape scaling factor ``s2`` (eq. 36) [-]."""
SOLVE_TIME_US = "solve_time_us"
"""QP solve time of the cycle [us]."""
CYCLE_TIME_US = "cycle_time_us"
"""Whole control-cycle compute time [us]."""
TASKS_DONE = "tasks_done"
"""Tasks completed so far by this robot (int)."""
AT_GOAL = "at_goal"
"""The robot is at its goal (bool)."""
RADIUS = "radius"
"""Radius of the robot's disc (bounding disc for polygons) [m]."""

OMEGA = "omega"
"""Commanded turn rate [rad/s] (commands table)."""

KIND = "kind"
"""Event kind (str), e.g. ``TASK_COMPLETED``."""
VALUE = "value"
"""Event value (float; meaning depends on ``kind``)."""
DETAIL = "detail"
"""Event detail (str)."""

TASK_COMPLETED = "task_completed"
"""Event kind a robot emits when it finishes a task (reaches a station, Sec. VIII-A)."""

RISK_NAMES: tuple[str, ...] = RISK_LABELS
"""Names of the risk levels 0..3, in order."""

STATE_COLUMNS: Mapping[str, str] = {
    TRIAL: "str",
    T_S: "float64",
    ROBOT: "int64",
    X: "float64",
    Y: "float64",
    HEADING: "float64",
    VX: "float64",
    VY: "float64",
    GOAL_ERROR: "float64",
    RISK: "int8",
    D: "float64",
    SHAPE_THETA: "float64",
    SHAPE_S1: "float64",
    SHAPE_S2: "float64",
    SOLVE_TIME_US: "float64",
    CYCLE_TIME_US: "float64",
    TASKS_DONE: "int64",
    AT_GOAL: "bool",
    RADIUS: "float64",
}
"""States table: column name -> dtype (``str`` columns may also be categorical)."""

EVENT_COLUMNS: Mapping[str, str] = {
    TRIAL: "str",
    T_S: "float64",
    ROBOT: "int64",
    KIND: "str",
    VALUE: "float64",
    DETAIL: "str",
}
"""Events table: column name -> dtype."""

COMMAND_COLUMNS: Mapping[str, str] = {
    TRIAL: "str",
    T_S: "float64",
    ROBOT: "int64",
    VX: "float64",
    VY: "float64",
    OMEGA: "float64",
}
"""Commands table (the velocity each controller asked for): column name -> dtype."""

STATE_SORT = (TRIAL, ROBOT, T_S)
"""Canonical row order of a states table."""


def _empty(columns: Mapping[str, str]) -> pd.DataFrame:
    return pd.DataFrame(
        {
            name: pd.Series([], dtype=object if dtype == "str" else dtype)
            for name, dtype in columns.items()
        }
    )


def empty_states() -> pd.DataFrame:
    """A states table with no rows and every column."""
    return _empty(STATE_COLUMNS)


def empty_events() -> pd.DataFrame:
    """An events table with no rows and every column."""
    return _empty(EVENT_COLUMNS)


def empty_commands() -> pd.DataFrame:
    """A commands table with no rows and every column."""
    return _empty(COMMAND_COLUMNS)


def _check(frame: pd.DataFrame, columns: Mapping[str, str], source: str) -> pd.DataFrame:
    missing = [name for name in columns if name not in frame.columns]
    if missing:
        raise LogError(path=source, problem=f"missing columns {missing}")
    out = frame.copy(deep=False)  # copy-on-write: columns are copied when changed
    for name, dtype in columns.items():
        col = out[name]
        if dtype == "str":
            if not (
                isinstance(col.dtype, pd.CategoricalDtype)
                or pd.api.types.is_string_dtype(col.dtype)
                or col.dtype == object
            ):
                out[name] = col.astype(str)
            continue
        if dtype == "bool":
            if col.isna().any():
                raise LogError(path=source, problem=f"column {name!r} has missing values")
            out[name] = col.astype(bool)
            continue
        if not pd.api.types.is_numeric_dtype(col.dtype) and col.dtype != bool:
            raise LogError(path=source, problem=f"column {name!r} is not numeric ({col.dtype})")
        if dtype.startswith("int"):
            if col.isna().any():
                raise LogError(path=source, problem=f"column {name!r} has missing values")
        out[name] = col.astype(np.dtype(dtype))
    return out


def validate_states(frame: pd.DataFrame, *, source: str = "states") -> pd.DataFrame:
    """``frame`` with the states dtypes (``STATE_COLUMNS``), sorted by trial, robot, time.

    Extra columns are kept. Raises ``LogError`` naming ``source`` if a column is missing,
    not numeric where it must be, or a risk level lies outside 0..3.
    """
    out = _check(frame, STATE_COLUMNS, source)
    risk = out[RISK].to_numpy()
    if risk.size and (risk.min() < 0 or risk.max() > len(RISK_NAMES) - 1):
        raise LogError(path=source, problem="risk levels must lie in 0..3")
    if _is_sorted(out):
        return out.reset_index(drop=True)
    return out.sort_values(list(STATE_SORT), kind="stable").reset_index(drop=True)


def _is_sorted(states: pd.DataFrame) -> bool:
    """Whether rows are in ``STATE_SORT`` order (categorical trials by category order)."""
    if len(states) < 2:
        return True
    trial = states[TRIAL]
    if isinstance(trial.dtype, pd.CategoricalDtype):
        keys = [trial.cat.codes.to_numpy()]
    elif trial.is_monotonic_increasing:
        keys = [pd.factorize(trial)[0]]
    else:
        return False
    keys += [states[ROBOT].to_numpy(), states[T_S].to_numpy()]
    ok = np.ones(len(states) - 1, dtype=bool)
    decided = np.zeros(len(states) - 1, dtype=bool)
    for key in keys:
        step = np.diff(key)
        ok &= decided | (step >= 0)
        decided |= step > 0
    return bool(ok.all())


def validate_events(frame: pd.DataFrame, *, source: str = "events") -> pd.DataFrame:
    """``frame`` with the events dtypes (``EVENT_COLUMNS``), sorted by trial and time."""
    out = _check(frame, EVENT_COLUMNS, source)
    return out.sort_values([TRIAL, T_S], kind="stable").reset_index(drop=True)


STATE_DEFAULTS: Mapping[str, float | int | str | bool] = {
    TRIAL: "trial",
    HEADING: 0.0,
    VX: 0.0,
    VY: 0.0,
    GOAL_ERROR: np.nan,
    RISK: 0,
    D: np.nan,
    SHAPE_THETA: 0.0,
    SHAPE_S1: 1.0,
    SHAPE_S2: 1.0,
    SOLVE_TIME_US: np.nan,
    CYCLE_TIME_US: np.nan,
    TASKS_DONE: 0,
    AT_GOAL: False,
    RADIUS: 0.0,
}
"""Values ``states_frame`` fills in for columns it is not given."""


def states_frame(columns: Mapping[str, object], *, source: str = "states") -> pd.DataFrame:
    """A valid states table from column arrays (or scalars).

    ``t_s``, ``robot``, ``x``, ``y`` are required; other columns, and missing values in
    them, take ``STATE_DEFAULTS``.
    """
    frame = pd.DataFrame({name: columns[name] for name in columns})
    for name, value in STATE_DEFAULTS.items():
        if name not in frame.columns:
            frame[name] = value
        elif frame[name].isna().any():
            frame[name] = frame[name].fillna(value)
    return validate_states(frame, source=source)


def speed(states: pd.DataFrame) -> FloatArray:
    """``||v_i||`` [m/s] of every row of a states table, shape [N]."""
    result: FloatArray = np.hypot(states[VX].to_numpy(np.float64), states[VY].to_numpy(np.float64))
    return result


@dataclass(frozen=True, kw_only=True, slots=True)
class Station:
    """A workstation ``k`` with its virtual stand-off circle (centre ``p_k``, radius ``R_k``).

    Robots serve the station on the circle ``||p_i - p_k|| = R_k`` (Sec. VIII-A).
    """

    name: str
    x: float
    y: float
    radius: float


@dataclass(frozen=True, kw_only=True, slots=True)
class MapInfo:
    """The workspace of a run.

    ``bounds`` ``(x_min, x_max, y_min, y_max)`` [m]; ``obstacles`` circles ``(x, y, r)``
    and polygons in the world frame; ``stations`` their stand-off circles;
    ``footprints`` robot id -> body-frame footprint vertices [V, 2] [m] of the robots
    that are polygons (the others are discs of their logged ``radius``).
    """

    bounds: tuple[float, float, float, float]
    obstacles: Obstacles = field(default_factory=Obstacles)
    stations: tuple[Station, ...] = ()
    footprints: Mapping[int, FloatArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        x_min, x_max, y_min, y_max = self.bounds
        if not (x_min < x_max and y_min < y_max):
            raise ValueError(f"MapInfo.bounds must be (x_min, x_max, y_min, y_max), got "
                             f"{self.bounds}")

    @property
    def width(self) -> float:
        return self.bounds[1] - self.bounds[0]

    @property
    def height(self) -> float:
        return self.bounds[3] - self.bounds[2]

    @staticmethod
    def around(states: pd.DataFrame, *, margin: float = 0.25) -> MapInfo:
        """A map with no obstacles whose bounds hold every robot disc of ``states``."""
        if states.empty:
            return MapInfo(bounds=(0.0, 1.0, 0.0, 1.0))
        r = float(states[RADIUS].max()) + margin
        return MapInfo(
            bounds=(
                float(states[X].min()) - r,
                float(states[X].max()) + r,
                float(states[Y].min()) - r,
                float(states[Y].max()) + r,
            )
        )


@dataclass(frozen=True, kw_only=True, slots=True)
class Runs:
    """One group of trials as loaded: states, events and commands tables, each trial's map,
    and what the loader lost.

    ``maps`` maps a trial label to its workspace (trials without one are absent);
    ``info`` a trial label to what its logs say about it (``scenario``, ``shaping``
    ``"on"``/``"off"``, ``seed``, ``sources``, ``duplicates_dropped``); ``warnings``
    the loader's notes, in words, on what could not be read.
    """

    states: pd.DataFrame
    events: pd.DataFrame = field(default_factory=empty_events)
    commands: pd.DataFrame = field(default_factory=empty_commands)
    maps: Mapping[str, MapInfo] = field(default_factory=dict)
    info: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def trials(self) -> tuple[str, ...]:
        """Trial labels in order of first appearance."""
        return tuple(str(t) for t in pd.unique(self.states[TRIAL].astype(str)))

    def map_for(self, trial: str | None = None) -> MapInfo:
        """The map of ``trial`` (default: the first trial with one), else one around the data."""
        if trial is not None and trial in self.maps:
            return self.maps[trial]
        if trial is None and self.maps:
            return next(iter(self.maps.values()))
        return MapInfo.around(self.states)

    def describe(self, key: str) -> str | None:
        """The value of ``info[trial][key]`` if every trial has the same one, else None."""
        values = {self.info.get(t, {}).get(key) for t in self.trials}
        return values.pop() if len(values) == 1 else None
