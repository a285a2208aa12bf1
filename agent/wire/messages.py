"""Every message on the fleet bus: typed frozen values that own their binary encoding.

Each payload starts with a 4-byte header ``b"UJ"``, schema version (u8), message type
(u8), then a little-endian body packed with :mod:`struct` (no padding). Timestamps are
integer nanoseconds on the fleet clock (``time.time_ns()`` in distributed runs, simulated
time in batch runs). Positions and velocities are in the world frame, SI units.

``RobotState``, ``VelocityCommand`` and ``MocapPose`` have a fixed size, so a batch of
them decodes in one ``np.frombuffer`` call (:func:`decode_batch`); ``Event``,
``RunInfo`` and ``Metrics`` carry strings and have a variable size.

Decoding never raises anything but :class:`~agent.errors.WireError`: foreign bytes, a
truncated payload, an unknown version or an out-of-range field all name the problem.
Constructing a message with an out-of-range field raises the same error, so a value
that exists can always be encoded.
"""

from __future__ import annotations

import math
import operator
import struct
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any, ClassVar, NamedTuple, Self, TypeAlias, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from agent.control.types import RiskLevel
from agent.errors import WireError

Buffer: TypeAlias = bytes | bytearray | memoryview

MAGIC = b"UJ"
"""First two bytes of every unjam payload."""
HEADER = struct.Struct("<2sBB")
"""``magic, schema version, message type``."""
NO_ROBOT = 0xFFFF_FFFF
"""Robot id field value meaning "no robot" (fleet-wide events and metrics)."""
MAX_ROBOT_ID = NO_ROBOT - 1
_RISKS: tuple[RiskLevel, ...] = tuple(RiskLevel)
MAX_SHAPE_DIM = 3
"""Largest CLF shape dimension ``k`` a ``RobotState`` carries (``s`` has ``k`` scales)."""
MAX_DETAIL_BYTES = 255

_U16 = 0xFFFF
_U32 = 0xFFFF_FFFF
_I64_MIN, _I64_MAX = -(2**63), 2**63 - 1


class MessageType(IntEnum):
    """The message type byte of the header."""

    ROBOT_STATE = 1
    VELOCITY_COMMAND = 2
    MOCAP_POSE = 3
    EVENT = 4
    RUN_INFO = 5
    METRICS = 6


class EventKind(IntEnum):
    """What an :class:`Event` reports."""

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


def _fail(cls: type, problem: str, topic: str = "") -> WireError:
    return WireError(problem=f"{cls.__name__}: {problem}", topic=topic)


def _check_int(cls: type, name: str, value: int, low: int, top: int) -> None:
    try:
        ok = low <= operator.index(value) <= top
    except TypeError:
        ok = False
    if not ok:
        raise _fail(cls, f"{name}={value!r} is not an integer in [{low}, {top}]")


def _check_uint(cls: type, name: str, value: int, top: int) -> None:
    _check_int(cls, name, value, 0, top)


def _check_stamp(cls: type, value: int) -> None:
    _check_int(cls, "stamp_ns", value, _I64_MIN, _I64_MAX)


def _is_finite(value: object) -> bool:
    try:
        return math.isfinite(value)  # type: ignore[arg-type]
    except TypeError:
        return False


def _is_number(value: object) -> bool:
    try:
        math.isnan(value)  # type: ignore[arg-type]
    except TypeError:
        return False
    return True


def _check_finite(cls: type, names: Sequence[str], obj: object) -> None:
    for name in names:
        value = getattr(obj, name)
        if not _is_finite(value):
            raise _fail(cls, f"{name}={value!r} is not a finite number")


def _check_not_nan(cls: type, name: str, value: float) -> None:
    try:
        ok = not math.isnan(value)
    except TypeError:
        ok = False
    if not ok:
        raise _fail(cls, f"{name}={value!r} is not a number")


