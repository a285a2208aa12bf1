"""The layout families of the stress suite: each draws a :class:`Plan` from a generator.

Sizes are in units of the fleet's largest bounding radius ``R`` (0.2 m for the disc
robots) where the issue gives them in robot radii. Every family keeps starts and goals
out of the places other robots must pass (the crossing of a junction, the mouth of a
corridor, the space in front of a door), so that where a single robot can reach its
goal, an order of moves exists that brings every robot to its goal: a robot waiting
in a hall, a room or the depth of an arm lets the others by.

- ``junction``: a T or a four-way crossing of corridors ``2.5 R`` to ``6 R`` wide, arms
  3-4.5 m long ending at the world bounds; 2-8 robots queue in the arms (slots
  ``2 R + 0.3 m`` apart from 0.4 m outside the crossing) and each goes to a slot of
  another arm. Corridors narrower than ``4 R + 0.2 m`` are single-lane: robots sit on
  the centre line; wider ones place them at random across.
- ``corridor``: a corridor ``2.2 R`` to ``6 R`` wide and 3-7 m long between two halls,
  half of them with one or two bays (side pockets one robot fits in). Swaps (two thirds):
  2-6 robots from both halls or from inside the corridor, each to the opposite hall.
  Overtaking (one third): 2-4 robots queue in the corridor and go to the far hall, the
  one in front at 25-50% of the others' speed.
- ``rooms``: two or three rooms (2.5-4 m square-ish) in a row, each wall with one or two
  doorways ``1.8 R`` to ``6 R`` wide; 2-8 robots each go to another room. A doorway
  narrower than the robot makes some layouts infeasible, as it would in a building.
- ``dense``: 0-20 random circular obstacles (radius 0.2-0.5 m, surfaces 0.3-0.8 m
  apart) in a square of 1.5-4 m^2 per robot, then 10-40 robots with random starts and
  goals among them (the parser's ``random`` layout, 0.2 m from each other and from the
  obstacles); gaps between obstacles narrower than a robot can seal a start or a goal
  off.
- ``symmetric``: 2-16 robots on a circle (radius 1.5-4 m, or more so neighbours keep
  0.3 m) swap to the antipodes (the parser's ``circle`` layout), half of the layouts
  with a circular obstacle at the centre.
- ``polygonal``: one of the five layouts above, drawn for the ``polygons`` fleet
  (triangles and rectangles on the holonomic base); dense fields hold 10-20 of them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .layout import DISCS, POLYGONS, Fleet, Plan, PlannedRobot, Point, Rect

Rng = np.random.Generator
Generator = Callable[[Rng, Fleet], Plan]

GAP_M = 0.2
"""Smallest surface gap [m] between two starts or two goals (bounding discs)."""
WALL_MARGIN_M = 0.1
"""Smallest gap [m] from a start or goal to a wall or the bounds."""
_ATTEMPTS = 2_000


class _Placer:
    """Draws non-overlapping discs in rectangles, away from keep-out rectangles."""

    def __init__(self, rng: Rng, keep_out: Sequence[Rect] = (), *, gap: float = GAP_M,
                 margin: float = WALL_MARGIN_M) -> None:
        self.rng = rng
        self.keep_out = tuple(keep_out)
        self.gap = gap
        self.margin = margin
        self.placed: list[tuple[Point, float]] = []

    def fits(self, p: Point, r: float) -> bool:
        if any(math.dist(p, q) < r + rq + self.gap for q, rq in self.placed):
            return False
        return not any(_disc_hits_rect(p, r, k) for k in self.keep_out)

    def take(self, p: Point, r: float) -> Point:
        self.placed.append((p, r))
        return p

    def sample(self, region: Rect, r: float) -> Point:
        x0, y0, x1, y1 = region
        m = r + self.margin
        if x1 - x0 < 2 * m or y1 - y0 < 2 * m:
            raise ValueError(f"region {region} is too small for a disc of radius {r:g}")
        for _ in range(_ATTEMPTS):
            p = (float(self.rng.uniform(x0 + m, x1 - m)), float(self.rng.uniform(y0 + m, y1 - m)))
            if self.fits(p, r):
                return self.take(p, r)
        raise ValueError(f"no room for another disc of radius {r:g} in {region}")


def _disc_hits_rect(p: Point, r: float, rect: Rect) -> bool:
    x0, y0, x1, y1 = rect
    dx = max(x0 - p[0], 0.0, p[0] - x1)
    dy = max(y0 - p[1], 0.0, p[1] - y1)
    return math.hypot(dx, dy) < r


def _heading(rng: Rng, fleet: Fleet) -> float:
    return float(rng.uniform(-math.pi, math.pi)) if fleet.holonomic else 0.0


def _lateral(rng: Rng, half_width: float, r: float) -> float:
    """Across-corridor offset [m]: 0 in a single-lane corridor (narrower than two robots
    and 0.2 m), else uniform within the corridor."""
    room = half_width - r - WALL_MARGIN_M / 2
    if 2 * half_width < 4 * r + 0.2 or room <= 0:
        return 0.0
    return float(rng.uniform(-room, room))


# ------------------------------------------------------------------------- junction
def junction(rng: Rng, fleet: Fleet) -> Plan:
    R = fleet.size
    cross = bool(rng.random() < 0.5)
    w = float(rng.uniform(2.5, 6.0)) * R
    h = w / 2
    E = h + float(rng.uniform(3.0, 4.5))
    arms: dict[str, Point] = {"E": (1.0, 0.0), "W": (-1.0, 0.0), "S": (0.0, -1.0)}
    walls: list[Rect] = [(-E, -E, -h, -h), (h, -E, E, -h)]
    if cross:
        arms["N"] = (0.0, 1.0)
        walls += [(-E, h, -h, E), (h, h, E, E)]
    bounds = ((-E, -E), (E, E if cross else h))
    spacing = 2 * R + 0.3
    depths = list(np.arange(h + R + 0.4, E - R - WALL_MARGIN_M, spacing))
    n = int(rng.integers(2, 9))
    for _ in range(_ATTEMPTS):
        robots = _junction_robots(rng, fleet, n, arms, depths, h)
        if robots is not None:
            break
    else:
        raise ValueError(f"cannot place {n} robots in the arms")
    kind = "four-way" if cross else "T"
    return Plan(kind=f"junction-{'cross' if cross else 't'}", walled=True, bounds=bounds,
                summary=f"{kind} junction of {w:.2f} m corridors ({w / R:.1f} robot radii), "
                        f"{n} robots from the arms to other arms",
                walls=tuple(walls), robots=tuple(robots))


# ------------------------------------------------------------------------- corridor
def corridor(rng: Rng, fleet: Fleet) -> Plan:
    R = fleet.size
    w = float(rng.uniform(2.2, 6.0)) * R
    h = w / 2
    Lc = float(rng.uniform(3.0, 7.0))
    c = Lc / 2
    hall = float(rng.uniform(2.0, 3.0))
    overtake = bool(rng.random() < 1 / 3)
    bays: list[tuple[int, float, float, float]] = []  # side, x centre, width, depth
    if rng.random() < 0.5:
        for _ in range(int(rng.integers(1, 3))):
            side = 1 if rng.random() < 0.5 else -1
            bw = 2 * R + float(rng.uniform(0.3, 0.8))
            bd = 2 * R + float(rng.uniform(0.1, 0.3))
            lo, hi = -c + bw / 2 + 0.5, c - bw / 2 - 0.5
            if hi <= lo:
                continue
            xb = float(rng.uniform(lo, hi))
            if all(s != side or abs(xb - x) > (bw + b) / 2 + 0.3 for s, x, b, _ in bays):
                bays.append((side, xb, bw, bd))
    deepest = max((bd for *_, bd in bays), default=0.0)
    H = max(float(rng.uniform(1.25, 1.75)), h + deepest + 0.3, h + 0.5)
    walls: list[Rect] = []
    for side in (1, -1):
        cuts = sorted((x - b / 2, x + b / 2, d) for s, x, b, d in bays if s == side)
        a = -c
        for b0, b1, d in cuts:
            walls.append(_side_rect(side, a, b0, h, H))
            walls.append(_side_rect(side, b0, b1, h + d, H))
            a = b1
        walls.append(_side_rect(side, a, c, h, H))
    bounds = ((-c - hall, -H), (c + hall, H))
    left: Rect = (-c - hall, -H, -c, H)
    right: Rect = (c, -H, c + hall, H)
    mouth = 2 * R + 0.3
    keep_out = [(-c - mouth, -h - R, -c, h + R), (c, -h - R, c + mouth, h + R)]
    starts, goals = _Placer(rng, keep_out), _Placer(rng, keep_out)
    spacing = 2 * R + 0.3
    robots: list[PlannedRobot] = []
    if overtake:
        n = int(rng.integers(2, 5))
        xs = [float(x) for x in np.arange(-c + R + 0.2, c - R - 0.2, spacing)][:n]
        n = len(xs)
        slow = float(rng.uniform(0.25, 0.5))
        for k, x in enumerate(xs):
            body = fleet.draw(rng)
            start = starts.take((x, _lateral(rng, h, body.radius)), body.radius)
            goal = goals.sample(right, body.radius)
            v = fleet.v_max * slow if k == n - 1 else None
            robots.append(PlannedRobot(start=start, goal=goal, body=body, v_max=v,
                                       heading=_heading(rng, fleet)))
        what = f"{n} robots overtaking, the front one at {slow:.0%} speed"
    else:
        n = int(rng.integers(2, 7))
        n_left = int(rng.integers(1, n))
        inside = {1: [float(x) for x in np.arange(-c + R + 0.2, -R - 0.2, spacing)],
                  -1: [float(x) for x in np.arange(c - R - 0.2, R + 0.2, -spacing)]}
        for k in range(n):
            body = fleet.draw(rng)
            heading_right = 1 if k < n_left else -1
            slots = inside[heading_right]
            if slots and rng.random() < 0.5:
                start = starts.take((slots.pop(0), _lateral(rng, h, body.radius)),
                                    body.radius)
            else:
                start = starts.sample(left if heading_right == 1 else right, body.radius)
            goal = goals.sample(right if heading_right == 1 else left, body.radius)
            robots.append(PlannedRobot(start=start, goal=goal, body=body,
                                       heading=_heading(rng, fleet)))
        what = f"{n} robots swapping ({n_left} left to right)"
    bay_text = f", {len(bays)} bay{'s' if len(bays) > 1 else ''}" if bays else ", no bays"
    return Plan(kind="corridor-overtake" if overtake else "corridor-swap", walled=True,
                bounds=bounds, walls=tuple(walls), robots=tuple(robots),
                summary=f"{Lc:.1f} m corridor {w:.2f} m wide ({w / R:.1f} robot radii)"
                        f"{bay_text}, {what}")


def _junction_robots(rng: Rng, fleet: Fleet, n: int, arms: dict[str, Point],
                     depths: list[float], h: float) -> list[PlannedRobot] | None:
    """``n`` robots in arm slots, each with a goal slot in another arm (``None`` when the
    draw leaves a robot no free goal slot outside its own arm)."""
    names = list(arms)
    start_slots = {a: list(depths) for a in names}
    goal_slots = {a: list(depths) for a in names}

    def at(arm: str, depth: float, lateral: float) -> Point:
        ux, uy = arms[arm]
        return (ux * depth - uy * lateral, uy * depth + ux * lateral)

    robots = []
    for _ in range(n):
        body = fleet.draw(rng)
        open_arms = [a for a in names if start_slots[a]]
        arm = open_arms[int(rng.integers(len(open_arms)))]
        start = at(arm, start_slots[arm].pop(0), _lateral(rng, h, body.radius))
        targets = [a for a in names if a != arm and goal_slots[a]]
        if not targets:
            return None
        target = targets[int(rng.integers(len(targets)))]
        slots = goal_slots[target]
        depth = slots.pop(int(rng.integers(len(slots))))
        goal = at(target, depth, _lateral(rng, h, body.radius))
        robots.append(PlannedRobot(start=start, goal=goal, body=body,
                                   heading=_heading(rng, fleet), via=((0.0, 0.0),)))
    return robots


def _side_rect(side: int, x0: float, x1: float, inner: float, outer: float) -> Rect:
    """A wall block over ``[x0, x1]`` from ``inner`` to ``outer`` off the axis on
    ``side`` (+1 above, -1 below)."""
    return (x0, inner, x1, outer) if side > 0 else (x0, -outer, x1, -inner)


# ---------------------------------------------------------------------------- rooms
def rooms(rng: Rng, fleet: Fleet) -> Plan:
    R = fleet.size
    count = 2 if rng.random() < 0.5 else 3
    widths = [float(rng.uniform(2.5, 4.0)) for _ in range(count)]
    H = float(rng.uniform(2.5, 4.0))
    t = 0.15
    spans: list[Rect] = []
    x = 0.0
    for k, wr in enumerate(widths):
        spans.append((x, 0.0, x + wr, H))
        x += wr + (t if k < count - 1 else 0.0)
    walls: list[Rect] = []
    doors: list[list[Point]] = []      # door centres per interior wall
    keep_out: list[Rect] = []
    door_widths: list[float] = []
    reach = 2 * R + 0.3
    for k in range(count - 1):
        wx0, wx1 = spans[k][2], spans[k + 1][0]
        intervals = _door_intervals(rng, R, H, 1 if rng.random() < 0.5 else 2)
        y = 0.0
        centres = []
        for d0, d1 in intervals:
            walls.append((wx0, y, wx1, d0))
            y = d1
            centres.append(((wx0 + wx1) / 2, (d0 + d1) / 2))
            keep_out.append((wx0 - reach, d0 - R, wx1 + reach, d1 + R))
            door_widths.append(d1 - d0)
        walls.append((wx0, y, wx1, H))
        doors.append(centres)
    n = int(rng.integers(2, 9))
    starts, goals = _Placer(rng, keep_out), _Placer(rng, keep_out)
    robots = []
    for _ in range(n):
        body = fleet.draw(rng)
        a, start = _in_some_room(rng, starts, spans, range(count), body.radius)
        b, goal = _in_some_room(rng, goals, spans, [k for k in range(count) if k != a],
                                body.radius)
        lo, hi = min(a, b), max(a, b)
        crossed = doors[lo:hi] if a < b else doors[lo:hi][::-1]
        via = min((tuple(c) for c in itertools.product(*crossed)),
                  key=lambda pts: _polyline([start, *pts, goal]))
        robots.append(PlannedRobot(start=start, goal=goal, body=body, via=via,
                                   heading=_heading(rng, fleet)))
    narrowest = min(door_widths)
    return Plan(kind=f"rooms-{count}", walled=True, bounds=((0.0, 0.0), (x, H)),
                walls=tuple(walls), robots=tuple(robots),
                summary=f"{count} rooms in a row, {len(door_widths)} "
                        f"doorway{'s' if len(door_widths) > 1 else ''} "
                        f"(narrowest {narrowest:.2f} m, {narrowest / R:.1f} robot radii), "
                        f"{n} robots to other rooms")


def _in_some_room(rng: Rng, placer: _Placer, spans: Sequence[Rect], choices: Sequence[int],
                  r: float) -> tuple[int, Point]:
    """A place in one of the rooms ``choices``, drawn at random; a full room passes the
    draw to another."""
    for k in rng.permutation(len(choices)):
        try:
            return choices[int(k)], placer.sample(spans[choices[int(k)]], r)
        except ValueError:
            continue
    raise ValueError(f"no room for another disc of radius {r:g} in any of rooms {choices}")


def _door_intervals(rng: Rng, R: float, H: float, count: int) -> list[tuple[float, float]]:
    """``count`` doorways ``[y0, y1]`` in a wall of height ``H``, 0.3 m from its ends and
    0.5 m apart, each ``1.8 R`` to ``6 R`` wide, sorted (one if two never fit)."""
    for _ in range(_ATTEMPTS):
        out = []
        for _ in range(count):
            dw = float(rng.uniform(1.8, 6.0)) * R
            yc = float(rng.uniform(0.3 + dw / 2, H - 0.3 - dw / 2))
            out.append((yc - dw / 2, yc + dw / 2))
        out.sort()
        if all(b0 - a1 >= 0.5 for (_, a1), (b0, _) in itertools.pairwise(out)):
            return out
    if count > 1:  # a wall too short for two doorways of these widths gets one
        return _door_intervals(rng, R, H, 1)
    raise ValueError(f"no room for a doorway in a {H:g} m wall")


def _polyline(points: Sequence[Point]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


# ---------------------------------------------------------------------------- dense
def dense(rng: Rng, fleet: Fleet, counts: tuple[int, int] = (10, 40)) -> Plan:
    n = int(rng.integers(counts[0], counts[1] + 1))
    m = int(rng.integers(0, 21))
    r_o = float(rng.uniform(0.2, 0.5))
    per_robot = float(rng.uniform(1.5, 4.0))
    gap = float(rng.uniform(0.3, 0.8))
    # random sequential discs fill about half the plane: twice their area per obstacle
    side = math.sqrt(n * per_robot + 2 * m * math.pi * (r_o + gap / 2) ** 2)
    half = side / 2
    obstacles = _Placer(rng, gap=gap, margin=0.0)
    circles = tuple((*obstacles.sample((-half, -half, half, half), r_o), r_o)
                    for _ in range(m))
    R = fleet.size
    inner = half - R - 0.05
    robots: dict[str, Any] = {"layout": "random", "count": n,
                              "region": [[-inner, -inner], [inner, inner]],
                              "min_gap": GAP_M}
    _bodies(rng, fleet, n, robots)
    if fleet.holonomic:
        robots["random_heading"] = True
    return Plan(kind="dense", walled=False, bounds=((-half, -half), (half, half)),
                circles=circles, generate={"robots": robots},
                summary=f"{n} robots with random starts and goals among {m} obstacles "
                        f"(r {r_o:.2f} m, {gap:.2f} m apart) in a {side:.1f} m square")


# ------------------------------------------------------------------------ symmetric
def symmetric(rng: Rng, fleet: Fleet) -> Plan:
    R = fleet.size
    n = int(rng.integers(2, 17))
    radius = max(float(rng.uniform(1.5, 4.0)), (2 * R + 0.3) / (2 * math.sin(math.pi / n)))
    central = bool(rng.random() < 0.5)
    circles: tuple[tuple[float, float, float], ...] = ()
    if central:
        circles = ((0.0, 0.0, min(float(rng.uniform(0.15, 0.45)) * radius,
                                  radius - R - 0.3)),)
    half = radius + R + float(rng.uniform(0.5, 1.5))
    robots: dict[str, Any] = {"layout": "circle", "count": n, "circle_radius": radius,
                              "center": [0.0, 0.0],
                              "phase_deg": float(rng.uniform(0.0, 360.0 / n))}
    if fleet.holonomic:
        robots["heading"] = _heading(rng, fleet)
    _bodies(rng, fleet, n, robots)
    obstacle = f", a {circles[0][2]:.2f} m obstacle at the centre" if central else ""
    return Plan(kind="symmetric-obstacle" if central else "symmetric", walled=False,
                bounds=((-half, -half), (half, half)), circles=circles,
                generate={"robots": robots},
                summary=f"{n} robots on a {radius:.2f} m circle swap to the antipodes"
                        f"{obstacle}")


def _bodies(rng: Rng, fleet: Fleet, n: int, table: dict[str, Any]) -> None:
    """A generator table's bodies: one radius for a disc fleet, else one drawn body per
    robot (the parser cycles through ``bodies``)."""
    if len(fleet.bodies) == 1 and fleet.bodies[0].footprint is None:
        table["radius"] = fleet.bodies[0].radius
        return
    table["bodies"] = [fleet.draw(rng) for _ in range(n)]


# ------------------------------------------------------------------------ polygonal
SHARED_KINDS: tuple[str, ...] = ("junction", "corridor", "rooms", "dense", "symmetric")


def polygonal(rng: Rng, fleet: Fleet = POLYGONS) -> Plan:
    kind = SHARED_KINDS[int(rng.integers(len(SHARED_KINDS)))]
    if kind == "dense":
        return dense(rng, fleet, counts=(10, 20))
    return GENERATORS[kind](rng, fleet)


GENERATORS: dict[str, Generator] = {
    "junction": junction, "corridor": corridor, "rooms": rooms, "dense": dense,
    "symmetric": symmetric, "polygonal": polygonal,
}
"""Family name -> generator (the JSON's family keys, in the report's order)."""
FLEETS: dict[str, Fleet] = {name: POLYGONS if name == "polygonal" else DISCS
                            for name in GENERATORS}
FAMILIES: tuple[str, ...] = tuple(GENERATORS)
