"""Knots: the roadmap, joint plans (LaCAM), their compression and their execution order.

Known answers on small maps: a corridor gets one chain of vertices along its middle, a
swap in a corridor with one bay is solved and every step of the plan keeps bodies
apart, the three-robot T junction of single lanes (no local rule resolves it) is solved
in the batch simulator.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from agent.control.config import ControllerConfig
from agent.control.controller import Controller
from agent.control.types import Neighbours, Observation, Obstacles, Polygon
from agent.knot.lacam import Lacam, compatible, compress, valid_step
from agent.knot.roadmap import Roadmap, build_roadmap, point_segment_distance, segment_distance
from agent.knot.schedule import execution_s, schedule
from agent.route import ClearanceMap
from agent.scenario import load_scenario
from sim_backend.metrics import COLLISION_TOL_M, compute_metrics
from sim_backend.runner import run

LAYOUTS = Path(__file__).parent / "layouts"
R = 0.2
SPACING = 2 * R + 0.04


def _rect(x0: float, y0: float, x1: float, y1: float) -> Polygon:
    return Polygon(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float))


def _corridor_with_bay() -> Roadmap:
    """A 6 m corridor 0.5 m wide along y = 0, with a 0.6 m bay above its middle."""
    walls = (_rect(-3.0, -1.0, 3.0, -0.25), _rect(-3.0, 0.25, -0.3, 1.0),
             _rect(0.3, 0.25, 3.0, 1.0))
    obstacles = Obstacles(circles=np.zeros((0, 3)), polygons=walls, bounds=(-3.0, -1.0, 3.0, 1.0))
    cmap = ClearanceMap(obstacles, (-3.0, -1.0, 3.0, 1.0))
    return build_roadmap(cmap, R, SPACING)


def test_segment_distances_are_known() -> None:
    assert point_segment_distance((0.0, 1.0), (-1.0, 0.0), (1.0, 0.0)) == pytest.approx(1.0)
    assert point_segment_distance((2.0, 0.0), (-1.0, 0.0), (1.0, 0.0)) == pytest.approx(1.0)
    assert segment_distance((-1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (1.0, -1.0)) == 0.0
    assert segment_distance((0.0, 0.0), (1.0, 0.0), (0.0, 0.5), (1.0, 0.5)) == pytest.approx(0.5)


def test_a_corridor_gets_a_chain_of_vertices_a_body_apart() -> None:
    rm = _corridor_with_bay()
    gaps = np.hypot(rm.xy[:, None, 0] - rm.xy[None, :, 0], rm.xy[:, None, 1] - rm.xy[None, :, 1])
    np.fill_diagonal(gaps, math.inf)
    assert gaps.min() >= SPACING - 1e-9
    lane = [v for v in range(rm.size) if abs(rm.xy[v, 1]) <= 0.08]
    assert len(lane) >= 10  # along the corridor's middle (within the free band)
    bay = [v for v in range(rm.size) if rm.xy[v, 1] > 0.3]
    assert bay, "the bay has a vertex"
    # the graph is connected
    d = rm.distances_to(0)
    assert np.isfinite(d).all()


def test_moves_that_would_touch_are_not_compatible() -> None:
    rm = _corridor_with_bay()
    lane = sorted((v for v in range(rm.size) if abs(rm.xy[v, 1]) <= 0.08),
                  key=lambda v: rm.xy[v, 0])
    a, b, c = lane[0], lane[1], lane[2]
    assert not compatible(rm, a, b, c, b)  # both into b
    assert not compatible(rm, a, b, b, a)  # swap
    assert compatible(rm, a, b, b, c)  # a follows the robot leaving b
    assert compatible(rm, a, a, c, c)  # both wait


def test_a_step_is_allowed_exactly_when_its_reverse_is() -> None:
    """The rules are symmetric in time, so a plan searched from the goals back to the
    starts, reversed, is a plan (:class:`agent.knot.planner.KnotPlanner`)."""
    rm = _corridor_with_bay()
    rng = np.random.default_rng(7)
    allowed = 0
    for _ in range(3000):
        Q = tuple(int(v) for v in rng.choice(rm.size, size=3, replace=False))
        Qn = tuple(int(rng.choice([Q[i], *rm.neighbours[Q[i]]])) for i in range(3))
        if len(set(Qn)) < 3:
            continue
        forward = valid_step(rm, Q, Qn)
        assert forward == valid_step(rm, Qn, Q), (Q, Qn)
        allowed += forward
    assert allowed > 100  # the sample holds allowed steps, not only refused ones


def test_a_robot_at_its_goal_in_a_dead_end_lets_the_others_past() -> None:
    """Three robots must pass one that stands at its goal in a lane whose far end is a
    dead end: forwards, PIBT pushes it deeper, ahead of them; the planner's backward
    searches find the plan (it steps out into the bay and back)."""
    from agent.knot.planner import KnotParams, KnotPlanner
    walls = (_rect(-3.0, -1.0, 3.0, -0.25), _rect(-3.0, 0.25, -0.3, 1.0),
             _rect(0.3, 0.25, 3.0, 1.0))
    obstacles = Obstacles(circles=np.zeros((0, 3)), polygons=walls, bounds=(-3.0, -1.0, 3.0, 1.0))
    cmap = ClearanceMap(obstacles, (-3.0, -1.0, 3.0, 1.0))
    P = np.array([[-1.0, 0.0], [0.9, 0.0], [1.4, 0.0], [1.9, 0.0]])
    goals = np.array([[-1.0, 0.0], [-2.6, 0.0], [-2.1, 0.0], [-1.6, 0.0]])
    planner = KnotPlanner(cmap, [R] * 4, goals, params=KnotParams(spacing_margin_m=0.04))
    knot = planner._plan(0.0, [0, 1, 2, 3], P, [True, False, False, False])
    assert knot is not None
    rm, plan = knot.roadmap, knot.plan
    configs = [tuple(plan.paths[m][t] for m in range(4)) for t in range(plan.steps + 1)]
    assert all(valid_step(rm, configs[t], configs[t + 1]) for t in range(plan.steps))
    ends = [rm.point(plan.paths[m][-1]) for m in range(4)]
    assert all(math.dist(ends[m], goals[m]) < 0.3 for m in range(4))
    assert any(rm.point(v)[1] > 0.2 for v in plan.paths[0])  # robot 0 used the bay


@pytest.mark.parametrize("seed", range(3))
def test_a_swap_through_the_bay_is_planned_and_every_step_keeps_bodies_apart(seed: int) -> None:
    rm = _corridor_with_bay()
    left = min(range(rm.size), key=lambda v: math.dist(rm.point(v), (-2.0, 0.0)))
    right = min(range(rm.size), key=lambda v: math.dist(rm.point(v), (2.0, 0.0)))
    plan = Lacam(rm, [left, right], [right, left], seed=seed).solve()
    assert plan is not None
    assert plan[0] == (left, right) and plan[-1] == (right, left)
    for Q, Qn in itertools.pairwise(plan):
        assert valid_step(rm, Q, Qn)
        for i in range(2):
            assert Qn[i] == Q[i] or Qn[i] in rm.neighbours[Q[i]]
    short = compress(rm, plan)
    assert short[0] == plan[0] and short[-1] == plan[-1]
    assert len(short) <= len(plan)
    assert all(valid_step(rm, Q, Qn) for Q, Qn in itertools.pairwise(short))
    # someone used the bay
    assert any(rm.xy[Q[i], 1] > 0.3 for Q in short for i in range(2))


def test_the_schedule_waits_only_on_earlier_steps_and_finishes() -> None:
    rm = _corridor_with_bay()
    left = min(range(rm.size), key=lambda v: math.dist(rm.point(v), (-2.0, 0.0)))
    right = min(range(rm.size), key=lambda v: math.dist(rm.point(v), (2.0, 0.0)))
    plan = compress(rm, Lacam(rm, [left, right], [right, left]).solve() or [])
    sch = schedule(rm, plan)
    for row in sch.needs:
        for t, need in enumerate(row):
            assert all(k <= t + 0.5 for k in need.values())
    took = execution_s(rm, sch, 1.0)
    assert math.isfinite(took) and took > 0.0


def test_an_impossible_knot_has_no_plan() -> None:
    """Two robots in a dead-end lane with no bay cannot swap."""
    walls = (_rect(-3.0, -1.0, 3.0, -0.25), _rect(-3.0, 0.25, 3.0, 1.0))
    obstacles = Obstacles(circles=np.zeros((0, 3)), polygons=walls, bounds=(-3.0, -1.0, 3.0, 1.0))
    rm = build_roadmap(ClearanceMap(obstacles, (-3.0, -1.0, 3.0, 1.0)), R, SPACING)
    left = min(range(rm.size), key=lambda v: math.dist(rm.point(v), (-2.0, 0.0)))
    right = min(range(rm.size), key=lambda v: math.dist(rm.point(v), (2.0, 0.0)))
    search = Lacam(rm, [left, right], [right, left])
    assert search.solve(max_work=20_000) is None
    assert search.exhausted  # every joint move was tried: no plan exists


def _four_in_the_bay_corridor() -> tuple[Roadmap, list[int], list[int]]:
    rm = _corridor_with_bay()

    def near(x: float) -> int:
        return min(range(rm.size), key=lambda v: math.dist(rm.point(v), (x, 0.0)))

    return rm, [near(-2.0), near(-1.5), near(1.5), near(2.0)], \
        [near(2.0), near(1.5), near(-1.5), near(-2.0)]


def test_a_search_resumed_in_turns_ends_as_one_uninterrupted_search() -> None:
    rm, starts, goals = _four_in_the_bay_corridor()
    whole = Lacam(rm, starts, goals, seed=1)
    plan = whole.solve(max_work=50_000)
    assert plan is not None
    turns = Lacam(rm, starts, goals, seed=1)
    got = None
    for budget in range(37, 50_000 + 37, 37):
        got = turns.solve(max_work=budget)
        if got is not None:
            break
    assert got == plan
    assert turns.work == whole.work


def test_the_search_never_tries_constraints_that_clash() -> None:
    """A constraint set in which two robots' moves are incompatible can only give steps
    that :func:`valid_step` refuses; the search leaves such sets out."""
    rm, starts, goals = _four_in_the_bay_corridor()
    search = Lacam(rm, starts, goals, seed=0)
    step = search._step
    tried = 0

    def checked(N, C):  # type: ignore[no-untyped-def]
        nonlocal tried
        for (i, v), (j, w) in itertools.combinations(C, 2):
            assert compatible(rm, N.Q[i], v, N.Q[j], w)
        tried += 1
        return step(N, C)

    search._step = checked  # type: ignore[method-assign]
    assert search.solve(max_work=50_000) is not None
    assert tried > 0


def test_three_robots_in_a_t_junction_of_single_lanes_all_arrive() -> None:
    """Each robot goes to another arm; one has to park in an arm for a moment while the
    others pass (right of way alone never resolved it)."""
    sc = load_scenario(LAYOUTS / "t-junction3.toml")
    m = compute_metrics(run(sc.with_options(shaping=True)))
    assert m.success, f"{m.robots_at_goal}/{m.robots} at goal"
    assert m.collisions == 0
    assert m.min_robot_gap_m is not None and m.min_robot_gap_m > -COLLISION_TOL_M


@pytest.mark.parametrize("planned", [False, True])
def test_a_planned_robot_closes_on_a_neighbour_at_the_scaled_barrier_rate(planned: bool) -> None:
    """Known answer of eq. (6c) for one robot row: closing on a neighbour straight ahead,
    ``dp . u >= -alpha h`` bounds the speed to ``alpha h / |dp|``; on a knot's plan
    ``alpha`` is ``planned_alpha_scale`` times larger, and one cycle at that speed keeps
    ``h`` at ``(1 - alpha dt)`` of itself or more."""
    cfg = ControllerConfig(shaping=True)
    ctrl = Controller(cfg)
    x = np.array([0.0, 0.0])
    ahead = np.array([[0.6, 0.0]])  # two 0.2 m discs, 0.2 m apart
    obs = Observation(x=x, e=np.array([-2.0, 0.0]), u_bar=np.array([1.0, 0.0]), planned=planned,
                      neighbours=Neighbours(ids=np.array([1]), positions=ahead,
                                            radii=np.array([0.2])))
    out = ctrl.step(obs)
    assert out.success
    h = 0.5 * (0.6**2 - 0.4**2)
    alpha = cfg.alpha_gain.robot * (cfg.planned_alpha_scale if planned else 1.0)
    assert out.u[0] == pytest.approx(alpha * h / 0.6, abs=2e-3)
    x1 = x + cfg.dt * out.u
    h1 = 0.5 * (float(np.sum((x1 - ahead[0]) ** 2)) - 0.4**2)
    assert h1 >= (1.0 - alpha * cfg.dt) * h - 1e-4


def test_a_robot_stuck_in_a_gap_between_round_obstacles_knots_only_after_gap_wait() -> None:
    """Round obstacles leave room to go round: a robot stuck in a narrow gap between
    two of them knots with its neighbour only once it has made no progress for
    ``gap_wait_s``, not after ``lane_wait_s`` as in a lane between walls."""
    from agent.knot.planner import KnotParams, KnotPlanner
    bounds = (-3.0, -3.0, 3.0, 3.0)
    circles = np.array([[0.0, 0.5, 0.3], [0.0, -0.5, 0.3]])  # a 0.4 m gap at x = 0
    cmap = ClearanceMap(Obstacles(circles=circles, polygons=(), bounds=bounds), bounds)
    walls = ClearanceMap(Obstacles(circles=np.zeros((0, 3)), polygons=(), bounds=bounds),
                         bounds)
    P = np.array([[0.0, 0.0], [0.5, 0.0]])
    goals = np.array([[2.0, 0.0], [-2.0, 0.0]])
    params = KnotParams()
    planner = KnotPlanner(cmap, [0.15, 0.15], goals, walls=walls, params=params)
    t = 0.0
    while t < params.gap_wait_s - 0.1:
        planner.update(t, P, [True, True], [False, False], [2.0, 2.5])
        assert not planner.knots and planner.plans + planner.failures == 0, t
        t = round(t + 0.1, 1)
    t = params.gap_wait_s
    planner.update(t, P, [True, True], [False, False], [2.0, 2.5])
    assert planner.plans + planner.failures >= 1