class WireMessage(ABC):
    """Base of every message: a schema name, a version and a header type byte."""

    __slots__ = ()

    TYPE: ClassVar[MessageType]
    VERSION: ClassVar[int] = 1
    SCHEMA_NAME: ClassVar[str]

    @abstractmethod
    def encode(self) -> bytes:
        """The payload, header included."""

    @classmethod
    @abstractmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> WireMessage:
        """The message in ``data``; :class:`WireError` (naming ``topic``) if it is not one."""

    @classmethod
    def schema_text(cls) -> str:
        """A human-readable description of the layout, stored as the MCAP schema."""
        return _schema_text(cls)

    @classmethod
    def _check_header(cls, data: Buffer, topic: str) -> None:
        if len(data) < HEADER.size:
            raise _fail(cls, f"{len(data)} bytes is shorter than the 4-byte header", topic)
        magic, version, kind = HEADER.unpack_from(data)
        if magic != MAGIC:
            raise _fail(cls, f"bad magic {bytes(magic)!r} (not an unjam message)", topic)
        if kind != cls.TYPE:
            raise _fail(cls, f"message type {kind} is not {int(cls.TYPE)}", topic)
        if version != cls.VERSION:
            raise _fail(cls, f"schema version {version} is not {cls.VERSION}", topic)


_M = TypeVar("_M", bound="FixedMessage")


class FixedMessage(WireMessage):
    """A message whose payload always has the same size (batch-decodable).

    ``LAYOUT`` lists ``(field, struct code)`` in payload order, header first; both the
    :mod:`struct` format and the numpy ``DTYPE`` are derived from it.
    """

    __slots__ = ()

    LAYOUT: ClassVar[tuple[tuple[str, str], ...]]
    STRUCT: ClassVar[struct.Struct]
    DTYPE: ClassVar[np.dtype[np.void]]
    SIZE: ClassVar[int]
    SETTERS: ClassVar[tuple[Callable[[Any, Any], None], ...]]
    """Each field's slot setter, in field order (for :func:`_unchecked`)."""

    @classmethod
    @abstractmethod
    def valid_rows(cls, rows: NDArray[np.void]) -> NDArray[np.bool_]:
        """Which rows of a ``DTYPE`` array :meth:`decode` would accept (vectorised)."""


_NUMPY_CODES = {"2s": "S2", "B": "u1", "H": "<u2", "I": "<u4", "q": "<i8", "d": "<f8"}
_HEADER_LAYOUT = (("magic", "2s"), ("version", "B"), ("type", "B"))


def _fixed_layout(cls: type[_M]) -> type[_M]:
    """Class decorator (over ``@dataclass``): derive ``STRUCT``, ``DTYPE`` and ``SIZE``
    from ``LAYOUT``, and ``SETTERS`` from the fields."""
    cls.STRUCT = struct.Struct("<" + "".join(code for _, code in cls.LAYOUT))
    cls.DTYPE = np.dtype([(name, _NUMPY_CODES[code]) for name, code in cls.LAYOUT])
    cls.SIZE = cls.STRUCT.size
    assert cls.DTYPE.itemsize == cls.SIZE
    cls.SETTERS = tuple(getattr(cls, f.name).__set__ for f in fields(cls))  # type: ignore[arg-type]
    return cls


_new = object.__new__


def _unchecked(cls: type[_M], values: Sequence[Any]) -> _M:
    """A ``cls`` of ``values`` in field order, without ``__post_init__``: for what
    :meth:`~FixedMessage.decode` has already checked (struct's codes fix the types and
    ranges of the integers; decode checks the rest). Three times faster than the
    keyword constructor, and an agent decodes a few hundred states a second."""
    message: _M = _new(cls)
    for put, value in zip(cls.SETTERS, values, strict=True):
        put(message, value)
    return message


def _header_ok(cls: type[FixedMessage], rows: NDArray[np.void]) -> NDArray[np.bool_]:
    ok: NDArray[np.bool_] = (
        (rows["magic"] == MAGIC) & (rows["version"] == cls.VERSION) & (rows["type"] == cls.TYPE)
    )
    return ok


def _all_finite(rows: NDArray[np.void], names: Sequence[str]) -> NDArray[np.bool_]:
    ok = np.ones(rows.shape[0], dtype=np.bool_)
    for name in names:
        ok &= np.isfinite(rows[name])
    return ok


_POSE_FIELDS: tuple[str, str, str] = ("x", "y", "heading")
_TWIST_FIELDS: tuple[str, str, str] = ("vx", "vy", "omega")


