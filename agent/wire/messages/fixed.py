"""The fixed-size messages: ``RobotState``, ``VelocityCommand`` and ``MocapPose``.

Each has one payload size, so a batch of them decodes in one ``np.frombuffer`` call
(:func:`~agent.wire.messages.decode_batch`); each checks its fields by its ``RULES``
(:mod:`.rules`), in its constructor, its decoder and over decoded arrays alike.
"""

from __future__ import annotations

import struct
from abc import abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Self, TypeVar

import numpy as np
from numpy.typing import NDArray

from agent.control.types import RiskLevel
from agent.errors import WireError

from .base import HEADER, MAGIC, MAX_ROBOT_ID, MAX_SHAPE_DIM, Buffer, MessageType, WireMessage
from .rules import (
    STAMP,
    U16,
    Finite,
    Flag,
    Member,
    NonNegative,
    NotNaN,
    Rule,
    Scales,
    Validation,
    compile_rules,
    fail,
    unsigned,
)

_RISKS: tuple[RiskLevel, ...] = tuple(RiskLevel)
_M = TypeVar("_M", bound="FixedMessage")


class FixedMessage(WireMessage):
    """A message whose payload always has the same size (batch-decodable).

    ``LAYOUT`` lists ``(field, struct code)`` in payload order, header first; both the
    :mod:`struct` format and the numpy ``DTYPE`` are derived from it. ``RULES`` are the
    checks of its fields, in order (:func:`~.rules.compile_rules`).
    """

    __slots__ = ()

    LAYOUT: ClassVar[tuple[tuple[str, str], ...]]
    RULES: ClassVar[tuple[Rule, ...]]
    STRUCT: ClassVar[struct.Struct]
    DTYPE: ClassVar[np.dtype[np.void]]
    SIZE: ClassVar[int]
    HEADER_BYTES: ClassVar[bytes]
    """The four header bytes every payload of the class starts with."""
    VALIDATION: ClassVar[Validation]
    SETTERS: ClassVar[tuple[Callable[[Any, Any], None], ...]]
    """Each field's slot setter, in field order (for :func:`_unchecked`)."""

    def __post_init__(self) -> None:
        check = self.VALIDATION
        values = check.values(self)
        if not check.ok(*values):
            check.explain(dict(zip(check.fields, values, strict=True)))

    @classmethod
    @abstractmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> Self:
        """The message in ``data``; :class:`WireError` (naming ``topic``) if it is not one."""

    @classmethod
    def valid_rows(cls, rows: NDArray[np.void]) -> NDArray[np.bool_]:
        """Which rows of a ``DTYPE`` array :meth:`decode` would accept (vectorised)."""
        ok: NDArray[np.bool_] = (
            (rows["magic"] == MAGIC) & (rows["version"] == cls.VERSION)
            & (rows["type"] == cls.TYPE)
        )  # fmt: skip
        return ok & cls.VALIDATION.rows(rows)

    @classmethod
    def body_text(cls) -> list[str]:
        return [f"fixed size {cls.SIZE} bytes, struct format {cls.STRUCT.format}",
                *(f"  {name}: {code}" for name, code in cls.LAYOUT[len(HEADER_LAYOUT) :])]

    @classmethod
    def _sized(cls, data: Buffer, topic: str) -> tuple[Any, ...]:
        """The unpacked payload, header and size checked."""
        if len(data) == cls.SIZE and data[:4] == cls.HEADER_BYTES:
            return cls.STRUCT.unpack(data)
        cls._check_header(data, topic)  # says what is wrong with the header, if anything
        raise fail(cls, f"{len(data)} bytes, expected {cls.SIZE}", topic)

    @classmethod
    def _built(cls, values: tuple[Any, ...], topic: str) -> Self:
        """The message of decoded ``values`` in field order: directly when the rules' fast
        predicate for decoded values holds, else by the constructor (which names the
        problem)."""
        if cls.VALIDATION.decoded_ok(*values):
            return _unchecked(cls, values)
        build: Callable[..., Self] = cls  # the concrete dataclass's keyword constructor
        try:
            return build(**dict(zip(cls.VALIDATION.fields, values, strict=True)))
        except WireError as exc:
            raise WireError(problem=exc.problem, topic=topic) from None


_NUMPY_CODES = {"2s": "S2", "B": "u1", "H": "<u2", "I": "<u4", "q": "<i8", "d": "<f8"}
HEADER_LAYOUT = (("magic", "2s"), ("version", "B"), ("type", "B"))
"""The header as ``LAYOUT`` entries."""


