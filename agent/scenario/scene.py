"""A scenario's map as MCAP logs store it (:class:`~agent.wire.scene.LogScene`)."""

from __future__ import annotations

from typing import Any

from agent.wire.scene import LogScene, SceneRobot, Station

from .model import Scenario


def scene_stations(scenario: Scenario) -> tuple[Station, ...]:
    """The workshop's stations with their stand-off circles (none without a workshop)."""
    if scenario.workshop is None:
        return ()
    return tuple(Station(name=s.name, x=s.center[0], y=s.center[1], radius=s.radius)
                 for s in scenario.workshop.stations)


def log_scene(scenario: Scenario, extra: dict[str, Any]) -> LogScene:
    """The scenario's bounds, obstacles, robots (starts, goals, shapes) and stations, with
    ``extra`` the writer's own fields."""
    return LogScene(
        name=scenario.name,
        bounds=scenario.world.bounds_rect,
        circles=tuple((c.center[0], c.center[1], c.radius) for c in scenario.circles),
        polygons=tuple(p.vertices for p in scenario.polygons),
        robots=tuple(
            SceneRobot(id=r.id, radius=r.radius, start=r.start, goal=r.goal,
                       footprint=r.footprint)
            for r in scenario.robots
        ),
        stations=scene_stations(scenario),
        extra=extra,
    )  # fmt: skip