@_fixed_layout
@dataclass(frozen=True, kw_only=True, slots=True)
class RobotState(FixedMessage):
    """One robot's state and controller diagnostics, published every control cycle.

    ``robot_id``; ``stamp_ns`` the time the state describes [ns] (an agent's measured pose
    carried forward by its last command to the state's publication); ``seq`` the robot's cycle
    counter; ``x``, ``y`` position [m; world]; ``heading`` [rad; world]; ``vx``, ``vy``
    commanded velocity [m/s; world] and ``omega`` [rad/s]; ``goal_error`` norm of the
    task's control error ``|e|`` [m]; ``risk`` the Sec. IV-B level; ``D`` signed distance
    to the potential deadlock region (eqs. 35 and 40; ``inf`` when none); ``theta`` the
    CLF shape rotation [rad] and ``s`` its ``k <= 3`` scales (``P = Q diag(s) Q^T``,
    eq. 30); ``solve_time_us`` QP time and ``cycle_time_us`` whole control step [us];
    ``n_constraints`` CBF rows in the QP; ``qp_success`` whether it solved;
    ``tasks_done`` completed tasks; ``at_goal``; ``radius`` bounding-disc radius [m].
    """

    TYPE: ClassVar[MessageType] = MessageType.ROBOT_STATE
    SCHEMA_NAME: ClassVar[str] = "unjam.RobotState"
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (
        *_HEADER_LAYOUT,
        ("robot_id", "I"),
        ("seq", "I"),
        ("stamp_ns", "q"),
        ("x", "d"),
        ("y", "d"),
        ("heading", "d"),
        ("vx", "d"),
        ("vy", "d"),
        ("omega", "d"),
        ("goal_error", "d"),
        ("D", "d"),
        ("theta", "d"),
        ("s0", "d"),
        ("s1", "d"),
        ("s2", "d"),
        ("radius", "d"),
        ("solve_time_us", "I"),
        ("cycle_time_us", "I"),
        ("tasks_done", "I"),
        ("n_constraints", "H"),
        ("risk", "B"),
        ("s_count", "B"),
        ("qp_success", "B"),
        ("at_goal", "B"),
    )

    robot_id: int
    stamp_ns: int
    seq: int
    x: float
    y: float
    heading: float
    vx: float
    vy: float
    omega: float
    goal_error: float
    risk: RiskLevel
    D: float
    theta: float
    s: tuple[float, ...]
    solve_time_us: int
    cycle_time_us: int
    n_constraints: int
    qp_success: bool
    tasks_done: int
    at_goal: bool
    radius: float

    def __post_init__(self) -> None:
        if not self._plainly_valid():
            self._check_each()

    def _check_each(self) -> None:
        """Every field's check; raises :class:`WireError` naming the first that fails."""
        cls = type(self)
        _check_uint(cls, "robot_id", self.robot_id, MAX_ROBOT_ID)
        _check_stamp(cls, self.stamp_ns)
        _check_uint(cls, "seq", self.seq, _U32)
        _check_finite(cls, (*_POSE_FIELDS, *_TWIST_FIELDS, "theta", "radius"), self)
        _check_not_nan(cls, "goal_error", self.goal_error)
        _check_not_nan(cls, "D", self.D)
        if not isinstance(self.risk, RiskLevel):
            raise _fail(cls, f"risk={self.risk!r} is not a RiskLevel")
        if not isinstance(self.s, tuple) or len(self.s) > MAX_SHAPE_DIM:
            raise _fail(cls, f"s={self.s!r} is not a tuple of at most {MAX_SHAPE_DIM} scales")
        if not all(_is_finite(v) for v in self.s):
            raise _fail(cls, f"s={self.s!r} has a value that is not a finite number")
        _check_uint(cls, "solve_time_us", self.solve_time_us, _U32)
        _check_uint(cls, "cycle_time_us", self.cycle_time_us, _U32)
        _check_uint(cls, "n_constraints", self.n_constraints, _U16)
        _check_uint(cls, "tasks_done", self.tasks_done, _U32)
        if self.radius < 0:
            raise _fail(cls, f"radius={self.radius!r} is negative")
        if self.goal_error < 0:
            raise _fail(cls, f"goal_error={self.goal_error!r} is negative")

    def _plainly_valid(self) -> bool:
        """The common case of :meth:`_check_each`, cheaply: plain ints in range, plain
        floats whose sum is finite (only if each is). ``False`` means "check each field"
        (which accepts numpy numbers too, and names the problem), not "invalid"."""
        ints = (self.seq, self.solve_time_us, self.cycle_time_us, self.tasks_done)
        s = self.s
        if not (type(s) is tuple and len(s) <= MAX_SHAPE_DIM):
            return False
        floats = (self.x, self.y, self.heading, self.vx, self.vy, self.omega, self.theta,
                  self.radius, *s)  # fmt: skip
        return (type(self.robot_id) is int and 0 <= self.robot_id <= MAX_ROBOT_ID
                and type(self.stamp_ns) is int and _I64_MIN <= self.stamp_ns <= _I64_MAX
                and all(type(v) is int and 0 <= v <= _U32 for v in ints)
                and type(self.n_constraints) is int and 0 <= self.n_constraints <= _U16
                and type(self.risk) is RiskLevel
                and all(type(v) is float for v in floats) and math.isfinite(sum(floats))
                and self.radius >= 0.0
                and type(self.goal_error) is float and self.goal_error >= 0.0
                and type(self.D) is float and not math.isnan(self.D))

    def encode(self) -> bytes:
        s = self.s
        k = len(s)
        return self.STRUCT.pack(
            MAGIC, self.VERSION, self.TYPE,
            self.robot_id, self.seq, self.stamp_ns,
            self.x, self.y, self.heading, self.vx, self.vy, self.omega,
            self.goal_error, self.D, self.theta,
            s[0] if k > 0 else 0.0, s[1] if k > 1 else 0.0, s[2] if k > 2 else 0.0,
            self.radius, self.solve_time_us, self.cycle_time_us, self.tasks_done,
            self.n_constraints, int(self.risk), k, int(self.qp_success), int(self.at_goal),
        )  # fmt: skip

    @classmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> RobotState:
        cls._check_header(data, topic)
        if len(data) != cls.SIZE:
            raise _fail(cls, f"{len(data)} bytes, expected {cls.SIZE}", topic)
        (_, _, _, robot_id, seq, stamp_ns, x, y, heading, vx, vy, omega, goal_error, D,
         theta, s0, s1, s2, radius, solve_us, cycle_us, tasks, n_rows, risk, k, ok,
         at_goal) = cls.STRUCT.unpack(data)  # fmt: skip
        if risk > RiskLevel.STRONG_DEADLOCK:
            raise _fail(cls, f"risk level {risk} is not 0..3", topic)
        if k > MAX_SHAPE_DIM:
            raise _fail(cls, f"shape dimension {k} is more than {MAX_SHAPE_DIM}", topic)
        if ok > 1 or at_goal > 1:
            raise _fail(cls, "qp_success/at_goal byte is not 0 or 1", topic)
        s = (s0, s1, s2)[:k]
        if (robot_id <= MAX_ROBOT_ID and radius >= 0.0 and goal_error >= 0.0 and D == D
                and math.isfinite(x + y + heading + vx + vy + omega + theta + radius + sum(s))):
            # Every check of __post_init__ passes (a sum is finite only if each term is;
            # NaN fails the comparisons): the common case, built without repeating them.
            return _unchecked(cls, (robot_id, stamp_ns, seq, x, y, heading, vx, vy, omega,
                                    goal_error, _RISKS[risk], D, theta, s, solve_us,
                                    cycle_us, n_rows, bool(ok), tasks, bool(at_goal),
                                    radius))  # fmt: skip
        values = dict(
            robot_id=robot_id, stamp_ns=stamp_ns, seq=seq, x=x, y=y, heading=heading,
            vx=vx, vy=vy, omega=omega, goal_error=goal_error, risk=_RISKS[risk], D=D,
            theta=theta, s=s, solve_time_us=solve_us, cycle_time_us=cycle_us,
            n_constraints=n_rows, qp_success=bool(ok), tasks_done=tasks,
            at_goal=bool(at_goal), radius=radius,
        )  # fmt: skip
        try:
            return cls(**values)
        except WireError as exc:
            raise WireError(problem=exc.problem, topic=topic) from None

    @classmethod
    def valid_rows(cls, rows: NDArray[np.void]) -> NDArray[np.bool_]:
        ok = _header_ok(cls, rows)
        ok &= _all_finite(rows, (*_POSE_FIELDS, *_TWIST_FIELDS, "theta", "radius"))
        ok &= ~np.isnan(rows["goal_error"]) & ~np.isnan(rows["D"])
        ok &= (rows["radius"] >= 0) & (rows["goal_error"] >= 0)
        ok &= (rows["robot_id"] <= MAX_ROBOT_ID) & (rows["risk"] <= RiskLevel.STRONG_DEADLOCK)
        ok &= (rows["qp_success"] <= 1) & (rows["at_goal"] <= 1)
        k = rows["s_count"]
        ok &= k <= MAX_SHAPE_DIM
        for i in range(MAX_SHAPE_DIM):
            ok &= (k <= i) | np.isfinite(rows[f"s{i}"])
        return ok


