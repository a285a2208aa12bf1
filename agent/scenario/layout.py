"""Checks of a scenario's layout: robots placed where they can start and end.

Every start and goal lies inside the world's bounds and clear of the obstacles and of
the other robots (exact shapes: discs and footprints); a formation's edges are no
longer than the connectivity radius at the start and in the target formation. Each
problem is a :class:`~agent.errors.ConfigError` naming the robot's field in the file.
"""

from __future__ import annotations

import math
import typing

import numpy as np

from agent.control.config import ControllerConfig
from agent.errors import ConfigError

from . import geometry
from .model import (
    CircleObstacle,
    FloatArray,
    FormationSpec,
    Point,
    PolygonObstacle,
    RobotSpec,
    World,
)


def check_layout(source: str, robots: list[RobotSpec], labels: list[str],
                 circles: list[CircleObstacle], polygons: list[PolygonObstacle],
                 world: World) -> None:
    """Ids unique; every start and goal inside the bounds and clear of the obstacles;
    no two starts, and no two goals, overlap (exact shapes)."""
    ids: dict[int, int] = {}
    for i, r in enumerate(robots):
        if r.id in ids:
            raise ConfigError(field=f"{labels[i]}.id", path=source,
                              problem=f"id {r.id} is used by {labels[ids[r.id]]} too")
        ids[r.id] = i
    for which in ("start", "goal"):
        for i, r in enumerate(robots):
            field = f"{labels[i]}.{which}"
            p: Point = getattr(r, which)
            if world.bounds is not None:
                (x0, y0), (x1, y1) = world.bounds
                if not (x0 + r.radius <= p[0] <= x1 - r.radius
                        and y0 + r.radius <= p[1] <= y1 - r.radius):
                    raise ConfigError(field=field, path=source,
                                      problem=f"{list(p)} puts the robot outside "
                                              "world.bounds")
            pose = (p[0], p[1], r.heading if which == "start" else 0.0)
            for j, c in enumerate(circles):
                if _robot_circle_gap(r, pose, c) < 0:
                    raise ConfigError(field=field, path=source,
                                      problem=f"{list(p)} overlaps obstacle circle {j}")
            for j, poly in enumerate(polygons):
                if _robot_polygon_gap(r, pose, poly.array()) < 0:
                    raise ConfigError(field=field, path=source,
                                      problem=f"{list(p)} overlaps obstacle polygon {j}")
            for k in range(i):
                other = robots[k]
                q: Point = getattr(other, which)
                if math.dist(p, q) >= r.radius + other.radius:
                    continue
                pose_k = (q[0], q[1], other.heading if which == "start" else 0.0)
                if _robots_gap(r, pose, other, pose_k) < 0:
                    raise ConfigError(field=field, path=source,
                                      problem=f"{list(p)} overlaps the {which} of robot "
                                              f"{other.id}")


def check_edge_lengths(source: str, formation: FormationSpec, robots: list[RobotSpec],
                       labels: list[str], controller: ControllerConfig) -> None:
    """Every edge of the topology within ``R_c`` (eq. 49b) at the start and in the
    target formation (the goals): a longer start edge violates its connectivity CBF
    from the first cycle; a longer target edge can never be reached."""
    by_id = {r.id: (r, labels[i]) for i, r in enumerate(robots)}
    R_c = controller.R_c
    for k, (a, b) in enumerate(formation.edges):
        (ra, la), (rb, lb) = by_id[a], by_id[b]
        for which, what in (("start", "the connectivity CBF is violated from the "
                             "start"),
                            ("goal", "the target formation can never be reached")):
            d = math.dist(getattr(ra, which), getattr(rb, which))
            if d > R_c:
                raise ConfigError(
                    field=f"formation.edges[{k}]", path=source,
                    problem=f"robots {a} and {b} are {d:.3g} m apart at their "
                            f"{which}s ({la}.{which}, {lb}.{which}), more than "
                            f"controller.R_c = {R_c:g} m: {what}")  # fmt: skip


def _robot_circle_gap(r: RobotSpec, pose: tuple[float, float, float],
                      c: CircleObstacle) -> float:
    fp = r.footprint_array()
    if fp is None:
        return math.dist(pose[:2], c.center) - r.radius - c.radius
    poly = geometry.posed(fp, *pose)
    return float(geometry.signed_distance(np.array([c.center]), poly)[0]) - c.radius


def _robot_polygon_gap(r: RobotSpec, pose: tuple[float, float, float],
                       vertices: FloatArray) -> float:
    fp = r.footprint_array()
    if fp is None:
        return float(geometry.signed_distance(np.array([pose[:2]]), vertices)[0]) - r.radius
    return geometry.polygon_gap(geometry.posed(fp, *pose), vertices)


def _robots_gap(a: RobotSpec, pa: tuple[float, float, float], b: RobotSpec,
                pb: tuple[float, float, float]) -> float:
    fa, fb = a.footprint_array(), b.footprint_array()
    if fa is None and fb is None:
        return math.dist(pa[:2], pb[:2]) - a.radius - b.radius
    if fa is None:
        poly = geometry.posed(typing.cast(FloatArray, fb), *pb)
        return float(geometry.signed_distance(np.array([pa[:2]]), poly)[0]) - a.radius
    if fb is None:
        poly = geometry.posed(fa, *pa)
        return float(geometry.signed_distance(np.array([pb[:2]]), poly)[0]) - b.radius
    return geometry.polygon_gap(geometry.posed(fa, *pa), geometry.posed(fb, *pb))
