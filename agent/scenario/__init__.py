"""The scenario format: what a fleet is asked to do, read from TOML.

- :mod:`~agent.scenario.model` the frozen values (:class:`Scenario`, its robots, world,
  obstacles and task tables);
- :mod:`~agent.scenario.parse` the file format and its parser (every problem a
  :class:`~agent.errors.ConfigError` naming the file and the field);
- :mod:`~agent.scenario.generate` the seeded random layouts of ``[generate]``;
- :mod:`~agent.scenario.layout` the checks that robots can start and end where placed;
- :mod:`~agent.scenario.registry` the shipped scenarios (``scenarios/NAME.toml``);
- :mod:`~agent.scenario.geometry` and :mod:`~agent.scenario.clearance` the planar
  geometry of the world's bodies, the ground truth the simulator's sensing and safety
  metrics and the log analysis share;
- :mod:`~agent.scenario.scene` the scenario's map as MCAP logs store it.

::

    from agent.scenario import load_scenario
    scenario = load_scenario("circle20", seed=3)
    scenario.controller_config(0), scenario.task(0), scenario.initial_pose(0)
"""

from __future__ import annotations

from .model import (
    MODEL_DIMS,
    CircleObstacle,
    FormationSpec,
    ModelSpec,
    PolygonObstacle,
    RobotSpec,
    Scenario,
    WorkshopSpec,
    World,
)
from .parse import parse_scenario
from .registry import list_scenarios, load_scenario, resolve

__all__ = [
    "MODEL_DIMS",
    "CircleObstacle",
    "FormationSpec",
    "ModelSpec",
    "PolygonObstacle",
    "RobotSpec",
    "Scenario",
    "WorkshopSpec",
    "World",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
    "resolve",
]
