"""Formation and workshop scenarios in the batch simulator: the [formation] and
[workshop] tables and their errors, tasks from scenarios, task_completed events, the
connectivity metric, ``unjam sim --json`` and a tiny ``unjam bench workshop``."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from agent.cli import main
from agent.errors import ConfigError
from agent.scenario import list_scenarios, load_scenario, parse_scenario
from agent.tasks import FormationTask, StationTour
from sim_backend import compute_metrics, run
from sim_backend.runner import Trace
from sim_backend.workshop_bench import trace_states, workshop_benchmark

NEW_SCENARIOS = {"formation-obstacle", "formation-corridor", "formation-transition",
                 "workshop"}

FORMATION = """
[world]
dt = 0.1
steps = 10
[controller]
R_c = 1.5
[formation]
leader = 0
edges = [[0, 1], [2, 1]]
[[robots]]
start = [0.0, 0.0]
goal = [5.0, 0.0]
[[robots]]
start = [-1.0, 0.0]
goal = [4.0, 0.0]
[[robots]]
start = [-2.0, 0.0]
goal = [3.0, 0.5]
"""

WORKSHOP = """
[world]
dt = 0.1
steps = 400
[controller]
p = 20.0
[workshop]
order = ["B", "A"]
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


def test_new_scenarios_are_shipped_and_load() -> None:
    assert NEW_SCENARIOS <= set(list_scenarios())
    for name in sorted(NEW_SCENARIOS):
        sc = load_scenario(name)
        assert (sc.formation is None) != (sc.workshop is None)
        for r in sc.robots:
            sc.task(r.id)


def test_workshop_scenario_has_six_rectangular_holonomic_robots_and_four_stations() -> None:
    sc = load_scenario("workshop")
    assert sc.model.kind == "holonomic" and len(sc.robots) == 6
    assert all(r.footprint is not None and len(r.footprint) == 4 for r in sc.robots)
    assert all(r.u_max == (0.3, 0.3, 1.0) for r in sc.robots)
    assert sc.workshop is not None
    assert [s.name for s in sc.workshop.stations] == ["A", "B", "C", "D"]
    (x0, y0), (x1, y1) = sc.world.bounds or ((0, 0), (0, 0))
    assert sorted([x1 - x0, y1 - y0]) == [2.5, 3.5]
    assert sc.controller_config(0).R_c > 0 and sc.link_edges() == ()


def test_formation_tasks_take_offsets_from_the_goals() -> None:
    sc = parse_scenario(FORMATION)
    assert sc.formation is not None and sc.formation.edges == ((0, 1), (1, 2))
    leader, middle, tail = (sc.task(i) for i in range(3))
    assert isinstance(leader, FormationTask) and isinstance(tail, FormationTask)
    assert leader.goal == (5.0, 0.0) and leader.offsets == ((1, (1.0, 0.0)),)
    assert isinstance(middle, FormationTask) and middle.goal is None
    assert middle.offsets == ((0, (-1.0, 0.0)), (2, (1.0, -0.5)))
    assert tail.links == (1,)
    assert sc.link_edges() == ((0, 1), (1, 2))


def test_the_runner_passes_graph_neighbours_as_links() -> None:
    from sim_backend.runner import Simulation

    sim = Simulation(parse_scenario(FORMATION))
    obs = sim.observations(sim.evaluate_tasks())
    assert np.allclose(obs[1].links, [[0.0, 0.0], [-2.0, 0.0]])
    assert np.allclose(obs[0].links, [[-1.0, 0.0]])


def test_min_connectivity_h_is_the_smallest_edge_value_over_the_run() -> None:
    sc = parse_scenario(FORMATION)
    trace = run(sc.with_options(steps=5))
    P = trace.positions
    d01 = np.linalg.norm(P[:, 0] - P[:, 1], axis=1)
    d12 = np.linalg.norm(P[:, 1] - P[:, 2], axis=1)
    expected = 0.5 * (1.5**2 - max(d01.max(), d12.max()) ** 2)
    m = compute_metrics(trace)
    assert m.min_connectivity_h == pytest.approx(expected)
    assert m.to_json()["min_connectivity_h"] == pytest.approx(expected)


