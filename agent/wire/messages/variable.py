"""The variable-size messages: ``Event``, ``RunInfo`` and ``Metrics`` (they carry strings).

Each checks its fields in its constructor, which its decoder calls too: one
validation per message.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, ClassVar, Self

from agent.errors import WireError

from .base import (
    HEADER,
    MAGIC,
    MAX_DETAIL_BYTES,
    MAX_ROBOT_ID,
    NO_ROBOT,
    Buffer,
    MessageType,
    WireMessage,
)
from .rules import I64_MAX, I64_MIN, U16, U32, check_int, check_not_nan, fail, is_number


class EventKind(IntEnum):
    """What an :class:`Event` reports.

    Kinds are only ever added, with new numbers, so the ``Event`` layout and its schema
    version stay as they are and every log stays readable; a reader older than a kind
    drops events of that kind as malformed (it cannot say what they mean).
    """

    ENTERED_WEAK_DEADLOCK = 1
    """Risk level rose to weak deadlock (Sec. IV-B); ``value`` is ``D``."""
    ENTERED_STRONG_DEADLOCK = 2
    """Risk level rose to strong deadlock; ``value`` is ``D``."""
    LEFT_DEADLOCK = 3
    """Risk level fell below weak deadlock; ``value`` is the episode length [s]."""
    COLLISION = 4
    """Bodies overlap; ``other`` the robot hit (or none for an obstacle), ``value`` depth [m]."""
    TASK_COMPLETED = 5
    """A task finished; ``value`` is the robot's completed-task count."""
    GOAL_REACHED = 6
    """The goal error fell below tolerance; ``value`` the goal error [m]."""
    QP_FAILED = 7
    """The QP failed and the robot stopped; ``detail`` the solver status."""
    STALE_NEIGHBOUR = 8
    """``other``'s last state is older than the timeout; ``value`` its age [s]."""
    NEIGHBOUR_LOST = 9
    """``other``'s liveliness token disappeared."""
    NEIGHBOUR_JOINED = 10
    """``other``'s liveliness token appeared."""
    WATCHDOG_STOP = 11
    """The sim backend stopped a robot whose last command was too old; ``value`` age [s]."""
    MALFORMED_MESSAGE = 12
    """Bytes that did not decode were dropped; ``value`` the running count, ``detail`` why."""
    AGENT_STARTED = 13
    AGENT_STOPPED = 14
    RUN_STARTED = 15
    RUN_ENDED = 16
    STALL_STARTED = 17
    """The robot stopped making progress on its task (:mod:`agent.control.stall`);
    ``value`` the task error [m]."""
    STALL_ENDED = 18
    """The robot made progress again, or its task is done; ``value`` the stall's
    length [s]."""
    OPERATOR_STOP = 19
    """An operator stopped the event's robot (``NO_ROBOT``: every robot) until resumed
    (``unjam stop``); an agent says it heard one with ``other`` the robot addressed."""
    OPERATOR_RESUME = 20
    """An operator let the event's robot (``NO_ROBOT``: every robot) go again (``unjam
    resume``); an agent says it heard one as for ``OPERATOR_STOP``."""
    FAULT_STARTED = 21
    """A fault injected on purpose (``unjam chaos``) began; ``detail`` says what and where
    (:meth:`sim_backend.chaos.plan.Fault.label`), ``value`` its number in the plan, the
    event's robot the one it targets (``NO_ROBOT``: a host, a service or all)."""
    FAULT_ENDED = 22
    """That fault was healed or undone (same ``detail`` and ``value``)."""


class VariableMessage(WireMessage):
    """A message with strings in it: its body's layout is ``BODY_TEXT``."""

    __slots__ = ()

    BODY_TEXT: ClassVar[str]

    @classmethod
    def body_text(cls) -> list[str]:
        return [cls.BODY_TEXT]

    @classmethod
    def _built(cls, topic: str, **values: Any) -> Self:
        """The message of ``values`` as decoded; its constructor's error names ``topic``."""
        build: Callable[..., Self] = cls  # the concrete dataclass's keyword constructor
        try:
            return build(**values)
        except WireError as exc:
            raise WireError(problem=exc.problem, topic=topic) from None


class _Cursor:
    """Bounds-checked reading of a variable-size body; errors become ``WireError``."""

    __slots__ = ("cls", "data", "pos", "topic")

    def __init__(self, cls: type, data: Buffer, topic: str) -> None:
        self.cls, self.data, self.pos, self.topic = cls, bytes(data), HEADER.size, topic

    def take(self, fmt: struct.Struct) -> tuple[Any, ...]:
        if self.pos + fmt.size > len(self.data):
            raise self.error(f"truncated: needs {self.pos + fmt.size} bytes, has {len(self.data)}")
        values = fmt.unpack_from(self.data, self.pos)
        self.pos += fmt.size
        return values

    def text(self, length: int, name: str) -> str:
        end = self.pos + length
        if end > len(self.data):
            raise self.error(f"truncated {name}: needs {end} bytes, has {len(self.data)}")
        raw, self.pos = self.data[self.pos : end], end
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self.error(f"{name} is not valid UTF-8") from None

    def finish(self) -> None:
        if self.pos != len(self.data):
            raise self.error(f"{len(self.data) - self.pos} unexpected trailing bytes")

    def error(self, problem: str) -> WireError:
        return fail(self.cls, problem, self.topic)


