"""The deterministic synchronous batch runner.

Each control cycle, in order: every robot evaluates its task and senses (from the
poses at the start of the cycle), every robot's own :class:`Controller` computes its
command, then every robot's model advances by ``dt``. No robot sees another's command
of the same cycle, and nothing depends on wall-clock time, so the same scenario and
seed give the same trajectories, bit for bit.

Sensing (what goes into each robot's :class:`Observation`, :mod:`agent.sensing`):

- neighbours: every other robot whose centre lies within
  ``sensing_radius + own radius + its radius`` of the robot's centre, i.e. whose
  bounding disc is at most ``sensing_radius`` from the robot's bounding disc;
- obstacles: every obstacle whose surface is within ``sensing_radius`` of the robot's
  bounding disc (circle: ``|p - c| - r_c - r <= R_s``; polygon: signed distance of the
  centre minus ``r``);
- the workspace bounds (``world.bounds``), always;
- links: the current positions of the robots named by the task's ``links`` (a
  formation's graph neighbours, connectivity CBFs of eq. 49b), whatever their distance.

The run is recorded in memory as a :class:`Trace` (per-step arrays for the metrics).
A :class:`RunObserver` sees every cycle as a :class:`StepFrame`, so a log writer
(MCAP) can follow a run without the runner knowing the format.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agent import sensing
from agent.control.config import ControllerConfig
from agent.control.types import (
    ControlOutput,
    Neighbours,
    Observation,
    Polygon,
    RiskLevel,
)
from agent.knot.planner import KnotPlanner
from agent.route import Route
from agent.scenario import Scenario
from agent.tasks import RoutedNavigationTask, Task, TaskStatus
from agent.yielding import Peer, RightOfWay

from .models import Model, ModelState, model_of

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class ControllerLike(Protocol):
    """What the runner needs from a controller (``agent.control.controller.Controller``)."""

    def step(self, obs: Observation) -> ControlOutput: ...

    def reset(self) -> None: ...


ControllerFactory = Callable[[ControllerConfig, int], ControllerLike]
"""Builds one robot's controller from its config and the model's state dimension."""


def default_controller(config: ControllerConfig, n: int) -> ControllerLike:
    """The deadlock-aware controller of ``agent.control``."""
    from agent.control.controller import Controller

    return Controller(config, n=n)


@dataclass(frozen=True, kw_only=True, slots=True)
class SimEvent:
    """Something that happened to one robot at ``time_ns`` [ns of simulated time].

    ``kind`` is the lower-case name of an ``agent.wire.messages.EventKind``, with
    ``value`` as that kind defines it: ``"entered_weak_deadlock"`` and
    ``"entered_strong_deadlock"`` (``value`` = ``D``), ``"left_deadlock"`` (``value`` =
    the episode's length [s]), ``"goal_reached"`` (``value`` = goal error [m]),
    ``"task_completed"`` (``value`` = the robot's completed-task count; a station
    tour's visits, Sec. VIII-A), ``"qp_failed"`` (``detail`` = solver status),
    ``"stall_started"`` (``value`` = the task error [m]) and
    ``"stall_ended"`` (``value`` = the stall's length [s]; :mod:`agent.control.stall`).
    """

    time_ns: int
    robot: int
    kind: str
    value: float = 0.0
    detail: str = ""


@dataclass(frozen=True, slots=True)
class StepFrame:
    """One control cycle as an observer sees it (poses before the cycle's motion).

    ``poses`` [N, n]; ``velocities`` [N, 2] world-frame velocity each robot had when
    sensing [m/s]; ``commands`` [N, m]; ``errors`` [N, k] task errors; ``done`` [N];
    ``outputs`` each robot's controller output; ``events`` of this cycle.
    """

    step: int
    time_ns: int
    ids: NDArray[np.int64]
    poses: FloatArray
    velocities: FloatArray
    commands: FloatArray
    errors: FloatArray
    done: BoolArray
    outputs: tuple[ControlOutput, ...]
    events: tuple[SimEvent, ...]


class RunObserver(Protocol):
    """Follows a run: called before the first cycle, after each cycle, at the end."""

    def on_start(self, scenario: Scenario) -> None: ...

    def on_step(self, frame: StepFrame) -> None: ...

    def on_end(self, trace: Trace) -> None: ...


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class Trace:
    """A finished run, recorded per control cycle (``T`` cycles, ``N`` robots).

    ``poses`` [T+1, N, n] (row ``t`` is the state at time ``t * dt``); ``velocities``
    [T, N, 2] world-frame velocity applied during cycle ``t`` [m/s]; ``commands``
    [T, N, m]; ``goal_error`` [T+1, N] task error norms [m]; ``done`` [T+1, N];
    ``risk`` [T, N] (``RiskLevel`` values); ``D`` [T, N]; ``shape_theta`` [T, N] [rad];
    ``shape_s`` [T, N, k]; ``delta`` [T, N] CLF slack; ``cycle_time_s``,
    ``solve_time_s`` [T, N] [s]; ``qp_success`` [T, N]; ``n_constraints`` [T, N];
    ``completion_step`` the first cycle at whose start every task was done, if any;
    ``tasks_done`` [T+1, N] tasks completed so far (station tours; zeros otherwise);
    ``stalled`` [T, N] whether the robot's controller counted it stalled in cycle ``t``.
    """

    scenario: Scenario
    dt: float
    ids: NDArray[np.int64]
    poses: FloatArray
    velocities: FloatArray
    commands: FloatArray
    goal_error: FloatArray
    done: BoolArray
    risk: NDArray[np.int8]
    D: FloatArray
    shape_theta: FloatArray
    shape_s: FloatArray
    delta: FloatArray
    cycle_time_s: FloatArray
    solve_time_s: FloatArray
    qp_success: BoolArray
    n_constraints: NDArray[np.int32]
    completion_step: int | None
    events: tuple[SimEvent, ...]
    tasks_done: NDArray[np.int64] | None = None
    stalled: BoolArray | None = None

    @property
    def steps(self) -> int:
        """Control cycles run, ``T``."""
        return int(self.risk.shape[0])

    @property
    def positions(self) -> FloatArray:
        """[T+1, N, 2] [m; world frame]."""
        return self.poses[:, :, :2]

    @property
    def headings(self) -> FloatArray:
        """[T+1, N] [rad] (zeros for the integrator)."""
        if self.poses.shape[2] >= 3:
            return self.poses[:, :, 2]
        return np.zeros(self.poses.shape[:2])


class Simulation:
    """A fleet stepping in lockstep; :func:`run` drives one to the end.

    ``controller_factory`` builds each robot's controller (default: the
    deadlock-aware controller); tests inject doubles here.
    """

    def __init__(self, scenario: Scenario,
                 controller_factory: ControllerFactory | None = None) -> None:
        self.scenario = scenario
        factory = controller_factory or default_controller
        robots = scenario.robots
        self.ids = np.array([r.id for r in robots], dtype=np.int64)
        self.n = scenario.model.n
        self.dt = scenario.world.dt
        self._dt_ns = round(self.dt * 1e9)
        self.models: list[Model] = [model_of(scenario, r.id) for r in robots]
        self.tasks: list[Task] = [scenario.task(r.id) for r in robots]
        configs = [scenario.controller_config(r.id) for r in robots]
        self.controllers = [factory(c, self.n) for c in configs]
        self.states: list[ModelState] = [
            m.initial(scenario.initial_pose(r.id)) for m, r in zip(self.models, robots,
                                                                   strict=True)
        ]
        self._index = {int(i): k for k, i in enumerate(self.ids)}
        self._radii = np.array([r.radius for r in robots])
        self._sensing = np.array([c.sensing_radius for c in configs])
        fps = [r.footprint_array() for r in robots]
        self._footprints: tuple[Polygon | None, ...] | None = (
            tuple(None if f is None else Polygon(f) for f in fps)
            if any(f is not None for f in fps) else None
        )
        self._obstacles = scenario.obstacles()
        self.step_index = 0
        self._risk = [RiskLevel.COMPLETELY_FREE] * len(robots)
        self._was_done = [False] * len(robots)
        self._qp_ok = [True] * len(robots)
        self._deadlock_since = [0] * len(robots)
        self._tasks_done = [0] * len(robots)
        self._stalled_since: list[int | None] = [None] * len(robots)
        self._stalled = [False] * len(robots)
        """Per robot: stalled for at least ``stall_act_s`` (the stall is being resolved)."""
        self._act_s = [c.stall_act_s for c in configs]
        self._v_max = [c.v_max for c in configs]
        # stall resolution (routes, right of way) belongs to the deadlock-aware controller:
        # with shaping off the fleet is the plain CLF-CBF-QP baseline
        self.right_of_way: list[RightOfWay | None] = [
            RightOfWay(int(r.id), r.radius, _route_getter(t), self._route_of)
            if isinstance(t, RoutedNavigationTask) and scenario.shaping else None
            for r, t in zip(robots, self.tasks, strict=True)]
        self.knots: KnotPlanner | None = None
        if scenario.shaping and robots and all(isinstance(t, RoutedNavigationTask)
                                               for t in self.tasks):
            self.knots = KnotPlanner(
                scenario.clearance_map(), self._radii.tolist(),
                np.array([r.goal for r in robots], dtype=np.float64),
                walls=scenario.clearance_map(walls_only=True))
        self._planned = [False] * len(robots)
        self._stalling = [False] * len(robots)
        """Per robot: stalled (:mod:`agent.control.stall`), however long."""

    @property
    def poses(self) -> FloatArray:
        """[N, n] current poses."""
        return np.array([s.x for s in self.states])

    def evaluate_tasks(self) -> list[TaskStatus]:
        """Every robot's task at the current poses."""
        poses = self.poses
        out = []
        for task, state in zip(self.tasks, self.states, strict=True):
            peers = {pid: poses[self._index[pid], :2] for pid in task.peers}
            out.append(task.evaluate(state.x, peers))
        if any(row is not None for row in self.right_of_way):
            out = self._give_way(poses, out)
        if self.knots is not None:
            out = self._untie(poses, out)
        return out

    def _untie(self, poses: FloatArray, statuses: list[TaskStatus]) -> list[TaskStatus]:
        """Knots (:mod:`agent.knot`): a robot in a knot aims at its plan's next vertex."""
        assert self.knots is not None
        P = poses[:, :2]
        targets = self.knots.update(self.step_index * self.dt, P, self._stalling,
                                    [s.done for s in statuses],
                                    [s.progress_m for s in statuses])
        out = list(statuses)
        for i, target in enumerate(targets):
            self._planned[i] = target is not None
            if target is not None:
                dx, dy = target[0] - P[i, 0], target[1] - P[i, 1]
                out[i] = replace(statuses[i], e=np.array([-dx, -dy]),
                                 u_bar=self._towards(i, dx, dy))
        return out

    def _towards(self, i: int, dx: float, dy: float) -> FloatArray:
        """A nominal input (``u_bar`` of eq. 6a) at the robot's top speed towards a plan's
        vertex ``(dx, dy)`` [m] away, slowing over the last ``KNOT_SLOW_M``."""
        d = math.hypot(dx, dy)
        v = self._v_max[i] * min(1.0, d / KNOT_SLOW_M) / max(d, 1e-9)
        vx, vy = v * dx, v * dy
        if self.n == 2:
            return np.array([vx, vy])
        th = float(self.states[i].x[2])
        c, s = math.cos(th), math.sin(th)
        return np.array([c * vx + s * vy, -s * vx + c * vy, 0.0])

    def _route_of(self, robot_id: int) -> Route | None:
        """The route robot ``robot_id`` follows now: its refuge while it yields."""
        k = self._index.get(robot_id)
        if k is None:
            return None
        row = self.right_of_way[k]
        if row is not None and row.refuge is not None:
            return row.refuge
        task = self.tasks[k]
        return task.route if isinstance(task, RoutedNavigationTask) else None

    def _give_way(self, poses: FloatArray, statuses: list[TaskStatus]) -> list[TaskStatus]:
        """Right of way (:mod:`agent.yielding`): a yielding robot aims at its refuge."""
        P = poses[:, :2]
        near = sensing.neighbour_mask(P, self._radii, self._sensing)
        ranks = [row.rank if row is not None else float(i)
                 for row, i in zip(self.right_of_way, self.ids, strict=True)]
        t_s = self.step_index * self.dt
        out = list(statuses)
        for i, row in enumerate(self.right_of_way):
            if row is None:
                continue
            peers = [Peer(id=int(self.ids[j]), p=(float(P[j, 0]), float(P[j, 1])),
                          radius=float(self._radii[j]), rank=ranks[j], stalled=self._stalled[j])
                     for j in np.flatnonzero(near[i]).tolist()]
            p = (float(P[i, 0]), float(P[i, 1]))
            if self._stalled[i]:
                task = self.tasks[i]
                if isinstance(task, RoutedNavigationTask) and not task.engaged:
                    task.engage()
                    out[i] = task.evaluate(self.states[i].x, {})
            refuge = row.update(t_s, p, self._stalled[i], statuses[i].done, peers)
            if refuge is not None:
                cx, cy = refuge.carrot(*p)
                out[i] = replace(statuses[i], e=np.array([p[0] - cx, p[1] - cy]))
        return out

    def observations(self, statuses: Sequence[TaskStatus]) -> list[Observation]:
        """What each robot senses now (rules in :mod:`agent.sensing`)."""
        poses = self.poses
        P = poses[:, :2]
        headings = poses[:, 2] if self.n >= 3 else np.zeros(len(P))
        r = self._radii
        near = sensing.neighbour_mask(P, r, self._sensing)
        seen = sensing.sensed_obstacles(P, r, self._sensing, self._obstacles)
        fps = self._footprints
        out = []
        for i, status in enumerate(statuses):
            idx = np.flatnonzero(near[i])
            neighbours = Neighbours(
                ids=self.ids[idx], positions=P[idx], radii=r[idx], headings=headings[idx],
                footprints=None if fps is None else tuple(fps[j] for j in idx),
            )
            task = self.tasks[i]
            link_ids = task.links
            links = (P[[self._index[j] for j in link_ids]] if link_ids
                     else np.zeros((0, 2)))
            routed = isinstance(task, RoutedNavigationTask) and task.engaged
            out.append(Observation(x=self.states[i].x.copy(), e=status.e, neighbours=neighbours,
                                   obstacles=seen[i], u_bar=status.u_bar, links=links,
                                   done=status.done, progress_m=status.progress_m,
                                   routed=routed, planned=self._planned[i]))
        return out

    def step(self, statuses: Sequence[TaskStatus]) -> tuple[list[ControlOutput],
                                                            list[SimEvent]]:
        """One control cycle from already evaluated ``statuses``; advances the models."""
        observations = self.observations(statuses)
        outputs = [c.step(o) for c, o in zip(self.controllers, observations, strict=True)]
        events = self._events(statuses, outputs)
        self.states = [m.step(s, o.u, self.dt)
                       for m, s, o in zip(self.models, self.states, outputs, strict=True)]
        self.step_index += 1
        return outputs, events

    def _events(self, statuses: Sequence[TaskStatus],
                outputs: Sequence[ControlOutput]) -> list[SimEvent]:
        t = self.step_index * self._dt_ns
        weak = RiskLevel.WEAK_DEADLOCK
        events = []
        for i, (status, out) in enumerate(zip(statuses, outputs, strict=True)):
            rid = int(self.ids[i])
            if status.done and not self._was_done[i]:
                events.append(SimEvent(time_ns=t, robot=rid, kind="goal_reached",
                                       value=status.error_norm))
            self._was_done[i] = status.done
            if status.tasks_done > self._tasks_done[i]:
                events.append(SimEvent(time_ns=t, robot=rid, kind="task_completed",
                                       value=float(status.tasks_done)))
            self._tasks_done[i] = status.tasks_done
            old, new = self._risk[i], out.risk
            if new == RiskLevel.STRONG_DEADLOCK and old != new:
                events.append(SimEvent(time_ns=t, robot=rid, kind="entered_strong_deadlock",
                                       value=out.D))
            elif new == weak and old < weak:
                events.append(SimEvent(time_ns=t, robot=rid, kind="entered_weak_deadlock",
                                       value=out.D))
            if new >= weak and old < weak:
                self._deadlock_since[i] = t
            elif new < weak and old >= weak:
                length_s = (t - self._deadlock_since[i]) * 1e-9
                events.append(SimEvent(time_ns=t, robot=rid, kind="left_deadlock",
                                       value=length_s))
            self._risk[i] = new
            if not out.success and self._qp_ok[i]:
                events.append(SimEvent(time_ns=t, robot=rid, kind="qp_failed",
                                       detail=out.status))
            self._qp_ok[i] = out.success
            self._stalled[i] = out.stalled and out.stall_s >= self._act_s[i]
            self._stalling[i] = out.stalled
            since = self._stalled_since[i]
            if out.stalled and since is None:
                self._stalled_since[i] = t
                events.append(SimEvent(time_ns=t, robot=rid, kind="stall_started",
                                       value=status.error_norm))
            elif not out.stalled and since is not None:
                self._stalled_since[i] = None
                events.append(SimEvent(time_ns=t, robot=rid, kind="stall_ended",
                                       value=(t - since) * 1e-9))
        return events

    def time_ns(self) -> int:
        return self.step_index * self._dt_ns


KNOT_SLOW_M = 0.25
"""A robot in a knot slows down over this distance [m] before its plan's next vertex."""


def _route_getter(task: RoutedNavigationTask) -> Callable[[], Route]:
    """The task's route, computed when first asked for."""
    return lambda: task.route


def run(scenario: Scenario, *, controller_factory: ControllerFactory | None = None,
        observer: RunObserver | None = None, stop_when_done: bool = True) -> Trace:
    """Run ``scenario`` for ``world.steps`` cycles (or until every task is done).

    Switch shaping or change the step limit with :meth:`Scenario.with_options` first.
    """
    sim = Simulation(scenario, controller_factory)
    T, N, n = scenario.world.steps, len(scenario.robots), sim.n
    m = sim.models[0].m if sim.models else n
    k = 2
    rec = _Recorder(T, N, n, m, k)
    if observer is not None:
        observer.on_start(scenario)
    completion: int | None = None
    events: list[SimEvent] = []
    velocities = np.zeros((N, 2))
    for t in range(T):
        statuses = sim.evaluate_tasks()
        rec.state(t, sim.poses, statuses)
        if completion is None and all(s.done for s in statuses):
            completion = t
            if stop_when_done:
                rec.truncate(t)
                break
        poses = sim.poses
        outputs, step_events = sim.step(statuses)
        velocities_next = np.array([mod.world_velocity(s)
                                    for mod, s in zip(sim.models, sim.states, strict=True)])
        rec.cycle(t, outputs, velocities_next)
        events += step_events
        if observer is not None:
            observer.on_step(StepFrame(
                step=t, time_ns=t * sim._dt_ns, ids=sim.ids, poses=poses,
                velocities=velocities, commands=rec.commands[t].copy(),
                errors=np.array([s.e for s in statuses]),
                done=np.array([s.done for s in statuses]), outputs=tuple(outputs),
                events=tuple(step_events),
            ))
        velocities = velocities_next
    else:
        statuses = sim.evaluate_tasks()
        rec.state(T, sim.poses, statuses)
        if completion is None and all(s.done for s in statuses):
            completion = T
    trace = rec.trace(scenario, sim.ids, completion, tuple(events))
    if observer is not None:
        observer.on_end(trace)
    return trace


class _Recorder:
    """Preallocated per-step arrays of one run."""

    def __init__(self, T: int, N: int, n: int, m: int, k: int) -> None:
        self.T = T
        self.poses = np.zeros((T + 1, N, n))
        self.goal_error = np.zeros((T + 1, N))
        self.tasks_done = np.zeros((T + 1, N), dtype=np.int64)
        self.done = np.zeros((T + 1, N), dtype=bool)
        self.velocities = np.zeros((T, N, 2))
        self.commands = np.zeros((T, N, m))
        self.risk = np.zeros((T, N), dtype=np.int8)
        self.D = np.zeros((T, N))
        self.shape_theta = np.zeros((T, N))
        self.shape_s = np.zeros((T, N, k))
        self.delta = np.zeros((T, N))
        self.cycle_time_s = np.zeros((T, N))
        self.solve_time_s = np.zeros((T, N))
        self.qp_success = np.zeros((T, N), dtype=bool)
        self.n_constraints = np.zeros((T, N), dtype=np.int32)
        self.stalled = np.zeros((T, N), dtype=bool)

    def state(self, t: int, poses: FloatArray, statuses: Sequence[TaskStatus]) -> None:
        self.poses[t] = poses
        self.goal_error[t] = [s.error_norm for s in statuses]
        self.tasks_done[t] = [s.tasks_done for s in statuses]
        self.done[t] = [s.done for s in statuses]

    def cycle(self, t: int, outputs: Sequence[ControlOutput], velocities: FloatArray) -> None:
        self.velocities[t] = velocities
        for i, o in enumerate(outputs):
            self.commands[t, i] = o.u
            self.risk[t, i] = int(o.risk)
            self.D[t, i] = o.D
            self.shape_theta[t, i] = o.theta
            s = np.asarray(o.s, dtype=np.float64)
            self.shape_s[t, i, : s.shape[0]] = s[: self.shape_s.shape[2]]
            self.delta[t, i] = o.delta
            self.cycle_time_s[t, i] = o.cycle_time_s
            self.solve_time_s[t, i] = o.solve_time_s
            self.qp_success[t, i] = o.success
            self.n_constraints[t, i] = o.n_constraints
            self.stalled[t, i] = o.stalled

    def truncate(self, t: int) -> None:
        """Keep cycles ``< t`` and states ``<= t``."""
        self.T = t
        for name in ("poses", "goal_error", "done", "tasks_done"):
            setattr(self, name, getattr(self, name)[: t + 1])
        for name in ("velocities", "commands", "risk", "D", "shape_theta", "shape_s", "delta",
                     "cycle_time_s", "solve_time_s", "qp_success", "n_constraints",
                     "stalled"):
            setattr(self, name, getattr(self, name)[:t])

    def trace(self, scenario: Scenario, ids: NDArray[np.int64], completion: int | None,
              events: tuple[SimEvent, ...]) -> Trace:
        return Trace(
            scenario=scenario, dt=scenario.world.dt, ids=ids, poses=self.poses,
            velocities=self.velocities, commands=self.commands, goal_error=self.goal_error,
            done=self.done, risk=self.risk, D=self.D, shape_theta=self.shape_theta,
            shape_s=self.shape_s, delta=self.delta, cycle_time_s=self.cycle_time_s,
            solve_time_s=self.solve_time_s, qp_success=self.qp_success,
            n_constraints=self.n_constraints, completion_step=completion, events=events,
            tasks_done=self.tasks_done, stalled=self.stalled,
        )