class _RobotTriple(FixedMessage):
    """A fixed message of ``robot_id, seq, stamp_ns`` and three finite floats ``FLOATS``."""

    __slots__ = ()

    FLOATS: ClassVar[tuple[str, str, str]]

    @staticmethod
    def layout(floats: tuple[str, str, str]) -> tuple[tuple[str, str], ...]:
        ids = (("robot_id", "I"), ("seq", "I"), ("stamp_ns", "q"))
        return (*_HEADER_LAYOUT, *ids, *((name, "d") for name in floats))

    def __post_init__(self) -> None:
        if not self._plainly_valid():
            self._check_each()

    def _plainly_valid(self) -> bool:
        """The common case of :meth:`_check_each`, cheaply (see RobotState)."""
        robot_id, stamp_ns, seq = (getattr(self, n) for n in ("robot_id", "stamp_ns", "seq"))
        a, b, c = (getattr(self, name) for name in self.FLOATS)
        return (type(robot_id) is int and 0 <= robot_id <= MAX_ROBOT_ID
                and type(stamp_ns) is int and _I64_MIN <= stamp_ns <= _I64_MAX
                and type(seq) is int and 0 <= seq <= _U32
                and type(a) is float and type(b) is float and type(c) is float
                and math.isfinite(a + b + c))

    def _check_each(self) -> None:
        """Every field's check; raises :class:`WireError` naming the first that fails."""
        cls = type(self)
        robot_id, stamp_ns, seq = (getattr(self, n) for n in ("robot_id", "stamp_ns", "seq"))
        _check_uint(cls, "robot_id", robot_id, MAX_ROBOT_ID)
        _check_stamp(cls, stamp_ns)
        _check_uint(cls, "seq", seq, _U32)
        _check_finite(cls, self.FLOATS, self)

    def encode(self) -> bytes:
        a, b, c = (getattr(self, n) for n in self.FLOATS)
        robot_id, seq, stamp_ns = (getattr(self, n) for n in ("robot_id", "seq", "stamp_ns"))
        return self.STRUCT.pack(MAGIC, self.VERSION, self.TYPE, robot_id, seq, stamp_ns, a, b, c)

    @classmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> Self:
        cls._check_header(data, topic)
        if len(data) != cls.SIZE:
            raise _fail(cls, f"{len(data)} bytes, expected {cls.SIZE}", topic)
        _, _, _, robot_id, seq, stamp_ns, a, b, c = cls.STRUCT.unpack(data)
        if robot_id <= MAX_ROBOT_ID and math.isfinite(a + b + c):  # as __post_init__ checks
            return _unchecked(cls, (robot_id, stamp_ns, seq, a, b, c))
        f0, f1, f2 = cls.FLOATS
        values = {"robot_id": robot_id, "stamp_ns": stamp_ns, "seq": seq, f0: a, f1: b, f2: c}
        build: Callable[..., Self] = cls  # the concrete dataclass's keyword constructor
        try:
            return build(**values)
        except WireError as exc:
            raise WireError(problem=exc.problem, topic=topic) from None

    @classmethod
    def valid_rows(cls, rows: NDArray[np.void]) -> NDArray[np.bool_]:
        ok = _header_ok(cls, rows) & (rows["robot_id"] <= MAX_ROBOT_ID)
        ok &= _all_finite(rows, cls.FLOATS)
        return ok


