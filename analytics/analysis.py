"""Every metric of one group of runs, computed once: ``analyse(runs) -> Analysis``.

``Analysis`` holds the tidy result tables the report and the comparison read:

* ``robots`` — one row per trial and robot: reached, completion time, path length,
  minimum clearances, share of samples per risk level, tasks completed;
* ``trials`` — one row per trial: the Table II numbers for that trial (``success``:
  every robot of the scenario at its goal at the end; ``completion_s``: when the last
  of them arrived, NaN unless ``success``; ``at_goal_share``: the share of the
  scenario's robots at their goals at the end) plus congestion, deadlock episodes and
  tasks;
* ``levels`` / ``congestion`` / ``congestion_per_trial`` — Fig. 18 (see
  ``analytics.congestion``);
* ``occupancy`` — Fig. 17 (see ``analytics.occupancy``);
* ``deadlocks`` / ``congestions`` — the episodes of ``analytics.navigation.episodes``;
* ``stalls`` — every stall (``analytics.stalls``), whose robot-seconds and longest
  interval each trial sums up (``stalled_robot_s``, ``longest_stall_s``);
* ``tasks`` — Fig. 16 curves;
* ``summary`` — the group's numbers (``SUMMARY_METRICS``), the row of a Table II: the
  success rate is the share of trials that succeeded and the completion time is over
  successful trials only, as ``unjam bench navigation`` computes them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analytics import congestion as cg
from analytics import navigation as nav
from analytics import stalls as st
from analytics.frames import RISK_NAMES, ROBOT, T_S, TRIAL, Runs
from analytics.occupancy import Footprint, OccupancyGrid, occupancy
from analytics.timebase import sample_period


@dataclass(frozen=True, kw_only=True, slots=True)
class AnalysisOptions:
    """How to compute the metrics.

    ``interval_s`` congestion interval (Fig. 18) [s]; ``heatmap_interval_s`` occupancy
    interval (Fig. 17; default ``interval_s``) [s]; ``cell_m`` occupancy cell [m];
    ``footprint`` robot footprint on the grid; ``thresholds`` when a robot is congested;
    ``step_s`` common time step (default: the median sample period) [s];
    ``min_episode_s`` shortest deadlock/congestion episode reported [s].
    """

    interval_s: float = 60.0
    heatmap_interval_s: float | None = None
    cell_m: float = 0.05
    footprint: Footprint = "disc"
    thresholds: cg.CongestionThresholds = field(default_factory=cg.CongestionThresholds)
    step_s: float | None = None
    min_episode_s: float = 0.0

    def __post_init__(self) -> None:
        if self.interval_s <= 0 or self.cell_m <= 0:
            raise ValueError("interval_s and cell_m must be positive")
        if self.heatmap_interval_s is not None and self.heatmap_interval_s <= 0:
            raise ValueError("heatmap_interval_s must be positive")


SUMMARY_METRICS: dict[str, str] = {
    "trials": "trials",
    "robots": "robots per trial (mean)",
    "duration_s": "duration [s] (mean)",
    "success_rate": "success rate SR [-] (share of trials with every robot at its goal)",
    "at_goal_share": "robots at goal at the end [-] (share)",
    "completion_mean_s": "completion time T_f [s] (mean over successful trials)",
    "completion_std_s": "completion time T_f [s] (std over successful trials)",
    "path_mean_m": "path length L_t [m] (mean)",
    "path_std_m": "path length L_t [m] (std)",
    "solve_mean_ms": "QP solve time [ms] (mean)",
    "cycle_mean_ms": "cycle time T_c [ms] (mean)",
    "cycle_p50_ms": "cycle time [ms] (p50)",
    "cycle_p99_ms": "cycle time [ms] (p99)",
    "min_robot_clearance_m": "min robot-robot clearance [m]",
    "min_obstacle_clearance_m": "min robot-obstacle clearance [m]",
    "congestion_mean": "congestion level [-] (mean)",
    "congestion_max": "congestion level [-] (max)",
    **{f"share_{name}": f"time share {name} [-]" for name in RISK_NAMES},
    "deadlock_episodes": "deadlock episodes per trial",
    "deadlock_time_s": "time in deadlock per robot [s]",
    "congestion_episodes": "congestion episodes per trial",
    "stalled_robot_s": "time stalled [robot-s] (mean per trial)",
    "longest_stall_s": "longest stall [s] (max)",
    "tasks_per_robot": "tasks per robot",
    "tasks_per_min": "tasks per minute (fleet)",
}
"""Summary metric name -> human label with unit."""


@dataclass(frozen=True, kw_only=True, slots=True)
class Analysis:
    """The metrics of one group of runs (see the module docstring)."""

    robots: pd.DataFrame
    trials: pd.DataFrame
    levels: pd.DataFrame
    congestion: pd.DataFrame
    congestion_per_trial: pd.DataFrame
    occupancy: OccupancyGrid
    deadlocks: pd.DataFrame
    congestions: pd.DataFrame
    stalls: pd.DataFrame
    tasks: pd.DataFrame
    summary: pd.Series
    options: AnalysisOptions


def _robot_table(runs: Runs, options: AnalysisOptions, step_s: float) -> pd.DataFrame:
    states = runs.states
    keys = [TRIAL, ROBOT]
    table = nav.completion(states)
    table[TRIAL] = table[TRIAL].astype(str)
    for part in (
        nav.path_lengths(states),
        nav.robot_clearances(states, step_s=step_s, maps=runs.maps),
        nav.obstacle_clearances(states, runs.maps),
        nav.risk_shares(states),
    ):
        part = part.assign(**{TRIAL: part[TRIAL].astype(str)})
        table = table.merge(part, on=keys, how="left")
    return table


def _trial_table(
    runs: Runs,
    robots: pd.DataFrame,
    levels: pd.DataFrame,
    deadlocks: pd.DataFrame,
    congestions: pd.DataFrame,
    stalls: pd.DataFrame,
    tasks: pd.DataFrame,
) -> pd.DataFrame:
    states = runs.states
    trials = _one_trial_sizes(states)
    if trials is None:
        by_trial = states.groupby(TRIAL, sort=False, observed=True)
        trials = pd.DataFrame(
            {
                "robots": by_trial[ROBOT].nunique(),
                "duration_s": by_trial[T_S].max() - by_trial[T_S].min(),
                "samples": by_trial.size(),
            }
        )
    trials.index = trials.index.astype(str)
    per_robot = robots.groupby(TRIAL, sort=False)
    expected = pd.Series({t: _scenario_robots(runs, t) for t in trials.index}, dtype=float)
    trials["robots_expected"] = np.fmax(expected, trials["robots"].astype(float))
    arrived = per_robot[nav.REACHED].sum().reindex(trials.index, fill_value=0)
    trials["at_goal_share"] = arrived / trials["robots_expected"]
    success = arrived.to_numpy(np.float64) == trials["robots_expected"].to_numpy(np.float64)
    trials["success"] = success.astype(np.float64)
    last_arrival = per_robot[nav.COMPLETION_S].max().reindex(trials.index)
    trials["completion_s"] = last_arrival.where(success)
    trials["path_mean_m"] = per_robot[nav.PATH_M].mean()
    trials["min_robot_clearance_m"] = per_robot[nav.ROBOT_CLEARANCE_M].min()
    trials["min_obstacle_clearance_m"] = per_robot[nav.OBSTACLE_CLEARANCE_M].min()
    for name in RISK_NAMES:
        trials[f"share_{name}"] = per_robot[name].mean()
    times = nav.compute_times(states).assign(**{TRIAL: lambda f: f[TRIAL].astype(str)})
    trials = trials.join(times.set_index(TRIAL))
    level = levels.assign(**{TRIAL: levels[TRIAL].astype(str)}).groupby(TRIAL)[cg.LEVEL]
    trials["congestion_mean"] = level.mean()
    trials["congestion_max"] = level.max()
    for name, table in (("deadlock", deadlocks), ("congestion", congestions)):
        counts = table.assign(**{TRIAL: table[TRIAL].astype(str)}).groupby(TRIAL).size()
        trials[f"{name}_episodes"] = counts.reindex(trials.index, fill_value=0)
    stuck = deadlocks.assign(**{TRIAL: deadlocks[TRIAL].astype(str)})
    time_in = stuck.groupby(TRIAL)["duration_s"].sum().reindex(trials.index, fill_value=0.0)
    trials["deadlock_time_s"] = time_in / trials["robots"]
    trials = trials.join(st.stall_figures(stalls, trials.index))
    final = tasks.groupby([TRIAL, ROBOT])[nav.TASKS].max().groupby(TRIAL).sum()
    trials["tasks"] = final.reindex(trials.index, fill_value=0)
    trials["tasks_per_robot"] = trials["tasks"] / trials["robots"]
    minutes = np.maximum(trials["duration_s"].to_numpy(np.float64) / 60.0, 1e-9)
    trials["tasks_per_min"] = trials["tasks"].to_numpy(np.float64) / minutes
    trials.index.name = TRIAL
    return trials.reset_index()


def _one_trial_sizes(states: pd.DataFrame) -> pd.DataFrame | None:
    """``robots``, ``duration_s`` and ``samples`` of a states table of one trial (a
    categorical label, robots in order, no NaN time), as the trial groupby gives them;
    ``None`` for any other table."""
    trial = states[TRIAL]
    if not len(states) or not isinstance(trial.dtype, pd.CategoricalDtype):
        return None
    codes = trial.cat.codes.to_numpy()
    t = states[T_S].to_numpy(np.float64)
    robot = states[ROBOT].to_numpy(np.int64)
    step = np.diff(robot)
    if codes[0] < 0 or not bool((codes == codes[0]).all()) or bool(np.isnan(t).any()) or bool(
            (step < 0).any()):  # fmt: skip
        return None
    # the first largest and smallest time, as the groupby's max and min keep them
    duration = t[int(np.argmax(t))] - t[int(np.argmin(t))]
    index = pd.Index([trial.cat.categories[codes[0]]], name=TRIAL)
    return pd.DataFrame({"robots": np.array([1 + np.count_nonzero(step)], dtype=np.int64),
                         "duration_s": np.array([duration], dtype=np.float64),
                         "samples": np.array([t.size], dtype=np.int64)}, index=index)  # fmt: skip


def _scenario_robots(runs: Runs, trial: str) -> float:
    """How many robots the trial's scenario has, if its logs say (``RunInfo``), else 0."""
    try:
        return float(runs.info.get(trial, {}).get("robots", 0))
    except ValueError:
        return 0.0