def test_min_connectivity_h_known_answer_on_a_hand_made_trace() -> None:
    sc = parse_scenario(FORMATION)
    trace = run(sc.with_options(steps=1))
    poses = np.array([[[0.0, 0.0], [-1.0, 0.0], [-2.0, 0.0]],
                      [[0.0, 0.0], [-1.2, 0.0], [-2.0, 0.0]]])
    from dataclasses import replace

    hand: Trace = replace(trace, poses=poses)
    assert compute_metrics(hand).min_connectivity_h == pytest.approx(0.5 * (2.25 - 1.44))


def test_navigation_runs_have_no_connectivity_value() -> None:
    m = compute_metrics(run(load_scenario("swap3").with_options(steps=2)))
    assert m.min_connectivity_h is None and m.to_json()["min_connectivity_h"] is None


def test_first_stations_are_drawn_from_the_seed_per_robot() -> None:
    firsts = {seed: tuple(load_scenario("workshop", seed=seed).first_station(i)
                          for i in range(6)) for seed in range(6)}
    assert firsts == {seed: tuple(load_scenario("workshop", seed=seed).first_station(i)
                                  for i in range(6)) for seed in range(6)}
    assert len(set(firsts.values())) > 1
    assert all(0 <= f < 4 for fs in firsts.values() for f in fs)


def test_a_tour_in_the_runner_emits_task_completed_in_station_order() -> None:
    sc = parse_scenario(WORKSHOP, seed=0)
    task = sc.task(0)
    assert isinstance(task, StationTour)
    first = task.station.name
    trace = run(sc, stop_when_done=False)
    done = [e for e in trace.events if e.kind == "task_completed"]
    assert len(done) >= 3
    assert [e.value for e in done] == [float(k + 1) for k in range(len(done))]
    assert trace.tasks_done is not None
    assert int(trace.tasks_done[-1, 0]) == len(done)
    assert np.all(np.diff(trace.tasks_done[:, 0]) >= 0)
    # stations alternate (order B, A) starting from the seeded first one
    at = [trace.positions[round(e.time_ns * 1e-9 / trace.dt), 0] for e in done]
    names = ["A" if np.linalg.norm(p) < 1.0 else "B" for p in at]
    assert names[0] == first
    assert all(a != b for a, b in itertools.pairwise(names))
    assert compute_metrics(trace).tasks_done_per_robot == (len(done),)


def test_trace_states_feed_the_analytics_congestion() -> None:
    from analytics.congestion import congestion_levels

    trace = run(parse_scenario(WORKSHOP).with_options(steps=30), stop_when_done=False)
    states = trace_states(trace, "t0")
    assert len(states) == trace.steps
    levels = congestion_levels(states, step_s=trace.dt)
    assert len(levels) == trace.steps and levels["level"].between(0, 1).all()


