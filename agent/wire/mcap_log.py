"""The one MCAP layout of every unjam log: recorder, per-agent local logs, batch simulator.

Channels (one per topic, each with a declared schema; log and publish times in ns)::

    /robot/<id>/state    unjam.RobotState        encoding unjam-binary
    /robot/<id>/cmd      unjam.VelocityCommand   encoding unjam-binary
    /robot/<id>/mocap    unjam.MocapPose         encoding unjam-binary
    /events              unjam.Event             encoding unjam-binary
    /metrics             unjam.Metrics           encoding unjam-binary
    /run                 unjam.RunInfo           encoding unjam-binary
    /scene/map           foxglove.SceneUpdate    encoding json (schema jsonschema)
    /scene/robots        foxglove.SceneUpdate    encoding json (schema jsonschema)

``unjam-binary`` schemas hold a text description of the struct layout and its schema
version (:meth:`WireMessage.schema_text`); payloads are exactly the bus payloads of
:mod:`agent.wire.messages`. Metadata records: ``unjam.log`` (layout version, writer
``source``, robot id for per-agent logs, run id) and ``unjam.scene`` (key ``json``: the
:class:`LogScene`). Publish time is the message's ``stamp_ns``; log time is when the
writer received it (wall clock for live processes, simulated time for batch runs).

Chunks are small (64 KiB) and also closed every ``flush_interval_s`` of wall time, and
each closed chunk goes straight to the operating system, so a writer killed at any
moment leaves a file readable up to its last complete chunk. :class:`LogReader` reads
such files (and corrupted ones) keeping whatever is intact, and says what was lost.

Nothing here imports Zenoh.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import time
import warnings
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, BinaryIO, NamedTuple, cast

import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from agent.errors import ConfigError, LogError, WireError

from . import foxglove
from .messages import (
    NO_ROBOT,
    Batch,
    Buffer,
    Event,
    FixedMessage,
    Message,
    Metrics,
    MocapPose,
    RobotState,
    RunInfo,
    VelocityCommand,
    WireMessage,
    decode,
    decode_batch,
)
from .scene import LogScene

LAYOUT_VERSION = 1
"""Version of this channel/metadata layout (in the ``unjam.log`` metadata record)."""
PROFILE = "unjam"
ENCODING = "unjam-binary"
CHUNK_SIZE = 64 * 1024
FLUSH_INTERVAL_S = 1.0
SCENE_HZ = 5.0
MAP_PERIOD_S = 5.0
LOG_METADATA = "unjam.log"
SCENE_METADATA = "unjam.scene"
EVENTS_TOPIC = "/events"
METRICS_TOPIC = "/metrics"
RUN_TOPIC = "/run"
SCENE_MAP_TOPIC = "/scene/map"
SCENE_ROBOTS_TOPIC = "/scene/robots"

_MAGIC = b"\x89MCAP0\r\n"
_ROBOT_TOPICS: dict[type[WireMessage], str] = {
    RobotState: "state",
    VelocityCommand: "cmd",
    MocapPose: "mocap",
}


def robot_topic(robot_id: int, kind: str) -> str:
    """``/robot/<id>/<kind>`` for ``kind`` in ``state``, ``cmd``, ``mocap``."""
    return f"/robot/{robot_id}/{kind}"


def topic_for(message: Message) -> str:
    """The log topic a message goes to."""
    kind = _ROBOT_TOPICS.get(type(message))
    if kind is not None:
        return robot_topic(cast(RobotState, message).robot_id, kind)
    if isinstance(message, Event):
        return EVENTS_TOPIC
    if isinstance(message, Metrics):
        return METRICS_TOPIC
    return RUN_TOPIC


class _DirectFile:
    """An unbuffered file for the MCAP writer: every record it writes reaches the OS at once.

    (The writer itself keeps the open chunk in memory, so what a SIGKILL loses is that
    chunk, never half of an older one sitting in a userspace buffer.)
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


