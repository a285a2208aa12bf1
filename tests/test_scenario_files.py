"""Scenario files: shipped names, the Table II layout, generators, and bad files.

Every bad file must fail with a ConfigError naming the file, the field as a dotted path
and the problem.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from agent.errors import ConfigError
from agent.scenario import geometry, list_scenarios, load_scenario, parse_scenario

CONTRACT_NAMES = {"example1", "swap3", "circle20", "narrow-passage", "polygons"}

MINIMAL = """
[world]
dt = 0.1
steps = 10

[[robots]]
start = [0.0, 0.0]
goal = [1.0, 0.0]
"""


def test_every_contract_scenario_is_shipped_and_loads() -> None:
    assert CONTRACT_NAMES <= set(list_scenarios())
    for name in list_scenarios():
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.robots
        for r in sc.robots:  # every robot's config is valid
            assert sc.controller_config(r.id).body.radius == r.radius


def test_circle20_is_the_table_ii_layout() -> None:
    sc = load_scenario("circle20", seed=4)
    assert (sc.world.dt, sc.world.steps) == (0.1, 1000)
    assert len(sc.robots) == 20
    for r in sc.robots:
        assert math.hypot(*r.start) == pytest.approx(6.0)
        assert np.allclose(r.goal, -np.asarray(r.start))  # antipodal
        assert r.radius == 0.2 and r.v_max == 1.0
    angles = sorted(math.atan2(r.start[1], r.start[0]) % (2 * math.pi) for r in sc.robots)
    assert np.allclose(np.diff(angles), 2 * math.pi / 20)
    c = sc.controller
    assert (c.p, c.gamma_gain, c.gamma_power, c.sensing_radius) == (5.0, 3.0, 0.5, 1.0)
    assert c.rho.robot == c.rho.obstacle == 0.1
    assert c.alpha_gain.robot == c.alpha_gain.obstacle == 1.0
    assert c.user_s == (1.0, 1.0)
    assert len(sc.circles) == 15
    centres = np.array([o.center for o in sc.circles])
    assert all(o.radius == 0.4 for o in sc.circles)
    assert np.all(np.abs(centres) <= 4.5)  # central 9 m x 9 m square
    for a, b in itertools.combinations(sc.circles, 2):
        assert math.dist(a.center, b.center) - 0.8 >= 0.3 - 1e-12
    for r, o in itertools.product(sc.robots, sc.circles):
        for p in (r.start, r.goal):
            assert math.dist(p, o.center) - 0.6 >= 0.3 - 1e-12


def test_generators_are_deterministic_per_seed() -> None:
    a, b = load_scenario("circle20", seed=11), load_scenario("circle20", seed=11)
    assert a.circles == b.circles and a.robots == b.robots
    assert load_scenario("circle20", seed=12).circles != a.circles
    p, q = load_scenario("polygons", seed=3), load_scenario("polygons", seed=3)
    assert p.robots == q.robots
    assert load_scenario("polygons", seed=4).robots != p.robots


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_robot_layout_keeps_its_gaps(seed: int) -> None:
    sc = load_scenario("polygons", seed=seed)
    assert len(sc.robots) == 8
    assert {len(r.footprint or ()) for r in sc.robots} == {3, 4}  # triangles, rectangles
    for which in ("start", "goal"):
        for a, b in itertools.combinations(sc.robots, 2):
            gap = math.dist(getattr(a, which), getattr(b, which)) - a.radius - b.radius
            assert gap >= 0.3 - 1e-12
        for r, poly in itertools.product(sc.robots, sc.polygons):
            sd = geometry.signed_distance(np.array([getattr(r, which)]), poly.array())[0]
            assert sd - r.radius >= 0.3 - 1e-12


def test_example1_is_the_paper_setup() -> None:
    sc = load_scenario("example1")
    (robot,) = sc.robots
    assert robot.start == (-3.0, 3.0) and robot.goal == (0.0, 0.0)
    safety = [o.radius + robot.radius for o in sc.circles]
    assert np.allclose([0.5 * d * d for d in safety], 0.32)  # h = 0.5|x - c|^2 - 0.32
    assert {o.center for o in sc.circles} == {(-1.5, 1.0), (-2.5, 0.5)}
    c = sc.controller
    assert c.user_s == (1.0, 4.0) and c.user_theta == 0.0  # V = 0.5 x1^2 + 2 x2^2
    assert (c.rho.obstacle, c.mu, c.D0) == (1.5, 1.1, 1.5)


def test_controller_tables_accept_every_config_field_and_per_kind_forms() -> None:
    sc = parse_scenario(MINIMAL + """
