"""Reading unjam MCAP logs (the layout is in :mod:`agent.wire.mcap_layout`), keeping
whatever is intact in a truncated or corrupt file and saying what was lost.

:func:`read_log` makes one pass over the file's records (memory-mapped): it appends every
decompressed chunk to one buffer, notes where each message record starts, and then
gathers every message's channel, log and publish times and payload offset with numpy,
decoding no payload and making no object per message. A channel's payloads are a
:class:`Payloads` (offsets into that buffer, read as ``bytes`` one by one);
:meth:`LogContents.table` gathers a fixed-size class's records straight from the buffer
into one structured array, reading the buffer in file order, and
:meth:`LogContents.columns` splits them straight into one array per field;
:meth:`LogContents.event_table` decodes the events in bulk.

Why a reader of its own, beside the mcap library that writes the files: it is faster,
and it tolerates damage chunk by chunk. On the 124.5 MB, 1,463,119-message log of ``unjam bench
analytics`` (2 cores, AMD EPYC, load average 4.4, 2026-12-18), every message read and
none decoded took 3.3 s here, 22.1 s with the library's ``StreamReader(f).records`` and
38.1 s with its ``make_reader(f).iter_messages()`` (``reads_s`` of ``unjam bench
analytics --repeat 3 --json``, ``bench/analytics.json``). The library builds a record
object per message and copies each chunk through a stream; this reader makes no object
per message, only one offset. The library's stream
reader stops at the first chunk that does not decompress, and raises at a file cut off
mid-write; per-chunk tolerance with it takes a loop of one's own over its chunks
(``emit_chunks=True``, ``breakup_chunk`` for each, failures caught), which is what this
reader does: it skips a chunk that does not decompress or fails its CRC and reads on,
and keeps every complete chunk of a truncated file. That it reads what the library
reads (every message's topic, times and bytes, channels, metadata, attachments) is
tested on intact files of each compression (``tests/test_wire_mcap_log.py``).
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import warnings
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import numpy as np
from numpy.typing import DTypeLike, NDArray

from agent.errors import ConfigError, LogError, WireError

from .mcap_layout import EVENTS_TOPIC, LOG_METADATA, MAGIC, RUN_TOPIC, SCENE_METADATA
from .mcap_payloads import BLOCK_ROWS, Payloads, gather, merged, records, split
from .messages import Buffer, Event, EventKind, FixedMessage, Message, RunInfo, decode
from .scene import LogScene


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
    payloads: Payloads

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


class Columns(NamedTuple):
    """Fixed-size messages of one class from a log, one array per field.

    ``columns`` field name -> values, as :attr:`Table.rows` of that field would give
    them; ``log_time_ns``, ``publish_time_ns`` and ``rejected`` as in :class:`Table`.
    """

    columns: dict[str, NDArray[Any]]
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]
    rejected: int


class EventTable(NamedTuple):
    """The ``Event`` messages of a log's events topic, decoded together, in file order:
    what :meth:`LogContents.events` gives, one array per field.

    ``robot_id``, ``other`` (``NO_ROBOT`` for none), ``stamp_ns``, ``value`` and ``kind``
    (``EventKind`` values) arrays, ``detail`` a list; ``log_time_ns`` [N];
    ``rejected`` payloads that are not a valid ``Event``.
    """

    robot_id: NDArray[np.uint32]
    other: NDArray[np.uint32]
    stamp_ns: NDArray[np.int64]
    value: NDArray[np.float64]
    kind: NDArray[np.uint8]
    detail: list[str]
    log_time_ns: NDArray[np.int64]
    rejected: int


_EVENT_HEAD = np.dtype([("header", "<u4"), ("robot_id", "<u4"), ("other", "<u4"),
                        ("stamp_ns", "<i8"), ("value", "<f8"), ("kind", "u1"),
                        ("length", "u1")])  # fmt: skip
"""An ``Event`` payload up to its detail: the header as one word, then the body."""
_EVENT_KINDS = np.array([int(k) for k in EventKind], dtype=np.uint8)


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
        parts = [c.payloads for c in chans]
        rows, valid = gather(parts, cls.DTYPE)
        for codec in cls.PAST_BY_SIZE.values():  # earlier versions, upgraded in place
            old, was = gather(parts, codec.dtype, cls.DTYPE.itemsize if codec.prefix else None)
            if was.any():
                rows, valid = merged(rows, valid, codec.rows(cls, old), was)
        # in blocks that stay in the cache: each check reads every row's field
        good = np.empty(rows.size, dtype=np.bool_)
        for lo in range(0, rows.size, BLOCK_ROWS):
            good[lo : lo + BLOCK_ROWS] = cls.valid_rows(rows[lo : lo + BLOCK_ROWS])
        valid[valid] = good
        if not good.all():
            rows = rows[good]
        log = np.concatenate([c.log_time_ns for c in chans])
        pub = np.concatenate([c.publish_time_ns for c in chans])
        if not valid.all():
            log, pub = log[valid], pub[valid]
        return Table(rows, log, pub, int(valid.size - np.count_nonzero(valid)))

    def columns(self, cls: type[FixedMessage], dtypes: Mapping[str, DTypeLike]) -> Columns:
        """The fields ``dtypes`` names (field -> dtype) of every message of fixed-size class
        ``cls``: ``table(cls).rows[field].astype(dtype)`` for each, read from the buffer
        straight into the columns (:func:`~agent.wire.mcap_payloads.split`), without
        the table's array of every row."""
        chans = [c for c in self.by_schema(cls.SCHEMA_NAME) if len(c)]
        columns, valid = split([c.payloads for c in chans], cls, dtypes)
        if not chans:
            empty = np.zeros(0, dtype=np.int64)
            return Columns(columns, empty, empty.copy(), 0)
        log = np.concatenate([c.log_time_ns for c in chans])
        pub = np.concatenate([c.publish_time_ns for c in chans])
        if not valid.all():
            log, pub = log[valid], pub[valid]
        return Columns(columns, log, pub, int(valid.size - np.count_nonzero(valid)))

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

    def event_table(self) -> EventTable:
        """The events of :meth:`events` as arrays, decoded in bulk: a payload is kept
        when ``Event.decode`` accepts it (its header, its size, a known kind, a value
        that is a number and a UTF-8 detail), with no object per event."""
        data = self.channel(EVENTS_TOPIC)
        if data is None:
            none = np.zeros(0, dtype=_EVENT_HEAD)
            return EventTable(none["robot_id"], none["other"], none["stamp_ns"], none["value"],
                              none["kind"], [], np.zeros(0, np.int64), 0)  # fmt: skip
        payloads = data.payloads
        lengths = payloads.lengths
        sized = lengths >= _EVENT_HEAD.itemsize
        head = records(payloads.data, _EVENT_HEAD)[payloads.starts[sized]]
        n = head["length"].astype(np.int64)
        value = head["value"]
        valid = sized.copy()
        valid[sized] = ((head["header"] == Event.HEADER_WORD)
                        & (lengths[sized] == _EVENT_HEAD.itemsize + n)
                        & np.isin(head["kind"], _EVENT_KINDS) & ~np.isnan(value))  # fmt: skip
        head = head[valid[sized]]
        detail = [""] * head.size
        texts = np.flatnonzero(head["length"] > 0)
        if texts.size:
            view = memoryview(payloads.data).cast("B")
            first = payloads.starts[valid][texts] + _EVENT_HEAD.itemsize
            keep = np.ones(head.size, dtype=np.bool_)
            for k, lo, size in zip(texts.tolist(), first.tolist(),
                                   head["length"][texts].tolist(), strict=True):  # fmt: skip
                try:
                    detail[k] = bytes(view[lo : lo + size]).decode("utf-8")
                except UnicodeDecodeError:
                    keep[k] = False
            if not keep.all():
                valid[np.flatnonzero(valid)[~keep]] = False
                head = head[keep]
                detail = [d for d, kept in zip(detail, keep.tolist(), strict=True) if kept]
        return EventTable(head["robot_id"], head["other"], head["stamp_ns"], head["value"],
                          head["kind"], detail, data.log_time_ns[valid],
                          int(valid.size - np.count_nonzero(valid)))  # fmt: skip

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


