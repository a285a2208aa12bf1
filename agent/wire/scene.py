"""The map of a run, as stored in every MCAP log so that analytics can draw it.

A :class:`LogScene` is written once per log as the MCAP metadata record ``unjam.scene``
(key ``json``): world bounds, obstacles, robots with their starts and goals, and work
stations. Whoever writes a log builds it from their own scenario type.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agent.errors import ConfigError

Point = tuple[float, float]

SCENE_FORMAT = 1
"""Version of the JSON layout of :meth:`LogScene.to_json`."""


def _point(value: Any, name: str) -> Point:
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(field=name, problem=f"{value!r} is not an [x, y] pair") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(field=name, problem=f"{value!r} is not finite")
    return x, y


def _positive(value: Any, name: str, *, zero: bool = False) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(field=name, problem=f"{value!r} is not a number") from None
    if not math.isfinite(number) or number < 0 or (number == 0 and not zero):
        raise ConfigError(field=name, problem=f"{value!r} must be {'>=' if zero else '>'} 0")
    return number


@dataclass(frozen=True, kw_only=True, slots=True)
class SceneRobot:
    """One robot: ``id``; bounding-disc ``radius`` [m]; ``start`` and ``goal`` positions
    [m; world] (``goal`` ``None`` for task-driven robots); optional body-frame
    ``footprint`` polygon vertices [m]."""

    id: int
    radius: float
    start: Point
    goal: Point | None = None
    footprint: tuple[Point, ...] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.id, bool) or not isinstance(self.id, int) or self.id < 0:
            raise ConfigError(field="robots.id", problem=f"{self.id!r} is not an id >= 0")
        object.__setattr__(self, "radius", _positive(self.radius, "robots.radius"))
        object.__setattr__(self, "start", _point(self.start, "robots.start"))
        if self.goal is not None:
            object.__setattr__(self, "goal", _point(self.goal, "robots.goal"))
        if self.footprint is not None:
            pts = tuple(_point(p, "robots.footprint") for p in self.footprint)
            if len(pts) < 3:
                raise ConfigError(field="robots.footprint", problem="needs >= 3 vertices")
            object.__setattr__(self, "footprint", pts)


@dataclass(frozen=True, kw_only=True, slots=True)
class Station:
    """A work station: centre ``(x, y)`` [m; world] and stand-off circle ``radius`` [m]
    (the paper's ``p_k`` and ``R_k``, Sec. VIII)."""

    name: str
    x: float
    y: float
    radius: float = 0.0

    def __post_init__(self) -> None:
        _point((self.x, self.y), "stations.position")
        _positive(self.radius, "stations.radius", zero=True)


@dataclass(frozen=True, kw_only=True, slots=True)
class LogScene:
    """The workspace of a run.

    ``bounds`` ``(xmin, ymin, xmax, ymax)`` [m] or ``None``; ``circles`` obstacle discs
    ``(x, y, radius)`` [m]; ``polygons`` obstacle polygons (world-frame vertices [m],
    counter-clockwise); ``robots``; ``stations``; ``extra`` any JSON-serialisable detail
    the writer wants to keep (scenario parameters, controller configuration).
    """

    name: str = ""
    bounds: tuple[float, float, float, float] | None = None
    circles: tuple[tuple[float, float, float], ...] = ()
    polygons: tuple[tuple[Point, ...], ...] = ()
    robots: tuple[SceneRobot, ...] = ()
    stations: tuple[Station, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.bounds is not None:
            xmin, ymin, xmax, ymax = (float(b) for b in self.bounds)
            if not (math.isfinite(xmin + ymin + xmax + ymax) and xmin < xmax and ymin < ymax):
                raise ConfigError(field="bounds", problem=f"{self.bounds!r} is not a box")
            object.__setattr__(self, "bounds", (xmin, ymin, xmax, ymax))
        circles = []
        for c in self.circles:
            if len(c) != 3:
                raise ConfigError(field="circles", problem=f"{c!r} is not (x, y, radius)")
            x, y = _point(c[:2], "circles")
            circles.append((x, y, _positive(c[2], "circles.radius")))
        object.__setattr__(self, "circles", tuple(circles))
        polygons = []
        for poly in self.polygons:
            pts = tuple(_point(p, "polygons") for p in poly)
            if len(pts) < 3:
                raise ConfigError(field="polygons", problem="a polygon needs >= 3 vertices")
            polygons.append(pts)
        object.__setattr__(self, "polygons", tuple(polygons))
        ids = [r.id for r in self.robots]
        if len(set(ids)) != len(ids):
            raise ConfigError(field="robots", problem="robot ids are not unique")
        try:
            json.dumps(dict(self.extra))
        except (TypeError, ValueError) as exc:
            raise ConfigError(field="extra", problem=f"not JSON-serialisable: {exc}") from None

    def robot(self, robot_id: int) -> SceneRobot | None:
        return next((r for r in self.robots if r.id == robot_id), None)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": SCENE_FORMAT,
            "name": self.name,
            "bounds": list(self.bounds) if self.bounds else None,
            "circles": [list(c) for c in self.circles],
            "polygons": [[list(p) for p in poly] for poly in self.polygons],
            "robots": [
                {
                    "id": r.id,
                    "radius": r.radius,
                    "start": list(r.start),
                    "goal": list(r.goal) if r.goal else None,
                    "footprint": [list(p) for p in r.footprint] if r.footprint else None,
                }
                for r in self.robots
            ],
            "stations": [
                {"name": s.name, "x": s.x, "y": s.y, "radius": s.radius} for s in self.stations
            ],
            "extra": dict(self.extra),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"), allow_nan=False)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LogScene:
        """The scene in ``data`` (as :meth:`to_dict` wrote it); :class:`ConfigError` if not."""
        try:
            if data.get("format", SCENE_FORMAT) != SCENE_FORMAT:
                raise ConfigError(field="format", problem=f"unknown version {data['format']!r}")
            robots: Sequence[Mapping[str, Any]] = data.get("robots") or ()
            return cls(
                name=str(data.get("name", "")),
                bounds=tuple(data["bounds"]) if data.get("bounds") else None,  # type: ignore[arg-type]
                circles=tuple(tuple(c) for c in data.get("circles") or ()),
                polygons=tuple(tuple(map(tuple, p)) for p in data.get("polygons") or ()),
                robots=tuple(
                    SceneRobot(
                        id=r["id"],
                        radius=r["radius"],
                        start=r["start"],
                        goal=r.get("goal"),
                        footprint=r.get("footprint"),
                    )
                    for r in robots
                ),
                stations=tuple(
                    Station(name=str(s["name"]), x=s["x"], y=s["y"], radius=s.get("radius", 0))
                    for s in data.get("stations") or ()
                ),
                extra=dict(data.get("extra") or {}),
            )
        except ConfigError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ConfigError(field="scene", problem=f"malformed scene: {exc!r}") from None

    @classmethod
    def from_json(cls, text: str) -> LogScene:
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ConfigError(field="scene", problem=f"not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ConfigError(field="scene", problem="not a JSON object")
        return cls.from_dict(data)


__all__ = ["SCENE_FORMAT", "LogScene", "Point", "SceneRobot", "Station"]
