"""``foxglove.SceneUpdate`` messages (JSON encoding) so that logs open in Foxglove as is.

Two channels carry them (see :mod:`agent.wire.mcap_log`): ``/scene/map`` with the static
workspace (bounds, obstacles, stations, goals; re-sent every few seconds so that it is
there after a seek) and ``/scene/robots`` with every robot's latest pose, drawn as a
cylinder coloured by its deadlock risk level (Sec. IV-B), a heading arrow and its id.
Only the JSON schema is written here; no protobuf dependency is needed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import Any

from agent.control.types import RiskLevel

from .messages import RobotState
from .scene import LogScene

SCHEMA_NAME = "foxglove.SceneUpdate"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
FRAME_ID = "world"

RISK_COLOURS: dict[RiskLevel, tuple[float, float, float, float]] = {
    RiskLevel.COMPLETELY_FREE: (0.20, 0.70, 0.30, 0.9),
    RiskLevel.RESTRICTED_FREE: (0.95, 0.80, 0.15, 0.9),
    RiskLevel.WEAK_DEADLOCK: (0.95, 0.45, 0.10, 0.9),
    RiskLevel.STRONG_DEADLOCK: (0.85, 0.10, 0.10, 0.9),
}
"""RGBA per risk level: green free, yellow restricted, orange weak, red strong deadlock."""
OBSTACLE_COLOUR = (0.35, 0.35, 0.40, 1.0)
BOUNDS_COLOUR = (0.10, 0.10, 0.10, 1.0)
GOAL_COLOUR = (0.20, 0.40, 0.90, 0.5)
STATION_COLOUR = (0.55, 0.25, 0.75, 0.6)
ROBOT_HEIGHT = 0.15
OBSTACLE_HEIGHT = 0.3


def _obj(properties: dict[str, Any], description: str = "") -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "object", "properties": properties}
    if description:
        schema["description"] = description
    return schema


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


def _build_schema() -> dict[str, Any]:
    num = {"type": "number"}
    integer = {"type": "integer"}
    text = {"type": "string"}
    boolean = {"type": "boolean"}
    time = _obj({"sec": integer, "nsec": integer}, "seconds and nanoseconds")
    vec3 = _obj({"x": num, "y": num, "z": num})
    quat = _obj({"x": num, "y": num, "z": num, "w": num})
    pose = _obj({"position": vec3, "orientation": quat})
    colour = _obj({"r": num, "g": num, "b": num, "a": num}, "RGBA in [0, 1]")
    point = _obj({"x": num, "y": num, "z": num})
    sized = _obj({"pose": pose, "size": vec3, "color": colour})
    cylinder = _obj(
        {"pose": pose, "size": vec3, "bottom_scale": num, "top_scale": num, "color": colour}
    )
    arrow = _obj(
        {
            "pose": pose,
            "shaft_length": num,
            "shaft_diameter": num,
            "head_length": num,
            "head_diameter": num,
            "color": colour,
        }
    )
    line = _obj(
        {
            "type": {"type": "integer", "description": "0 strip, 1 loop, 2 list"},
            "pose": pose,
            "thickness": num,
            "scale_invariant": boolean,
            "points": _array(point),
            "color": colour,
            "colors": _array(colour),
            "indices": _array(integer),
        }
    )
    triangles = _obj(
        {
            "pose": pose,
            "points": _array(point),
            "color": colour,
            "colors": _array(colour),
            "indices": _array(integer),
        }
    )
    label = _obj(
        {
            "pose": pose,
            "billboard": boolean,
            "font_size": num,
            "scale_invariant": boolean,
            "color": colour,
            "text": text,
        }
    )
    model = _obj(
        {
            "pose": pose,
            "scale": vec3,
            "color": colour,
            "override_color": boolean,
            "url": text,
            "media_type": text,
            "data": {"type": "string", "contentEncoding": "base64"},
        }
    )
    entity = _obj(
        {
            "timestamp": time,
            "frame_id": text,
            "id": text,
            "lifetime": time,
            "frame_locked": boolean,
            "metadata": _array(_obj({"key": text, "value": text})),
            "arrows": _array(arrow),
            "cubes": _array(sized),
            "spheres": _array(sized),
            "cylinders": _array(cylinder),
            "lines": _array(line),
            "triangles": _array(triangles),
            "texts": _array(label),
            "models": _array(model),
        }
    )
    deletion_type = {"type": "integer", "description": "0 by id, 1 all"}
    deletion = _obj({"timestamp": time, "type": deletion_type, "id": text})
    schema = _obj(
        {"deletions": _array(deletion), "entities": _array(entity)},
        "An update to the entities of a 3D scene (Foxglove SceneUpdate)",
    )
    schema["title"] = SCHEMA_NAME
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


SCHEMA_TEXT = json.dumps(_build_schema(), indent=1)
"""The JSON schema of ``foxglove.SceneUpdate`` stored with the scene channels."""


def _time(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _colour(rgba: tuple[float, float, float, float]) -> dict[str, float]:
    r, g, b, a = rgba
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> dict[str, Any]:
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
    }


def _entity(entity_id: str, stamp_ns: int, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": _time(stamp_ns),
        "frame_id": FRAME_ID,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": primitives.pop("metadata", []),
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        entity[kind] = primitives.get(kind, [])
    entity["models"] = []
    return entity


def _loop(points: Iterable[tuple[float, float]], colour: tuple[float, float, float, float],
          thickness: float = 0.02) -> dict[str, Any]:  # fmt: skip
    return {
        "type": 1,
        "pose": _pose(0.0, 0.0),
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": x, "y": y, "z": 0.0} for x, y in points],
        "color": _colour(colour),
        "colors": [],
        "indices": [],
    }


def _disc(x: float, y: float, radius: float, height: float,
          colour: tuple[float, float, float, float]) -> dict[str, Any]:  # fmt: skip
    return {
        "pose": _pose(x, y, height / 2),
        "size": {"x": 2 * radius, "y": 2 * radius, "z": height},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": _colour(colour),
    }


def map_update(scene: LogScene, stamp_ns: int) -> dict[str, Any]:
    """The static workspace as one SceneUpdate: bounds, obstacles, stations and goals."""
    entities = []
    if scene.bounds is not None:
        xmin, ymin, xmax, ymax = scene.bounds
        box = [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)]
        entities.append(_entity("map/bounds", stamp_ns, lines=[_loop(box, BOUNDS_COLOUR)]))
    for i, (x, y, r) in enumerate(scene.circles):
        disc = _disc(x, y, r, OBSTACLE_HEIGHT, OBSTACLE_COLOUR)
        entities.append(_entity(f"map/circle/{i}", stamp_ns, cylinders=[disc]))
    for i, poly in enumerate(scene.polygons):
        outline = _loop(poly, OBSTACLE_COLOUR, thickness=0.04)
        entities.append(_entity(f"map/polygon/{i}", stamp_ns, lines=[outline]))
    for station in scene.stations:
        marks = [_disc(station.x, station.y, max(station.radius, 0.05), 0.01, STATION_COLOUR)]
        label = _label(station.x, station.y, station.name or "station")
        entities.append(_entity(f"map/station/{station.name}", stamp_ns, cylinders=marks,
                                texts=[label]))  # fmt: skip
    for robot in scene.robots:
        if robot.goal is not None:
            gx, gy = robot.goal
            goal = _disc(gx, gy, robot.radius, 0.01, GOAL_COLOUR)
            entities.append(_entity(f"map/goal/{robot.id}", stamp_ns, cylinders=[goal]))
    return {"deletions": [], "entities": entities}


def _label(x: float, y: float, text: str, z: float = 0.3) -> dict[str, Any]:
    return {
        "pose": _pose(x, y, z),
        "billboard": True,
        "font_size": 14.0,
        "scale_invariant": True,
        "color": _colour((0.0, 0.0, 0.0, 1.0)),
        "text": text,
    }


def robots_update(states: Iterable[RobotState], stamp_ns: int) -> dict[str, Any]:
    """Every robot's latest pose as one SceneUpdate, coloured by risk level."""
    entities = []
    for s in states:
        colour = RISK_COLOURS[s.risk]
        radius = s.radius if s.radius > 0 else 0.1
        arrow = {
            "pose": _pose(s.x, s.y, ROBOT_HEIGHT + 0.01, s.heading),
            "shaft_length": radius,
            "shaft_diameter": radius / 5,
            "head_length": radius / 2,
            "head_diameter": radius / 2.5,
            "color": _colour((0.1, 0.1, 0.1, 1.0)),
        }
        metadata = [
            {"key": "risk", "value": s.risk.label},
            {"key": "D", "value": f"{s.D:.3g}"},
            {"key": "goal_error", "value": f"{s.goal_error:.3f}"},
        ]
        entities.append(
            _entity(
                f"robot/{s.robot_id}",
                stamp_ns,
                cylinders=[_disc(s.x, s.y, radius, ROBOT_HEIGHT, colour)],
                arrows=[arrow],
                texts=[_label(s.x, s.y, str(s.robot_id))],
                metadata=metadata,
            )
        )
    return {"deletions": [], "entities": entities}


def encode(update: dict[str, Any]) -> bytes:
    """A SceneUpdate as the JSON bytes of its MCAP message."""
    return json.dumps(update, separators=(",", ":"), allow_nan=False).encode()


__all__ = [
    "FRAME_ID",
    "MESSAGE_ENCODING",
    "RISK_COLOURS",
    "SCHEMA_ENCODING",
    "SCHEMA_NAME",
    "SCHEMA_TEXT",
    "encode",
    "map_update",
    "robots_update",
]
