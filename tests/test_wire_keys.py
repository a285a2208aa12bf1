"""Key expressions: the layout, spatial cells covering the communication disc, matching."""

from __future__ import annotations

import math

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.errors import ConfigError, WireError
from agent.wire import keys
from agent.wire.keys import (
    KeyInfo,
    Topic,
    cell_of,
    cells_within,
    key_matches,
    neighbour_cell_keys,
    parse_key,
    state_key,
)

coords = st.floats(-50, 50, allow_nan=False)


def test_layout() -> None:
    assert state_key("lab", (-1, 2), 5) == "unjam/lab/state/-1/2/5"
    assert keys.cell_states_expr("lab", (-1, 2)) == "unjam/lab/state/-1/2/*"
    assert keys.robot_states_expr("lab", 5) == "unjam/lab/state/*/*/5"
    assert keys.cmd_key("lab", 7) == "unjam/lab/cmd/7"
    assert keys.mocap_key("lab", 0) == "unjam/lab/mocap/0"
    assert keys.event_key("lab", 3) == "unjam/lab/event/3"
    assert keys.event_key("lab", None) == "unjam/lab/event/fleet"
    assert keys.metrics_key("lab", None) == "unjam/lab/metrics/fleet"
    assert keys.run_key("lab") == "unjam/lab/run"
    assert keys.alive_key("lab", 12) == "unjam/lab/alive/12"
    assert keys.fleet_expr("lab") == "unjam/lab/**"
    for expr in (keys.all_states_expr("lab"), keys.fleet_expr("lab")):
        assert key_matches(expr, "unjam/lab/state/-1/2/5")
    assert key_matches(keys.robot_states_expr("lab", 5), "unjam/lab/state/-1/2/5")
    assert not key_matches(keys.robot_states_expr("lab", 5), "unjam/lab/state/-1/2/6")
    assert not key_matches(keys.all_states_expr("lab"), "unjam/lab/cmd/7")
    assert not key_matches(keys.all_cmds_expr("lab"), "unjam/lab/state/-1/2/5")


def test_a_cell_subscription_hears_every_robot_of_the_cell_and_no_other_layout() -> None:
    """An agent subscribes to each cell's robots (keys.py); the older layout, one key per
    cell, is told apart."""
    for expr in neighbour_cell_keys("lab", 0.3, -2.0, 2.2, 1.0):
        cell_key = expr.removesuffix("/*")
        key = f"{cell_key}/7"
        assert parse_key(key).topic is Topic.STATE and parse_key(key).robot_id == 7
        assert key_matches(expr, key) and not key_matches(expr, cell_key)
        assert not key_matches(keys.older_states_expr("lab"), key)
        assert key_matches(keys.older_states_expr("lab"), cell_key)  # the layout before


def test_every_key_is_a_valid_zenoh_key_expression() -> None:
    for key in (
        state_key("a-b.c_1", (-3, -4), 0), keys.all_states_expr("x"), keys.fleet_expr("x"),
        keys.alive_key("x", 1), keys.event_key("x", None), *neighbour_cell_keys("x", 0, 0, 1, 1),
    ):  # fmt: skip
        assert str(zenoh.KeyExpr(key)) == key


def test_parse_key_round_trips() -> None:
    assert parse_key(state_key("f", (-1, 3), 4)) == KeyInfo("f", Topic.STATE, 4, (-1, 3))
    assert parse_key(keys.cmd_key("f", 2)) == KeyInfo("f", Topic.CMD, 2, None)
    assert parse_key(keys.event_key("f", None)) == KeyInfo("f", Topic.EVENT, None, None)
    assert parse_key(keys.run_key("f")) == KeyInfo("f", Topic.RUN, None, None)
    assert parse_key(keys.alive_key("f", 5)).robot_id == 5


@pytest.mark.parametrize(
    "key, words",
    [
        ("other/f/cmd/1", "not an unjam fleet key"),
        ("unjam/f/bogus/1", "unknown topic"),
        ("unjam/f/cmd/1/2", "4 chunks"),
        ("unjam/f/cmd/x", "not a decimal"),
        ("unjam/f/cmd/01", "not a decimal"),
        ("unjam/f/cmd/fleet", "not a decimal"),
        ("unjam/f/state/a/0/1", "cell coordinate"),
        ("unjam/f/state/0/0", "6 chunks"),
        ("unjam/f/state/0/0/x", "not a decimal"),
        ("unjam/f/cmd/99999999999", "out of range"),
    ],
)
def test_parse_key_rejects_foreign_keys(key: str, words: str) -> None:
    with pytest.raises(WireError, match=words) as info:
        parse_key(key)
    assert info.value.topic == key


