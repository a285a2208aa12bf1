"""The synchronous runner: what robots sense, lockstep, determinism, observers, MCAP."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agent.control.config import ControllerConfig
from agent.control.types import ControlOutput, Observation, RiskLevel
from agent.scenario import Scenario, load_scenario, parse_scenario
from agent.wire.mcap_log import read_log
from agent.wire.messages import EventKind, RobotState
from sim_backend.runner import ControllerLike, StepFrame, Trace, run

SENSING = """
[world]
dt = 0.1
steps = 3
[controller]
sensing_radius = 1.0
[[obstacles.circle]]    # surface 0.99 m from robot 0's disc: sensed by robot 0
center = [-1.49, 0.0]
radius = 0.3
[[obstacles.circle]]    # 1.01 m: not sensed by robot 0
center = [0.0, 2.0]
radius = 0.79
[[obstacles.polygon]]   # 0.95 m from robot 2's disc: sensed by robot 2 only
vertices = [[-1.0, -2.8], [1.0, -2.8], [1.0, -2.6], [-1.0, -2.6]]
[[robots]]              # robot 0, r = 0.2
radius = 0.2
start = [0.0, 0.0]
goal = [0.0, 5.0]
[[robots]]              # centre 1.49 m from robot 0 < 1 + 0.2 + 0.3: neighbours
radius = 0.3
start = [1.49, 0.0]
goal = [5.0, 5.0]
[[robots]]              # 1.41 m from robot 0 > 1 + 0.2 + 0.2: not neighbours
radius = 0.2
start = [0.0, -1.41]
goal = [-5.0, 5.0]
"""


class Recorder:
    """A controller double: remembers what it was shown, commands ``u`` (default zero)."""

    def __init__(self, config: ControllerConfig, n: int, u: np.ndarray | None = None) -> None:
        self.config = config
        self.n = n
        self.u = np.zeros(n) if u is None else u
        self.seen: list[Observation] = []

    def step(self, obs: Observation) -> ControlOutput:
        self.seen.append(obs)
        return ControlOutput(u=self.u.copy(), success=True, status="ok", delta=0.0,
                             risk=RiskLevel.COMPLETELY_FREE, D=math.inf, Q=np.eye(2),
                             s=np.ones(2), active=np.zeros(0, np.int64), n_constraints=0,
                             solve_time_s=1e-6, cycle_time_s=2e-6)

    def reset(self) -> None:
        self.seen.clear()


def _run_recorded(sc: Scenario) -> tuple[Trace, list[Recorder]]:
    made: list[Recorder] = []

    def factory(config: ControllerConfig, n: int) -> ControllerLike:
        made.append(Recorder(config, n))
        return made[-1]

    return run(sc, controller_factory=factory), made


def test_robots_sense_neighbours_and_obstacles_within_the_sensing_radius() -> None:
    _, ctrls = _run_recorded(parse_scenario(SENSING))
    obs = [c.seen[0] for c in ctrls]
    assert list(obs[0].neighbours.ids) == [1]
    assert list(obs[1].neighbours.ids) == [0]
    assert list(obs[2].neighbours.ids) == []
    assert np.allclose(obs[0].neighbours.radii, [0.3])
    assert np.allclose(obs[0].obstacles.circles, [[-1.49, 0.0, 0.3]])
    assert obs[0].obstacles.polygons == () and len(obs[2].obstacles.polygons) == 1
    assert np.allclose(obs[0].e, [0.0, -5.0])  # navigation error p - p_goal
    assert obs[0].u_bar is None
    assert ctrls[0].config.body.radius == 0.2 and ctrls[1].config.body.radius == 0.3


def test_the_fleet_moves_in_lockstep_from_the_poses_at_the_start_of_a_cycle() -> None:
    sc = parse_scenario(SENSING)
    made: list[Recorder] = []

    def factory(config: ControllerConfig, n: int) -> ControllerLike:
        made.append(Recorder(config, n, u=np.array([0.5, 0.25 * len(made)])))
        return made[-1]

    trace = run(sc, controller_factory=factory)
    assert trace.steps == 3 and trace.poses.shape == (4, 3, 2)
    assert np.allclose(trace.positions[3, 1] - trace.positions[0, 1], [0.15, 0.075])
    assert np.allclose(trace.velocities[:, 1], [0.5, 0.25])
    # at cycle 2 robot 1 sees robot 0 where robot 0 was after two cycles: its own
    # command of cycle 2 is not applied before everybody has sensed
    seen = made[1].seen[2].neighbours
    assert list(seen.ids) == [0]
    assert np.allclose(seen.positions[0], trace.positions[2, 0])
    assert np.allclose(made[1].seen[2].x, trace.positions[2, 1])


def test_same_seed_same_run_bit_for_bit() -> None:
    sc = load_scenario("circle20", seed=5).with_options(steps=60)
    a, b = run(sc), run(sc)
    assert np.array_equal(a.poses, b.poses)
    assert np.array_equal(a.risk, b.risk) and np.array_equal(a.D, b.D)
    assert np.array_equal(a.shape_s, b.shape_s)
    other = run(load_scenario("circle20", seed=6).with_options(steps=60))
    assert not np.array_equal(a.poses, other.poses)


def test_noisy_lagged_runs_are_reproducible_too() -> None:
    text = Path(load_scenario("swap3").source).read_text()
    text += "\n[model]\nlag_s = 0.1\nnoise_std = 0.02\n"
    sc = parse_scenario(text, source="noisy").with_options(steps=40)
    a, b = run(sc), run(sc)
    assert np.array_equal(a.poses, b.poses)
    c = run(parse_scenario(text, source="noisy", seed=1).with_options(steps=40))
    assert not np.array_equal(a.poses, c.poses)


class FrameLog:
    def __init__(self) -> None:
        self.started: Scenario | None = None
        self.frames: list[StepFrame] = []
        self.trace: Trace | None = None

    def on_start(self, scenario: Scenario) -> None:
        self.started = scenario

    def on_step(self, frame: StepFrame) -> None:
        self.frames.append(frame)

    def on_end(self, trace: Trace) -> None:
        self.trace = trace


def test_observer_sees_every_cycle_and_the_events() -> None:
    log = FrameLog()
    trace = run(load_scenario("swap3"), observer=log)
    assert log.started is not None and log.trace is trace
    assert len(log.frames) == trace.steps
    assert [f.step for f in log.frames] == list(range(trace.steps))
    assert log.frames[3].time_ns == round(3 * trace.dt * 1e9)
    assert np.array_equal(log.frames[5].poses, trace.poses[5])
    kinds = {e.kind for f in log.frames for e in f.events}
    assert "goal_reached" in kinds  # robots 1 and 2 arrive before the last step
    assert trace.completion_step == trace.steps  # stopped when every task was done
    assert trace.done[-1].all()


def test_batch_runs_write_the_fleet_mcap_layout(tmp_path: Path) -> None:
    from sim_backend.mcap_observer import McapObserver

    out = tmp_path / "swap3.mcap"
    trace = run(load_scenario("swap3").with_options(shaping=False, steps=120),
                observer=McapObserver(out))
    log = read_log(out)
    info = log.run_info()
    assert info is not None and info.scenario == "swap3" and not info.shaping
    states = log.table(RobotState)
    # one state per robot per recorded state: every cycle's, and the one after the last
    assert len(states.rows) == 3 * (trace.steps + 1)
    final = states.rows[states.publish_time_ns == round(trace.steps * trace.dt * 1e9)]
    assert sorted(final["robot_id"].tolist()) == [0, 1, 2]
    np.testing.assert_array_equal(final["x"], trace.positions[-1, final["robot_id"], 0])
    assert (final["cycle_time_us"] == 0).all()  # no control cycle behind it
    kinds = {ev.kind for _, ev in log.events()}
    assert EventKind.ENTERED_WEAK_DEADLOCK in kinds
    assert log.scene is not None and len(log.scene.robots) == 3


@pytest.mark.parametrize("name", ["narrow-passage", "polygons"])
def test_every_model_and_shape_runs_a_few_cycles(name: str) -> None:
    trace = run(load_scenario(name).with_options(steps=5))
    assert trace.steps == 5 and trace.qp_success.all()


def test_batch_logs_of_equal_runs_name_different_runs(tmp_path: Path) -> None:
    from sim_backend.mcap_observer import McapObserver, run_id

    scenario = load_scenario("swap3").with_options(shaping=True, steps=3)
    ids = []
    for k in range(2):
        run(scenario, observer=McapObserver(tmp_path / f"{k}.mcap"))
        info = read_log(tmp_path / f"{k}.mcap").run_info()
        assert info is not None
        ids.append(info.run_id)
    assert ids[0] != ids[1]
    assert all(i.startswith("swap3-seed0-shaping-on-") for i in ids)
    assert run_id(scenario, "x") == "swap3-seed0-shaping-on-x"


def test_final_arrivals_are_logged(tmp_path: Path) -> None:
    from sim_backend.mcap_observer import McapObserver

    out = tmp_path / "on.mcap"
    trace = run(load_scenario("swap3").with_options(shaping=True), observer=McapObserver(out))
    assert trace.completion_step == trace.steps  # stopped when the last robot arrived
    log = read_log(out)
    reached = [ev for _, ev in log.events() if ev.kind == EventKind.GOAL_REACHED]
    assert sorted(ev.robot_id for ev in reached) == [0, 1, 2]
    end_ns = round(trace.steps * trace.dt * 1e9)
    assert max(ev.stamp_ns for ev in reached) == end_ns
    rows = log.table(RobotState).rows
    last = rows[rows["stamp_ns"] == end_ns]
    assert last["at_goal"].all() and (last["tasks_done"] == 1).all()


def test_batch_and_distributed_metrics_count_a_reached_goal_as_one_task(tmp_path: Path) -> None:
    from sim_backend.fleet.fleet_metrics import fleet_metrics
    from sim_backend.mcap_observer import McapObserver
    from sim_backend.metrics import compute_metrics

    out = tmp_path / "swap3.mcap"
    scenario = load_scenario("swap3")
    trace = run(scenario, observer=McapObserver(out))
    assert trace.done[-1].all()
    batch = compute_metrics(trace).tasks_done_per_robot
    assert batch == (1, 1, 1)
    # the distributed runs' metrics read the same count off the robots' states
    assert fleet_metrics(out, scenario).tasks_done_per_robot == batch