def _utf8(cls: type, name: str, value: str, limit: int) -> bytes:
    if not isinstance(value, str):
        raise fail(cls, f"{name}={value!r} is not a string")
    try:
        raw = value.encode("utf-8")
    except UnicodeEncodeError:
        raise fail(cls, f"{name} is not encodable as UTF-8") from None
    if len(raw) > limit:
        raise fail(cls, f"{name} is {len(raw)} UTF-8 bytes, more than {limit}")
    return raw


_EVENT_BODY = struct.Struct("<IIqdBB")


@dataclass(frozen=True, kw_only=True, slots=True)
class Event(VariableMessage):
    """Something that happened to a robot (or to the fleet when ``robot_id`` is ``NO_ROBOT``).

    ``kind`` what (see :class:`EventKind` for what ``value`` means per kind); ``other``
    the other robot involved, if any; ``detail`` a short UTF-8 note (<= 255 bytes).
    """

    TYPE: ClassVar[MessageType] = MessageType.EVENT
    SCHEMA_NAME: ClassVar[str] = "unjam.Event"
    BODY_TEXT: ClassVar[str] = (
        "body <IIqdBB: robot_id, other (0xFFFFFFFF none), stamp_ns, value, kind, detail "
        "length; then detail (UTF-8)")

    HEADER_WORD: ClassVar[int]
    """The four header bytes of an event as a little-endian ``u32`` (bulk decoding)."""
    MAX_SIZE: ClassVar[int]
    """The largest event payload [bytes]: the longest ``detail``."""

    robot_id: int
    stamp_ns: int
    kind: EventKind
    value: float = 0.0
    other: int | None = None
    detail: str = ""

    def __post_init__(self) -> None:
        cls = type(self)
        check_int(cls, "robot_id", self.robot_id, 0, NO_ROBOT)
        check_int(cls, "stamp_ns", self.stamp_ns, I64_MIN, I64_MAX)
        if not isinstance(self.kind, EventKind):
            raise fail(cls, f"kind={self.kind!r} is not an EventKind")
        if self.other is not None:
            check_int(cls, "other", self.other, 0, MAX_ROBOT_ID)
        check_not_nan(cls, "value", self.value)
        _utf8(cls, "detail", self.detail, MAX_DETAIL_BYTES)

    def encode(self) -> bytes:
        detail = self.detail.encode("utf-8")
        other = NO_ROBOT if self.other is None else self.other
        body = _EVENT_BODY.pack(
            self.robot_id, other, self.stamp_ns, self.value, int(self.kind), len(detail)
        )
        return HEADER.pack(MAGIC, self.VERSION, self.TYPE) + body + detail

    @classmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> Event:
        cls._check_header(data, topic)
        cur = _Cursor(cls, data, topic)
        robot_id, other, stamp_ns, value, kind, n = cur.take(_EVENT_BODY)
        detail = cur.text(n, "detail")
        cur.finish()
        try:
            event_kind = EventKind(kind)
        except ValueError:
            raise cur.error(f"unknown event kind {kind}") from None
        return cls._built(
            topic, robot_id=robot_id, stamp_ns=stamp_ns, kind=event_kind, value=value,
            other=None if other == NO_ROBOT else other, detail=detail,
        )  # fmt: skip


Event.HEADER_WORD = int.from_bytes(HEADER.pack(MAGIC, Event.VERSION, Event.TYPE), "little")
Event.MAX_SIZE = HEADER.size + _EVENT_BODY.size + MAX_DETAIL_BYTES

_RUN_BODY = struct.Struct("<qQIBHHI")


