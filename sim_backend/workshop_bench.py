"""``unjam bench workshop``: the parallel-operation protocol of Sec. VIII-A (Fig. 18).

Ten (``trials``) runs of the ``workshop`` scenario for shaping on and off, each
``minutes`` long, the initial station assignment drawn from seed = trial index. Per
setting the result holds:

- ``congestion_by_minute``: for each 1-minute interval the mean, min and max over trials
  of each trial's mean congestion level (share of robots with ``||v|| <= 0.05 m/s`` and
  ``||e|| > 0.1 m``), computed by :mod:`analytics.congestion` from the trials' states;
- ``tasks_per_robot``: completed station visits per robot at the end of a trial, mean
  and min over every robot of every trial (plus each trial's list);
- ``system_deadlock_trials``: trials whose congestion level reached 1.0 (every robot
  stopped away from its station) at some time step;
- minimum robot-robot and robot-obstacle clearances over all trials [m], collisions.

Trials run in worker processes (``multiprocessing``, spawn); each worker reduces its
trace to the congestion levels per time step before sending it back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from agent.scenario import load_scenario

from .batch import on_off_jobs, run_jobs
from .metrics import compute_metrics
from .runner import Trace, run

if TYPE_CHECKING:
    import pandas as pd

Progress = Callable[[int, int], None]
WORKSHOP_SCENARIO = "workshop"
INTERVAL_S = 60.0
"""Congestion is averaged over 1-minute intervals (Fig. 18)."""


def trace_states(trace: Trace, trial: str) -> pd.DataFrame:
    """The analytics states table of a batch trace (one row per robot and cycle).

    Row ``t`` holds the pose and task error at the start of cycle ``t`` and the world
    velocity applied during it; ``tasks_done`` the visits completed so far.
    """
    from analytics import frames as f

    T, N = trace.steps, len(trace.ids)
    t_s = np.arange(T) * trace.dt
    tasks = trace.tasks_done[:T] if trace.tasks_done is not None else np.zeros((T, N))
    radii = np.array([r.radius for r in trace.scenario.robots])
    columns = {
        f.TRIAL: trial,
        f.T_S: np.tile(t_s, N),
        f.ROBOT: np.repeat(trace.ids, T),
        f.X: trace.positions[:T, :, 0].T.ravel(),
        f.Y: trace.positions[:T, :, 1].T.ravel(),
        f.HEADING: trace.headings[:T].T.ravel(),
        f.VX: trace.velocities[:, :, 0].T.ravel(),
        f.VY: trace.velocities[:, :, 1].T.ravel(),
        f.GOAL_ERROR: trace.goal_error[:T].T.ravel(),
        f.RISK: trace.risk.T.ravel(),
        f.TASKS_DONE: np.asarray(tasks, dtype=np.int64).T.ravel(),
        f.RADIUS: np.repeat(radii, T),
    }
    return f.states_frame(columns, source=f"trial {trial}")


@dataclass(frozen=True, kw_only=True, slots=True)
class WorkshopTrial:
    """One trial reduced to what the summary needs.

    ``levels_t_s`` [T] time steps [s] and ``levels`` [T] congestion level at each;
    ``tasks_per_robot`` visits completed by each robot; clearances [m].
    """

    seed: int
    shaping: bool
    levels_t_s: NDArray[np.float64]
    levels: NDArray[np.float64]
    tasks_per_robot: tuple[int, ...]
    min_robot_gap_m: float | None
    min_obstacle_gap_m: float | None
    collisions: int
    qp_failures: int

    @property
    def system_deadlock(self) -> bool:
        """The congestion level reached 100% (every robot stuck) at some step."""
        return bool(self.levels.size and float(self.levels.max()) >= 1.0 - 1e-9)


def run_workshop_trial(scenario: str, seed: int, shaping: bool,
                       minutes: float) -> WorkshopTrial:
    """One trial (module-level so worker processes can run it)."""
    from analytics.congestion import LEVEL, congestion_levels
    from analytics.frames import T_S

    sc = load_scenario(scenario, seed=seed)
    steps = max(1, round(minutes * 60.0 / sc.world.dt))
    sc = sc.with_options(shaping=shaping, steps=steps)
    trace = run(sc, stop_when_done=False)
    m = compute_metrics(trace)
    levels = congestion_levels(trace_states(trace, f"{seed}"), step_s=trace.dt)
    return WorkshopTrial(
        seed=seed, shaping=shaping, levels_t_s=levels[T_S].to_numpy(np.float64),
        levels=levels[LEVEL].to_numpy(np.float64), tasks_per_robot=m.tasks_done_per_robot,
        min_robot_gap_m=m.min_robot_gap_m, min_obstacle_gap_m=m.min_obstacle_gap_m,
        collisions=m.collisions, qp_failures=m.qp_failures,
    )


@dataclass(frozen=True, kw_only=True, slots=True)
class WorkshopSetting:
    """One setting (shaping on or off) over its trials; see the module docstring."""

    trials: tuple[WorkshopTrial, ...]

    def congestion_by_minute(self) -> list[dict[str, float]]:
        """Fig. 18: per interval, mean, min and max over trials of the trial means."""
        import pandas as pd

        from analytics.congestion import LEVEL, congestion_by_interval
        from analytics.frames import T_S, TRIAL

        levels = pd.DataFrame({
            TRIAL: np.concatenate([np.full(t.levels.size, str(t.seed)) for t in self.trials]),
            T_S: np.concatenate([t.levels_t_s for t in self.trials]),
            LEVEL: np.concatenate([t.levels for t in self.trials]),
        })
        table = congestion_by_interval(levels, interval_s=INTERVAL_S)
        return [{"mean": float(r["mean"]), "min": float(r["min"]), "max": float(r["max"])}
                for _, r in table.iterrows()]

    def to_json(self) -> dict[str, Any]:
        tasks = [n for t in self.trials for n in t.tasks_per_robot]
        robot_gaps = [t.min_robot_gap_m for t in self.trials if t.min_robot_gap_m is not None]
        obstacle_gaps = [t.min_obstacle_gap_m for t in self.trials
                         if t.min_obstacle_gap_m is not None]
        return {
            "trials": len(self.trials),
            "congestion_by_minute": self.congestion_by_minute(),
            "tasks_per_robot": {"mean": float(np.mean(tasks)) if tasks else 0.0,
                                "min": int(min(tasks)) if tasks else 0},
            "tasks_per_robot_by_trial": [list(t.tasks_per_robot) for t in self.trials],
            "system_deadlock_trials": sum(t.system_deadlock for t in self.trials),
            "system_deadlock_seeds": [t.seed for t in self.trials if t.system_deadlock],
            "min_robot_gap_m": min(robot_gaps) if robot_gaps else None,
            "min_obstacle_gap_m": min(obstacle_gaps) if obstacle_gaps else None,
            "collisions": sum(t.collisions for t in self.trials),
            "qp_failures": sum(t.qp_failures for t in self.trials),
        }


@dataclass(frozen=True, kw_only=True, slots=True)
class WorkshopBenchmark:
    """Both settings of the workshop protocol."""

    scenario: str
    minutes: float
    shaping_on: WorkshopSetting
    shaping_off: WorkshopSetting

    def to_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "minutes": self.minutes,
                "shaping_on": self.shaping_on.to_json(),
                "shaping_off": self.shaping_off.to_json()}


def workshop_benchmark(trials: int = 10, *, minutes: float = 5.0, workers: int = 2,
                       scenario: str = WORKSHOP_SCENARIO, first_seed: int = 0,
                       progress: Progress | None = None) -> WorkshopBenchmark:
    """``trials`` runs of ``minutes`` each (seeds ``first_seed...``), shaping on and off.

    ``workers`` processes run the trials (1: in this process).
    """
    if not minutes > 0:
        raise ValueError("minutes must be > 0")
    jobs = on_off_jobs(scenario, trials, workers, first_seed, minutes)
    results = run_jobs(run_workshop_trial, jobs, workers, progress)
    results.sort(key=lambda r: (r.seed, not r.shaping))
    return WorkshopBenchmark(
        scenario=scenario, minutes=minutes,
        shaping_on=WorkshopSetting(trials=tuple(r for r in results if r.shaping)),
        shaping_off=WorkshopSetting(trials=tuple(r for r in results if not r.shaping)),
    )
