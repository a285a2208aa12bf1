"""Every message class by its header's type byte and by its MCAP schema name."""

from __future__ import annotations

from typing import TypeAlias, cast

from agent.errors import WireError

from .base import HEADER, MAGIC, Buffer, WireMessage
from .fixed import MocapPose, RobotState, VelocityCommand
from .variable import Event, Metrics, RunInfo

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
