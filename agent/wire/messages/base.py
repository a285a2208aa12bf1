"""What every message shares: the header, the fleet-wide constants, the base class."""

from __future__ import annotations

import struct
from abc import ABC, abstractmethod
from dataclasses import fields
from enum import IntEnum
from typing import ClassVar, TypeAlias

from .rules import fail

Buffer: TypeAlias = bytes | bytearray | memoryview

MAGIC = b"UJ"
"""First two bytes of every unjam payload."""
HEADER = struct.Struct("<2sBB")
"""``magic, schema version, message type``."""
NO_ROBOT = 0xFFFF_FFFF
"""Robot id field value meaning "no robot" (fleet-wide events and metrics)."""
MAX_ROBOT_ID = NO_ROBOT - 1
MAX_SHAPE_DIM = 3
"""Largest CLF shape dimension ``k`` a ``RobotState`` carries (``s`` has ``k`` scales)."""
MAX_DETAIL_BYTES = 255


class MessageType(IntEnum):
    """The message type byte of the header."""

    ROBOT_STATE = 1
    VELOCITY_COMMAND = 2
    MOCAP_POSE = 3
    EVENT = 4
    RUN_INFO = 5
    METRICS = 6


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
    @abstractmethod
    def body_text(cls) -> list[str]:
        """The body's layout in words, for :meth:`schema_text`."""

    @classmethod
    def schema_text(cls) -> str:
        """A human-readable description of the layout, stored as the MCAP schema."""
        doc = " ".join((cls.__doc__ or "").split())
        lines = [
            f"{cls.SCHEMA_NAME} schema version {cls.VERSION}, message type {int(cls.TYPE)}",
            "encoding unjam-binary: little-endian, packed (python struct), header first",
            f"header: magic {MAGIC!r} (2s), version (u8), type (u8)",
            *cls.body_text(),
        ]
        field_names = ", ".join(f.name for f in fields(cls))  # type: ignore[arg-type]
        lines += [f"fields: {field_names}", doc]
        return "\n".join(lines) + "\n"

    @classmethod
    def versions(cls) -> tuple[int, ...]:
        """The schema versions :meth:`decode` reads: ``VERSION`` and any earlier ones still
        read (:class:`~.fixed.PastLayout`)."""
        return (cls.VERSION,)

    @classmethod
    def _check_header(cls, data: Buffer, topic: str) -> None:
        if len(data) < HEADER.size:
            raise fail(cls, f"{len(data)} bytes is shorter than the 4-byte header", topic)
        magic, version, kind = HEADER.unpack_from(data)
        if magic != MAGIC:
            raise fail(cls, f"bad magic {bytes(magic)!r} (not an unjam message)", topic)
        if kind != cls.TYPE:
            raise fail(cls, f"message type {kind} is not {int(cls.TYPE)}", topic)
        if version not in cls.versions():
            known = " or ".join(map(str, cls.versions()))
            raise fail(cls, f"schema version {version} is not {known}", topic)