@_fixed_layout
@dataclass(frozen=True, kw_only=True, slots=True)
class VelocityCommand(_RobotTriple):
    """The velocity a robot's controller asks its base for (the QP's ``u``, eq. 6).

    ``vx``, ``vy`` [m/s; world frame], ``omega`` [rad/s] (zero for the integrator model);
    ``stamp_ns`` when it was computed [ns]; ``seq`` the robot's cycle counter.
    """

    TYPE: ClassVar[MessageType] = MessageType.VELOCITY_COMMAND
    SCHEMA_NAME: ClassVar[str] = "unjam.VelocityCommand"
    FLOATS: ClassVar[tuple[str, str, str]] = _TWIST_FIELDS
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = _RobotTriple.layout(_TWIST_FIELDS)

    robot_id: int
    stamp_ns: int
    seq: int = 0
    vx: float
    vy: float
    omega: float = 0.0


@_fixed_layout
@dataclass(frozen=True, kw_only=True, slots=True)
class MocapPose(_RobotTriple):
    """A robot's measured pose, as motion capture (or the sim backend) reports it.

    ``x``, ``y`` [m; world frame], ``heading`` [rad]; ``stamp_ns`` measurement time [ns];
    ``seq`` the publisher's frame counter (gaps reveal lost messages).
    """

    TYPE: ClassVar[MessageType] = MessageType.MOCAP_POSE
    SCHEMA_NAME: ClassVar[str] = "unjam.MocapPose"
    FLOATS: ClassVar[tuple[str, str, str]] = _POSE_FIELDS
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = _RobotTriple.layout(_POSE_FIELDS)

    robot_id: int
    stamp_ns: int
    seq: int = 0
    x: float
    y: float
    heading: float = 0.0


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
        return _fail(self.cls, problem, self.topic)


