"""A synthetic fleet run for benchmarks and demos (not a simulation of the controller).

``synthetic_run`` moves ``robots`` discs between the stations of a small factory map in
the A-B-C-D order of Sec. VIII-A: each robot drives straight to the stand-off circle of
its next station, stops there for a service time (a completed task), and now and then
stalls on the way with a weak or strong deadlock reported and its CLF shape deformed.
It yields a states table and the ``MapInfo``; nothing here is physics.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from agent.control.types import Obstacles
from analytics.frames import (
    AT_GOAL,
    CYCLE_TIME_US,
    GOAL_ERROR,
    HEADING,
    RADIUS,
    RISK,
    ROBOT,
    SHAPE_S1,
    SHAPE_S2,
    SHAPE_THETA,
    SOLVE_TIME_US,
    T_S,
    TASKS_DONE,
    TRIAL,
    VX,
    VY,
    D,
    MapInfo,
    Station,
    X,
    Y,
    validate_states,
)


def factory_map(width: float = 6.0, height: float = 4.0) -> MapInfo:
    """Four stations A-D with stand-off circles and a few round pillars (cf. Fig. 14)."""
    w, h = width, height
    stations = (
        Station(name="A", x=0.2 * w, y=0.75 * h, radius=0.35),
        Station(name="B", x=0.8 * w, y=0.25 * h, radius=0.35),
        Station(name="C", x=0.8 * w, y=0.75 * h, radius=0.35),
        Station(name="D", x=0.2 * w, y=0.25 * h, radius=0.35),
    )
    circles = np.array([(s.x, s.y, 0.2) for s in stations] + [(0.5 * w, 0.5 * h, 0.25)])
    return MapInfo(bounds=(0.0, w, 0.0, h), obstacles=Obstacles(circles=circles),
                   stations=stations)


def synthetic_run(
    *,
    robots: int = 6,
    duration_s: float = 300.0,
    rate_hz: float = 20.0,
    trial: str = "synthetic",
    seed: int = 0,
    stall_rate_per_min: float = 0.5,
    map_info: MapInfo | None = None,
) -> tuple[pd.DataFrame, MapInfo]:
    """States of ``robots`` robots for ``duration_s`` seconds at ``rate_hz``, and the map."""
    rng = np.random.default_rng(seed)
    world = map_info or factory_map()
    stations = np.array([(s.x, s.y, s.radius) for s in world.stations])
    steps = round(duration_s * rate_hz)
    dt = 1.0 / rate_hz
    radius = 0.12
    speed_max = 0.3
    pos = np.column_stack([
        rng.uniform(world.bounds[0] + 0.5, world.bounds[1] - 0.5, robots),
        rng.uniform(world.bounds[2] + 0.5, world.bounds[3] - 0.5, robots),
    ])  # fmt: skip
    target = rng.integers(0, len(stations), robots)
    angle = rng.uniform(0, 2 * np.pi, robots)
    service = np.zeros(robots)
    stall = np.zeros(robots)
    stall_level = np.zeros(robots, dtype=np.int64)
    tasks = np.zeros(robots, dtype=np.int64)
    p_stall = stall_rate_per_min / 60.0 * dt

    shape = (steps, robots)
    out = {name: np.empty(shape) for name in (X, Y, HEADING, VX, VY, GOAL_ERROR, D,
                                              SHAPE_THETA, SHAPE_S1, SHAPE_S2)}
    risk = np.zeros(shape, dtype=np.int64)
    tasks_out = np.zeros(shape, dtype=np.int64)
    at_goal = np.zeros(shape, dtype=bool)
    for k in range(steps):
        centre = stations[target, :2]
        goal = centre + (stations[target, 2] + radius)[:, None] * np.column_stack(
            [np.cos(angle), np.sin(angle)]
        )
        error = goal - pos
        distance = np.hypot(error[:, 0], error[:, 1])
        arrived = (distance < 0.02) & (service <= 0)
        service = np.where(arrived, rng.uniform(3.0, 8.0, robots), service)
        serving = service > 0
        start_stall = ~serving & (stall <= 0) & (rng.random(robots) < p_stall)
        stall = np.where(start_stall, rng.exponential(6.0, robots), stall)
        stall_level = np.where(start_stall, rng.integers(2, 4, robots), stall_level)
        stalled = stall > 0
        moving = ~serving & ~stalled
        step = np.minimum(distance, speed_max * dt)
        direction = error / np.maximum(distance, 1e-9)[:, None]
        velocity = np.where(moving[:, None], direction * (step / dt)[:, None], 0.0)
        velocity += rng.normal(0.0, 0.004, velocity.shape) * moving[:, None]
        pos = pos + velocity * dt
        done = serving & (service - dt <= 0)
        tasks += done
        target = np.where(done, (target + 1) % len(stations), target)
        angle = np.where(done, rng.uniform(0, 2 * np.pi, robots), angle)
        service = np.maximum(service - dt, 0.0)
        stall = np.maximum(stall - dt, 0.0)
        near = moving & (distance < 0.6)
        out[X][k], out[Y][k] = pos[:, 0], pos[:, 1]
        out[HEADING][k] = np.arctan2(direction[:, 1], direction[:, 0])
        out[VX][k], out[VY][k] = velocity[:, 0], velocity[:, 1]
        out[GOAL_ERROR][k] = np.where(serving, 0.0, distance)
        out[D][k] = np.where(stalled, -0.05, np.where(near, 0.3, np.inf))
        out[SHAPE_THETA][k] = np.where(stalled, 0.6, 0.0)
        out[SHAPE_S1][k] = 1.0
        out[SHAPE_S2][k] = np.where(stalled, 0.15, 1.0)
        risk[k] = np.where(stalled, stall_level, np.where(near, 1, 0))
        tasks_out[k] = tasks
        at_goal[k] = serving
    solve = rng.gamma(4.0, 250.0, shape)
    table: dict[str, object] = {name: values.T.ravel() for name, values in out.items()}
    table |= {
        TRIAL: trial,
        T_S: np.tile(np.arange(steps) * dt, robots),
        ROBOT: np.repeat(np.arange(robots), steps),
        RISK: risk.T.ravel(),
        SOLVE_TIME_US: solve.T.ravel(),
        CYCLE_TIME_US: (solve * 1.3 + 150.0).T.ravel(),
        TASKS_DONE: tasks_out.T.ravel(),
        AT_GOAL: at_goal.T.ravel(),
        RADIUS: radius,
    }
    return validate_states(pd.DataFrame(table), source=f"synthetic {trial}"), world
