"""Wire messages: exact round trips, WireError (and nothing else) for bad bytes, batch decoding."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import cast

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent import yielding
from agent.control.types import RiskLevel
from agent.errors import WireError
from agent.wire.messages import (
    HEADER,
    MAGIC,
    MESSAGE_CLASSES,
    NO_ROBOT,
    Event,
    EventKind,
    FixedMessage,
    MessageType,
    Metrics,
    MocapPose,
    RobotState,
    RunInfo,
    VelocityCommand,
    class_for_schema,
    decode,
    decode_batch,
    decode_concatenated,
)
from agent.wire.messages.fixed import DONE_RANK_OFFSET
from agent.wire.state_rows import robot_state_columns

SETTINGS = settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.too_slow])

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
not_nan = st.floats(allow_nan=False, width=64)
robot_ids = st.integers(0, NO_ROBOT - 1)
stamps = st.integers(-(2**63), 2**63 - 1)
u32 = st.integers(0, 2**32 - 1)
short_text = st.text(max_size=40)

robot_states = st.builds(
    RobotState,
    robot_id=robot_ids,
    stamp_ns=stamps,
    seq=u32,
    x=finite,
    y=finite,
    heading=finite,
    vx=finite,
    vy=finite,
    omega=finite,
    goal_error=st.floats(min_value=0, allow_nan=False),
    risk=st.sampled_from(list(RiskLevel)),
    D=not_nan,
    theta=finite,
    s=st.lists(finite, max_size=3).map(tuple),
    solve_time_us=u32,
    cycle_time_us=u32,
    n_constraints=st.integers(0, 0xFFFF),
    qp_success=st.booleans(),
    tasks_done=u32,
    at_goal=st.booleans(),
    radius=st.floats(min_value=0, allow_nan=False, allow_infinity=False),
    rank=finite,
    stalled=st.booleans(),
)
commands = st.builds(
    VelocityCommand, robot_id=robot_ids, stamp_ns=stamps, seq=u32, vx=finite, vy=finite,
    omega=finite,
)  # fmt: skip
poses = st.builds(
    MocapPose, robot_id=robot_ids, stamp_ns=stamps, seq=u32, x=finite, y=finite, heading=finite
)
events = st.builds(
    Event,
    robot_id=st.integers(0, NO_ROBOT),
    stamp_ns=stamps,
    kind=st.sampled_from(list(EventKind)),
    value=not_nan,
    other=st.none() | robot_ids,
    detail=st.text(max_size=60),
)
runs = st.builds(
    RunInfo,
    stamp_ns=stamps,
    run_id=short_text,
    scenario=short_text,
    n_robots=u32,
    shaping=st.booleans(),
    seed=st.integers(0, 2**64 - 1),
    params_json=st.text(max_size=200),
)
metrics = st.builds(
    Metrics,
    stamp_ns=stamps,
    robot_id=st.integers(0, NO_ROBOT),
    values=st.dictionaries(st.text(max_size=20), not_nan, max_size=8).map(
        lambda d: tuple(d.items())
    ),
)
messages = st.one_of(robot_states, commands, poses, events, runs, metrics)


def state(**changes: object) -> RobotState:
    fields: dict[str, object] = dict(
        robot_id=3, stamp_ns=1_000, seq=7, x=1.0, y=-2.0, heading=0.5, vx=0.1, vy=0.0,
        omega=0.0, goal_error=2.2, risk=RiskLevel.WEAK_DEADLOCK, D=-0.3, theta=0.2,
        s=(1.0, 0.5), solve_time_us=120, cycle_time_us=800, n_constraints=4, qp_success=True,
        tasks_done=2, at_goal=False, radius=0.2, rank=3.0, stalled=False,
    )  # fmt: skip
    fields.update(changes)
    return RobotState(**fields)  # type: ignore[arg-type]


@SETTINGS
@given(messages)
def test_every_message_round_trips_exactly(message: FixedMessage) -> None:
    data = message.encode()
    assert data[:2] == MAGIC
    assert decode(data) == message
    assert type(message).decode(data) == message


@SETTINGS
@given(st.binary(max_size=300))
def test_random_bytes_raise_only_wire_error(data: bytes) -> None:
    try:
        decode(data, topic="unjam/x")
    except WireError as exc:
        assert exc.topic == "unjam/x" and exc.problem
    for cls in MESSAGE_CLASSES:
        try:
            cls.decode(data)
        except WireError:
            pass


@SETTINGS
@given(st.sampled_from(list(MessageType)), st.integers(0, 3), st.binary(max_size=200))
def test_bytes_behind_a_valid_header_raise_only_wire_error(
    kind: MessageType, version: int, body: bytes
) -> None:
    data = HEADER.pack(MAGIC, version, kind) + body
    try:
        message = decode(data)
    except WireError:
        return
    again = message.encode()  # the bytes, or (a RobotState's normalised fields) a
    assert again == data or (isinstance(message, RobotState)  # canonical form
                             and decode(again).encode() == again)  # fmt: skip


@SETTINGS
@given(messages, st.data())
def test_corrupted_payloads_decode_or_raise_wire_error(
    message: FixedMessage, data: st.DataObject
) -> None:
    raw = bytearray(message.encode())
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    for candidate in (bytes(raw), bytes(raw[:cut]), bytes(raw) + b"\x00"):
        try:
            decode(candidate)
        except WireError:
            pass


fixed_messages = st.one_of(robot_states, commands, poses)
OFFSETS = (4, *range(12, 124, 8))
"""Offsets of the 8-byte fields: robot id and seq, the stamp, the floats (a RobotState's
``x`` to ``radius``; a pose's or command's three, the rest past its end)."""
SPECIALS = (math.nan, math.inf, -math.inf, -1.0, 1e308, -0.0)


def _agrees(cls: type[FixedMessage], data: bytes) -> None:
    """decode accepts ``data`` exactly when valid_rows does, and then gives what the
    keyword constructor (which checks every field) gives."""
    row_ok = bool(cls.valid_rows(np.frombuffer(data, dtype=cls.DTYPE))[0])
    try:
        decoded = cls.decode(data)
    except WireError:
        assert not row_ok
        return
    assert row_ok
    rebuilt = cls(**{f.name: getattr(decoded, f.name) for f in dataclasses.fields(cls)})
    assert rebuilt == decoded  # (unused shape slots of a RobotState are not kept)


@SETTINGS
@given(fixed_messages, st.lists(st.tuples(st.sampled_from(OFFSETS), st.sampled_from(SPECIALS)),
                                max_size=3))  # fmt: skip
def test_decoding_accepts_exactly_what_the_constructor_and_valid_rows_accept(
    message: FixedMessage, changes: list[tuple[int, float]]
) -> None:
    """The fast path of decode (no __post_init__) agrees with the keyword constructor and
    with the vectorised check: every field overwritten with NaN, inf, huge and negative
    values one at a time, and random combinations of such changes."""
    cls = type(message)
    good = message.encode()
    for offset in OFFSETS:
        for value in SPECIALS:
            if offset + 8 <= len(good):
                one = bytearray(good)
                struct.pack_into("<d", one, offset, value)
                _agrees(cls, bytes(one))
    no_robot = bytearray(good)
    struct.pack_into("<I", no_robot, 4, NO_ROBOT)  # the one robot id a message cannot carry
    _agrees(cls, bytes(no_robot))
    raw = bytearray(good)
    for offset, value in changes:
        if offset + 8 <= len(raw):
            struct.pack_into("<d", raw, offset, value)
    _agrees(cls, bytes(raw))


def test_foreign_bytes_name_the_problem() -> None:
    with pytest.raises(WireError, match="magic"):
        decode(b"XX\x01\x01" + bytes(200))
    with pytest.raises(WireError, match="shorter than the 4-byte header"):
        decode(b"UJ")
    with pytest.raises(WireError, match="unknown message type 99"):
        decode(HEADER.pack(MAGIC, 1, 99))
    good = state().encode()
    with pytest.raises(WireError, match="schema version 9"):
        RobotState.decode(HEADER.pack(MAGIC, 9, MessageType.ROBOT_STATE) + good[4:])
    with pytest.raises(WireError, match="expected 151"):
        RobotState.decode(good[:-1])
    with pytest.raises(WireError, match="message type 2 is not 1"):
        RobotState.decode(VelocityCommand(robot_id=1, stamp_ns=0, vx=0, vy=0).encode())
    event = Event(robot_id=1, stamp_ns=0, kind=EventKind.COLLISION, detail="abc").encode()
    with pytest.raises(WireError, match="trailing"):
        decode(event + b"!")
    with pytest.raises(WireError, match="truncated detail"):
        decode(event[:-1])
    bad_utf8 = event[:-3] + b"\xff\xfe\xfd"
    with pytest.raises(WireError, match="UTF-8"):
        decode(bad_utf8)


def test_out_of_range_fields_fail_at_construction() -> None:
    for changes, words in [
        ({"robot_id": -1}, "robot_id"),
        ({"robot_id": NO_ROBOT}, "robot_id"),
        ({"x": math.nan}, "x="),
        ({"heading": math.inf}, "heading"),
        ({"D": math.nan}, "D="),
        ({"s": (1.0, 2.0, 3.0, 4.0)}, "at most 3"),
        ({"s": (math.inf,)}, "finite"),
        ({"n_constraints": 70_000}, "n_constraints"),
        ({"radius": -0.1}, "radius"),
        ({"risk": 2}, "RiskLevel"),
        ({"stamp_ns": 2**63}, "stamp_ns"),
        ({"seq": 1.5}, "seq"),
    ]:
        with pytest.raises(WireError, match=words):
            state(**changes)
    with pytest.raises(WireError, match="255"):
        Event(robot_id=0, stamp_ns=0, kind=EventKind.QP_FAILED, detail="é" * 200)
    with pytest.raises(WireError, match="twice"):
        Metrics(stamp_ns=0, values=(("a", 1.0), ("a", 2.0)))
    with pytest.raises(WireError, match="not a number"):
        Metrics(stamp_ns=0, values=(("a", True),))  # type: ignore[arg-type]


def test_numpy_scalars_are_accepted() -> None:
    msg = state(robot_id=np.int64(4), x=np.float64(0.25), seq=np.uint32(9))
    assert RobotState.decode(msg.encode()) == msg


def test_robot_state_layout_is_documented_in_its_schema() -> None:
    text = RobotState.schema_text()
    assert "unjam.RobotState schema version 2" in text
    assert RobotState.STRUCT.format in text
    assert f"fixed size {RobotState.SIZE} bytes" in text
    assert RobotState.SIZE == 151
    assert struct.calcsize(RobotState.STRUCT.format) == RobotState.DTYPE.itemsize
    for cls in MESSAGE_CLASSES:
        assert class_for_schema(cls.SCHEMA_NAME) is cls
        assert "version" in cls.schema_text()


def _as_version_1(message: RobotState) -> bytes:
    """``message`` as a version-1 payload: the layout without ``rank`` and ``stalled``."""
    v1 = RobotState.STRUCT.format[: -len("dB")]
    values = RobotState.STRUCT.unpack(message.encode())[:-2]
    return struct.pack(v1, MAGIC, 1, *values[2:])


def test_a_version_1_state_reads_as_not_stalled_ranked_by_id() -> None:
    """States of the layout before ``rank`` and ``stalled`` (older logs and agents) read,
    one by one and in bulk, with the fields they lack filled."""
    going, arrived = state(robot_id=5, rank=0.5, stalled=True), state(robot_id=6, at_goal=True)
    old = [_as_version_1(going), _as_version_1(arrived)]
    assert [len(p) for p in old] == [142, 142] and old[0][2] == 1
    one = [RobotState.decode(p) for p in old]
    assert one[0] == dataclasses.replace(going, rank=5.0, stalled=False)
    assert one[1] == dataclasses.replace(arrived, rank=6.0 + DONE_RANK_OFFSET, stalled=False)
    batch = decode_batch(RobotState, [old[0], going.encode(), old[1], b"junk"])
    assert batch.valid.tolist() == [True, True, True, False]
    assert batch.rows["rank"].tolist() == [5.0, 0.5, 6.0 + DONE_RANK_OFFSET]
    assert batch.rows["stalled"].tolist() == [0, 1, 0]
    assert batch.rows["version"].tolist() == [2, 2, 2]
    assert RobotState.versions() == (2, 1)
    with pytest.raises(WireError, match="schema version 3 is not 2 or 1"):
        RobotState.decode(HEADER.pack(MAGIC, 3, MessageType.ROBOT_STATE) + bytes(147))
    wrong = bytearray(old[0])
    wrong[2] = 2  # the new version's number on the old layout's size: rejected
    assert not decode_batch(RobotState, [bytes(wrong)]).valid.any()
    with pytest.raises(WireError, match="142 bytes, expected 151"):
        RobotState.decode(bytes(wrong))


def test_the_wire_ranks_done_robots_as_the_right_of_way_does() -> None:
    assert DONE_RANK_OFFSET == yielding.DONE_RANK_OFFSET
    rules = yielding.RightOfWay(4, 0.2, None, lambda _: None)  # type: ignore[arg-type]
    for stalled in (False, True):
        for done in (False, True):
            assert RobotState.own_rank(4, stalled, done) == rules.own_rank(stalled, done)
    assert RobotState.own_rank(4, False, False) == 4.0


def test_stall_events_round_trip() -> None:
    for kind, value in ((EventKind.STALL_STARTED, 2.5), (EventKind.STALL_ENDED, 7.25)):
        event = Event(robot_id=2, stamp_ns=9, kind=kind, value=value)
        assert decode(event.encode()) == event
    assert (EventKind.STALL_STARTED, EventKind.STALL_ENDED) == (17, 18)


@SETTINGS
@given(st.lists(st.one_of(robot_states.map(lambda m: m.encode()), st.binary(max_size=160),
                          st.binary(min_size=142, max_size=142), st.binary(min_size=151,
                          max_size=151), robot_states.map(_as_version_1)),
                max_size=30))  # fmt: skip
def test_batch_decoding_agrees_with_one_by_one(payloads: list[bytes]) -> None:
    batch = decode_batch(RobotState, payloads)
    expected = []
    for p in payloads:
        try:
            expected.append(RobotState.decode(p))
        except WireError:
            expected.append(None)
    assert batch.valid.tolist() == [e is not None for e in expected]
    good = [e for e in expected if e is not None]
    assert len(batch.rows) == len(good)
    assert batch.rejected == len(payloads) - len(good)
    columns = robot_state_columns(batch.rows)
    for i, msg in enumerate(good):
        assert columns["robot_id"][i] == msg.robot_id
        assert columns["x"][i] == msg.x
        assert columns["D"][i] == msg.D or (math.isinf(msg.D) and columns["D"][i] == msg.D)
        assert RiskLevel(int(columns["risk"][i])) is msg.risk
        assert bool(columns["qp_success"][i]) is msg.qp_success
        assert bool(columns["stalled"][i]) is msg.stalled
        assert columns["rank"][i] == msg.rank
        assert columns["s_count"][i] == len(msg.s)
        for k in range(3):
            value = columns[f"s{k}"][i]
            assert (math.isnan(value) and k >= len(msg.s)) or value == msg.s[k]


def test_concatenated_payloads_decode_in_one_call() -> None:
    msgs = [state(robot_id=i, x=0.1 * i) for i in range(100)]
    batch = decode_concatenated(RobotState, b"".join(m.encode() for m in msgs))
    assert batch.valid.all()
    np.testing.assert_array_equal(batch.rows["robot_id"], np.arange(100))
    with pytest.raises(WireError, match="whole number"):
        decode_concatenated(RobotState, b"\x00" * (RobotState.SIZE + 1))
    cmds = [VelocityCommand(robot_id=i, stamp_ns=i, vx=1.0, vy=-1.0) for i in range(5)]
    poses = decode_batch(MocapPose, [c.encode() for c in cmds])
    assert not poses.valid.any()
    assert decode_batch(VelocityCommand, [c.encode() for c in cmds]).valid.all()


def test_columns_are_tidy() -> None:
    rows = decode_batch(RobotState, [state(s=(2.0,), at_goal=True).encode()]).rows
    columns = robot_state_columns(rows)
    assert "magic" not in columns and "version" not in columns
    assert columns["at_goal"].dtype == np.bool_
    assert columns["s0"][0] == 2.0 and math.isnan(columns["s1"][0])


_any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(
    [0.0, -0.0, 1e308, -1e308, math.nan, math.inf, -math.inf]))
_odd = st.one_of(_any_float, st.integers(-3, 2**64), st.booleans(), st.none(), st.text(max_size=2),
                 st.builds(np.float64, _any_float), st.builds(np.int64, st.integers(-5, 5)))


def _unchecked(cls: type, values: dict[str, object]) -> object:
    """An instance with these field values, ``__post_init__`` not run."""
    obj = object.__new__(cls)
    for name, value in values.items():
        object.__setattr__(obj, name, value)
    return obj


def _sound(obj: FixedMessage) -> None:
    """The quick check may only accept what every field's check accepts."""
    check = obj.VALIDATION
    values = check.values(obj)
    if check.ok(*values):
        check.explain(dict(zip(check.fields, values, strict=True)))


