"""Scenario files: TOML a user can write, parsed into frozen, validated values.

A scenario holds the world (bounds, ``dt``, step limit), the fleet-wide controller
parameters, the motion model, obstacles and robots, and random generators for
obstacle layouts and start/goal layouts driven by one seed. Every problem fails at load
time with :class:`~agent.errors.ConfigError` naming the file, the field as a dotted
path (``robots[3].goal``, ``controller.rho.robot``) and the problem; unknown keys are
errors too. The format::

    name = "circle20"                    # optional (default: the file's stem)
    description = "..."                  # optional

    [world]
    bounds = [[-7, -7], [7, 7]]          # optional lower-left, upper-right corner [m];
                                         # robots must stay inside (a CBF per wall)
    dt = 0.1                             # control period and integration step [s]
    steps = 1000                         # step limit
    seed = 0                             # generators' seed (load_scenario(seed=) wins)

    [controller]                         # any ControllerConfig field, as fleet default
    p = 5.0
    rho = 0.1                            # per-kind fields: one number for all kinds, or
    alpha_gain = { robot = 1.0, obstacle = 1.0 }   # a table (missing kinds: default)
    body = { radius = 0.2 }              # default robot shape (or footprint = [...])

    [model]
    kind = "integrator"                  # or "holonomic" ([px, py, theta], body-frame u)
    lag_s = 0.0                          # first-order velocity tracking lag [s]
    noise_std = 0.0                      # Gaussian velocity noise [m/s, rad/s]

    [[obstacles.circle]]
    center = [-1.5, 1.0]
    radius = 0.8
    [[obstacles.polygon]]
    vertices = [[0, 0], [1, 0], [0, 1]]  # simple polygon (either orientation)

    [[robots]]
    id = 0                               # optional (default: index); unique, >= 0
    radius = 0.2                         # or footprint = [[x, y], ...] (body frame)
    start = [-3.0, 3.0]
    goal = [0.0, 0.0]
    heading = 0.0                        # initial heading [rad] (holonomic model)
    v_max = 1.0                          # optional limits (default: [controller])
    u_max = [1.0, 1.0]

    [generate.robots]                    # appended after [[robots]], ids continue
    layout = "circle"                    # count robots on a circle, goals antipodal
    count = 20
    circle_radius = 6.0
    center = [0.0, 0.0]
    phase_deg = 0.0
    radius = 0.2                         # or footprint, or bodies = [{...}, ...] cycled
    # layout = "random": region = [[x0, y0], [x1, y1]], min_gap [m] between starts,
    # between goals and to obstacles (bounding discs), random_heading = false

    [generate.obstacles]                 # circular obstacles placed uniformly at random
    count = 15
    radius = 0.4
    region = [[-4.5, -4.5], [4.5, 4.5]]  # where centres may lie
    min_gap = 0.3                        # surface gap between obstacles [m]
    robot_gap = 0.3                      # surface gap to every start and goal [m]

Two task tables replace navigation for the whole fleet (at most one of them)::

    [formation]                          # leader-follower formation (Sec. VI-C)
    leader = 0                           # robot id of the leader
    edges = [[0, 1], [1, 2], [2, 3]]     # communication topology (undirected, robot ids)
    tolerance = 0.05                     # a robot is done within this of its goal [m]
    # each robot's goal is its place in the target formation: f_ij = goal_i - goal_j;
    # the leader steers to its own goal (eq. 47), followers keep the offsets (eq. 48);
    # every edge is a connectivity CBF with controller.R_c (eq. 49b): each edge must be
    # at most R_c long both at the start and in the target formation (the goals)

    [workshop]                           # parallel operation (Sec. VIII-A)
    order = ["A", "B", "C", "D"]         # visiting order (default: stations as listed);
                                         # at least 2 stations, none twice in a row,
                                         # counting the wrap from the last to the first
    tolerance = 0.05                     # on the stand-off circle within this [m]
    heading_tolerance = 0.1              # and facing the workpiece within this [rad]
    heading_gain = 0.8                   # u_bar = [0, 0, -gain * (theta - theta_r)]
    [[workshop.stations]]
    name = "A"
    center = [0.5, 0.5]                  # p_k: the workpiece centre [m]
    radius = 0.4                         # R_k: the stand-off circle [m]
    # robots need no goal; each starts its tour at a station drawn from the seed (its
    # own stream per robot id); workpieces are ordinary [[obstacles.polygon]] entries

Generated layouts depend only on the seed (robots and obstacles draw from separate
streams), so ``seed = trial index`` reproduces a Monte Carlo trial exactly.
"""

from __future__ import annotations

import functools
import math
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal, NoReturn

import numpy as np
from numpy.typing import NDArray

from agent.control.config import ControllerConfig, PerKind, RobotBody
from agent.control.types import Obstacles, Polygon
from agent.errors import ConfigError
from agent.route import ClearanceMap, Route, RouteParams, half_width
from agent.tasks import (
    FormationTask,
    NavigationTask,
    RoutedNavigationTask,
    Station,
    StationTour,
    Task,
)

from . import geometry
from .models import Actuation, HolonomicBase, Model, SingleIntegrator