def set_aside(path: str | Path) -> Path | None:
    """Move an existing log at ``path`` out of the way, named after its last change
    (``agent-3.mcap`` -> ``agent-3.20261215-081500.mcap``), so that a process restarted
    on the same log path (a robot's service after a crash) does not overwrite the log of
    the run before. The new name, or ``None`` if there was nothing (or only an empty
    file) to keep."""
    p = Path(path)
    try:
        info = p.stat()
    except FileNotFoundError:
        return None
    if not p.is_file() or info.st_size == 0:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(info.st_mtime))
    for k in range(1, 1000):
        kept = p.with_name(f"{p.stem}.{stamp}{'' if k == 1 else f'-{k}'}{p.suffix}")
        try:  # a link fails on a name taken meanwhile, where a rename would overwrite it
            os.link(p, kept)
        except FileExistsError:
            continue
        p.unlink()
        return kept
    raise LogError(path=str(p), problem="1000 earlier logs of the same second are in the way")


class LogWriter:
    """Writes one unjam MCAP log; use as a context manager (or call :meth:`close`).

    ``out`` a path or a binary stream (left open); ``source`` who writes (``recorder``,
    ``agent``, ``batch``); ``robot_id`` for a per-agent local log; ``scene`` the map
    (stored as metadata and drawn in Foxglove); ``run`` written first on ``/run``;
    ``chunk_size`` [bytes]; ``flush_interval_s`` wall time after which an open chunk is
    closed (``None``: only by size, as a batch run wants); ``scene_hz`` rate of
    ``/scene/robots`` updates in log time (0 disables the Foxglove channels);
    ``compression`` ``zstd``, ``lz4`` or ``none``. Log times and message stamps should
    share one clock (wall time for live processes, simulated time for batch runs), or
    Foxglove's timeline will span both.
    """

    def __init__(
        self,
        out: str | Path | BinaryIO,
        *,
        source: str = "unknown",
        robot_id: int | None = None,
        scene: LogScene | None = None,
        run: RunInfo | None = None,
        chunk_size: int = CHUNK_SIZE,
        flush_interval_s: float | None = FLUSH_INTERVAL_S,
        scene_hz: float = SCENE_HZ,
        compression: str = "zstd",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if chunk_size < 1024:
            raise ConfigError(field="chunk_size", problem=f"{chunk_size} must be >= 1024 bytes")
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise ConfigError(field="flush_interval_s", problem="must be > 0 or None")
        if not scene_hz >= 0:
            raise ConfigError(field="scene_hz", problem=f"{scene_hz} must be >= 0")
        if compression not in _COMPRESSION:
            raise ConfigError(
                field="compression", problem=f"{compression!r} is not one of {sorted(_COMPRESSION)}"
            )
        self._file: _DirectFile | None = None
        stream: IO[Any]
        if isinstance(out, str | Path):
            self._file = _DirectFile(Path(out))
            stream = cast(IO[Any], self._file)
        else:
            stream = out
        self.path = str(out) if isinstance(out, str | Path) else getattr(out, "name", "<stream>")
        self._writer = Writer(stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=f"unjam mcap_log {LAYOUT_VERSION}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._clock = clock
        self._flush_interval = flush_interval_s
        self._last_flush = clock()
        self._scene = scene
        self._scene_period_ns = int(1e9 / scene_hz) if scene_hz > 0 else 0
        self._next_robots_ns: int | None = None
        self._next_map_ns: int | None = None
        self._latest: dict[int, RobotState] = {}
        self._closed = False
        self.messages_written = 0
        info = {"layout": str(LAYOUT_VERSION), "source": source}
        if robot_id is not None:
            info["robot_id"] = str(robot_id)
        if run is not None:
            info["run_id"] = run.run_id
        self._writer.add_metadata(LOG_METADATA, info)
        if scene is not None:
            self._writer.add_metadata(SCENE_METADATA, {"json": scene.to_json()})
        if run is not None:
            self.write(run, log_time_ns=run.stamp_ns)

    def _channel(self, topic: str, schema_name: str, schema_encoding: str, schema: str,
                 message_encoding: str, metadata: Mapping[str, str]) -> int:  # fmt: skip
        channel = self._channels.get(topic)
        if channel is None:
            schema_id = self._schemas.get(schema_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=schema_name, encoding=schema_encoding, data=schema.encode()
                )
                self._schemas[schema_name] = schema_id
            channel = self._writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                metadata=dict(metadata),
            )  # fmt: skip
            self._channels[topic] = channel
        return channel

    def write(self, message: Message, *, log_time_ns: int, data: bytes | None = None) -> None:
        """Log ``message`` at ``log_time_ns``; ``data`` its encoding if the caller has it."""
        if self._closed:
            raise LogError(path=self.path, problem="write after close")
        topic = topic_for(message)
        channel = self._channels.get(topic)
        if channel is None:
            cls = type(message)
            robot = getattr(message, "robot_id", NO_ROBOT)
            metadata = {"robot_id": str(robot)} if cls in _ROBOT_TOPICS else {}
            channel = self._channel(topic, cls.SCHEMA_NAME, ENCODING, cls.schema_text(),
                                    ENCODING, metadata)  # fmt: skip
        if self._scene_period_ns:
            self._maybe_scene(log_time_ns)
        self._writer.add_message(
            channel_id=channel, log_time=int(log_time_ns), publish_time=int(message.stamp_ns),
            data=message.encode() if data is None else data,
            sequence=getattr(message, "seq", 0),
        )  # fmt: skip
        self.messages_written += 1
        if isinstance(message, RobotState):
            self._latest[message.robot_id] = message
        if self._flush_interval is not None:
            now = self._clock()
            if now - self._last_flush >= self._flush_interval:
                self.flush()

    def _scene_message(self, topic: str, update: dict[str, Any], log_time_ns: int) -> None:
        channel = self._channel(topic, foxglove.SCHEMA_NAME, foxglove.SCHEMA_ENCODING,
                                foxglove.SCHEMA_TEXT, foxglove.MESSAGE_ENCODING, {})  # fmt: skip
        self._writer.add_message(
            channel_id=channel, log_time=log_time_ns, publish_time=log_time_ns,
            data=foxglove.encode(update),
        )  # fmt: skip

    def _maybe_scene(self, log_time_ns: int) -> None:
        t = int(log_time_ns)
        if self._scene is not None and (self._next_map_ns is None or t >= self._next_map_ns):
            self._scene_message(SCENE_MAP_TOPIC, foxglove.map_update(self._scene, t), t)
            self._next_map_ns = t + int(MAP_PERIOD_S * 1e9)
        if self._latest and (self._next_robots_ns is None or t >= self._next_robots_ns):
            update = foxglove.robots_update(self._latest.values(), t)
            self._scene_message(SCENE_ROBOTS_TOPIC, update, t)
            self._next_robots_ns = t + self._scene_period_ns

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An extra MCAP metadata record (string keys and values)."""
        self._writer.add_metadata(name, dict(data))

    def add_attachment(
        self, name: str, data: bytes, *, media_type: str, log_time_ns: int = 0
    ) -> None:
        """An extra MCAP attachment (for example the scenario file itself)."""
        self._writer.add_attachment(
            create_time=log_time_ns, log_time=log_time_ns, name=name, media_type=media_type,
            data=data,
        )  # fmt: skip

    def flush(self) -> None:
        """Close the open chunk and hand it to the operating system."""
        self._writer.flush()  # type: ignore[no-untyped-call]
        self._last_flush = self._clock()

    def close(self) -> None:
        """Write the summary and footer (and close the file if this writer opened it)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            if self._file is not None:
                self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.close()


# ----------------------------------------------------------------------------- reading


class LogDamagedWarning(UserWarning):
    """A log was truncated or partly corrupt; what was lost is in the message."""


class ChannelInfo(NamedTuple):
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    metadata: Mapping[str, str]


class Attachment(NamedTuple):
    name: str
    media_type: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True, slots=True)
