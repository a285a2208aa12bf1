"""Every message on the fleet bus: typed frozen values that own their binary encoding.

Each payload starts with a 4-byte header ``b"UJ"``, schema version (u8), message type
(u8), then a little-endian body packed with :mod:`struct` (no padding). Timestamps are
integer nanoseconds on the fleet clock (``time.time_ns()`` in distributed runs, simulated
time in batch runs). Positions and velocities are in the world frame, SI units.

``RobotState``, ``VelocityCommand`` and ``MocapPose`` have a fixed size, so a batch of
them decodes in one ``np.frombuffer`` call (:func:`decode_batch`); ``Event``,
``RunInfo`` and ``Metrics`` carry strings and have a variable size.

Versions: a message's layout only ever grows at its end, with its schema version bumped;
decoders still read the earlier versions a class lists (a fixed message's ``PAST``,
:class:`~.fixed.PastLayout`), filling the fields added since, so older logs and agents
stay readable (``RobotState`` 2 added ``rank`` and ``stalled``). New ``EventKind``
values keep the ``Event`` layout and its version.

Decoding never raises anything but :class:`~agent.errors.WireError`: foreign bytes, a
truncated payload, an unknown version or an out-of-range field all name the problem.
Constructing a message with an out-of-range field raises the same error, so a value
that exists can always be encoded. Each message has one validation: the fixed-size
ones their field rules (:mod:`.rules`), the variable-size ones their constructor.

- :mod:`.base` the header, constants and base class;
- :mod:`.fixed` ``RobotState``, ``VelocityCommand``, ``MocapPose``;
- :mod:`.variable` ``Event``, ``RunInfo``, ``Metrics``;
- :mod:`.batch` decoding many fixed-size payloads at once;
- :mod:`.registry` any message by its header or schema name.
"""

from __future__ import annotations

from .base import (
    HEADER,
    MAGIC,
    MAX_DETAIL_BYTES,
    MAX_ROBOT_ID,
    MAX_SHAPE_DIM,
    NO_ROBOT,
    Buffer,
    MessageType,
    WireMessage,
)
from .batch import Batch, decode_batch, decode_concatenated
from .fixed import FixedMessage, MocapPose, PastLayout, RobotState, VelocityCommand
from .registry import MESSAGE_CLASSES, Message, class_for_schema, decode, message_type
from .variable import Event, EventKind, Metrics, RunInfo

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
    "PastLayout",
    "RobotState",
    "RunInfo",
    "VelocityCommand",
    "WireMessage",
    "class_for_schema",
    "decode",
    "decode_batch",
    "decode_concatenated",
    "message_type",
]