def _utf8(cls: type, name: str, value: str, limit: int) -> bytes:
    if not isinstance(value, str):
        raise _fail(cls, f"{name}={value!r} is not a string")
    try:
        raw = value.encode("utf-8")
    except UnicodeEncodeError:
        raise _fail(cls, f"{name} is not encodable as UTF-8") from None
    if len(raw) > limit:
        raise _fail(cls, f"{name} is {len(raw)} UTF-8 bytes, more than {limit}")
    return raw


_EVENT_BODY = struct.Struct("<IIqdBB")


@dataclass(frozen=True, kw_only=True, slots=True)
class Event(WireMessage):
    """Something that happened to a robot (or to the fleet when ``robot_id`` is ``NO_ROBOT``).

    ``kind`` what (see :class:`EventKind` for what ``value`` means per kind); ``other``
    the other robot involved, if any; ``detail`` a short UTF-8 note (<= 255 bytes).
    """

    TYPE: ClassVar[MessageType] = MessageType.EVENT
    SCHEMA_NAME: ClassVar[str] = "unjam.Event"

    robot_id: int
    stamp_ns: int
    kind: EventKind
    value: float = 0.0
    other: int | None = None
    detail: str = ""

    def __post_init__(self) -> None:
        cls = type(self)
        _check_uint(cls, "robot_id", self.robot_id, NO_ROBOT)
        _check_stamp(cls, self.stamp_ns)
        if not isinstance(self.kind, EventKind):
            raise _fail(cls, f"kind={self.kind!r} is not an EventKind")
        if self.other is not None:
            _check_uint(cls, "other", self.other, MAX_ROBOT_ID)
        _check_not_nan(cls, "value", self.value)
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
        try:
            return cls(
                robot_id=robot_id, stamp_ns=stamp_ns, kind=event_kind, value=value,
                other=None if other == NO_ROBOT else other, detail=detail,
            )  # fmt: skip
        except WireError as exc:
            raise WireError(problem=exc.problem, topic=topic) from None


_RUN_BODY = struct.Struct("<qQIBHHI")


@dataclass(frozen=True, kw_only=True, slots=True)
class RunInfo(WireMessage):
    """What a run is: published once by whoever starts it, and logged on ``/run``.

    ``stamp_ns`` start time [ns]; ``run_id`` a unique name; ``scenario`` its name;
    ``n_robots``; ``shaping`` whether the CLF shaping module (Algorithm 1) is on;
    ``seed``; ``params_json`` any further parameters as a JSON object text.
    """

    TYPE: ClassVar[MessageType] = MessageType.RUN_INFO
    SCHEMA_NAME: ClassVar[str] = "unjam.RunInfo"

    stamp_ns: int
    run_id: str
    scenario: str
    n_robots: int
    shaping: bool
    seed: int = 0
    params_json: str = "{}"

    def __post_init__(self) -> None:
        cls = type(self)
        _check_stamp(cls, self.stamp_ns)
        _utf8(cls, "run_id", self.run_id, _U16)
        _utf8(cls, "scenario", self.scenario, _U16)
        _utf8(cls, "params_json", self.params_json, _U32)
        _check_uint(cls, "n_robots", self.n_robots, _U32)
        _check_uint(cls, "seed", self.seed, 2**64 - 1)
        if not isinstance(self.shaping, bool):
            raise _fail(cls, f"shaping={self.shaping!r} is not a bool")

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
        try:
            return cls(
                stamp_ns=stamp_ns, run_id=run_id, scenario=scenario, n_robots=n_robots,
                shaping=bool(shaping), seed=seed, params_json=params,
            )  # fmt: skip
        except WireError as exc:
            raise WireError(problem=exc.problem, topic=topic) from None