[controller]
rho = { robot = 0.3 }
alpha_gain = 2.0
shaping = false
u_max = [0.5, 0.5]
body = { footprint = [[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1], [0.1, -0.1]] }
""")
    c = sc.controller
    assert c.rho.robot == 0.3 and c.rho.obstacle == 0.1  # missing kinds keep defaults
    assert c.alpha_gain.bounds == 2.0
    assert not sc.shaping
    assert c.dt == 0.1  # from world.dt
    (robot,) = sc.robots
    assert robot.footprint is not None and robot.radius == pytest.approx(math.sqrt(0.02))
    assert robot.u_max == (0.5, 0.5)


def test_with_options_switches_shaping_and_the_step_limit() -> None:
    sc = load_scenario("swap3").with_options(shaping=False, steps=7)
    assert not sc.shaping and sc.world.steps == 7
    assert not sc.controller_config(0).shaping


def test_unknown_shipped_name_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="circle20"):
        load_scenario("no-such-scenario")


BAD_FILES: list[tuple[str, str, str, str]] = [
    # (description, text, field, problem fragment)
    ("unknown top-level key", "colour = 'red'\n" + MINIMAL, "colour", "unknown key"),
    ("missing world", "[[robots]]\nstart = [0, 0]\ngoal = [1, 1]\n", "world", "required"),
    ("negative dt", MINIMAL.replace("dt = 0.1", "dt = -0.1"), "world.dt", "> 0"),
    ("steps not an integer", MINIMAL.replace("steps = 10", "steps = 1.5"), "world.steps",
     "integer"),
    ("goal of the wrong length", MINIMAL + """
[[robots]]
start = [3.0, 0.0]
goal = [1.0, 2.0, 3.0]
""", "robots[1].goal", "2 numbers"),
    ("unknown key in a robot", MINIMAL.replace("goal = [1.0, 0.0]",
                                               "goal = [1.0, 0.0]\nspeed = 3"),
     "robots[0].speed", "unknown key"),
    ("config rule broken", MINIMAL + "[controller]\nrho = { robot = -1.0 }\n",
     "controller.rho.robot", "> 0"),
    ("escape hold negative", MINIMAL + "[controller]\nescape_hold_cycles = -1\n",
     "controller.escape_hold_cycles", ">= 0"),
    ("stall share too big", MINIMAL + "[controller]\nescape_stall_share = 1.5\n",
     "controller.escape_stall_share", "[0, 1)"),
    ("not a config field", MINIMAL + "[controller]\nfancy = 1\n", "controller.fancy",
     "not a ControllerConfig field"),
    ("kind of wrong type", MINIMAL + "[controller]\nshaping = 'yes'\n", "controller.shaping",
     "true or false"),
    ("radius is a string", MINIMAL + "[[obstacles.circle]]\ncenter = [5, 5]\nradius = 'big'\n",
     "obstacles.circle[0].radius", "number"),
    ("start inside an obstacle", MINIMAL + "[[obstacles.circle]]\ncenter = [0.1, 0]\n"
     "radius = 0.3\n", "robots[0].start", "overlaps obstacle circle 0"),
    ("duplicate ids", MINIMAL + "[[robots]]\nid = 0\nstart = [3, 3]\ngoal = [4, 4]\n",
     "robots[1].id", "used by robots[0]"),
    ("self-crossing polygon", MINIMAL + "[[obstacles.polygon]]\n"
     "vertices = [[5, 5], [6, 6], [6, 5], [5, 6]]\n", "obstacles.polygon[0].vertices",
     "simple"),
    ("unknown model", MINIMAL + "[model]\nkind = 'unicycle'\n", "model.kind", "one of"),
    ("u_max of the wrong length", MINIMAL.replace("goal = [1.0, 0.0]",
                                                  "goal = [1.0, 0.0]\nu_max = [1.0, 1.0]")
     + "[model]\nkind = 'holonomic'\n", "robots[0].u_max", "3 numbers"),
    ("radius and footprint", MINIMAL.replace(
        "goal = [1.0, 0.0]", "goal = [1.0, 0.0]\nradius = 0.2\nfootprint = [[0,0],[1,0],[0,1]]"),
     "robots[0].footprint", "not both"),
    ("impossible obstacle layout", MINIMAL + """
