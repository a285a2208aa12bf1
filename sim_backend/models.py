"""Kinematic robot models, all with one shape: ``step(state, u, dt) -> state``.

A model turns a velocity command into motion the way a robot's wheels would: the
command is clipped to the input limits, tracked with an optional first-order lag and
disturbed by optional seeded Gaussian noise, then integrated over ``dt``.

- :class:`SingleIntegrator` ``p_dot = u`` (Sec. VI-B), state ``[px, py]``, input
  ``[vx, vy]`` [m/s; world frame].
- :class:`HolonomicBase` ``x_dot = [R(theta) [vx, vy], omega]`` (Sec. VIII-A), state
  ``[px, py, theta]``, input ``[vx, vy, omega]`` in the BODY frame [m/s, rad/s].

:class:`PerfectTracking` applies every command exactly and is the test double;
:func:`model_of` builds the model a scenario gives one of its robots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agent.errors import ConfigError
from agent.scenario import Scenario

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ModelState:
    """Pose ``x`` [n] and the velocity ``v`` [m] the actuators currently deliver.

    ``v`` is in the input's coordinates (body frame for the holonomic base); it is what
    the lag tracks towards the command.
    """

    x: FloatArray
    v: FloatArray


@dataclass(frozen=True, kw_only=True, slots=True)
class Actuation:
    """How a command becomes the velocity a robot actually moves with.

    ``u_max`` per-component bound ``|u_i| <= u_max[i]`` (``None``: none); ``speed_max``
    bound on the planar speed ``||(u_0, u_1)||`` [m/s] (``None``: none); ``lag_s``
    time constant ``tau`` [s] of the first-order tracking ``v_dot = (u - v) / tau``
    (0: instant); ``noise_std`` standard deviation of the Gaussian noise added to every
    velocity component each step [m/s or rad/s] (0: none); ``seed`` of that noise.
    """

    u_max: tuple[float, ...] | None = None
    speed_max: float | None = None
    lag_s: float = 0.0
    noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.u_max is not None and not all(math.isfinite(b) and b > 0 for b in self.u_max):
            raise ConfigError(field="u_max", problem="each bound must be a finite number > 0")
        if self.speed_max is not None and not (
            math.isfinite(self.speed_max) and self.speed_max > 0
        ):
            raise ConfigError(field="speed_max", problem="must be a finite number > 0")
        if not (math.isfinite(self.lag_s) and self.lag_s >= 0):
            raise ConfigError(field="lag_s", problem="must be >= 0")
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ConfigError(field="noise_std", problem="must be >= 0")


class Model(Protocol):
    """A robot's motion: ``n`` state and ``m`` input coordinates."""

    @property
    def n(self) -> int: ...

    @property
    def m(self) -> int: ...

    def initial(self, x0: FloatArray) -> ModelState:
        """At rest at pose ``x0`` [n]."""
        ...

    def step(self, state: ModelState, u: FloatArray, dt: float) -> ModelState:
        """The state ``dt`` [s] after applying command ``u`` [m] from ``state``."""
        ...

    def world_velocity(self, state: ModelState) -> FloatArray:
        """Planar velocity [m/s; world frame] that ``state`` moves with."""
        ...


class _Actuated:
    """Limits, lag and noise shared by the kinematic models."""

    n: int
    m: int

    def __init__(self, actuation: Actuation | None = None) -> None:
        self.actuation = actuation or Actuation()
        a = self.actuation
        if a.u_max is not None and len(a.u_max) != self.m:
            raise ConfigError(field="u_max", problem=f"needs {self.m} bounds, got {len(a.u_max)}")
        self._u_max = None if a.u_max is None else np.asarray(a.u_max, dtype=np.float64)
        self._rng = np.random.default_rng(a.seed)

    def initial(self, x0: FloatArray) -> ModelState:
        x = np.asarray(x0, dtype=np.float64).copy()
        if x.shape != (self.n,):
            raise ConfigError(field="x0", problem=f"needs shape ({self.n},), got {x.shape}")
        return ModelState(x=x, v=np.zeros(self.m))

    def clip(self, u: FloatArray) -> FloatArray:
        """``u`` within the box ``u_max`` and the planar speed bound."""
        u = np.asarray(u, dtype=np.float64)
        if self._u_max is not None:
            u = np.clip(u, -self._u_max, self._u_max)
        speed_max = self.actuation.speed_max
        if speed_max is not None:
            speed = math.hypot(u[0], u[1])
            if speed > speed_max:
                u = u.copy()
                u[:2] *= speed_max / speed
        return u

    def velocity(self, state: ModelState, u: FloatArray, dt: float) -> FloatArray:
        """Delivered velocity after ``dt``: clipped command through lag, plus noise.

        The lag is integrated exactly for a command held over the step (zero-order
        hold): ``v' = u + (v - u) exp(-dt / tau)``.
        """
        target = self.clip(u)
        a = self.actuation
        if a.lag_s > 0:
            v = target + (state.v - target) * math.exp(-dt / a.lag_s)
        else:
            v = target
        if a.noise_std > 0:
            v = v + self._rng.normal(0.0, a.noise_std, size=self.m)
        return np.asarray(v, dtype=np.float64)