@dataclass(frozen=True, kw_only=True, slots=True)
class RunInfo(VariableMessage):
    """What a run is: published once by whoever starts it, and logged on ``/run``.

    ``stamp_ns`` start time [ns]; ``run_id`` a unique name; ``scenario`` its name;
    ``n_robots``; ``shaping`` whether the CLF shaping module (Algorithm 1) is on;
    ``seed``; ``params_json`` any further parameters as a JSON object text.
    """

    TYPE: ClassVar[MessageType] = MessageType.RUN_INFO
    SCHEMA_NAME: ClassVar[str] = "unjam.RunInfo"
    BODY_TEXT: ClassVar[str] = (
        "body <qQIBHHI: stamp_ns, seed, n_robots, shaping, lengths of run_id, scenario, "
        "params_json; then the three UTF-8 strings")

    stamp_ns: int
    run_id: str
    scenario: str
    n_robots: int
    shaping: bool
    seed: int = 0
    params_json: str = "{}"

    def __post_init__(self) -> None:
        cls = type(self)
        check_int(cls, "stamp_ns", self.stamp_ns, I64_MIN, I64_MAX)
        _utf8(cls, "run_id", self.run_id, U16)
        _utf8(cls, "scenario", self.scenario, U16)
        _utf8(cls, "params_json", self.params_json, U32)
        check_int(cls, "n_robots", self.n_robots, 0, U32)
        check_int(cls, "seed", self.seed, 0, 2**64 - 1)
        if not isinstance(self.shaping, bool):
            raise fail(cls, f"shaping={self.shaping!r} is not a bool")

    def encode(self) -> bytes:
        run_id, scenario = self.run_id.encode(), self.scenario.encode()
        params = self.params_json.encode()
        body = _RUN_BODY.pack(
            self.stamp_ns, self.seed, self.n_robots, int(self.shaping),
            len(run_id), len(scenario), len(params),
        )  # fmt: skip
        return HEADER.pack(MAGIC, self.VERSION, self.TYPE) + body + run_id + scenario + params

    @classmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> RunInfo:
        cls._check_header(data, topic)
        cur = _Cursor(cls, data, topic)
        stamp_ns, seed, n_robots, shaping, n_id, n_scenario, n_params = cur.take(_RUN_BODY)
        if shaping > 1:
            raise cur.error("shaping byte is not 0 or 1")
        run_id = cur.text(n_id, "run_id")
        scenario = cur.text(n_scenario, "scenario")
        params = cur.text(n_params, "params_json")
        cur.finish()
        return cls._built(
            topic, stamp_ns=stamp_ns, run_id=run_id, scenario=scenario, n_robots=n_robots,
            shaping=bool(shaping), seed=seed, params_json=params,
        )  # fmt: skip


_METRICS_BODY = struct.Struct("<qIH")
_METRIC_NAME = struct.Struct("<B")
_METRIC_VALUE = struct.Struct("<d")


@dataclass(frozen=True, kw_only=True, slots=True)
class Metrics(VariableMessage):
    """Named numbers summarising a run (fleet-wide) or one robot's part of it.

    ``values`` ``(name, value)`` pairs in order, names unique and <= 255 UTF-8 bytes;
    units belong in the names (``completion_time_s``).
    """

    TYPE: ClassVar[MessageType] = MessageType.METRICS
    SCHEMA_NAME: ClassVar[str] = "unjam.Metrics"
    BODY_TEXT: ClassVar[str] = (
        "body <qIH: stamp_ns, robot_id (0xFFFFFFFF fleet), count; then count times (name "
        "length u8, name UTF-8, value f64)")

    stamp_ns: int
    robot_id: int = NO_ROBOT
    values: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        cls = type(self)
        check_int(cls, "stamp_ns", self.stamp_ns, I64_MIN, I64_MAX)
        check_int(cls, "robot_id", self.robot_id, 0, NO_ROBOT)
        if not isinstance(self.values, tuple) or len(self.values) > U16:
            raise fail(cls, "values is not a tuple of at most 65535 (name, value) pairs")
        seen: set[str] = set()
        for pair in self.values:
            if not (isinstance(pair, tuple) and len(pair) == 2):
                raise fail(cls, f"{pair!r} is not a (name, value) pair")
            name, value = pair
            _utf8(cls, "metric name", name, 255)
            if name in seen:
                raise fail(cls, f"metric {name!r} appears twice")
            seen.add(name)
            if isinstance(value, bool) or not is_number(value):
                raise fail(cls, f"metric {name!r}={value!r} is not a number")

    def as_dict(self) -> dict[str, float]:
        return dict(self.values)

    def encode(self) -> bytes:
        parts = [HEADER.pack(MAGIC, self.VERSION, self.TYPE)]
        parts.append(_METRICS_BODY.pack(self.stamp_ns, self.robot_id, len(self.values)))
        for name, value in self.values:
            raw = name.encode()
            parts += [_METRIC_NAME.pack(len(raw)), raw, _METRIC_VALUE.pack(value)]
        return b"".join(parts)

    @classmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> Metrics:
        cls._check_header(data, topic)
        cur = _Cursor(cls, data, topic)
        stamp_ns, robot_id, count = cur.take(_METRICS_BODY)
        values = []
        for _ in range(count):
            (n,) = cur.take(_METRIC_NAME)
            name = cur.text(n, "metric name")
            (value,) = cur.take(_METRIC_VALUE)
            values.append((name, value))
        cur.finish()
        return cls._built(topic, stamp_ns=stamp_ns, robot_id=robot_id, values=tuple(values))