def test_bad_names_fail_with_config_error() -> None:
    with pytest.raises(ConfigError, match="fleet"):
        keys.cmd_key("a/b", 1)
    with pytest.raises(ConfigError, match="fleet"):
        keys.cmd_key("*", 1)
    with pytest.raises(ConfigError, match="robot_id"):
        keys.cmd_key("f", -1)
    with pytest.raises(ConfigError, match="cell_size"):
        cell_of(0, 0, 0)
    with pytest.raises(ConfigError, match="radius"):
        cells_within(0, 0, -1, 1)


def test_cells_known_answers() -> None:
    assert cell_of(0.0, 0.0, 1.0) == (0, 0)
    assert cell_of(-0.01, 2.5, 1.0) == (-1, 2)
    assert cell_of(3.0, -3.0, 1.5) == (2, -2)
    # A disc in the middle of a cell, smaller than it, touches just that cell.
    assert cells_within(0.5, 0.5, 0.4, 1.0) == [(0, 0)]
    # A disc reaching past the sides but not the corners: the plus shape of five cells.
    assert sorted(cells_within(0.5, 0.5, 0.6, 1.0)) == [(-1, 0), (0, -1), (0, 0), (0, 1), (1, 0)]
    assert len(cells_within(0.5, 0.5, 0.8, 1.0)) == 9


@settings(deadline=None, max_examples=200)
@given(coords, coords, st.floats(0, 5), st.floats(0.2, 3), st.floats(0, 2 * math.pi),
       st.floats(0, 1))  # fmt: skip
def test_cells_cover_the_disc_and_nothing_far(
    x: float, y: float, radius: float, size: float, angle: float, frac: float
) -> None:
    cells = cells_within(x, y, radius, size)
    r = radius * frac
    px, py = x + r * math.cos(angle), y + r * math.sin(angle)
    assert cell_of(px, py, size) in cells
    for cx, cy in cells:
        nx = min(max(x, cx * size), (cx + 1) * size)
        ny = min(max(y, cy * size), (cy + 1) * size)
        assert math.hypot(nx - x, ny - y) <= radius + 1e-9


@settings(deadline=None, max_examples=300)
@given(coords, coords, st.floats(0, 5), st.floats(0.1, 3))
def test_cells_are_those_whose_nearest_point_is_within_the_radius(
    x: float, y: float, radius: float, size: float
) -> None:
    """Cell by cell over the disc's bounding box: the nearest point of the cell to the
    centre, per axis, no farther than ``radius`` (exactly, in the same arithmetic)."""
    (cx0, cy0), (cx1, cy1) = cell_of(x - radius, y - radius, size), cell_of(x + radius,
                                                                            y + radius, size)
    expected = []
    for cx in range(cx0, cx1 + 1):
        dx = max(cx * size - x, 0.0, x - (cx + 1) * size)
        for cy in range(cy0, cy1 + 1):
            dy = max(cy * size - y, 0.0, y - (cy + 1) * size)
            if dx * dx + dy * dy <= radius * radius:
                expected.append((cx, cy))
    assert cells_within(x, y, radius, size) == expected


def test_neighbour_keys_reach_exactly_the_robots_in_range() -> None:
    size, radius = 1.0, 1.5
    me = (0.3, 0.2)
    subs = neighbour_cell_keys("f", *me, radius, size)
    for i, (x, y) in enumerate([(1.0, 1.0), (-1.1, 0.1), (0.3, 1.6), (3.0, 0.0), (0.0, -3.0)]):
        key = state_key("f", cell_of(x, y, size), i)
        received = any(key_matches(s, key) for s in subs)
        if math.dist(me, (x, y)) <= radius:
            assert received, (i, x, y)
    assert not any(key_matches(s, state_key("f", cell_of(3.0, 0.0, size), 3)) for s in subs)


CHUNKS = ["a", "b", "c1", "*", "**", "a$*", "$*1"]
KEY_CHUNKS = ["a", "b", "c1", "ab", "b1"]


@settings(deadline=None, max_examples=300)
@given(st.lists(st.sampled_from(CHUNKS), min_size=1, max_size=5),
       st.lists(st.sampled_from(KEY_CHUNKS), min_size=1, max_size=5))  # fmt: skip
def test_matching_agrees_with_zenoh(expr_chunks: list[str], key_chunks: list[str]) -> None:
    expr, key = "/".join(expr_chunks), "/".join(key_chunks)
    reference = zenoh.KeyExpr.autocanonize(expr).intersects(zenoh.KeyExpr(key))
    assert key_matches(expr, key) == reference, (expr, key)