def _bad(text: str, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_scenario(text, source="bad.toml")
    assert info.value.field == field, str(info.value)
    assert "bad.toml" in str(info.value)


@pytest.mark.parametrize(("old", "new", "field"), [
    ("leader = 0", "leader = 7", "formation.leader"),
    ("edges = [[0, 1], [2, 1]]", "edges = [[0, 1], [1, 1], [1, 2]]", "formation.edges[1]"),
    ("edges = [[0, 1], [2, 1]]", "edges = [[0, 1], [1, 0], [1, 2]]", "formation.edges[1]"),
    ("edges = [[0, 1], [2, 1]]", "edges = [[0, 1], [1, 9]]", "formation.edges[1]"),
    ("edges = [[0, 1], [2, 1]]", "edges = [[0, 1]]", "formation.edges"),
    ("edges = [[0, 1], [2, 1]]", "edges = [[0, 1.5]]", "formation.edges[0]"),
    ("edges = [[0, 1], [2, 1]]", "edges = []", "formation.edges"),
    ("leader = 0", "leader = 0\nspacing = 1.0", "formation.spacing"),
    ("leader = 0", "leader = 0\ntolerance = -1.0", "formation.tolerance"),
])
def test_bad_formation_tables(old: str, new: str, field: str) -> None:
    _bad(FORMATION.replace(old, new), field)


def test_formation_robots_need_goals() -> None:
    _bad(FORMATION.replace('goal = [3.0, 0.5]\n', ''), "robots[2].goal")


@pytest.mark.parametrize(("old", "new", "field"), [
    ('order = ["B", "A"]', 'order = ["B", "E"]', "workshop.order"),
    ('order = ["B", "A"]', 'order = []', "workshop.order"),
    ('name = "B"', 'name = "A"', "workshop.stations[1].name"),
    ("radius = 0.5\n[[robots]]", "radius = 0.0\n[[robots]]", "workshop.stations[1].radius"),
    ("radius = 0.5\n[[robots]]", "radius = 0.5\nsize = 1\n[[robots]]",
     "workshop.stations[1].size"),
    ('order = ["B", "A"]', 'order = ["B", "A"]\nheading_gain = 0', "workshop.heading_gain"),
    ('order = ["B", "A"]', 'order = ["B", "A"]\nrandom = true', "workshop.random"),
])
def test_bad_workshop_tables(old: str, new: str, field: str) -> None:
    _bad(WORKSHOP.replace(old, new), field)


def test_a_workshop_needs_stations_and_excludes_a_formation() -> None:
    no_stations = WORKSHOP.split("[[workshop.stations]]")[0] + "[[robots]]\nstart = [1.0, 1.0]\n"
    _bad(no_stations.replace('order = ["B", "A"]\n', ''), "workshop.stations")
    both = WORKSHOP + "[formation]\nleader = 0\nedges = [[0, 0]]\n"
    _bad(both, "formation")


def test_sim_json_has_min_connectivity_h(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "formation-obstacle", "--steps", "20", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["min_connectivity_h"] is not None and data["min_connectivity_h"] > 0


def test_tiny_workshop_bench_reports_both_settings() -> None:
    result = workshop_benchmark(1, minutes=0.05, workers=1).to_json()
    for setting in ("shaping_on", "shaping_off"):
        s = result[setting]
        assert s["trials"] == 1
        assert len(s["congestion_by_minute"]) == 1
        assert set(s["congestion_by_minute"][0]) == {"mean", "min", "max"}
        assert set(s["tasks_per_robot"]) == {"mean", "min"}
        assert s["system_deadlock_trials"] == 0
        assert {"min_robot_gap_m", "min_obstacle_gap_m", "collisions"} <= set(s)


def _reversals(trace: Trace) -> np.ndarray:
    """[N] cycles in which a robot's applied velocity turned by more than 120 degrees from
    the cycle before, both faster than 0.1 m/s: chatter."""
    a, b = trace.velocities[1:], trace.velocities[:-1]
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    turned = (np.sum(a * b, axis=-1) < -0.5 * na * nb) & (np.minimum(na, nb) > 0.1)
    result: np.ndarray = turned.sum(axis=0)
    return result


def test_an_escaped_shape_is_held_so_a_weak_deadlock_does_not_chatter() -> None:
    """In the corridor, robot 2 sits in a weak deadlock against a wall. With every cycle
    escaping anew (Algorithm 1 as written, the default), the escapes alternate between two
    shapes and the robot goes forward and back every cycle; holding the escaped shape
    while it moves (``escape_hold_cycles``) keeps it going."""
    from dataclasses import replace

    as_written = load_scenario("formation-corridor").with_options(shaping=True)
    assert as_written.controller.escape_hold_cycles == 0  # the default
    hold = replace(as_written, controller=replace(as_written.controller, escape_hold_cycles=10))
    chatter = run(as_written)
    held = run(hold)
    assert compute_metrics(chatter).success and compute_metrics(held).success
    assert int(_reversals(chatter)[2]) > 1000  # measured 1,286 of 2,442 cycles
    assert int(_reversals(held).max()) < 0.2 * int(_reversals(chatter)[2])