class _Decompressor:
    """Decompresses chunk records (one zstd context for the whole file)."""

    def __init__(self) -> None:
        self._zstd: Any = None

    def __call__(self, compression: str, data: Buffer, size: int) -> Buffer:
        if compression == "":
            return data
        if compression == "zstd":
            if self._zstd is None:
                import zstandard

                self._zstd = zstandard.ZstdDecompressor()
            out: bytes = self._zstd.decompress(data, max_output_size=size)
            return out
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
        self.data = bytearray()
        """Every message record's body (chunks decompressed), end to end."""
        self.starts: list[int] = []
        """Where each message record's body starts in ``data``, in file order."""
        self._decompress = _Decompressor()
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: list[Attachment] = []
        self.problems: list[str] = []
        self.profile = ""
        self._saw_header = False

    def run(self) -> LogContents:
        buf = self.buf
        if len(buf) < len(MAGIC) or bytes(buf[: len(MAGIC)]) != MAGIC:
            raise LogError(path=self.path, problem="not an MCAP file (bad magic)")
        pos, end = len(MAGIC), len(buf)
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
        if len(body) < _MESSAGE_HEAD.size:
            raise ValueError(f"{len(body)} bytes are too few for a message record")
        self.data += _RECORD.pack(_MESSAGE, len(body))
        self.starts.append(len(self.data))
        self.data += body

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
        length = f.u64()
        if f.pos + length > len(body):
            raise ValueError("field runs past the end of its record")
        records = body[f.pos : f.pos + length]
        try:
            data = self._decompress(compression, records, size)
        except Exception as exc:  # the compressors raise their own error types
            raise ValueError(f"does not decompress ({exc})") from None
        if len(data) != size or (crc and zlib.crc32(data) != crc):
            raise ValueError(f"checksum mismatch, messages logged {start}..{stop} ns lost")
        base = len(self.data)
        self.data += data
        del data
        view = memoryview(self.data)[base:]
        try:
            self._walk_chunk(view, base, offset)
        finally:
            view.release()

    def _walk_chunk(self, view: memoryview, base: int, offset: int) -> None:
        """Note the message records of a chunk's records (``view``, at ``base`` in
        ``data``), parse the others; what follows a record that does not fit is lost."""
        pos, end = 0, len(view)
        message, unpack, head_size = _MESSAGE, _RECORD.unpack_from, _RECORD.size
        min_size = _MESSAGE_HEAD.size
        starts = self.starts
        note = starts.append
        others: list[tuple[int, int, int]] = []
        while pos < end:
            if pos + head_size > end:
                self._keep_walked(view, base, others, offset)
                raise ValueError("a record runs past the end of the chunk")
            opcode, length = unpack(view, pos)
            inner = pos + head_size
            if length > end - inner:
                self._keep_walked(view, base, others, offset)
                raise ValueError("a record runs past the end of the chunk")
            if opcode == message:
                if length < min_size:
                    self._keep_walked(view, base, others, offset)
                    raise ValueError(f"{length} bytes are too few for a message record")
                note(base + inner)
            else:
                others.append((opcode, inner, length))
            pos = inner + length
        self._keep_walked(view, base, others, offset)

    def _keep_walked(self, view: memoryview, base: int, others: list[tuple[int, int, int]],
                     offset: int) -> None:  # fmt: skip
        """Parse the non-message records a chunk walk set aside (schemas, channels...)."""
        for opcode, inner, length in others:
            if opcode == _CHUNK:
                self.problems.append(f"skipped a chunk record inside the chunk at offset {offset}")
                continue
            self._record(opcode, view[inner : inner + length], offset)
        others.clear()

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
        if complete and (not footer or bytes(buf[end - len(MAGIC) : end]) != MAGIC):
            self.problems.append("truncated after the data: the summary or footer is cut off "
                                 "(every message was read; other MCAP tools may refuse the "
                                 "file)")  # fmt: skip

    def _columns(self) -> dict[int, tuple[NDArray[np.int64], NDArray[np.int64], Payloads]]:
        """Per channel id: log and publish times and payloads of its messages."""
        data = self.data
        starts = np.array(self.starts, dtype=np.int64)
        self.starts = []
        if not starts.size:
            return {}
        channel = records(data, np.dtype("<u2"))[starts]
        log = records(data, np.dtype("<i8"))[starts + 6]
        pub = records(data, np.dtype("<i8"))[starts + 14]
        # every body in ``data`` follows its record's opcode and length (u64)
        lengths = records(data, np.dtype("<i8"))[starts - 8] - _MESSAGE_HEAD.size
        order = np.argsort(channel, kind="stable")
        ids, first = np.unique(channel[order], return_index=True)
        bounds = [*first.tolist(), order.size]
        out: dict[int, tuple[NDArray[np.int64], NDArray[np.int64], Payloads]] = {}
        for k, channel_id in enumerate(ids.tolist()):
            mine = order[bounds[k] : bounds[k + 1]]
            payloads = Payloads(data, starts[mine] + _MESSAGE_HEAD.size, lengths[mine])
            out[int(channel_id)] = (log[mine], pub[mine], payloads)
        return out

    def _contents(self, complete: bool) -> LogContents:
        channels: dict[int, ChannelData] = {}
        orphans = 0
        for channel_id, (log, pub, payloads) in self._columns().items():
            info = self.channels.get(channel_id)
            if info is None:
                orphans += len(payloads)
                continue
            channels[channel_id] = ChannelData(info, log, pub, payloads)
        for channel_id, info in self.channels.items():
            if channel_id not in channels:
                empty = np.zeros(0, dtype=np.int64)
                none = Payloads(b"", empty.copy(), empty.copy())
                channels[channel_id] = ChannelData(info, empty, empty.copy(), none)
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
    "Attachment",
    "ChannelData",
    "ChannelInfo",
    "Columns",
    "EventTable",
    "LogContents",
    "LogDamagedWarning",
    "LogMessage",
    "LogReader",
    "Payloads",
    "Table",
    "read_log",
]
