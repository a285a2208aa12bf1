"""The stress suite: layouts nobody tuned to, generated from seeds (``unjam bench stress``).

Six families (:mod:`sim_backend.stress.families`): ``junction``, ``corridor``,
``rooms``, ``dense``, ``symmetric`` and ``polygonal``. ``generate(family, seed)`` draws
one layout and gives it as scenario TOML parsed by the project's scenario parser
(:mod:`sim_backend.stress.suite`); ``check_feasibility(scenario)`` says whether every
robot can reach its goal at all (:mod:`sim_backend.stress.feasibility`);
``stress_benchmark(...)`` runs the feasible layouts with shaping on and off in worker
processes and summarises them per family (:mod:`sim_backend.stress.bench`)::

    from sim_backend.stress import generate, check_feasibility, stress_benchmark
    layout = generate("junction", 7)           # layout.toml, layout.scenario
    check_feasibility(layout.scenario).feasible
    result = stress_benchmark(["junction"], seeds=5, workers=2)
    result.to_json()                           # the `unjam bench stress --json` object
"""

from __future__ import annotations

from .bench import (
    DEFAULT_SEEDS,
    LayoutResult,
    RunOutcome,
    SettingResult,
    StressBenchmark,
    Summary,
    run_layout,
    stress_benchmark,
)
from .families import FAMILIES
from .feasibility import CELL_M, Feasibility, check_feasibility
from .suite import TIME_FACTOR, TIME_MARGIN_S, Layout, generate

__all__ = [
    "CELL_M",
    "DEFAULT_SEEDS",
    "FAMILIES",
    "TIME_FACTOR",
    "TIME_MARGIN_S",
    "Feasibility",
    "Layout",
    "LayoutResult",
    "RunOutcome",
    "SettingResult",
    "StressBenchmark",
    "Summary",
    "check_feasibility",
    "generate",
    "run_layout",
    "stress_benchmark",
]