_METRICS_BODY = struct.Struct("<qIH")
_METRIC_NAME = struct.Struct("<B")
_METRIC_VALUE = struct.Struct("<d")


@dataclass(frozen=True, kw_only=True, slots=True)
class Metrics(WireMessage):
    """Named numbers summarising a run (fleet-wide) or one robot's part of it.

    ``values`` ``(name, value)`` pairs in order, names unique and <= 255 UTF-8 bytes;
    units belong in the names (``completion_time_s``).
    """

    TYPE: ClassVar[MessageType] = MessageType.METRICS
    SCHEMA_NAME: ClassVar[str] = "unjam.Metrics"

    stamp_ns: int
    robot_id: int = NO_ROBOT
    values: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        cls = type(self)
        _check_stamp(cls, self.stamp_ns)
        _check_uint(cls, "robot_id", self.robot_id, NO_ROBOT)
        if not isinstance(self.values, tuple) or len(self.values) > _U16:
            raise _fail(cls, "values is not a tuple of at most 65535 (name, value) pairs")
        seen: set[str] = set()
        for pair in self.values:
            if not (isinstance(pair, tuple) and len(pair) == 2):
                raise _fail(cls, f"{pair!r} is not a (name, value) pair")
            name, value = pair
            _utf8(cls, "metric name", name, 255)
            if name in seen:
                raise _fail(cls, f"metric {name!r} appears twice")
            seen.add(name)
            if isinstance(value, bool) or not _is_number(value):
                raise _fail(cls, f"metric {name!r}={value!r} is not a number")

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
        try:
            return cls(stamp_ns=stamp_ns, robot_id=robot_id, values=tuple(values))
        except WireError as exc:
            raise WireError(problem=exc.problem, topic=topic) from None


Message: TypeAlias = RobotState | VelocityCommand | MocapPose | Event | RunInfo | Metrics
MESSAGE_CLASSES: tuple[type[WireMessage], ...] = (
    RobotState, VelocityCommand, MocapPose, Event, RunInfo, Metrics,
)  # fmt: skip
_BY_TYPE: dict[int, type[WireMessage]] = {int(c.TYPE): c for c in MESSAGE_CLASSES}
_BY_SCHEMA: dict[str, type[WireMessage]] = {c.SCHEMA_NAME: c for c in MESSAGE_CLASSES}


def message_type(data: Buffer, *, topic: str = "") -> type[WireMessage]:
    """The class of the message in ``data``, from its header alone."""
    if len(data) < HEADER.size:
        raise WireError(problem=f"{len(data)} bytes is shorter than the 4-byte header", topic=topic)
    magic, _, kind = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise WireError(problem=f"bad magic {bytes(magic)!r} (not an unjam message)", topic=topic)
    cls = _BY_TYPE.get(kind)
    if cls is None:
        raise WireError(problem=f"unknown message type {kind}", topic=topic)
    return cls


def decode(data: Buffer, *, topic: str = "") -> Message:
    """Any unjam message; :class:`WireError` naming ``topic`` and the problem otherwise."""
    return cast(Message, message_type(data, topic=topic).decode(data, topic=topic))


def class_for_schema(name: str) -> type[WireMessage] | None:
    """The message class whose ``SCHEMA_NAME`` is ``name`` (MCAP schema lookup)."""
    return _BY_SCHEMA.get(name)


class Batch(NamedTuple):
    """Fixed-size messages decoded together.

    ``rows`` a structured array with the class's ``DTYPE`` (one row per valid payload;
    its fields are the layout's names); ``valid`` [N] which input payloads were valid
    (index other per-message arrays such as log times with it).
    """

    rows: NDArray[np.void]
    valid: NDArray[np.bool_]

    @property
    def rejected(self) -> int:
        return int(self.valid.size - np.count_nonzero(self.valid))


def decode_batch(cls: type[FixedMessage], payloads: Sequence[Buffer]) -> Batch:
    """Decode many payloads of one fixed-size class at once (vectorised, no per-message objects).

    Payloads of the wrong size, with a foreign header or with fields :meth:`decode` would
    reject are left out and marked in ``valid``; nothing raises.
    """
    size = cls.SIZE
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    sized = lengths == size
    if sized.all():
        buffer = b"".join(payloads)
    else:
        buffer = b"".join(p for p, ok in zip(payloads, sized, strict=True) if ok)
    rows = np.frombuffer(buffer, dtype=cls.DTYPE)
    good = cls.valid_rows(rows)
    valid = sized.copy()
    valid[sized] = good
    if not good.all():
        rows = rows[good]
    return Batch(rows=rows, valid=valid)