[generate.obstacles]
count = 50
radius = 1.0
region = [[-2, -2], [2, 2]]
min_gap = 0.5
""", "generate.obstacles.count", "could not place"),
    ("circle-only key in a random layout", """
[world]
dt = 0.1
steps = 10
[generate.robots]
layout = "random"
count = 2
region = [[-2, -2], [2, 2]]
circle_radius = 3.0
""", "generate.robots.circle_radius", "layout 'random'"),
    ("start outside the bounds", MINIMAL.replace("steps = 10",
                                                 "steps = 10\nbounds = [[0.5, -1], [2, 1]]"),
     "robots[0].start", "outside world.bounds"),
    ("no robots", "[world]\ndt = 0.1\nsteps = 10\n", "robots", "no robots"),
    ("TOML syntax error", "[world\ndt = 0.1\n", "<toml>", "not valid TOML"),
]

TOUR = """
[world]
dt = 0.1
steps = 10
[workshop]
ORDER
[[workshop.stations]]
name = "A"
center = [0.0, 0.0]
radius = 0.5
[[workshop.stations]]
name = "B"
center = [2.0, 0.0]
radius = 0.5
[[robots]]
start = [1.0, 1.0]
"""
PAIR = """
[world]
dt = 0.1
steps = 10
[controller]
R_c = 1.2
[formation]
leader = 0
edges = [[0, 1]]
[[robots]]
start = [0.0, 0.0]
goal = [3.0, 0.0]
[[robots]]
start = [-1.0, 0.0]
goal = [2.0, 0.0]
"""
BAD_FILES += [
    # a tour that would count a visit every cycle while the robot stands still
    ("one-station tour", TOUR.replace("ORDER", 'order = ["A"]'), "workshop.order",
     "at least 2 stations"),
    ("one station listed", TOUR.replace("ORDER", "").split('[[workshop.stations]]\nname = "B"')[0]
     + "[[robots]]\nstart = [1.0, 1.0]\n", "workshop.stations", "at least 2 stations"),
    ("a station twice in a row", TOUR.replace("ORDER", 'order = ["A", "A", "B"]'),
     "workshop.order", "'A' comes twice in a row at positions 0 and 1"),
    ("a station twice across the wrap", TOUR.replace("ORDER", 'order = ["A", "B", "A"]'),
     "workshop.order", "'A' comes twice in a row at the end and the start"),
    # a formation edge longer than R_c (eq. 49b)
    ("formation edge too long at the start", PAIR.replace("start = [-1.0, 0.0]",
                                                          "start = [-1.5, 0.0]"),
     "formation.edges[0]", "1.5 m apart at their starts"),
    ("formation edge too long in the target", PAIR.replace("goal = [2.0, 0.0]",
                                                           "goal = [1.5, 0.0]"),
     "formation.edges[0]", "can never be reached"),
]


def test_tours_and_formations_that_pass_the_checks_load() -> None:
    tour = parse_scenario(TOUR.replace("ORDER", 'order = ["A", "B", "A", "B"]'))
    assert tour.workshop is not None and len(tour.workshop.stations) == 4
    edge_at_R_c = parse_scenario(PAIR.replace("start = [-1.0, 0.0]", "start = [-1.2, 0.0]"))
    assert edge_at_R_c.formation is not None  # on the boundary: h = 0 is allowed
    for name in ("formation-obstacle", "formation-corridor", "formation-transition",
                 "workshop"):
        load_scenario(name)


@pytest.mark.parametrize(("text", "field", "problem"), [c[1:] for c in BAD_FILES],
                         ids=[c[0] for c in BAD_FILES])
def test_bad_files_name_the_file_the_field_and_the_problem(
        tmp_path: Path, text: str, field: str, problem: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path))
    err = info.value
    assert err.path == str(path)
    assert err.field == field
    assert problem in err.problem
    assert str(path) in str(err) and field in str(err)