class SingleIntegrator(_Actuated):
    """``p_dot = v`` with ``v`` the delivered velocity [m/s; world frame] (Sec. VI-B)."""

    n = 2
    m = 2

    def step(self, state: ModelState, u: FloatArray, dt: float) -> ModelState:
        v = self.velocity(state, u, dt)
        return ModelState(x=state.x + dt * v, v=v)

    def world_velocity(self, state: ModelState) -> FloatArray:
        return np.asarray(state.v[:2], dtype=np.float64)


class HolonomicBase(_Actuated):
    """``x_dot = [R(theta) [vx, vy], omega]``, input in the body frame (Sec. VIII-A).

    The pose is integrated exactly for a body velocity held over the step (the robot
    moves along a circular arc when ``omega != 0``).
    """

    n = 3
    m = 3

    def step(self, state: ModelState, u: FloatArray, dt: float) -> ModelState:
        v = self.velocity(state, u, dt)
        px, py, theta = state.x
        vx, vy, omega = v
        dtheta = omega * dt
        # integral_0^dt R(theta + omega t) dt = dt * R(theta + dtheta/2) * sinc-factor
        if abs(dtheta) < 1e-9:
            a, b = dt, 0.0
        else:
            a, b = math.sin(dtheta) / omega, (1.0 - math.cos(dtheta)) / omega
        c, s = math.cos(theta), math.sin(theta)
        # R(theta) @ [[a, -b], [b, a]] @ [vx, vy]
        bx, by = a * vx - b * vy, b * vx + a * vy
        x = np.array([px + c * bx - s * by, py + s * bx + c * by, _wrap(theta + dtheta)])
        return ModelState(x=x, v=v)

    def world_velocity(self, state: ModelState) -> FloatArray:
        c, s = math.cos(state.x[2]), math.sin(state.x[2])
        vx, vy = state.v[0], state.v[1]
        return np.array([c * vx - s * vy, s * vx + c * vy])


class PerfectTracking:
    """Applies every command exactly: ``x' = x + dt * u`` with no limits (test double).

    ``n`` state coordinates; the input has the same coordinates as the state.
    """

    def __init__(self, n: int = 2) -> None:
        self._n = n

    @property
    def n(self) -> int:
        return self._n

    @property
    def m(self) -> int:
        return self._n

    def initial(self, x0: FloatArray) -> ModelState:
        x = np.asarray(x0, dtype=np.float64).copy()
        return ModelState(x=x, v=np.zeros(self._n))

    def step(self, state: ModelState, u: FloatArray, dt: float) -> ModelState:
        v = np.asarray(u, dtype=np.float64).copy()
        return ModelState(x=state.x + dt * v, v=v)

    def world_velocity(self, state: ModelState) -> FloatArray:
        return np.asarray(state.v[:2], dtype=np.float64)



def model_of(scenario: Scenario, robot_id: int) -> Model:
    """The motion model of ``robot_id`` in ``scenario``: its limits, the lag and seeded
    noise (its own stream per robot id)."""
    r = scenario.robot(robot_id)
    seed = int(np.random.SeedSequence([scenario.seed, 2, r.id]).generate_state(1)[0])
    act = Actuation(u_max=r.u_max, speed_max=r.v_max, lag_s=scenario.model.lag_s,
                    noise_std=scenario.model.noise_std, seed=seed)
    if scenario.model.kind == "holonomic":
        return HolonomicBase(act)
    return SingleIntegrator(act)

def _wrap(angle: float) -> float:
    """``angle`` in ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