@SETTINGS
@given(robot_states, st.data())
def test_the_quick_robot_state_check_accepts_only_valid_states(
    message: RobotState, data: st.DataObject
) -> None:
    """Constructors skip the field-by-field checks when a cheaper one passes; it must never
    pass where they would fail (odd types, NaN, inf, out-of-range integers)."""
    values = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)}
    for name in data.draw(st.lists(st.sampled_from(sorted(values)), max_size=4)):
        values[name] = data.draw(_odd)
    if data.draw(st.booleans()):
        values["s"] = tuple(data.draw(st.lists(_odd, max_size=4)))
    _sound(cast(RobotState, _unchecked(RobotState, values)))


@SETTINGS
@given(st.sampled_from([MocapPose, VelocityCommand]), st.lists(_odd, min_size=6, max_size=6))
def test_the_quick_triple_check_accepts_only_valid_messages(
    cls: type[MocapPose] | type[VelocityCommand], odd: list[object]
) -> None:
    names = ["robot_id", "stamp_ns", "seq", *cls.FLOATS]
    _sound(cast(FixedMessage, _unchecked(cls, dict(zip(names, odd, strict=True)))))
    _sound(cast(FixedMessage, _unchecked(cls, dict(zip(names, [1, 5, 2, *odd[3:]], strict=True)))))


@SETTINGS
@given(robot_states, st.data())
def test_the_decoders_quick_check_agrees_with_the_constructors(
    message: RobotState, data: st.DataObject
) -> None:
    """For values of the types the decoder gives (floats, ints, the enum, a tuple), the
    decoder's range-only check accepts exactly what the constructor's quick check does."""
    values = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)}
    floats = ["x", "y", "heading", "vx", "vy", "omega", "goal_error", "D", "theta", "radius"]
    for name in data.draw(st.lists(st.sampled_from(floats), max_size=4)):
        values[name] = data.draw(_any_float)
    check = RobotState.VALIDATION
    ordered = [values[name] for name in check.fields]
    assert check.decoded_ok(*ordered) == check.ok(*ordered)
