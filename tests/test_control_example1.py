"""The paper's Example 1 (Sec. IV-A, Fig. 2) and its shaped twin (Sec. V-E, Fig. 7).

A 2-D integrator goes to the origin past two circular obstacles with
``h_i = 0.5 ||x - c_i||^2 - 0.32`` and ``V = 0.5 x1^2 + 2 x2^2``. Without shaping it
settles at the intersection of the two CBF boundaries, where Theorem 1's condition (8)
holds with nonnegative multipliers; with shaping it reaches the origin.
"""

from __future__ import annotations

import numpy as np
import pytest

from agent.control.config import ControllerConfig, PerKind, RobotBody
from agent.control.controller import Controller
from agent.control.types import Observation, Obstacles, RiskLevel

CENTRES = np.array([[-1.5, 1.0], [-2.5, 0.5]])
CIRCLES = np.column_stack([CENTRES, np.full(2, 0.8)])
DT = 0.01


def _config(shaping: bool) -> ControllerConfig:
    rho = PerKind(robot=1.5, obstacle=1.5, connectivity=1.5, bounds=1.5)
    return ControllerConfig(
        shaping=shaping, user_s=(1.0, 4.0), body=RobotBody(radius=1e-9), rho=rho, D0=1.5,
        mu=1.1, v_max=10.0, dt=DT,
    )


def _run(shaping: bool, steps: int) -> tuple[Controller, np.ndarray, list[RiskLevel]]:
    ctrl = Controller(_config(shaping))
    x = np.array([-3.0, 3.0])
    risks = []
    for _ in range(steps):
        out = ctrl.step(Observation(x=x, e=x.copy(), obstacles=Obstacles(circles=CIRCLES)))
        assert out.success, out.status
        x = x + DT * out.u
        risks.append(out.risk)
        h = 0.5 * np.sum((x - CENTRES) ** 2, axis=1) - 0.32
        assert np.all(h >= -1e-6)
    return ctrl, x, risks


def test_shaping_off_settles_at_the_cbf_intersection_theorem_1() -> None:
    ctrl, x, risks = _run(shaping=False, steps=1500)
    dist = np.linalg.norm(x - CENTRES, axis=1)
    assert np.allclose(dist, 0.8, atol=2e-3)  # Theorem 1 (ii): on both boundaries
    assert np.linalg.norm(x) > 2.0  # an undesired equilibrium, not the goal
    assert risks[-1] == RiskLevel.WEAK_DEADLOCK

    # Theorem 1 (i) at the deadlock point: with f = 0, u_bar = 0, condition (8) reads
    # p gamma(V) grad_V = sum_i lambda_i grad_h_i with lambda_i >= 0.
    cfg = ctrl.config
    rows = ctrl.rows(Observation(x=x, e=x, obstacles=Obstacles(circles=CIRCLES)))
    P = np.diag([1.0, 4.0])
    grad_V = P @ x
    gamma_V = cfg.gamma(0.5 * x @ P @ x)
    res = ctrl._qp.solve(grad_V, gamma_V, rows.grad_h, rows.h)  # the QP of this state
    assert np.linalg.norm(res.u) < 5e-3
    assert np.isclose(res.lambda_clf, cfg.p * gamma_V, rtol=2e-2)  # lambda_0 = p gamma(V)
    lam = res.lambda_cbf
    assert np.all(lam >= -1e-9) and np.all(lam > 1e-3)  # both CBFs active
    balance = cfg.p * gamma_V * grad_V - rows.grad_h.T @ lam
    assert np.linalg.norm(balance) < 2e-2 * np.linalg.norm(cfg.p * gamma_V * grad_V)


def test_shaping_on_reaches_the_origin_fig_7() -> None:
    ctrl, x, risks = _run(shaping=True, steps=2500)
    assert np.linalg.norm(x) < 0.05
    assert RiskLevel.RESTRICTED_FREE in risks  # the virtual CBF phase of Fig. 7 (b)
    assert risks[-1] == RiskLevel.COMPLETELY_FREE
    assert np.allclose(ctrl.s, [1.0, 4.0], atol=1e-2)  # rebounded to the user's shape


@pytest.mark.parametrize("shaping", [False, True])
def test_same_inputs_same_commands(shaping: bool) -> None:
    _, x1, _ = _run(shaping, 300)
    _, x2, _ = _run(shaping, 300)
    assert np.array_equal(x1, x2)