class ChannelData:
    """Every message of one channel, in file order: times [ns] and raw payloads."""

    channel: ChannelInfo
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]
    payloads: list[bytes]

    def __len__(self) -> int:
        return len(self.payloads)


class Table(NamedTuple):
    """Fixed-size messages of one class from a log, decoded in one go.

    ``rows`` structured array (the class's ``DTYPE``), ``log_time_ns`` and
    ``publish_time_ns`` [N] aligned with it; ``rejected`` payloads that did not decode.
    """

    rows: NDArray[np.void]
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]
    rejected: int


class LogMessage(NamedTuple):
    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True, slots=True)
class LogContents:
    """Everything intact in one log file.

    ``complete`` whether the writer finished the file (data end record seen);
    ``problems`` what was lost or skipped, in words (empty for a clean file).
    """

    path: str
    channels: dict[int, ChannelData]
    metadata: dict[str, dict[str, str]]
    attachments: list[Attachment]
    problems: tuple[str, ...]
    complete: bool
    profile: str = ""

    @property
    def message_count(self) -> int:
        return sum(len(c) for c in self.channels.values())

    @property
    def source(self) -> dict[str, str]:
        """The ``unjam.log`` metadata: ``layout``, ``source``, maybe ``robot_id``, ``run_id``."""
        return dict(self.metadata.get(LOG_METADATA, {}))

    @property
    def scene(self) -> LogScene | None:
        """The map, or ``None`` if the log has none (or it does not parse)."""
        text = self.metadata.get(SCENE_METADATA, {}).get("json")
        if text is None:
            return None
        try:
            return LogScene.from_json(text)
        except ConfigError:
            return None

    def topics(self) -> list[str]:
        return sorted({c.channel.topic for c in self.channels.values()})

    def channel(self, topic: str) -> ChannelData | None:
        return next((c for c in self.channels.values() if c.channel.topic == topic), None)

    def by_schema(self, schema_name: str) -> list[ChannelData]:
        return [c for c in self.channels.values() if c.channel.schema_name == schema_name]

    def table(self, cls: type[FixedMessage]) -> Table:
        """All messages of fixed-size class ``cls`` (every channel with its schema), vectorised."""
        chans = [c for c in self.by_schema(cls.SCHEMA_NAME) if len(c)]
        if not chans:
            empty = np.zeros(0, dtype=np.int64)
            return Table(np.zeros(0, dtype=cls.DTYPE), empty, empty.copy(), 0)
        payloads: list[bytes] = []
        for c in chans:
            payloads += c.payloads
        batch: Batch = decode_batch(cls, payloads)
        log = np.concatenate([c.log_time_ns for c in chans])[batch.valid]
        pub = np.concatenate([c.publish_time_ns for c in chans])[batch.valid]
        return Table(batch.rows, log, pub, batch.rejected)

    def decoded(self, topic: str) -> list[tuple[int, Message]]:
        """``(log_time_ns, message)`` of every message on ``topic`` that decodes."""
        data = self.channel(topic)
        if data is None:
            return []
        out: list[tuple[int, Message]] = []
        for t, payload in zip(data.log_time_ns.tolist(), data.payloads, strict=True):
            try:
                out.append((t, decode(payload, topic=topic)))
            except WireError:
                continue
        return out

    def events(self) -> list[tuple[int, Event]]:
        return [(t, m) for t, m in self.decoded(EVENTS_TOPIC) if isinstance(m, Event)]

    def run_info(self) -> RunInfo | None:
        runs = [m for _, m in self.decoded(RUN_TOPIC) if isinstance(m, RunInfo)]
        return runs[0] if runs else None

    def messages(self) -> Iterator[LogMessage]:
        """Every message, ordered by log time (stable across channels in file order)."""
        chans = list(self.channels.values())
        if not chans:
            return
        times = np.concatenate([c.log_time_ns for c in chans])
        which = np.concatenate([np.full(len(c), i) for i, c in enumerate(chans)])
        index = np.concatenate([np.arange(len(c)) for c in chans])
        for k in np.argsort(times, kind="stable").tolist():
            c = chans[int(which[k])]
            i = int(index[k])
            yield LogMessage(c.channel.topic, int(c.log_time_ns[i]), int(c.publish_time_ns[i]),
                             c.payloads[i])  # fmt: skip


