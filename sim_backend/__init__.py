"""The world the robots act in: kinematic models, a deterministic batch runner, metrics,
the live ``unjam sim-backend`` process and ``unjam run``'s fleet (:mod:`sim_backend.fleet`).

The batch API::

    from agent.scenario import load_scenario
    from sim_backend import run, compute_metrics
    scenario = load_scenario("circle20", seed=3).with_options(shaping=False)
    trace = run(scenario)                 # per-step arrays (Trace)
    metrics = compute_metrics(trace)      # RunMetrics; .to_json() for `unjam sim --json`

Scenarios (:mod:`agent.scenario`) are what every agent reads too; the simulator adds
each robot's motion model, :func:`~sim_backend.models.model_of`.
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
    model_of,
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

__all__ = [
    "COLLISION_TOL_M",
    "Actuation",
    "Clearances",
    "ControllerFactory",
    "ControllerLike",
    "HolonomicBase",
    "MeanStd",
    "Model",
    "ModelState",
    "NavigationBenchmark",
    "Percentiles",
    "PerfectTracking",
    "RunMetrics",
    "RunObserver",
    "SettingSummary",
    "SimEvent",
    "Simulation",
    "SingleIntegrator",
    "StepFrame",
    "Trace",
    "TrialResult",
    "compute_metrics",
    "default_controller",
    "model_of",
    "navigation_benchmark",
    "run",
    "run_trial",
    "simulate",
]