FloatArray = NDArray[np.float64]
Point = tuple[float, float]
ModelKind = Literal["integrator", "holonomic"]
MODEL_DIMS: dict[str, int] = {"integrator": 2, "holonomic": 3}
"""State (and input) dimension of each model kind."""

SCENARIO_DIR = "scenarios"
_GEN_ATTEMPTS_PER_ITEM = 2_000


# ---------------------------------------------------------------------------- values
@dataclass(frozen=True, kw_only=True, slots=True)
class FormationSpec:
    """A leader-follower team (Sec. VI-C): ``leader`` id, undirected ``edges`` of the
    communication topology (robot id pairs, each once, smaller id first) and the
    ``tolerance`` [m] within which a robot counts as at its place in the formation."""

    leader: int
    edges: tuple[tuple[int, int], ...]
    tolerance: float

    def neighbours(self, robot_id: int) -> tuple[int, ...]:
        """Graph neighbours ``N_i`` of ``robot_id``, sorted."""
        out = {b for a, b in self.edges if a == robot_id}
        out |= {a for a, b in self.edges if b == robot_id}
        return tuple(sorted(out))


@dataclass(frozen=True, kw_only=True, slots=True)
class WorkshopSpec:
    """The parallel-operation task (Sec. VIII-A): ``stations`` in visiting order, the
    stand-off ``tolerance`` [m], ``heading_tolerance`` [rad] and ``heading_gain``."""

    stations: tuple[Station, ...]
    tolerance: float
    heading_tolerance: float
    heading_gain: float


@dataclass(frozen=True, kw_only=True, slots=True)
class World:
    """``bounds`` ``((xmin, ymin), (xmax, ymax))`` [m] or ``None``; ``dt`` [s]; ``steps``."""

    bounds: tuple[Point, Point] | None
    dt: float
    steps: int

    @property
    def bounds_rect(self) -> tuple[float, float, float, float] | None:
        """``(xmin, ymin, xmax, ymax)`` [m] as the controller's ``Obstacles.bounds``."""
        if self.bounds is None:
            return None
        (x0, y0), (x1, y1) = self.bounds
        return (x0, y0, x1, y1)


@dataclass(frozen=True, kw_only=True, slots=True)
class CircleObstacle:
    """A disc obstacle: ``center`` [m; world frame], ``radius`` [m]."""

    center: Point
    radius: float


@dataclass(frozen=True, kw_only=True, slots=True)
class PolygonObstacle:
    """A simple polygon obstacle, ``vertices`` counter-clockwise [m; world frame]."""

    vertices: tuple[Point, ...]

    def array(self) -> FloatArray:
        return np.asarray(self.vertices, dtype=np.float64)


@dataclass(frozen=True, kw_only=True, slots=True)
class ModelSpec:
    """Motion model of every robot: ``kind``, tracking lag ``lag_s`` [s], ``noise_std``."""

    kind: ModelKind = "integrator"
    lag_s: float = 0.0
    noise_std: float = 0.0

    @property
    def n(self) -> int:
        """State dimension (2: ``[px, py]``; 3: ``[px, py, theta]``)."""
        return MODEL_DIMS[self.kind]


@dataclass(frozen=True, kw_only=True, slots=True)
class RobotSpec:
    """One robot: shape, start pose, goal and input limits.

    ``radius`` [m] the disc radius, or for a polygonal robot the radius of its bounding
    disc; ``footprint`` body-frame counter-clockwise vertices [m] or ``None`` for a
    disc; ``start`` [m], ``heading`` [rad] initial pose; ``goal`` [m]; ``v_max`` planar
    speed bound [m/s]; ``u_max`` optional per-input bounds.
    """

    id: int
    radius: float
    footprint: tuple[Point, ...] | None
    start: Point
    heading: float
    goal: Point
    v_max: float
    u_max: tuple[float, ...] | None

    @property
    def body(self) -> RobotBody:
        fp = None if self.footprint is None else Polygon(np.asarray(self.footprint, dtype=float))
        return RobotBody(radius=self.radius, footprint=fp)

    def footprint_array(self) -> FloatArray | None:
        return None if self.footprint is None else np.asarray(self.footprint, dtype=np.float64)