def _summary(robots: pd.DataFrame, trials: pd.DataFrame) -> pd.Series:
    done = trials.loc[trials["success"] == 1.0, "completion_s"]
    values: dict[str, float] = {
        "trials": float(len(trials)),
        "robots": float(trials["robots"].mean()) if len(trials) else np.nan,
        "duration_s": float(trials["duration_s"].mean()) if len(trials) else np.nan,
        "success_rate": float(trials["success"].mean()) if len(trials) else np.nan,
        "at_goal_share": float(trials["at_goal_share"].mean()) if len(trials) else np.nan,
        "completion_mean_s": float(done.mean()) if len(done) else np.nan,
        "completion_std_s": float(done.std(ddof=0)) if len(done) else np.nan,
        "path_mean_m": float(robots[nav.PATH_M].mean()) if len(robots) else np.nan,
        "path_std_m": float(robots[nav.PATH_M].std(ddof=0)) if len(robots) else np.nan,
        "min_robot_clearance_m": float(robots[nav.ROBOT_CLEARANCE_M].min()),
        "min_obstacle_clearance_m": float(robots[nav.OBSTACLE_CLEARANCE_M].min()),
        "congestion_max": float(trials["congestion_max"].max()),
    }
    for name in (
        "solve_mean_ms", "cycle_mean_ms", "cycle_p50_ms", "congestion_mean",
        *[f"share_{n}" for n in RISK_NAMES], "deadlock_episodes", "deadlock_time_s",
        "congestion_episodes", "stalled_robot_s", "tasks_per_robot", "tasks_per_min",
    ):  # fmt: skip
        values[name] = float(trials[name].mean())
    values["cycle_p99_ms"] = float(trials["cycle_p99_ms"].max())
    values["longest_stall_s"] = float(trials["longest_stall_s"].max())
    return pd.Series({name: values[name] for name in SUMMARY_METRICS}, dtype=np.float64)


