"""Log a batch run to MCAP in the fleet's layout (``agent.wire.mcap_log``).

:class:`McapObserver` is a :class:`~sim_backend.runner.RunObserver`: the runner knows
nothing of MCAP. Per cycle it writes every robot's ``RobotState`` (pose at the start of
the cycle, world-frame command, risk level, ``D``, CLF shape, solve stats) and
``VelocityCommand``, plus the cycle's events; at the start the ``RunInfo``, the map as
a ``LogScene`` and the scenario file as an attachment; at the end the run's
``Metrics``. Log time is simulated time [ns], so a batch log and a distributed log of
the same scenario read the same way.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from agent.wire.mcap_log import LogWriter
from agent.wire.messages import Event, EventKind, Metrics, RobotState, RunInfo, VelocityCommand
from agent.wire.scene import LogScene, SceneRobot, Station

from .metrics import compute_metrics
from .runner import StepFrame, Trace
from .scenario import Scenario


def run_id(scenario: Scenario) -> str:
    """``NAME-seedN-shaping-on|off``."""
    return f"{scenario.name}-seed{scenario.seed}-shaping-{'on' if scenario.shaping else 'off'}"


def scene_stations(scenario: Scenario) -> tuple[Station, ...]:
    """The workshop's stations with their stand-off circles (none without a workshop)."""
    if scenario.workshop is None:
        return ()
    return tuple(Station(name=s.name, x=s.center[0], y=s.center[1], radius=s.radius)
                 for s in scenario.workshop.stations)


def log_scene(scenario: Scenario) -> LogScene:
    """The scenario's map and robots as the log's ``LogScene``."""
    robots = tuple(
        SceneRobot(id=r.id, radius=r.radius, start=r.start, goal=r.goal, footprint=r.footprint)
        for r in scenario.robots
    )
    return LogScene(
        name=scenario.name,
        bounds=scenario.world.bounds_rect,
        circles=tuple((c.center[0], c.center[1], c.radius) for c in scenario.circles),
        polygons=tuple(p.vertices for p in scenario.polygons),
        robots=robots,
        stations=scene_stations(scenario),
        extra={"dt_s": scenario.world.dt, "steps": scenario.world.steps,
               "model": scenario.model.kind, "description": scenario.description},
    )


class McapObserver:
    """Writes the run to ``path``; closes the file at :meth:`on_end` (or :meth:`close`)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._writer: LogWriter | None = None
        self._radii: dict[int, float] = {}
        self._goal_count: dict[int, int] = {}

    def on_start(self, scenario: Scenario) -> None:
        info = RunInfo(stamp_ns=0, run_id=run_id(scenario), scenario=scenario.name,
                       n_robots=len(scenario.robots), shaping=scenario.shaping,
                       seed=scenario.seed, params_json=json.dumps(_params(scenario)))
        self._writer = LogWriter(self.path, source="batch", scene=log_scene(scenario), run=info,
                                 flush_interval_s=None)
        source = Path(scenario.source)
        if source.is_file():
            self._writer.add_attachment(source.name, source.read_bytes(),
                                        media_type="application/toml")
        self._radii = {r.id: r.radius for r in scenario.robots}
        self._goal_count = {r.id: 0 for r in scenario.robots}

    def on_step(self, frame: StepFrame) -> None:
        w = self._writer
        if w is None:
            return
        t = frame.time_ns
        for i, out in enumerate(frame.outputs):
            rid = int(frame.ids[i])
            pose = frame.poses[i]
            heading = float(pose[2]) if pose.shape[0] >= 3 else 0.0
            u = out.u
            vx, vy = float(u[0]), float(u[1])
            if pose.shape[0] >= 3:  # body-frame command -> world frame
                c, s = math.cos(heading), math.sin(heading)
                vx, vy = c * vx - s * vy, s * vx + c * vy
            omega = float(u[2]) if u.shape[0] >= 3 else 0.0
            state = RobotState(
                robot_id=rid, stamp_ns=t, seq=frame.step, x=float(pose[0]), y=float(pose[1]),
                heading=heading, vx=vx, vy=vy, omega=omega,
                goal_error=float(math.hypot(*frame.errors[i][:2])), risk=out.risk,
                D=float(out.D), theta=out.theta, s=tuple(float(v) for v in out.s[:3]),
                solve_time_us=_us(out.solve_time_s), cycle_time_us=_us(out.cycle_time_s),
                n_constraints=min(out.n_constraints, 0xFFFF), qp_success=out.success,
                tasks_done=self._goal_count.get(rid, 0), at_goal=bool(frame.done[i]),
                radius=self._radii.get(rid, 0.0),
            )
            w.write(state, log_time_ns=t)
            w.write(VelocityCommand(robot_id=rid, stamp_ns=t, seq=frame.step, vx=vx, vy=vy,
                                    omega=omega), log_time_ns=t)
        for ev in frame.events:
            if ev.kind in ("goal_reached", "task_completed"):
                self._goal_count[ev.robot] = self._goal_count.get(ev.robot, 0) + 1
            w.write(Event(robot_id=ev.robot, stamp_ns=ev.time_ns, kind=EventKind[ev.kind.upper()],
                          value=ev.value, detail=ev.detail[:200]), log_time_ns=ev.time_ns)

    def on_end(self, trace: Trace) -> None:
        w = self._writer
        if w is None:
            return
        end_ns = round(trace.steps * trace.dt * 1e9)
        values = _metric_values(compute_metrics(trace).to_json())
        w.write(Metrics(stamp_ns=end_ns, values=tuple(values)), log_time_ns=end_ns)
        self.close()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _us(seconds: float) -> int:
    return max(0, min(round(seconds * 1e6), 0xFFFF_FFFF))


def _params(scenario: Scenario) -> dict[str, Any]:
    c = scenario.controller
    return {"dt_s": scenario.world.dt, "steps": scenario.world.steps,
            "model": scenario.model.kind, "p": c.p, "gamma_gain": c.gamma_gain,
            "gamma_power": c.gamma_power, "rho_robot": c.rho.robot,
            "rho_obstacle": c.rho.obstacle, "D0": c.D0, "mu": c.mu, "zeta": c.zeta,
            "sensing_radius": c.sensing_radius}


def _metric_values(data: dict[str, Any], prefix: str = "") -> list[tuple[str, float]]:
    """Flatten the numeric leaves of the metrics JSON into ``(name, value)`` pairs."""
    out: list[tuple[str, float]] = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, bool):
            out.append((name, float(value)))
        elif isinstance(value, int | float):
            out.append((name, float(value)))
        elif isinstance(value, dict):
            out += _metric_values(value, f"{name}.")
    return out
