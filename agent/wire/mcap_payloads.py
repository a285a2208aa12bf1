"""Message payloads of an MCAP log kept where they were read: offsets into one buffer.

:class:`Payloads` is a channel's payloads as a sequence of ``bytes`` made on demand;
the functions below gather fixed-size records from such buffers into structured numpy
arrays without a Python object per message (:mod:`agent.wire.mcap_reader`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any, overload

import numpy as np
from numpy.typing import DTypeLike, NDArray

from .messages import Buffer, FixedMessage
from .messages.fixed import PastCodec

BLOCK_ROWS = 8192
"""Rows of a structured array checked or split into columns at a time (about 1 MB)."""


class Payloads(Sequence[bytes]):
    """The payloads of one channel's messages, in file order, as slices of one buffer.

    ``data`` the bytes they lie in (shared by every channel of a log), ``starts`` and
    ``lengths`` [N] each payload's offset in it and its size. An item is a ``bytes``
    copy of its slice; :meth:`fixed` gathers payloads of one size into an array.
    """

    __slots__ = ("data", "lengths", "starts")

    def __init__(self, data: Buffer, starts: NDArray[np.int64], lengths: NDArray[np.int64]) -> None:
        self.data, self.starts, self.lengths = data, starts, lengths

    @classmethod
    def of(cls, payloads: Sequence[bytes]) -> Payloads:
        """``payloads`` laid end to end in a buffer of their own."""
        lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
        starts = np.zeros(lengths.size, dtype=np.int64)
        np.cumsum(lengths[:-1], out=starts[1:])
        return cls(b"".join(payloads), starts, lengths)

    def __len__(self) -> int:
        return int(self.starts.size)

    @overload
    def __getitem__(self, index: int) -> bytes: ...

    @overload
    def __getitem__(self, index: slice) -> Payloads: ...

    def __getitem__(self, index: int | slice) -> bytes | Payloads:
        if isinstance(index, slice):
            return Payloads(self.data, self.starts[index], self.lengths[index])
        start = int(self.starts[index])
        return bytes(memoryview(self.data)[start : start + int(self.lengths[index])])

    def __iter__(self) -> Iterator[bytes]:
        view = memoryview(self.data)
        for start, length in zip(self.starts.tolist(), self.lengths.tolist(), strict=True):
            yield bytes(view[start : start + length])

    def fixed(self, dtype: np.dtype[Any]) -> tuple[NDArray[Any], NDArray[np.bool_]]:
        """The payloads of ``dtype.itemsize`` bytes as one array of ``dtype`` (a copy),
        and [N] which payloads had that size."""
        return gather([self], dtype)


def gather(
    parts: Sequence[Payloads], dtype: np.dtype[Any], width: int | None = None
) -> tuple[NDArray[Any], NDArray[np.bool_]]:
    """The ``dtype.itemsize``-byte payloads of ``parts`` in order as one ``dtype`` array,
    and which payloads had that size; one gather per distinct buffer.

    With ``width`` (more than the item size) each row is ``width`` bytes, its first
    ``dtype.itemsize`` the payload and the rest whatever follows it (zeros past the
    buffer's end): the room of fields a caller fills in place.
    """
    wide = dtype if width is None else padded(dtype, width)
    lengths = np.concatenate([p.lengths for p in parts]) if parts else np.zeros(0, np.int64)
    sized = lengths == dtype.itemsize
    pieces: list[NDArray[Any]] = []
    k = 0
    while k < len(parts):
        same = k + 1
        while same < len(parts) and parts[same].data is parts[k].data:
            same += 1
        starts = np.concatenate([p.starts for p in parts[k:same]])
        keep = np.concatenate([p.lengths == dtype.itemsize for p in parts[k:same]])
        pieces.append(take(parts[k].data, starts[keep], wide))
        k = same
    rows = np.concatenate(pieces) if len(pieces) > 1 else (pieces[0] if pieces else
                                                            np.zeros(0, dtype=wide))  # fmt: skip
    return rows, sized


def split(
    parts: Sequence[Payloads], cls: type[FixedMessage], dtypes: Mapping[str, DTypeLike]
) -> tuple[dict[str, NDArray[Any]], NDArray[np.bool_]]:
    """The fields of the ``cls`` payloads of ``parts`` that ``cls.valid_rows`` accepts,
    one array per field of ``dtypes`` (field name -> dtype), and [N] which payloads those
    were: ``{name: rows[name].astype(dtype)}`` of the rows that ``gather``, the upgrade of
    earlier versions and ``valid_rows`` give, read from the buffer straight into the
    columns ``BLOCK_ROWS`` payloads at a time, with no array of every row.

    A block of one part's payloads is gathered, upgraded, checked and copied into every
    column while it is in the cache.
    """
    pasts = {codec.size: codec for codec in cls.PAST_BY_SIZE.values()}
    known = [np.isin(p.lengths, [cls.SIZE, *pasts]) for p in parts]
    starts = [p.starts[mine] for p, mine in zip(parts, known, strict=True)]
    lengths = [p.lengths[mine] for p, mine in zip(parts, known, strict=True)]
    at = np.cumsum([0, *(s.size for s in starts)])
    total = int(at[-1])
    out = {name: np.empty(total, dtype=np.dtype(dtype)) for name, dtype in dtypes.items()}
    good = np.empty(total, dtype=np.bool_)
    item = np.dtype((np.void, cls.DTYPE.itemsize))
    items = [records(p.data, item) if bool((n == cls.SIZE).all()) else None
             for p, n in zip(parts, lengths, strict=True)]  # fmt: skip
    # blocks in the order of their first payload: the blocks of all parts (a robot's
    # channel each) over one stretch of the file are read one after the other, while
    # that stretch is in the cache
    blocks = sorted((int(s[lo]), k, lo) for k, s in enumerate(starts)
                    for lo in range(0, s.size, BLOCK_ROWS))  # fmt: skip
    for _, k, lo in blocks:
        block = starts[k][lo : lo + BLOCK_ROWS]
        whole = items[k]
        if whole is not None:
            rows = whole[block].view(cls.DTYPE)
        else:
            rows = _upgraded(cls, parts[k].data, block, lengths[k][lo : lo + BLOCK_ROWS], pasts)
        first = int(at[k]) + lo
        done = first + block.size
        good[first:done] = cls.valid_rows(rows)
        for name, column in out.items():
            np.copyto(column[first:done], rows[name], casting="unsafe")
    valid = np.concatenate(known) if known else np.zeros(0, dtype=np.bool_)
    valid[valid] = good
    if not good.all():
        out = {name: column[good] for name, column in out.items()}
    return out, valid


def _upgraded(cls: type[FixedMessage], data: Buffer, starts: NDArray[np.int64],
              lengths: NDArray[np.int64], pasts: Mapping[int, PastCodec]) -> NDArray[np.void]:
    """The payloads at ``starts`` (each of the size of the current layout or an earlier
    one) as rows of ``cls.DTYPE``, the earlier ones upgraded as ``LogContents.table``
    upgrades them."""
    rows = np.empty(starts.size, dtype=cls.DTYPE)
    now = lengths == cls.SIZE
    if now.any():
        rows[now] = take(data, starts[now], cls.DTYPE)
    for size, codec in pasts.items():
        was = lengths == size
        if was.any():
            wide = padded(codec.dtype, cls.DTYPE.itemsize) if codec.prefix else codec.dtype
            rows[was] = codec.rows(cls, take(data, starts[was], wide))
    return rows


def padded(dtype: np.dtype[Any], width: int) -> np.dtype[Any]:
    """``dtype`` with its fields where they are, in items of ``width`` bytes."""
    fields = dict(dtype.fields or {})
    names = list(dtype.names or ())
    return np.dtype({"names": names, "formats": [fields[n][0] for n in names],
                     "offsets": [fields[n][1] for n in names], "itemsize": width})  # fmt: skip


def merged(rows: NDArray[Any], valid: NDArray[np.bool_], more: NDArray[Any],
            where: NDArray[np.bool_]) -> tuple[NDArray[Any], NDArray[np.bool_]]:
    """``rows`` of the payloads marked in ``valid`` and ``more`` of those in ``where`` (no
    payload in both), as one array in payload order and the mask of either."""
    if not valid.any():  # only the other layout: its rows are every row, in order
        return more, where.copy()
    either = valid | where
    place = np.cumsum(either) - 1
    out = np.empty(int(np.count_nonzero(either)), dtype=rows.dtype)
    out[place[valid]] = rows
    out[place[where]] = more
    return out, either


def take(data: Buffer, starts: NDArray[np.int64], dtype: np.dtype[Any]) -> NDArray[Any]:
    """The ``dtype`` items of ``data`` at byte offsets ``starts``, in that order (a copy;
    an item running past the end of ``data`` is padded with zeros).

    The buffer is read in file order, ``BLOCK_ROWS`` items at a time, each block put in
    its place: channels interleave in the file, and reading one channel after another
    would jump through the whole buffer once per channel.
    """
    item = np.dtype((np.void, dtype.itemsize))
    items = records(data, item)
    order = np.argsort(starts, kind="stable")
    out = np.empty(starts.size, dtype=item)
    over = starts >= items.size  # items that run past the buffer's end (a wide dtype)
    last: NDArray[Any] | None = None
    if over.any():
        size = len(memoryview(data).cast("B"))
        low = int(starts[over].min())
        tail = np.zeros(size - low + dtype.itemsize, dtype=np.uint8)
        tail[: size - low] = np.frombuffer(data, dtype=np.uint8, count=size - low, offset=low)
        last = records(tail.tobytes(), item)[starts[over] - low]
        starts = np.where(over, 0, starts)  # read anything there, then put the tail back
    if starts.size and bool((order == np.arange(starts.size)).all()):
        out[:] = items[starts]
    else:
        ordered = starts[order]
        for lo in range(0, starts.size, BLOCK_ROWS):
            out[order[lo : lo + BLOCK_ROWS]] = items[ordered[lo : lo + BLOCK_ROWS]]
    if last is not None:
        out[over] = last
    return out.view(dtype)


def records(data: Buffer, dtype: np.dtype[Any]) -> NDArray[Any]:
    """A read-only view of ``data`` as overlapping ``dtype`` items, one at every byte
    offset: indexing it with offsets copies the items that start there."""
    size = len(memoryview(data).cast("B"))
    count = size - dtype.itemsize + 1
    if count <= 0:
        return np.zeros(0, dtype=dtype)
    view: NDArray[Any] = np.ndarray((count,), dtype=dtype, buffer=data, strides=(1,))
    view.flags.writeable = False
    return view
