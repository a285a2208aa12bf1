"""A disc robot's cycle in the plane in floats (``Controller._planar_cycle``) gives the
outputs of the array code bit for bit.

The float path builds the CBF rows (eq. 6c), the QP's data, its active set and the
detection (Sec. IV-B) without numpy arrays in between; ``controller._PLANAR = False``
routes the same cycles through the array code. Every output of every cycle must be
identical, not merely close: the batch runner's trajectories, and so Table II's trials,
are then the same.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control import controller as controller_module
from agent.control.config import ControllerConfig
from agent.control.controller import Controller
from agent.control.types import ControlOutput, Neighbours, Observation, Obstacles
from agent.scenario import load_scenario
from sim_backend.runner import Trace, run

FIELDS = ("u", "success", "status", "delta", "risk", "D", "Q", "s", "active",
          "n_constraints", "stalled", "stall_s")  # fmt: skip


@contextmanager
def _array_code() -> Iterator[None]:
    old = controller_module._PLANAR
    controller_module._PLANAR = False
    try:
        yield
    finally:
        controller_module._PLANAR = old


def _same_output(a: ControlOutput, b: ControlOutput) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, name
            assert x.tobytes() == y.tobytes(), (name, x, y)  # bit for bit, zeros' signs too
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), name
        else:
            assert x == y and type(x) is type(y), (name, x, y)


def _same_trace(a: Trace, b: Trace) -> None:
    for name in ("poses", "commands", "risk", "D", "shape_theta", "shape_s", "delta",
                 "qp_success", "n_constraints", "goal_error"):  # fmt: skip
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.tobytes() == y.tobytes(), name
    assert a.completion_step == b.completion_step


def test_circle20_runs_are_identical_with_and_without_the_float_path() -> None:
    scenario = load_scenario("circle20", seed=3)
    for method, steps in (("shaping", 160), ("off", 100)):
        s = scenario.with_options(method=method, steps=steps)
        fast = run(s)
        with _array_code():
            slow = run(s)
        _same_trace(fast, slow)


_coord = st.floats(-2.0, 2.0, allow_nan=False)


@st.composite
def _observations(draw: st.DrawFn) -> Observation:
    """A disc robot near the walls among robots and circles, some of them overlapping it
    (h < 0), one possibly exactly on its centre, with or without a nominal input."""
    x = np.array([draw(_coord), draw(_coord)])
    K = draw(st.integers(0, 6))
    pos = [[float(x[0]) + draw(st.floats(-0.6, 0.6)), float(x[1]) + draw(st.floats(-0.6, 0.6))]
           for _ in range(K)]  # fmt: skip
    if K and draw(st.booleans()):
        pos[0] = x.tolist()  # on top of the robot's centre: direction +x
    C = draw(st.integers(0, 3))
    circles = np.array([[float(x[0]) + draw(st.floats(-1.0, 1.0)),
                         float(x[1]) + draw(st.floats(-1.0, 1.0)), draw(st.floats(0.05, 0.5))]
                        for _ in range(C)]).reshape(-1, 3)  # fmt: skip
    half = draw(st.floats(2.3, 4.0))
    u_bar = (np.array([draw(st.floats(-1.0, 1.0)), draw(st.floats(-1.0, 1.0))])
             if draw(st.booleans()) else None)  # fmt: skip
    e = np.array([draw(st.floats(-6.0, 6.0)), draw(st.floats(-6.0, 6.0))])
    return Observation(
        x=x, e=e,
        neighbours=Neighbours(ids=np.arange(K), positions=np.array(pos).reshape(-1, 2),
                              radii=np.full(K, 0.2), headings=np.zeros(K)),
        obstacles=Obstacles(circles=circles, bounds=(-half, -half, half, half)),
        u_bar=u_bar, planned=draw(st.booleans()),
    )  # fmt: skip


@settings(max_examples=150, deadline=None)
@given(_observations())
def test_every_output_of_the_float_path_is_the_array_codes(obs: Observation) -> None:
    cfg = ControllerConfig()
    fast, slow = Controller(cfg), Controller(cfg)
    for _ in range(4):  # the shape moves: escapes, rebounds, the virtual CBF
        a = fast.step(obs)
        with _array_code():
            b = slow.step(obs)
        _same_output(a, b)


_gen = st.sampled_from([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [2.0, 0.0], [0.0, 0.0],
                        [1.0, 1.0], [-0.5, -2.0], [0.3, -1.0]])  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(_gen, st.lists(_coord, min_size=2, max_size=2)), min_size=1,
                max_size=6), st.lists(_coord, min_size=2, max_size=2))  # fmt: skip
def test_a_cone_of_floats_is_the_cone_of_the_array(rows: list[list[float]],
                                                   b: list[float]) -> None:  # fmt: skip
    """``Cone.planar(rows)`` is ``Cone(np.array(rows))``, the closed form and the knife
    edge (a gap of exactly pi, parallel and zero generators) alike, and the float tests
    answer as the array ones."""
    from agent.control.cone import Cone

    a, p = Cone(np.array(rows)), Cone.planar(rows)
    assert a.A.tobytes() == p.A.tobytes() and a.A.shape == p.A.shape
    assert a.boundary.tolist() == p.boundary.tolist() and a.covers_space == p.covers_space
    bx, by = b
    assert a.contains(np.array(b)) == p.contains_xy(bx, by)
    assert a.distance(np.array(b)) == p.distance_xy(bx, by)
