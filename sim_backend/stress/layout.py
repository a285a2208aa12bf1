"""A generated layout before it becomes a scenario: walls, robots, and its TOML text.

A :class:`Plan` is what a family generator (:mod:`sim_backend.stress.families`) draws:
world bounds, walls (axis-aligned rectangles, written as polygon obstacles), circular
obstacles, robots with start, goal and body, and optionally ``[generate]`` tables whose
robots or obstacles the scenario parser draws itself from the file's seed.
:func:`render_toml` writes it as a scenario file that ``unjam sim FILE`` replays.

The controller tables are those of shipped scenarios: open layouts (dense fields,
circle swaps) take ``circle20``'s (Table II); walled layouts (junctions, corridors,
rooms) take ``narrow-passage``'s (lookahead 0.01 for walls and bounds, shape bounds
0.02-50) with a 2 m sensing radius so that walls are seen from well before they are
reached; polygonal robots take ``polygons``'s model and limits (holonomic base,
``v_max`` 0.5 m/s, ``u_max`` [0.5, 0.5, 1.0]) with dt 0.1 s.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

Point = tuple[float, float]
Rect = tuple[float, float, float, float]
"""``(xmin, ymin, xmax, ymax)`` [m; world frame]."""


@dataclass(frozen=True, kw_only=True, slots=True)
class Body:
    """A robot body: bounding-disc ``radius`` [m] and body-frame ``footprint`` vertices
    [m] (counter-clockwise), ``None`` for a disc of that radius."""

    radius: float
    footprint: tuple[Point, ...] | None = None


def polygon_body(footprint: Sequence[Point]) -> Body:
    """A polygonal body; its radius is the bounding disc's (as the parser computes it)."""
    fp = tuple((float(x), float(y)) for x, y in footprint)
    return Body(radius=max(math.hypot(x, y) for x, y in fp), footprint=fp)


@dataclass(frozen=True, kw_only=True, slots=True)
class Fleet:
    """The robots a layout is drawn for: ``bodies`` each robot draws from, the motion
    model (``holonomic``: ``[px, py, theta]``), ``v_max`` [m/s], ``u_max`` per-input
    bounds and the control period ``dt`` [s]."""

    name: str
    bodies: tuple[Body, ...]
    holonomic: bool
    v_max: float
    u_max: tuple[float, ...] | None
    dt: float

    @property
    def size(self) -> float:
        """The largest bounding radius [m]: widths of a layout scale with it."""
        return max(b.radius for b in self.bodies)

    def draw(self, rng: np.random.Generator) -> Body:
        return self.bodies[int(rng.integers(len(self.bodies)))]


DISCS = Fleet(name="discs", bodies=(Body(radius=0.2),), holonomic=False, v_max=1.0,
              u_max=None, dt=0.1)
"""Disc robots of ``circle20`` (r = 0.2 m, single integrator, 1 m/s, dt 0.1 s)."""

POLYGONS = Fleet(
    name="polygons",
    bodies=(
        polygon_body([(0.22, 0.0), (-0.15, 0.16), (-0.15, -0.16)]),             # triangle
        polygon_body([(0.2, 0.12), (-0.2, 0.12), (-0.2, -0.12), (0.2, -0.12)]),  # rectangle
        polygon_body([(0.13, 0.13), (-0.13, 0.13), (-0.13, -0.13), (0.13, -0.13)]),
        polygon_body([(0.28, 0.1), (-0.28, 0.1), (-0.28, -0.1), (0.28, -0.1)]),  # long
    ),
    holonomic=True, v_max=0.5, u_max=(0.5, 0.5, 1.0), dt=0.1,
)
"""The four footprints of ``polygons`` on its holonomic base and limits, at the disc
fleet's control period (0.1 s: a step at full speed is 5 cm, half a disc robot's)."""

OPEN_CONTROLLER: dict[str, Any] = {
    "p": 5.0, "gamma_gain": 3.0, "gamma_power": 0.5, "alpha_gain": 1.0, "rho": 0.1,
    "sensing_radius": 1.0,
}
"""``circle20``'s controller (Table II)."""

WALLED_CONTROLLER: dict[str, Any] = {
    "p": 5.0, "gamma_gain": 3.0, "gamma_power": 0.5, "alpha_gain": 1.0,
    "rho": {"robot": 0.5, "obstacle": 0.01, "bounds": 0.01},
    "sensing_radius": 2.0, "s_min": 0.02, "s_max": 50.0,
}
"""``narrow-passage``'s controller, with a 2 m sensing radius."""