def analyse(runs: Runs, options: AnalysisOptions | None = None) -> Analysis:
    """Every metric of ``runs`` (states sorted as ``validate_states`` leaves them)."""
    options = options or AnalysisOptions()
    states = runs.states
    step_s = options.step_s or sample_period(states)
    flags = cg.congested(states, options.thresholds)
    levels = cg.congestion_levels(states, thresholds=options.thresholds, step_s=step_s,
                                  flags=flags)  # fmt: skip
    deadlocks = nav.episodes(states, kind="deadlock", min_duration_s=options.min_episode_s)
    congestions = nav.episodes(
        states, kind="congestion", thresholds=options.thresholds,
        min_duration_s=options.min_episode_s, flags=flags,
    )  # fmt: skip
    tasks = nav.task_counts(states, runs.events)
    stalled = st.stalls(states, runs.events)
    robots = _robot_table(runs, options, step_s)
    robots = robots.merge(
        tasks.groupby([TRIAL, ROBOT])[nav.TASKS].max().reset_index(), on=[TRIAL, ROBOT],
        how="left",
    )  # fmt: skip
    trials = _trial_table(runs, robots, levels, deadlocks, congestions, stalled, tasks)
    grid = occupancy(
        states,
        map_info=runs.map_for(),
        cell_m=options.cell_m,
        interval_s=options.heatmap_interval_s or options.interval_s,
        footprint=options.footprint,
    )
    return Analysis(
        robots=robots,
        trials=trials,
        levels=levels,
        congestion=cg.congestion_by_interval(levels, interval_s=options.interval_s),
        congestion_per_trial=cg.congestion_by_trial_interval(levels, interval_s=options.interval_s),
        occupancy=grid,
        deadlocks=deadlocks,
        congestions=congestions,
        stalls=stalled,
        tasks=tasks,
        summary=_summary(robots, trials),
        options=options,
    )
