"""Batch simulation: kinematic models, TOML scenarios, a deterministic runner, metrics.

The public API::

    from sim_backend import load_scenario, run, compute_metrics
    scenario = load_scenario("circle20", seed=3).with_options(shaping=False)
    trace = run(scenario)                 # per-step arrays (Trace)
    metrics = compute_metrics(trace)      # RunMetrics; .to_json() for `unjam sim --json`

Scenarios (:mod:`sim_backend.scenario`) are also what the distributed runtime reads:
``scenario.robot(id)``, ``scenario.controller_config(id)``, ``scenario.task(id)``,
``scenario.make_model(id)``, ``scenario.initial_pose(id)``, ``scenario.obstacles()``.
The MCAP writer for batch runs is :class:`sim_backend.mcap_observer.McapObserver`
(imported on demand, so this package loads without MCAP).
"""

from __future__ import annotations

from .batch import (
    MeanStd,
    NavigationBenchmark,
    SettingSummary,
    TrialResult,
    navigation_benchmark,
    run_trial,
    simulate,
)
from .metrics import COLLISION_TOL_M, Clearances, Percentiles, RunMetrics, compute_metrics
from .models import (
    Actuation,
    HolonomicBase,
    Model,
    ModelState,
    PerfectTracking,
    SingleIntegrator,
)
from .runner import (
    ControllerFactory,
    ControllerLike,
    RunObserver,
    SimEvent,
    Simulation,
    StepFrame,
    Trace,
    default_controller,
    run,
)
from .scenario import (
    CircleObstacle,
    ModelSpec,
    PolygonObstacle,
    RobotSpec,
    Scenario,
    World,
    list_scenarios,
    load_scenario,
    parse_scenario,
)
from .sensing import neighbour_mask, sensed_obstacles

__all__ = [
    "COLLISION_TOL_M",
    "Actuation",
    "CircleObstacle",
    "Clearances",
    "ControllerFactory",
    "ControllerLike",
    "HolonomicBase",
    "MeanStd",
    "Model",
    "ModelSpec",
    "ModelState",
    "NavigationBenchmark",
    "Percentiles",
    "PerfectTracking",
    "PolygonObstacle",
    "RobotSpec",
    "RunMetrics",
    "RunObserver",
    "Scenario",
    "SettingSummary",
    "SimEvent",
    "Simulation",
    "SingleIntegrator",
    "StepFrame",
    "Trace",
    "TrialResult",
    "World",
    "compute_metrics",
    "default_controller",
    "list_scenarios",
    "load_scenario",
    "navigation_benchmark",
    "neighbour_mask",
    "parse_scenario",
    "run",
    "run_trial",
    "sensed_obstacles",
    "simulate",
]