@dataclass(frozen=True, kw_only=True, slots=True)
class PlannedRobot:
    """One robot of a plan: ``start``, ``goal`` [m], ``heading`` [rad], its ``body``,
    an optional own ``v_max`` [m/s], and ``via``: the points its route passes (the
    crossing, door centres) that make up its route length with start and goal."""

    start: Point
    goal: Point
    body: Body
    heading: float = 0.0
    v_max: float | None = None
    via: tuple[Point, ...] = ()

    def route_m(self) -> float:
        """Length [m] of the polyline start, ``via``..., goal."""
        pts = [self.start, *self.via, self.goal]
        return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))


@dataclass(frozen=True, kw_only=True, slots=True)
class Plan:
    """A drawn layout: ``kind`` (e.g. ``"junction-cross"``), a one-line ``summary``,
    ``walled`` (which controller table it takes), world ``bounds``, ``walls``,
    ``circles`` ``(x, y, r)`` [m], explicit ``robots``, and ``generate``: the
    ``[generate]`` tables (``robots``/``obstacles``) for the parser to draw from the
    seed (``None``: none)."""

    kind: str
    summary: str
    walled: bool
    bounds: tuple[Point, Point]
    walls: tuple[Rect, ...] = ()
    circles: tuple[tuple[float, float, float], ...] = ()
    robots: tuple[PlannedRobot, ...] = ()
    generate: Mapping[str, Mapping[str, Any]] | None = None


# ----------------------------------------------------------------------------- TOML
def render_toml(plan: Plan, fleet: Fleet, *, name: str, seed: int, steps: int,
                header: Sequence[str] = ()) -> str:
    """The plan as scenario TOML with ``steps`` cycles; ``header`` lines become the
    leading comment."""
    lines = [f"# {h}" if h else "#" for h in header]
    lines += [f"name = {_str(name)}", f"description = {_str(plan.summary)}", "", "[world]"]
    (x0, y0), (x1, y1) = plan.bounds
    lines += [f"bounds = {_points([(x0, y0), (x1, y1)])}", f"dt = {_num(fleet.dt)}",
              f"steps = {steps}", f"seed = {seed}", "", "[controller]"]
    controller = dict(WALLED_CONTROLLER if plan.walled else OPEN_CONTROLLER)
    controller["v_max"] = fleet.v_max
    if fleet.u_max is not None:
        controller["u_max"] = list(fleet.u_max)
    lines += [f"{k} = {_value(v)}" for k, v in controller.items()]
    if fleet.holonomic:
        lines += ["", "[model]", 'kind = "holonomic"']
    for wx0, wy0, wx1, wy1 in plan.walls:
        lines += ["", "[[obstacles.polygon]]",
                  f"vertices = {_points([(wx0, wy0), (wx1, wy0), (wx1, wy1), (wx0, wy1)])}"]
    for cx, cy, cr in plan.circles:
        lines += ["", "[[obstacles.circle]]", f"center = {_points([(cx, cy)])[1:-1]}",
                  f"radius = {_num(cr)}"]
    for r in plan.robots:
        lines += ["", "[[robots]]", *_body_lines(r.body),
                  f"start = {_points([r.start])[1:-1]}", f"goal = {_points([r.goal])[1:-1]}"]
        if fleet.holonomic:
            lines.append(f"heading = {_num(r.heading)}")
        if r.v_max is not None:
            lines.append(f"v_max = {_num(r.v_max)}")
    for table, values in (plan.generate or {}).items():
        lines += ["", f"[generate.{table}]"]
        bodies = values.get("bodies")
        lines += [f"{k} = {_value(v)}" for k, v in values.items() if k != "bodies"]
        for body in bodies or ():
            lines += ["", f"[[generate.{table}.bodies]]", *_body_lines(body)]
    return "\n".join(lines) + "\n"


def _body_lines(body: Body) -> list[str]:
    if body.footprint is None:
        return [f"radius = {_num(body.radius)}"]
    return [f"footprint = {_points(body.footprint)}"]


def _num(x: float) -> str:
    """A TOML float rounded to 0.1 mm (``-0.0`` written as ``0.0``)."""
    x = round(float(x), 4)
    if x == 0.0:
        return "0.0"
    text = f"{x:.4f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def _str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _points(points: Sequence[Point]) -> str:
    return "[" + ", ".join(f"[{_num(x)}, {_num(y)}]" for x, y in points) + "]"


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _num(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")