# MCAP opcodes (https://mcap.dev/spec)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_ATTACHMENT, _METADATA, _DATA_END = 0x09, 0x0C, 0x0F
_RECORD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_OPCODE_NAMES = {_SCHEMA: "schema", _CHANNEL: "channel", _MESSAGE: "message", _CHUNK: "chunk",
                 _ATTACHMENT: "attachment", _METADATA: "metadata", _HEADER: "header"}  # fmt: skip


class _Fields:
    """Reads MCAP record fields (prefixed strings, maps) from one record body."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: Buffer, pos: int = 0) -> None:
        self.buf, self.pos = buf, pos

    def u16(self) -> int:
        (v,) = _U16.unpack_from(self.buf, self.pos)
        self.pos += 2
        return int(v)

    def u32(self) -> int:
        (v,) = _U32.unpack_from(self.buf, self.pos)
        self.pos += 4
        return int(v)

    def u64(self) -> int:
        (v,) = _U64.unpack_from(self.buf, self.pos)
        self.pos += 8
        return int(v)

    def raw(self, n: int) -> bytes:
        if self.pos + n > len(self.buf):
            raise ValueError("field runs past the end of its record")
        data = bytes(self.buf[self.pos : self.pos + n])
        self.pos += n
        return data

    def text(self) -> str:
        return self.raw(self.u32()).decode("utf-8")

    def mapping(self) -> dict[str, str]:
        end = self.pos + self.u32()
        out: dict[str, str] = {}
        while self.pos < end:
            key = self.text()
            out[key] = self.text()
        return out


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return bytes(lz4.frame.decompress(data))
    raise ValueError(f"unsupported compression {compression!r}")


class LogReader:
    """Reads one unjam MCAP log, keeping everything intact in a damaged file.

    A file that does not start with the MCAP magic (or is too short to hold a header)
    raises :class:`LogError`. A truncated file, a corrupt chunk or a record that does not
    parse is skipped, described in ``LogContents.problems`` and, unless ``warn=False``,
    reported as one :class:`LogDamagedWarning`.
    """

    def __init__(self, source: str | Path | BinaryIO, *, warn: bool = True) -> None:
        named = isinstance(source, str | Path)
        self.path = str(source) if named else str(getattr(source, "name", "<stream>"))
        self._source = source
        self._warn = warn

    def read(self) -> LogContents:
        if isinstance(self._source, str | Path):
            try:
                with open(self._source, "rb") as f:
                    size = os.fstat(f.fileno()).st_size
                    if size == 0:
                        raise LogError(path=self.path, problem="empty file, not an MCAP log")
                    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
                        return self._parse(memoryview(mapped))
            except OSError as exc:
                raise LogError(path=self.path, problem=f"cannot read: {exc}") from None
        stream = self._source
        data = stream.getvalue() if isinstance(stream, io.BytesIO) else stream.read()
        return self._parse(memoryview(data))

    def _parse(self, buf: memoryview) -> LogContents:
        parser = _Parser(self.path, buf)
        try:
            contents = parser.run()
        finally:
            buf.release()
        if contents.problems and self._warn:
            warnings.warn(
                LogDamagedWarning(f"{self.path}: " + "; ".join(contents.problems)), stacklevel=3
            )
        return contents


def read_log(source: str | Path | BinaryIO, *, warn: bool = True) -> LogContents:
    """Shorthand for ``LogReader(source, warn=warn).read()``."""
    return LogReader(source, warn=warn).read()


class _Parser:
    """One pass over the records of an MCAP file, into per-channel columns."""

    def __init__(self, path: str, buf: memoryview) -> None:
        self.path, self.buf = path, buf
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self.log: dict[int, list[int]] = {}
        self.pub: dict[int, list[int]] = {}
        self.payloads: dict[int, list[bytes]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: list[Attachment] = []
        self.problems: list[str] = []
        self.profile = ""
        self._saw_header = False

    def run(self) -> LogContents:
        buf = self.buf
        if len(buf) < len(_MAGIC) or bytes(buf[: len(_MAGIC)]) != _MAGIC:
            raise LogError(path=self.path, problem="not an MCAP file (bad magic)")
        pos, end = len(_MAGIC), len(buf)
        if end < pos + _RECORD.size or buf[pos] != _HEADER:
            raise LogError(path=self.path, problem="no MCAP header record after the magic")
        complete = False
        while pos < end:
            if pos + _RECORD.size > end:
                self.problems.append(f"truncated: {end - pos} trailing bytes at offset {pos} "
                                     "are an incomplete record")  # fmt: skip
                break
            opcode, length = _RECORD.unpack_from(buf, pos)
            body = pos + _RECORD.size
            if length > end - body:
                what = _OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
                self.problems.append(
                    f"truncated: the {what} record at offset {pos} needs {length} bytes, "
                    f"only {end - body} remain; everything from there on is lost"
                )
                break
            if opcode == _DATA_END:
                complete = True
                pos = body + length
                break
            self._record(opcode, buf[body : body + length], pos)
            pos = body + length
        if not complete:
            self.problems.append("the writer did not finish the file (no data-end record; "
                                 "killed or still writing?)")  # fmt: skip
        if not self._saw_header:
            raise LogError(path=self.path, problem="no readable MCAP records")
        self._read_summary(pos, end, complete)
        return self._contents(complete)

    def _record(self, opcode: int, body: memoryview, offset: int) -> None:
        try:
            if opcode == _MESSAGE:
                self._message(body)
            elif opcode == _CHUNK:
                self._chunk(body, offset)
            elif opcode == _SCHEMA:
                self._schema(body)
            elif opcode == _CHANNEL:
                self._channel(body)
            elif opcode == _METADATA:
                f = _Fields(body)
                name = f.text()
                self.metadata[name] = f.mapping()
            elif opcode == _ATTACHMENT:
                f = _Fields(body)
                log_time, _create = f.u64(), f.u64()
                name, media = f.text(), f.text()
                data = f.raw(f.u64())
                self.attachments.append(Attachment(name, media, log_time, data))
            elif opcode == _HEADER:
                f = _Fields(body)
                self.profile = f.text()
                self._saw_header = True
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            what = _OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
            self.problems.append(f"skipped a corrupt {what} record at offset {offset}: {exc}")

    def _message(self, body: memoryview) -> None:
        channel, _seq, log_time, pub_time = _MESSAGE_HEAD.unpack_from(body)
        payloads = self.payloads.get(channel)
        if payloads is None:
            payloads = self.payloads[channel] = []
            self.log[channel], self.pub[channel] = [], []
        payloads.append(bytes(body[_MESSAGE_HEAD.size :]))
        self.log[channel].append(log_time)
        self.pub[channel].append(pub_time)

    def _schema(self, body: memoryview) -> None:
        f = _Fields(body)
        schema_id = f.u16()
        name, encoding = f.text(), f.text()
        self.schemas[schema_id] = (name, encoding)

    def _channel(self, body: memoryview) -> None:
        f = _Fields(body)
        channel_id, schema_id = f.u16(), f.u16()
        topic, encoding = f.text(), f.text()
        metadata = f.mapping()
        schema_name, schema_encoding = self.schemas.get(schema_id, ("", ""))
        self.channels[channel_id] = ChannelInfo(
            channel_id, topic, encoding, schema_name, schema_encoding, metadata
        )

    def _chunk(self, body: memoryview, offset: int) -> None:
        start, stop, size, crc = _CHUNK_HEAD.unpack_from(body)
        f = _Fields(body, _CHUNK_HEAD.size)
        compression = f.text()
        records = f.raw(f.u64())
        try:
            data = _decompress(compression, records, size)
        except Exception as exc:  # the compressors raise their own error types
            raise ValueError(f"does not decompress ({exc})") from None
        if len(data) != size or (crc and zlib.crc32(data) != crc):
            raise ValueError(f"checksum mismatch, messages logged {start}..{stop} ns lost")
        view, pos, end = memoryview(data), 0, len(data)
        message, header, head_size = _MESSAGE, _RECORD, _RECORD.size
        while pos < end:
            if pos + head_size > end:
                raise ValueError("a record runs past the end of the chunk")
            opcode, length = header.unpack_from(view, pos)
            inner = pos + head_size
            if length > end - inner:
                raise ValueError("a record runs past the end of the chunk")
            if opcode == message:
                self._message(view[inner : inner + length])
            else:
                self._record(opcode, view[inner : inner + length], offset)
            pos = inner + length

    def _read_summary(self, pos: int, end: int, complete: bool) -> None:
        """Schemas and channels repeated in the summary fill gaps left by a corrupt chunk;
        a ``complete`` data section without the footer after it is a problem too."""
        buf = self.buf
        footer = False
        while pos + _RECORD.size <= end:
            opcode, length = _RECORD.unpack_from(buf, pos)
            body = pos + _RECORD.size
            footer = opcode == _FOOTER
            if length > end - body or footer:
                break
            if opcode == _SCHEMA:
                self._record(opcode, buf[body : body + length], pos)
            elif opcode == _CHANNEL:
                channel_id = _U16.unpack_from(buf, body)[0]
                if channel_id not in self.channels:
                    self._record(opcode, buf[body : body + length], pos)
            pos = body + length
        if complete and (not footer or bytes(buf[end - len(_MAGIC) : end]) != _MAGIC):
            self.problems.append("truncated after the data: the summary or footer is cut off "
                                 "(every message was read; other MCAP tools may refuse the "
                                 "file)")  # fmt: skip

    def _contents(self, complete: bool) -> LogContents:
        channels: dict[int, ChannelData] = {}
        orphans = 0
        for channel_id, payloads in self.payloads.items():
            info = self.channels.get(channel_id)
            if info is None:
                orphans += len(payloads)
                continue
            channels[channel_id] = ChannelData(
                info,
                np.array(self.log[channel_id], dtype=np.int64),
                np.array(self.pub[channel_id], dtype=np.int64),
                payloads,
            )
        for channel_id, info in self.channels.items():
            if channel_id not in channels:
                empty = np.zeros(0, dtype=np.int64)
                channels[channel_id] = ChannelData(info, empty, empty.copy(), [])
        if orphans:
            self.problems.append(f"dropped {orphans} messages whose channel definition was lost")
        return LogContents(
            path=self.path,
            channels=dict(sorted(channels.items())),
            metadata=self.metadata,
            attachments=self.attachments,
            problems=tuple(self.problems),
            complete=complete,
            profile=self.profile,
        )


__all__ = [
    "CHUNK_SIZE",
    "ENCODING",
    "EVENTS_TOPIC",
    "LAYOUT_VERSION",
    "LOG_METADATA",
    "METRICS_TOPIC",
    "PROFILE",
    "RUN_TOPIC",
    "SCENE_MAP_TOPIC",
    "SCENE_METADATA",
    "SCENE_ROBOTS_TOPIC",
    "Attachment",
    "ChannelData",
    "ChannelInfo",
    "LogContents",
    "LogDamagedWarning",
    "LogMessage",
    "LogReader",
    "LogWriter",
    "Table",
    "read_log",
    "robot_topic",
    "set_aside",
    "topic_for",
]
