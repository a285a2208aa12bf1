"""Kinematic models: one step(state, u, dt) shape, limits, lag and seeded noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.errors import ConfigError
from sim_backend.models import (
    Actuation,
    HolonomicBase,
    PerfectTracking,
    SingleIntegrator,
)


def test_integrator_moves_by_dt_times_the_command() -> None:
    model = SingleIntegrator()
    s = model.step(model.initial(np.array([1.0, 2.0])), np.array([0.5, -1.0]), 0.1)
    assert np.allclose(s.x, [1.05, 1.9])
    assert np.allclose(model.world_velocity(s), [0.5, -1.0])


def test_box_and_speed_limits_are_applied_by_the_model() -> None:
    model = SingleIntegrator(Actuation(u_max=(0.3, 2.0), speed_max=1.0))
    v = model.step(model.initial(np.zeros(2)), np.array([5.0, 5.0]), 1.0).v
    boxed = np.array([0.3, 2.0])  # box first, then the speed bound keeps the direction
    assert np.allclose(v, boxed / np.linalg.norm(boxed))
    inside = model.step(model.initial(np.zeros(2)), np.array([0.2, -0.5]), 1.0).v
    assert np.array_equal(inside, [0.2, -0.5])


def test_first_order_lag_converges_to_the_command_exactly_as_discretised() -> None:
    tau, dt = 0.2, 0.01
    model = SingleIntegrator(Actuation(lag_s=tau))
    s = model.initial(np.zeros(2))
    u = np.array([1.0, -0.5])
    for k in range(1, 201):
        s = model.step(s, u, dt)
        if k == 20:  # t = tau: 1 - 1/e of the way
            assert np.allclose(s.v, u * (1 - math.exp(-1.0)))
    assert np.allclose(s.v, u, atol=1e-4)  # 10 tau later
    # the position lags the perfectly tracking robot by about tau * u
    assert np.allclose(s.x, u * (2.0 - tau), atol=0.02)


def test_noise_is_seeded_and_has_the_configured_spread() -> None:
    def sample(seed: int) -> np.ndarray:
        model = SingleIntegrator(Actuation(noise_std=0.1, seed=seed))
        s = model.initial(np.zeros(2))
        out = []
        for _ in range(2000):
            s = model.step(s, np.zeros(2), 0.1)
            out.append(s.v)
        return np.array(out)

    a, b, c = sample(7), sample(7), sample(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert abs(a.mean()) < 0.01
    assert a.std() == pytest.approx(0.1, rel=0.05)


def test_holonomic_base_takes_body_frame_commands() -> None:
    model = HolonomicBase()
    s = model.initial(np.array([0.0, 0.0, math.pi / 2]))
    s = model.step(s, np.array([1.0, 0.0, 0.0]), 0.5)  # forward = world +y
    assert np.allclose(s.x, [0.0, 0.5, math.pi / 2])
    assert np.allclose(model.world_velocity(s), [0.0, 1.0])


def test_holonomic_base_integrates_arcs_exactly() -> None:
    # forward speed v and turn rate w: a circle of radius v / w, closed after 2 pi / w
    v, w, steps = 0.3, 1.0, 8
    dt = 2 * math.pi / w / steps
    model = HolonomicBase()
    s = model.initial(np.array([1.0, 2.0, 0.0]))
    quarter = None
    for k in range(steps):
        s = model.step(s, np.array([v, 0.0, w]), dt)
        if k == steps // 4 - 1:
            quarter = s.x.copy()
    assert np.allclose(s.x, [1.0, 2.0, 0.0], atol=1e-12)
    assert quarter is not None
    assert np.allclose(quarter, [1.0 + v / w, 2.0 + v / w, math.pi / 2])


def test_holonomic_heading_is_wrapped() -> None:
    model = HolonomicBase()
    s = model.step(model.initial(np.array([0.0, 0.0, 3.0])), np.array([0.0, 0.0, 1.0]), 1.0)
    assert -math.pi <= s.x[2] < math.pi
    assert s.x[2] == pytest.approx(4.0 - 2 * math.pi)


def test_perfect_tracking_applies_any_command_exactly() -> None:
    model = PerfectTracking(3)
    s = model.step(model.initial(np.array([0.0, 0.0, 0.0])), np.array([10.0, 0.0, 1.0]), 0.1)
    assert np.allclose(s.x, [1.0, 0.0, 0.1])


@pytest.mark.parametrize("bad", [{"u_max": (1.0, -1.0)}, {"speed_max": 0.0}, {"lag_s": -1.0},
                                 {"noise_std": float("nan")}])
def test_bad_actuation_fails_at_construction(bad: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        Actuation(**bad)  # type: ignore[arg-type]


def test_limits_of_the_wrong_length_are_refused() -> None:
    with pytest.raises(ConfigError, match="u_max"):
        HolonomicBase(Actuation(u_max=(1.0, 1.0)))