@dataclass(frozen=True, kw_only=True, slots=True)
class Scenario:
    """A parsed, validated scenario (see the module docstring for the file format).

    ``controller`` holds the fleet-wide parameters; :meth:`controller_config` gives one
    robot's config with its own shape and limits.
    """

    name: str
    source: str
    seed: int
    description: str
    world: World
    controller: ControllerConfig
    model: ModelSpec
    circles: tuple[CircleObstacle, ...]
    polygons: tuple[PolygonObstacle, ...]
    robots: tuple[RobotSpec, ...]
    formation: FormationSpec | None = None
    workshop: WorkshopSpec | None = None

    @property
    def shaping(self) -> bool:
        return self.controller.shaping

    def robot(self, robot_id: int) -> RobotSpec:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise ConfigError(field="id", problem=f"no robot {robot_id} in scenario {self.name!r}",
                          path=self.source)

    def controller_config(self, robot_id: int) -> ControllerConfig:
        """The controller config of ``robot_id``: fleet parameters, its body and limits."""
        r = self.robot(robot_id)
        return replace(self.controller, body=r.body, v_max=r.v_max, u_max=r.u_max)

    def task(self, robot_id: int) -> Task:
        """What ``robot_id`` does: navigate to its goal (eq. 45), keep its place in the
        formation (eqs. 47-48) or tour the workshop's stations (Sec. VIII-A).

        A station tour is stateful: call this once per robot and keep the task.
        """
        r = self.robot(robot_id)
        if self.formation is not None:
            fm = self.formation
            goals = {q.id: q.goal for q in self.robots}
            offsets = tuple((j, (r.goal[0] - goals[j][0], r.goal[1] - goals[j][1]))
                            for j in fm.neighbours(robot_id) if j in goals)
            return FormationTask(offsets=offsets, target=r.goal, tolerance=fm.tolerance,
                                 goal=r.goal if robot_id == fm.leader else None)
        if self.workshop is not None:
            ws = self.workshop
            return StationTour(ws.stations, first=self.first_station(robot_id),
                               tolerance=ws.tolerance,
                               heading_tolerance=ws.heading_tolerance,
                               heading_gain=ws.heading_gain)
        route = Route(_clearance_map(self.circles, self.polygons, self.world.bounds_rect,
                                     tuple(q.start for q in self.robots)
                                     + tuple(q.goal for q in self.robots)),
                      r.goal, half_width(r.radius, r.footprint_array()))
        if not route.reachable[route.map.cell_of(*r.start)]:
            return NavigationTask(goal=r.goal)  # no route on the map: straight at the goal
        return RoutedNavigationTask(goal=r.goal, route=route)

    def first_station(self, robot_id: int) -> int:
        """Index of the station ``robot_id`` visits first: drawn from the seed, its own
        stream per robot (the workshop's random initial assignment)."""
        if self.workshop is None:
            raise ConfigError(field="workshop", problem="the scenario has no workshop",
                              path=self.source)
        rng = np.random.default_rng([self.seed, 3, self.robot(robot_id).id])
        return int(rng.integers(len(self.workshop.stations)))

    def link_edges(self) -> tuple[tuple[int, int], ...]:
        """Robot id pairs that carry a connectivity CBF (the formation's topology; edges
        to robots left out of a run, e.g. by ``unjam run --robots``, are dropped)."""
        if self.formation is None:
            return ()
        ids = {r.id for r in self.robots}
        return tuple((a, b) for a, b in self.formation.edges if a in ids and b in ids)

    def initial_pose(self, robot_id: int) -> FloatArray:
        """Start state [n]: ``[px, py]`` or ``[px, py, theta]``."""
        r = self.robot(robot_id)
        pose = [*r.start, r.heading][: self.model.n]
        return np.asarray(pose, dtype=np.float64)

    def make_model(self, robot_id: int) -> Model:
        """The motion model of ``robot_id``: its limits, the lag and seeded noise."""
        r = self.robot(robot_id)
        seed = int(np.random.SeedSequence([self.seed, 2, r.id]).generate_state(1)[0])
        act = Actuation(u_max=r.u_max, speed_max=r.v_max, lag_s=self.model.lag_s,
                        noise_std=self.model.noise_std, seed=seed)
        if self.model.kind == "holonomic":
            return HolonomicBase(act)
        return SingleIntegrator(act)

    def obstacles(self) -> Obstacles:
        """Every obstacle (and the workspace bounds) as the controller's value."""
        circles = np.array([[*c.center, c.radius] for c in self.circles], dtype=float)
        return Obstacles(
            circles=circles.reshape(-1, 3),
            polygons=tuple(Polygon(p.array()) for p in self.polygons),
            bounds=self.world.bounds_rect,
        )

    def with_options(self, *, shaping: bool | None = None, steps: int | None = None) -> Scenario:
        """The same scenario with shaping switched and/or another step limit."""
        out = self
        if shaping is not None:
            out = replace(out, controller=replace(out.controller, shaping=shaping))
        if steps is not None:
            if steps < 1:
                raise ConfigError(field="steps", problem="must be >= 1")
            out = replace(out, world=replace(out.world, steps=steps))
        return out


# --------------------------------------------------------------------------- loading
@functools.lru_cache(maxsize=8)
def _clearance_map(circles: tuple[CircleObstacle, ...], polygons: tuple[PolygonObstacle, ...],
                   bounds: tuple[float, float, float, float] | None,
                   points: tuple[Point, ...]) -> ClearanceMap:
    """The static map of a scenario, rasterised once for all its robots' routes."""
    obstacles = Obstacles(
        circles=np.array([[*c.center, c.radius] for c in circles], dtype=float).reshape(-1, 3),
        polygons=tuple(Polygon(p.array()) for p in polygons), bounds=bounds)
    params = RouteParams()
    return ClearanceMap(obstacles, ClearanceMap.extent_of(obstacles, points, params.margin_m),
                        params)


