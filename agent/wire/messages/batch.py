"""Many fixed-size payloads decoded at once, into one structured array (no per-message
objects): what logs are read with."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from agent.errors import WireError

from .base import Buffer
from .fixed import FixedMessage, PastCodec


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

    Payloads of an earlier version the class still reads (``cls.PAST``) come as rows of
    the current layout, their appended fields filled. Payloads of another size, with a
    foreign header or with fields :meth:`decode` would reject are left out and marked in
    ``valid``; nothing raises.
    """
    size = cls.SIZE
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    sized = lengths == size
    pasts = [(codec, lengths == n) for n, codec in cls.PAST_BY_SIZE.items()]
    pasts = [(codec, mask) for codec, mask in pasts if mask.any()]
    if pasts:
        return _decode_versions(cls, payloads, sized, pasts)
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


def _decode_versions(cls: type[FixedMessage], payloads: Sequence[Buffer],
                     sized: NDArray[np.bool_],
                     pasts: list[tuple[PastCodec, NDArray[np.bool_]]]) -> Batch:  # fmt: skip
    """:func:`decode_batch` of payloads some of which have an earlier layout."""
    candidate = sized.copy()
    for _, mask in pasts:
        candidate |= mask
    place = np.cumsum(candidate) - 1  # each candidate payload's row
    rows = np.zeros(int(np.count_nonzero(candidate)), dtype=cls.DTYPE)
    rows[place[sized]] = np.frombuffer(_joined(payloads, sized), dtype=cls.DTYPE)
    for codec, mask in pasts:
        old = np.frombuffer(_joined(payloads, mask), dtype=codec.dtype)
        rows[place[mask]] = codec.rows(cls, old)
    good = cls.valid_rows(rows)
    valid = candidate
    valid[candidate] = good
    return Batch(rows=rows[good], valid=valid)


def _joined(payloads: Sequence[Buffer], mask: NDArray[np.bool_]) -> bytes:
    return b"".join(p for p, ok in zip(payloads, mask.tolist(), strict=True) if ok)


def decode_concatenated(cls: type[FixedMessage], buffer: Buffer) -> Batch:
    """Like :func:`decode_batch` for payloads already laid end to end in one buffer (all
    of the current version: earlier ones, of another size, do not tile it)."""
    if len(buffer) % cls.SIZE:
        raise WireError(
            problem=f"{cls.__name__}: {len(buffer)} bytes is not a whole number of "
            f"{cls.SIZE}-byte payloads"
        )
    rows = np.frombuffer(buffer, dtype=cls.DTYPE)
    good = cls.valid_rows(rows)
    return Batch(rows=rows if good.all() else rows[good], valid=good)