def _fixed_layout(cls: type[_M]) -> type[_M]:
    """Class decorator (over ``@dataclass``): derive ``STRUCT``, ``DTYPE`` and ``SIZE``
    from ``LAYOUT``, ``VALIDATION`` from ``RULES`` and ``SETTERS`` from the fields."""
    cls.STRUCT = struct.Struct("<" + "".join(code for _, code in cls.LAYOUT))
    cls.DTYPE = np.dtype([(name, _NUMPY_CODES[code]) for name, code in cls.LAYOUT])
    cls.SIZE = cls.STRUCT.size
    assert cls.DTYPE.itemsize == cls.SIZE
    cls.HEADER_BYTES = HEADER.pack(MAGIC, cls.VERSION, cls.TYPE)
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    cls.VALIDATION = compile_rules(cls, names, cls.RULES)
    cls.SETTERS = tuple(getattr(cls, name).__set__ for name in names)
    return cls


_new = object.__new__


def _unchecked(cls: type[_M], values: Sequence[Any]) -> _M:
    """A ``cls`` of ``values`` in field order, without ``__post_init__``: for values the
    rules' fast predicate has accepted. Three times faster than the keyword constructor,
    and an agent decodes a few hundred states a second."""
    message: _M = _new(cls)
    for put, value in zip(cls.SETTERS, values, strict=True):
        put(message, value)
    return message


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
        *HEADER_LAYOUT,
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
    RULES: ClassVar[tuple[Rule, ...]] = (
        unsigned("robot_id", MAX_ROBOT_ID),
        STAMP,
        unsigned("seq"),
        Finite((*_POSE_FIELDS, *_TWIST_FIELDS, "theta", "radius")),
        NotNaN("goal_error"),
        NotNaN("D"),
        Member("risk", RiskLevel),
        Scales("s", MAX_SHAPE_DIM, count="s_count"),
        unsigned("solve_time_us"),
        unsigned("cycle_time_us"),
        unsigned("n_constraints", U16),
        unsigned("tasks_done"),
        NonNegative("radius"),
        NonNegative("goal_error"),
        Flag("qp_success"),
        Flag("at_goal"),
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
    def decode(cls, data: Buffer, *, topic: str = "") -> Self:
        (_, _, _, robot_id, seq, stamp_ns, x, y, heading, vx, vy, omega, goal_error, D,
         theta, s0, s1, s2, radius, solve_us, cycle_us, tasks, n_rows, risk, k, ok,
         at_goal) = cls._sized(data, topic)  # fmt: skip
        if risk > RiskLevel.STRONG_DEADLOCK:
            raise fail(cls, f"risk level {risk} is not 0..3", topic)
        if k > MAX_SHAPE_DIM:
            raise fail(cls, f"shape dimension {k} is more than {MAX_SHAPE_DIM}", topic)
        if ok > 1 or at_goal > 1:
            raise fail(cls, "qp_success/at_goal byte is not 0 or 1", topic)
        return cls._built((robot_id, stamp_ns, seq, x, y, heading, vx, vy, omega, goal_error,
                           _RISKS[risk], D, theta, (s0, s1, s2)[:k], solve_us, cycle_us,
                           n_rows, bool(ok), tasks, bool(at_goal), radius), topic)  # fmt: skip


def _triple_rules(floats: tuple[str, str, str]) -> tuple[Rule, ...]:
    return (unsigned("robot_id", MAX_ROBOT_ID), STAMP, unsigned("seq"), Finite(floats))


class _RobotTriple(FixedMessage):
    """A fixed message of ``robot_id, seq, stamp_ns`` and three finite floats ``FLOATS``."""

    __slots__ = ()

    FLOATS: ClassVar[tuple[str, str, str]]

    @staticmethod
    def layout(floats: tuple[str, str, str]) -> tuple[tuple[str, str], ...]:
        ids = (("robot_id", "I"), ("seq", "I"), ("stamp_ns", "q"))
        return (*HEADER_LAYOUT, *ids, *((name, "d") for name in floats))

    def encode(self) -> bytes:
        a, b, c = (getattr(self, n) for n in self.FLOATS)
        robot_id, seq, stamp_ns = (getattr(self, n) for n in ("robot_id", "seq", "stamp_ns"))
        return self.STRUCT.pack(MAGIC, self.VERSION, self.TYPE, robot_id, seq, stamp_ns, a, b, c)

    @classmethod
    def decode(cls, data: Buffer, *, topic: str = "") -> Self:
        _, _, _, robot_id, seq, stamp_ns, a, b, c = cls._sized(data, topic)
        return cls._built((robot_id, stamp_ns, seq, a, b, c), topic)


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
    RULES: ClassVar[tuple[Rule, ...]] = _triple_rules(_TWIST_FIELDS)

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
    RULES: ClassVar[tuple[Rule, ...]] = _triple_rules(_POSE_FIELDS)

    robot_id: int
    stamp_ns: int
    seq: int = 0
    x: float
    y: float
    heading: float = 0.0