def list_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped in ``sim_backend/scenarios``."""
    root = resources.files(__package__).joinpath(SCENARIO_DIR)
    return tuple(sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml")))


def resolve(name_or_path: str | Path) -> Path:
    """A shipped scenario's name, or a path to a TOML file, as a path."""
    p = Path(name_or_path)
    bare = p.suffix != ".toml" and len(p.parts) == 1
    if bare:
        shipped = resources.files(__package__).joinpath(SCENARIO_DIR, f"{p.name}.toml")
        if shipped.is_file():
            return Path(str(shipped))
        if not p.is_file():
            known = ", ".join(list_scenarios())
            raise ConfigError(field="scenario", problem=f"no shipped scenario "
                              f"{str(name_or_path)!r} (known: {known}) and no such file")
    if not p.is_file():
        problem = "is a directory, not a TOML file" if p.is_dir() else "no such file"
        raise ConfigError(field="scenario", problem=problem, path=str(p))
    return p


def load_scenario(name_or_path: str | Path, seed: int | None = None) -> Scenario:
    """Load a shipped scenario by name (``sim_backend/scenarios/NAME.toml``) or a file.

    ``seed`` overrides the file's ``world.seed`` for the random generators.
    """
    path = resolve(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(field="scenario", problem=f"cannot read: {exc}", path=str(path)) from exc
    return parse_scenario(text, source=str(path), seed=seed)


def parse_scenario(text: str, *, source: str = "<string>", seed: int | None = None) -> Scenario:
    """Parse scenario TOML ``text``; ``source`` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(field="<toml>", problem=f"not valid TOML: {exc}", path=source) from exc
    default_name = Path(source).stem if source != "<string>" else "scenario"
    return _Parser(source).scenario(_Table(data, "", source), default_name, seed)


# ------------------------------------------------------------------- table reading
_MISSING: Any = object()


class _Table:
    """A TOML table being read: knows its dotted path, flags keys never read."""

    def __init__(self, data: Mapping[str, Any], where: str, source: str) -> None:
        self.data = data
        self.where = where
        self.source = source
        self.used: set[str] = set()

    def path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, key: str, problem: str) -> NoReturn:
        raise ConfigError(field=self.path(key), problem=problem, path=self.source)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        if key not in self.data:
            if default is _MISSING:
                self.fail(key, "is required")
            return default
        self.used.add(key)
        return self.data[key]

    def number(self, key: str, default: Any = _MISSING, *, gt: float | None = None,
               ge: float | None = None) -> float:
        v = self.raw(key, default)
        return self.check_number(key, v, gt=gt, ge=ge)

    def check_number(self, key: str, v: Any, *, gt: float | None = None,
                     ge: float | None = None) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(key, f"must be a number, got {_kind(v)}")
        f = float(v)
        if not math.isfinite(f):
            self.fail(key, "must be a finite number")
        if gt is not None and not f > gt:
            self.fail(key, f"must be > {gt:g}, got {f:g}")
        if ge is not None and not f >= ge:
            self.fail(key, f"must be >= {ge:g}, got {f:g}")
        return f

    def integer(self, key: str, default: Any = _MISSING, *, ge: int | None = None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"must be an integer, got {_kind(v)}")
        if ge is not None and v < ge:
            self.fail(key, f"must be >= {ge}, got {v}")
        return int(v)

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"must be true or false, got {_kind(v)}")
        return v

    def string(self, key: str, default: Any = _MISSING, *,
               choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            self.fail(key, f"must be a string, got {_kind(v)}")
        if choices is not None and v not in choices:
            self.fail(key, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def numbers(self, key: str, default: Any = _MISSING, *, length: int | None = None,
                gt: float | None = None) -> tuple[float, ...]:
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return typing.cast(tuple[float, ...], v)
        if not isinstance(v, list) or not v:
            self.fail(key, f"must be a non-empty list of numbers, got {_kind(v)}")
        if length is not None and len(v) != length:
            self.fail(key, f"must have {length} numbers, got {len(v)}")
        return tuple(self.check_number(f"{key}[{i}]", x, gt=gt) for i, x in enumerate(v))

    def point(self, key: str, default: Any = _MISSING) -> Point:
        v = self.numbers(key, default, length=2)
        return (v[0], v[1])

    def points(self, key: str, *, at_least: int = 1) -> tuple[Point, ...]:
        v = self.raw(key)
        if not isinstance(v, list) or len(v) < at_least:
            self.fail(key, f"must be a list of at least {at_least} [x, y] points")
        out = []
        for i, p in enumerate(v):
            if not isinstance(p, list) or len(p) != 2:
                self.fail(f"{key}[{i}]", f"must be an [x, y] pair, got {_kind(p)}")
            out.append((self.check_number(f"{key}[{i}][0]", p[0]),
                        self.check_number(f"{key}[{i}][1]", p[1])))
        return tuple(out)

    def rect(self, key: str, default: Any = _MISSING) -> tuple[Point, Point] | None:
        if not self.has(key) and default is not _MISSING:
            return typing.cast("tuple[Point, Point] | None", default)
        corners = self.points(key, at_least=2)
        if len(corners) != 2:
            self.fail(key, "must be [[xmin, ymin], [xmax, ymax]]")
        (x0, y0), (x1, y1) = corners
        if not (x0 < x1 and y0 < y1):
            self.fail(key, "lower-left corner must lie below and left of the upper-right one")
        return corners[0], corners[1]

    def table(self, key: str) -> _Table | None:
        v = self.raw(key, None)
        if v is None:
            return None
        if not isinstance(v, dict):
            self.fail(key, f"must be a table, got {_kind(v)}")
        return _Table(v, self.path(key), self.source)

    def tables(self, key: str) -> Iterator[tuple[int, _Table]]:
        v = self.raw(key, [])
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            self.fail(key, "must be an array of tables ([[...]])")
        for i, t in enumerate(v):
            yield i, _Table(t, f"{self.path(key)}[{i}]", self.source)

    def done(self, hint: str = "") -> None:
        for key in self.data:
            if key not in self.used:
                self.fail(key, f"unknown key{hint}")


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int | float):
        return f"the number {v}"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


# ------------------------------------------------------------------------- parsing
_CONTROLLER_HINTS = typing.get_type_hints(ControllerConfig)
_PER_KIND_NAMES = tuple(f.name for f in fields(PerKind))


@dataclass(frozen=True, kw_only=True, slots=True)
class _Shape:
    radius: float
    footprint: tuple[Point, ...] | None


class _Parser:
    def __init__(self, source: str) -> None:
        self.source = source

    def scenario(self, top: _Table, default_name: str, seed: int | None) -> Scenario:
        name = top.string("name", default_name)
        description = top.string("description", "")
        world_t = top.table("world")
        if world_t is None:
            top.fail("world", "is required")
        world, file_seed = self.world(world_t)
        seed = file_seed if seed is None else seed
        controller = self.controller(top.table("controller"), world.dt)
        model = self.model(top.table("model"))
        circles: list[CircleObstacle] = []
        polygons: list[PolygonObstacle] = []
        obstacles_t = top.table("obstacles")
        if obstacles_t is not None:
            circles = [self.circle(t) for _, t in obstacles_t.tables("circle")]
            polygons = [self.polygon(t) for _, t in obstacles_t.tables("polygon")]
            obstacles_t.done(" (obstacles has 'circle' and 'polygon' arrays)")
        default_shape = _Shape(radius=controller.body.radius, footprint=_footprint_tuple(
            controller.body))
        workshop_t = top.table("workshop")
        workshop = None if workshop_t is None else self.workshop(workshop_t)
        formation_t = top.table("formation")
        if workshop_t is not None and formation_t is not None:
            top.fail("formation", "give [formation] or [workshop], not both")
        robots = [self.robot(t, i, controller, model, default_shape,
                             goal_required=workshop is None)
                  for i, t in top.tables("robots")]
        labels = [f"robots[{i}]" for i in range(len(robots))]
        generate_t = top.table("generate")
        if generate_t is not None:
            robots_t = generate_t.table("robots")
            if robots_t is not None:
                made = self.generate_robots(robots_t, robots, circles, polygons, controller,
                                            model, default_shape, seed)
                labels += [f"generate.robots (robot {r.id})" for r in made]
                robots += made
            obs_t = generate_t.table("obstacles")
            if obs_t is not None:
                circles += self.generate_obstacles(obs_t, circles, polygons, robots, seed)
            generate_t.done(" (generate has 'robots' and 'obstacles' tables)")
        top.done()
        if not robots:
            top.fail("robots", "the scenario has no robots ([[robots]] or [generate.robots])")
        self.check_layout(robots, labels, circles, polygons, world)
        formation = None if formation_t is None else self.formation(formation_t, robots)
        if formation is not None:
            self.check_edge_lengths(formation, robots, labels, controller)
        return Scenario(name=name, source=self.source, seed=seed, description=description,
                        world=world, controller=controller, model=model,
                        circles=tuple(circles), polygons=tuple(polygons), robots=tuple(robots),
                        formation=formation, workshop=workshop)

    # -- tables ----------------------------------------------------------------------
    def world(self, t: _Table) -> tuple[World, int]:
        bounds = t.rect("bounds", None)
        dt = t.number("dt", gt=0.0)
        steps = t.integer("steps", ge=1)
        seed = t.integer("seed", 0, ge=0)
        t.done()
        return World(bounds=bounds, dt=dt, steps=steps), seed

    def controller(self, t: _Table | None, dt: float) -> ControllerConfig:
        kwargs: dict[str, Any] = {"dt": dt}
        if t is not None:
            for f in fields(ControllerConfig):
                if t.has(f.name):
                    kwargs[f.name] = self.controller_field(t, f.name)
            t.done(" (not a ControllerConfig field)")
        try:
            return ControllerConfig(**kwargs)
        except ConfigError as exc:
            raise exc.in_file(self.source, "controller") from None

    def controller_field(self, t: _Table, name: str) -> Any:
        hint = _CONTROLLER_HINTS[name]
        if isinstance(hint, types.UnionType) and type(None) in typing.get_args(hint):
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
        if hint is bool:
            return t.boolean(name)
        if hint is int:
            return t.integer(name)
        if hint is float:
            return t.number(name)
        if typing.get_origin(hint) is tuple:
            return t.numbers(name)
        if hint is PerKind:
            return self.per_kind(t, name)
        if hint is RobotBody:
            sub = t.table(name)
            assert sub is not None
            shape = self.shape(sub, None)
            sub.done()
            fp = None if shape.footprint is None else Polygon(np.asarray(shape.footprint))
            return RobotBody(radius=shape.radius, footprint=fp)
        t.fail(name, f"cannot be set from a scenario file (type {hint})")

    def per_kind(self, t: _Table, name: str) -> PerKind:
        default = getattr(ControllerConfig(), name)
        v = t.raw(name)
        if not isinstance(v, dict):
            x = t.check_number(name, v)
            return PerKind(**{k: x for k in _PER_KIND_NAMES})
        sub = _Table(v, t.path(name), self.source)
        values = {k: sub.number(k, getattr(default, k)) for k in _PER_KIND_NAMES}
        sub.done(f" (kinds: {', '.join(_PER_KIND_NAMES)})")
        return PerKind(**values)

    def model(self, t: _Table | None) -> ModelSpec:
        if t is None:
            return ModelSpec()
        kind = t.string("kind", "integrator", choices=tuple(MODEL_DIMS))
        lag = t.number("lag_s", 0.0, ge=0.0)
        noise = t.number("noise_std", 0.0, ge=0.0)
        t.done()
        return ModelSpec(kind=typing.cast(ModelKind, kind), lag_s=lag, noise_std=noise)

    def circle(self, t: _Table) -> CircleObstacle:
        c = CircleObstacle(center=t.point("center"), radius=t.number("radius", gt=0.0))
        t.done()
        return c

    def polygon(self, t: _Table) -> PolygonObstacle:
        verts = self.simple_polygon(t, "vertices")
        t.done()
        return PolygonObstacle(vertices=verts)

    def simple_polygon(self, t: _Table, key: str) -> tuple[Point, ...]:
        verts = t.points(key, at_least=3)
        arr = np.asarray(verts, dtype=np.float64)
        if not geometry.is_simple(arr):
            t.fail(key, "polygon edges cross (it must be simple)")
        area = geometry.signed_area(arr)
        if abs(area) < 1e-12:
            t.fail(key, "polygon has zero area")
        return verts if area > 0 else tuple(reversed(verts))

    def shape(self, t: _Table, default: _Shape | None) -> _Shape:
        if t.has("radius") and t.has("footprint"):
            t.fail("footprint", "give radius or footprint, not both")
        if t.has("footprint"):
            fp = self.simple_polygon(t, "footprint")
            return _Shape(radius=geometry.bounding_radius(np.asarray(fp)), footprint=fp)
        if t.has("radius") or default is None:
            return _Shape(radius=t.number("radius", gt=0.0), footprint=None)
        return default

    def limits(self, t: _Table, controller: ControllerConfig,
               model: ModelSpec) -> tuple[float, tuple[float, ...] | None]:
        v_max = t.number("v_max", controller.v_max, gt=0.0)
        u_max = controller.u_max
        if t.has("u_max"):
            u_max = t.numbers("u_max", length=model.n, gt=0.0)
        elif u_max is not None and len(u_max) != model.n:
            t.fail("u_max", f"controller.u_max has {len(u_max)} bounds but the "
                   f"{model.kind} model has {model.n} inputs")
        return v_max, u_max

    def robot(self, t: _Table, index: int, controller: ControllerConfig, model: ModelSpec,
              default: _Shape, *, goal_required: bool = True) -> RobotSpec:
        shape = self.shape(t, default)
        v_max, u_max = self.limits(t, controller, model)
        start = t.point("start")
        spec = RobotSpec(
            id=t.integer("id", index, ge=0), radius=shape.radius, footprint=shape.footprint,
            start=start, heading=t.number("heading", 0.0),
            goal=t.point("goal", _MISSING if goal_required else start),
            v_max=v_max, u_max=u_max,
        )
        t.done()
        self.check_robot_config(spec, controller, t.where)
        return spec

    def check_robot_config(self, spec: RobotSpec, controller: ControllerConfig,
                           where: str) -> None:
        try:
            replace(controller, body=spec.body, v_max=spec.v_max, u_max=spec.u_max)
        except ConfigError as exc:
            raise exc.in_file(self.source, where) from None

    # -- task tables -----------------------------------------------------------------
    def formation(self, t: _Table, robots: list[RobotSpec]) -> FormationSpec:
        ids = {r.id for r in robots}
        leader = t.integer("leader", ge=0)
        if leader not in ids:
            t.fail("leader", f"no robot with id {leader}")
        raw = t.raw("edges")
        if not isinstance(raw, list) or not raw:
            t.fail("edges", "must be a non-empty list of [i, j] robot id pairs")
        edges: list[tuple[int, int]] = []
        for k, e in enumerate(raw):
            key = f"edges[{k}]"
            if (not isinstance(e, list) or len(e) != 2
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in e)):
                t.fail(key, f"must be an [i, j] pair of robot ids, got {_kind(e)}")
            a, b = sorted(e)
            if a == b:
                t.fail(key, f"joins robot {a} to itself")
            for v in (a, b):
                if v not in ids:
                    t.fail(key, f"no robot with id {v}")
            if (a, b) in edges:
                t.fail(key, f"edge [{a}, {b}] is listed twice")
            edges.append((a, b))
        tolerance = t.number("tolerance", 0.05, gt=0.0)
        t.done(" (formation has leader, edges, tolerance)")
        reached = {leader}
        frontier = [leader]
        while frontier:
            i = frontier.pop()
            for a, b in edges:
                for u, v in ((a, b), (b, a)):
                    if u == i and v not in reached:
                        reached.add(v)
                        frontier.append(v)
        if reached != ids:
            missing = sorted(ids - reached)
            t.fail("edges", f"the topology must connect every robot to the leader "
                   f"(not reached: {missing})")
        return FormationSpec(leader=leader, edges=tuple(edges), tolerance=tolerance)

    def workshop(self, t: _Table) -> WorkshopSpec:
        stations: list[Station] = []
        for _, sub in t.tables("stations"):
            name = sub.string("name")
            if any(s.name == name for s in stations):
                sub.fail("name", f"station {name!r} is listed twice")
            stations.append(Station(name=name, center=sub.point("center"),
                                    radius=sub.number("radius", gt=0.0)))
            sub.done(" (a station has name, center, radius)")
        if not stations:
            t.fail("stations", "the workshop needs at least one [[workshop.stations]]")
        by_name = {s.name: s for s in stations}
        if t.has("order"):
            order = t.raw("order")
            if not isinstance(order, list) or not order or not all(
                    isinstance(o, str) for o in order):
                t.fail("order", "must be a non-empty list of station names")
            for o in order:
                if o not in by_name:
                    t.fail("order", f"no station named {o!r} (known: {', '.join(by_name)})")
            stations = [by_name[o] for o in order]
        # A visit ends where the next begins: the same station twice in a row (or a
        # one-station tour) would be "visited" again at once, every cycle, standing still.
        key = "order" if t.has("order") else "stations"
        if len(stations) < 2:
            t.fail(key, "a tour needs at least 2 stations (one station would be visited "
                   "again every cycle without moving)")
        for k, here in enumerate(stations):
            after = stations[(k + 1) % len(stations)]
            if after.name == here.name:
                where = "at the end and the start (the tour wraps around)" if (
                    k == len(stations) - 1) else f"at positions {k} and {k + 1}"
                t.fail(key, f"station {here.name!r} comes twice in a row {where}; a visit "
                       "must lead to another station")
        spec = WorkshopSpec(
            stations=tuple(stations), tolerance=t.number("tolerance", 0.05, gt=0.0),
            heading_tolerance=t.number("heading_tolerance", 0.1, gt=0.0),
            heading_gain=t.number("heading_gain", 0.8, gt=0.0),
        )
        t.done(" (workshop has stations, order, tolerance, heading_tolerance, heading_gain)")
        return spec

    def check_edge_lengths(self, formation: FormationSpec, robots: list[RobotSpec],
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
                        field=f"formation.edges[{k}]", path=self.source,
                        problem=f"robots {a} and {b} are {d:.3g} m apart at their "
                                f"{which}s ({la}.{which}, {lb}.{which}), more than "
                                f"controller.R_c = {R_c:g} m: {what}")  # fmt: skip

    # -- generators ------------------------------------------------------------------
    def generate_robots(self, t: _Table, existing: list[RobotSpec],
                        circles: list[CircleObstacle], polygons: list[PolygonObstacle],
                        controller: ControllerConfig, model: ModelSpec, default: _Shape,
                        seed: int) -> list[RobotSpec]:
        layout = t.string("layout", choices=("circle", "random"))
        count = t.integer("count", ge=1)
        shapes = self.bodies(t, default)
        v_max, u_max = self.limits(t, controller, model)
        first_id = max((r.id for r in existing), default=-1) + 1
        rng = np.random.default_rng([seed, 0])
        starts: list[Point]
        goals: list[Point]
        headings = [0.0] * count
        if layout == "circle":
            center = t.point("center", (0.0, 0.0))
            radius = t.number("circle_radius", gt=0.0)
            phase = math.radians(t.number("phase_deg", 0.0))
            t.string("goals", "antipodal", choices=("antipodal",))
            headings = [t.number("heading", 0.0)] * count
            angles = phase + 2.0 * math.pi * np.arange(count) / count
            starts = [(center[0] + radius * math.cos(a), center[1] + radius * math.sin(a))
                      for a in angles]
            goals = [(2 * center[0] - s[0], 2 * center[1] - s[1]) for s in starts]
            t.done(" (for layout 'circle')")
        else:
            region = t.rect("region")
            assert region is not None
            gap = t.number("min_gap", 0.0, ge=0.0)
            random_heading = t.boolean("random_heading", False)
            radii = [shapes[i % len(shapes)].radius for i in range(count)]
            t.done(" (for layout 'random')")
            starts = self.sample_discs(t, "count", rng, region, radii, gap, circles, polygons)
            goals = self.sample_discs(t, "count", rng, region, radii, gap, circles, polygons)
            if random_heading:
                headings = [float(h) for h in rng.uniform(-math.pi, math.pi, size=count)]
        out = []
        for i in range(count):
            shape = shapes[i % len(shapes)]
            spec = RobotSpec(id=first_id + i, radius=shape.radius, footprint=shape.footprint,
                             start=starts[i], heading=headings[i], goal=goals[i],
                             v_max=v_max, u_max=u_max)
            self.check_robot_config(spec, controller, t.where)
            out.append(spec)
        return out

    def bodies(self, t: _Table, default: _Shape) -> list[_Shape]:
        if t.has("bodies"):
            if t.has("radius") or t.has("footprint"):
                t.fail("bodies", "give bodies or radius/footprint, not both")
            shapes = []
            for _, sub in t.tables("bodies"):
                shapes.append(self.shape(sub, None))
                sub.done()
            if not shapes:
                t.fail("bodies", "must list at least one body")
            return shapes
        return [self.shape(t, default)]

    def sample_discs(self, t: _Table, key: str, rng: np.random.Generator,
                     region: tuple[Point, Point], radii: list[float], gap: float,
                     circles: list[CircleObstacle],
                     polygons: list[PolygonObstacle]) -> list[Point]:
        """Disc centres in ``region``, pairwise and to obstacles at least ``gap`` apart."""
        (x0, y0), (x1, y1) = region
        placed: list[Point] = []
        placed_r: list[float] = []
        budget = _GEN_ATTEMPTS_PER_ITEM * len(radii)
        for r in radii:
            while True:
                budget -= 1
                if budget < 0:
                    t.fail(key, f"could not place {len(radii)} robots {gap:g} m apart in the "
                           "region after many tries (fewer robots, a smaller gap or a "
                           "larger region)")
                p = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
                if _disc_clear(p, r, gap, placed, placed_r, circles, polygons):
                    placed.append(p)
                    placed_r.append(r)
                    break
        return placed

    def generate_obstacles(self, t: _Table, circles: list[CircleObstacle],
                           polygons: list[PolygonObstacle], robots: list[RobotSpec],
                           seed: int) -> list[CircleObstacle]:
        count = t.integer("count", ge=1)
        radius = t.number("radius", gt=0.0)
        region = t.rect("region")
        assert region is not None
        gap = t.number("min_gap", 0.0, ge=0.0)
        robot_gap = t.number("robot_gap", gap, ge=0.0)
        t.done()
        rng = np.random.default_rng([seed, 1])
        keep_out = [(r.start, r.radius) for r in robots] + [(r.goal, r.radius) for r in robots]
        (x0, y0), (x1, y1) = region
        placed_c: list[Point] = [c.center for c in circles]
        placed_r: list[float] = [c.radius for c in circles]
        out: list[CircleObstacle] = []
        budget = _GEN_ATTEMPTS_PER_ITEM * count
        while len(out) < count:
            budget -= 1
            if budget < 0:
                t.fail("count", f"could not place {count} obstacles {gap:g} m apart in the "
                       "region after many tries (fewer obstacles, a smaller gap or a larger "
                       "region)")
            c = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
            if not _disc_clear(c, radius, gap, placed_c, placed_r, [], polygons):
                continue
            if any(math.dist(c, p) - radius - r < robot_gap for p, r in keep_out):
                continue
            placed_c.append(c)
            placed_r.append(radius)
            out.append(CircleObstacle(center=c, radius=radius))
        return out

    # -- consistency -----------------------------------------------------------------
    def check_layout(self, robots: list[RobotSpec], labels: list[str],
                     circles: list[CircleObstacle], polygons: list[PolygonObstacle],
                     world: World) -> None:
        ids: dict[int, int] = {}
        for i, r in enumerate(robots):
            if r.id in ids:
                raise ConfigError(field=f"{labels[i]}.id", path=self.source,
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
                        raise ConfigError(field=field, path=self.source,
                                          problem=f"{list(p)} puts the robot outside "
                                                  "world.bounds")
                pose = (p[0], p[1], r.heading if which == "start" else 0.0)
                for j, c in enumerate(circles):
                    if _robot_circle_gap(r, pose, c) < 0:
                        raise ConfigError(field=field, path=self.source,
                                          problem=f"{list(p)} overlaps obstacle circle {j}")
                for j, poly in enumerate(polygons):
                    if _robot_polygon_gap(r, pose, poly.array()) < 0:
                        raise ConfigError(field=field, path=self.source,
                                          problem=f"{list(p)} overlaps obstacle polygon {j}")
                for k in range(i):
                    other = robots[k]
                    q: Point = getattr(other, which)
                    if math.dist(p, q) >= r.radius + other.radius:
                        continue
                    pose_k = (q[0], q[1], other.heading if which == "start" else 0.0)
                    if _robots_gap(r, pose, other, pose_k) < 0:
                        raise ConfigError(field=field, path=self.source,
                                          problem=f"{list(p)} overlaps the {which} of robot "
                                                  f"{other.id}")


# ------------------------------------------------------------------------- helpers
def _footprint_tuple(body: RobotBody) -> tuple[Point, ...] | None:
    if body.footprint is None:
        return None
    return tuple((float(x), float(y)) for x, y in body.footprint.vertices)


def _disc_clear(p: Point, r: float, gap: float, centres: list[Point], radii: list[float],
                circles: list[CircleObstacle], polygons: list[PolygonObstacle]) -> bool:
    for c, rc in zip(centres, radii, strict=True):
        if math.dist(p, c) - r - rc < gap:
            return False
    for o in circles:
        if math.dist(p, o.center) - r - o.radius < gap:
            return False
    pt = np.array([p], dtype=np.float64)
    return all(float(geometry.signed_distance(pt, poly.array())[0]) - r >= gap
               for poly in polygons)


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