def decode_concatenated(cls: type[FixedMessage], buffer: Buffer) -> Batch:
    """Like :func:`decode_batch` for payloads already laid end to end in one buffer."""
    if len(buffer) % cls.SIZE:
        raise WireError(
            problem=f"{cls.__name__}: {len(buffer)} bytes is not a whole number of "
            f"{cls.SIZE}-byte payloads"
        )
    rows = np.frombuffer(buffer, dtype=cls.DTYPE)
    good = cls.valid_rows(rows)
    return Batch(rows=rows if good.all() else rows[good], valid=good)


def robot_state_columns(rows: NDArray[np.void]) -> dict[str, NDArray[Any]]:
    """Tidy columns of ``RobotState`` rows: header dropped, flags as bool, unused ``s_i`` NaN.

    Keys: the ``RobotState`` field names, with ``s`` spread over ``s0``, ``s1``, ``s2``
    and its length in ``s_count``.
    """
    columns: dict[str, NDArray[Any]] = {}
    k = rows["s_count"]
    for name, _ in RobotState.LAYOUT[len(_HEADER_LAYOUT) :]:
        column = rows[name]
        if name in ("qp_success", "at_goal"):
            column = column.astype(np.bool_)
        elif name in ("s0", "s1", "s2"):
            column = np.where(k > int(name[1]), column, np.nan)
        else:
            column = np.ascontiguousarray(column)
        columns[name] = column
    return columns


def _schema_text(cls: type[WireMessage]) -> str:
    doc = " ".join((cls.__doc__ or "").split())
    lines = [
        f"{cls.SCHEMA_NAME} schema version {cls.VERSION}, message type {int(cls.TYPE)}",
        "encoding unjam-binary: little-endian, packed (python struct), header first",
        f"header: magic {MAGIC!r} (2s), version (u8), type (u8)",
    ]
    if issubclass(cls, FixedMessage):
        lines.append(f"fixed size {cls.SIZE} bytes, struct format {cls.STRUCT.format}")
        lines += [f"  {name}: {code}" for name, code in cls.LAYOUT[len(_HEADER_LAYOUT) :]]
    else:
        lines.append(_VARIABLE_LAYOUTS[cls.TYPE])
    field_names = ", ".join(f.name for f in fields(cls))  # type: ignore[arg-type]
    lines += [f"fields: {field_names}", doc]
    return "\n".join(lines) + "\n"


_VARIABLE_LAYOUTS = {
    MessageType.EVENT: "body <IIqdBB: robot_id, other (0xFFFFFFFF none), stamp_ns, value, "
    "kind, detail length; then detail (UTF-8)",
    MessageType.RUN_INFO: "body <qQIBHHI: stamp_ns, seed, n_robots, shaping, lengths of "
    "run_id, scenario, params_json; then the three UTF-8 strings",
    MessageType.METRICS: "body <qIH: stamp_ns, robot_id (0xFFFFFFFF fleet), count; then "
    "count times (name length u8, name UTF-8, value f64)",
}


def ran_a_cycle(solve_time_us: NDArray[Any], cycle_time_us: NDArray[Any]) -> NDArray[np.bool_]:
    """Which ``RobotState`` rows came from a control cycle: one with ``solve_time_us ==
    cycle_time_us == 0`` ran no controller (a batch log's final state, a formation robot
    holding still until it hears its team)."""
    return np.asarray((solve_time_us != 0) | (cycle_time_us != 0))

__all__ = [
    "HEADER",
    "MAGIC",
    "MAX_DETAIL_BYTES",
    "MAX_ROBOT_ID",
    "MAX_SHAPE_DIM",
    "MESSAGE_CLASSES",
    "NO_ROBOT",
    "Batch",
    "Buffer",
    "Event",
    "EventKind",
    "FixedMessage",
    "Message",
    "MessageType",
    "Metrics",
    "MocapPose",
    "RobotState",
    "RunInfo",
    "VelocityCommand",
    "WireMessage",
    "class_for_schema",
    "decode",
    "decode_batch",
    "decode_concatenated",
    "message_type",
    "ran_a_cycle",
    "robot_state_columns",
]
