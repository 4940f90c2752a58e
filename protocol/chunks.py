"""Statistics messages too large for one sample, as numbered, checksummed chunks (numpy-free).

A dense message is the float64 words of its triangle form, ``words = triangle(R) || Q || yy``
(D(D+1)/2 + DC + C words, docs/dsi.md); a raw one is its sample rows. Either is cut into
chunks of about `CHUNK_BYTES`: chunk `index` of `total` carries a contiguous range of words
(dense: `offset`, `data`) or of rows (raw: `row`, `X`, `Y`), the crc32 of that range and the
blake2b-128 `digest` of the whole message, which every chunk repeats. The receiver keeps the
chunks of a message apart until all `total` have arrived, checks that they tile the message
exactly and that the digest matches, and only then rebuilds the ordinary `StatsDense` /
`StatsRaw` body, which is validated and summed like any other: a message is summed whole or
not at all, never in part. Zenoh's sample size is no limit here; 1 MiB chunks were chosen
because larger samples sometimes reached a late subscriber's history seconds late (measured,
docs/dsi_fleet.md).
"""

from __future__ import annotations

import hashlib
import re
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

from protocol.messages import Body, Count
from protocol.stats import (
    X_DTYPES,
    Y_DTYPES,
    StatsBody,
    StatsDense,
    StatsRaw,
    StatsValidationError,
    check_header,
    dense_nbytes,
    triangle_len,
)

CHUNK_BYTES = 1 << 20  # array bytes per chunk (a message at most this big travels whole)
MAX_CHUNKS = 1 << 20
WORD = 8  # a dense message's words are float64
_HEX32 = re.compile(r"^[0-9a-f]{32}$")
_HEX8 = re.compile(r"^[0-9a-f]{8}$")


class _Chunk(Body):
    """What every chunk carries: which message, which piece, and the whole message's identity."""

    msg: Count  # the statistics message's seq (the seq of the StatsDense / StatsRaw it rebuilds)
    index: Count  # 0 .. total - 1
    total: Count  # chunks of the message
    dim: int
    classes: int
    count: Count  # samples behind the whole message
    digest: str  # blake2b-128 hex of the message (header and every chunk's data, in order)
    crc: str  # crc32 hex (8 digits) of this chunk's data

    def __post_init__(self) -> None:
        check_header(self.dim, self.classes, self.count, self.msg)
        if not 0 <= self.index < self.total <= MAX_CHUNKS:
            raise ValueError(f"chunk {self.index} of {self.total} out of range")
        if not _HEX32.match(self.digest) or not _HEX8.match(self.crc):
            raise ValueError("digest must be 32 and crc 8 lowercase hex digits")


class DenseChunk(_Chunk):
    """Words [offset, offset + len(data) / 8) of a dense message, float64 little-endian."""

    offset: Count
    data: bytes


class RawChunk(_Chunk):
    """Sample rows [row, row + n) of a raw message: X [n, dim] and Y [n] or [n, classes]."""

    xdtype: str
    ydtype: str
    row: Count
    X: bytes
    Y: bytes


Chunk = DenseChunk | RawChunk


def _crc(*parts: bytes | memoryview) -> str:
    c = 0
    for p in parts:
        c = zlib.crc32(p, c)
    return f"{c:08x}"


def _header(kind: str, body: StatsBody) -> bytes:
    return f"{kind}|{body.seq}|{body.dim}|{body.classes}|{body.count}".encode()


def _digest(kind: str, body: StatsBody, parts: list[bytes]) -> str:
    h = hashlib.blake2b(_header(kind, body), digest_size=16)
    for p in parts:
        h.update(p)
    return h.hexdigest()


def _y_row_bytes(body: StatsRaw) -> int:
    return 4 if body.ydtype == "idx32" else Y_DTYPES[body.ydtype].itemsize * body.classes


def array_bytes(body: StatsBody) -> int:
    """The array bytes a message carries (what is cut into chunks)."""
    if isinstance(body, StatsDense):
        return len(body.R) + len(body.Q) + len(body.yy)
    return len(body.X) + len(body.Y)


def needs_chunks(body: StatsBody, chunk_bytes: int = CHUNK_BYTES) -> bool:
    return array_bytes(body) > chunk_bytes


def chunk_count(body: StatsBody, chunk_bytes: int = CHUNK_BYTES) -> int:
    """How many samples `split` publishes for this message (1: it travels whole)."""
    if not needs_chunks(body, chunk_bytes):
        return 1
    if isinstance(body, StatsDense):
        per = max(1, chunk_bytes // WORD)
        return -(-array_bytes(body) // WORD // per)
    row = body.dim * X_DTYPES[body.xdtype].itemsize + _y_row_bytes(body)
    return -(-body.count // max(1, chunk_bytes // row))


def max_chunks(dim: int, classes: int, chunk_bytes: int = CHUNK_BYTES) -> int:
    """Samples of the largest statistics message at this shape (a sender never sends raw
    samples once they would outweigh the dense sums, so the dense message is the largest)."""
    nbytes = dense_nbytes(dim, classes)
    return 1 if nbytes <= chunk_bytes else -(-nbytes // WORD // max(1, chunk_bytes // WORD))


def split(body: StatsBody, chunk_bytes: int = CHUNK_BYTES) -> Iterator[StatsBody | Chunk]:
    """The samples that carry `body`: itself if it fits one chunk, else its chunks, built one
    at a time (a 68 MB message never exists twice in memory)."""
    if not needs_chunks(body, chunk_bytes):
        yield body
        return
    if isinstance(body, StatsDense):
        yield from _dense_chunks(body, chunk_bytes)
    else:
        yield from _raw_chunks(body, chunk_bytes)


def _dense_chunks(body: StatsDense, chunk_bytes: int) -> Iterator[DenseChunk]:
    fields = [memoryview(body.R), memoryview(body.Q), memoryview(body.yy)]
    digest = _digest("dense", body, fields)  # type: ignore[arg-type]
    words = sum(len(f) for f in fields) // WORD
    per = max(1, chunk_bytes // WORD)
    total = -(-words // per)
    flat = _Flat(fields)
    for i in range(total):
        lo, hi = i * per, min(words, (i + 1) * per)
        data = flat.read(lo * WORD, hi * WORD)
        yield DenseChunk(msg=body.seq, index=i, total=total, dim=body.dim,
                         classes=body.classes, count=body.count, digest=digest,
                         crc=_crc(data), offset=lo, data=data)


def _raw_chunks(body: StatsRaw, chunk_bytes: int) -> Iterator[RawChunk]:
    xrow = body.dim * X_DTYPES[body.xdtype].itemsize
    yrow = _y_row_bytes(body)
    digest = _digest("raw", body, [body.X, body.Y])
    per = max(1, chunk_bytes // (xrow + yrow))
    total = -(-body.count // per)
    X, Y = memoryview(body.X), memoryview(body.Y)
    for i in range(total):
        lo, hi = i * per, min(body.count, (i + 1) * per)
        xb, yb = bytes(X[lo * xrow:hi * xrow]), bytes(Y[lo * yrow:hi * yrow])
        yield RawChunk(msg=body.seq, index=i, total=total, dim=body.dim, classes=body.classes,
                       count=body.count, digest=digest, crc=_crc(xb, yb), xdtype=body.xdtype,
                       ydtype=body.ydtype, row=lo, X=xb, Y=yb)


class _Flat:
    """Byte ranges of several buffers read as if they were one."""

    def __init__(self, parts: list[memoryview]) -> None:
        self.parts = parts

    def read(self, lo: int, hi: int) -> bytes:
        out, start = [], 0
        for p in self.parts:
            end = start + len(p)
            if hi > start and lo < end:
                out.append(p[max(lo, start) - start:min(hi, end) - start])
            start = end
        return b"".join(out)


# ----------------------------------------------------------------------------- reassembly


@dataclass
class Assembled:
    """What one chunk did: completed a message (`body`), or was the last chunk of a message
    already completed (`duplicate`, its seq: re-acknowledge it), or neither."""

    body: StatsBody | None = None
    duplicate: int | None = None


@dataclass
class _Partial:
    ident: tuple  # (kind, total, dim, classes, count, digest, dtypes)
    buffers: list[bytearray]
    ranges: dict[int, tuple[int, int]]  # index -> [lo, hi) in rows or words
    crcs: dict[int, str]
    size: int


class Reassembler:
    """Chunks per (sender, message) until complete; refuses a message whole on any mismatch.

    `dim`, `classes`: the receiver's own shape (a chunk of another shape is refused before
    anything is buffered). At most `max_partial` incomplete messages are kept per sender; a
    newer one evicts the oldest (counted in `dropped`: refused whole, never summed).
    """

    def __init__(self, dim: int, classes: int, *, max_partial: int = 2) -> None:
        self.dim, self.classes, self.max_partial = int(dim), int(classes), int(max_partial)
        self._partial: dict[tuple[str, int], _Partial] = {}
        self._done: dict[tuple[str, int], str] = {}  # completed (sender, msg) -> digest
        self.dropped: list[tuple[str, int, str]] = []  # (sender, msg, why)

    def pending(self) -> list[tuple[str, int, int, int]]:
        """(sender, msg, chunks held, chunks expected) of every incomplete message."""
        return [(s, m, len(p.ranges), p.ident[1]) for (s, m), p in sorted(self._partial.items())]

    def add(self, sender: str, chunk: Chunk) -> Assembled:
        key = (sender, chunk.msg)
        if (chunk.dim, chunk.classes) != (self.dim, self.classes):
            raise StatsValidationError("shape", f"chunk of a {chunk.dim} x {chunk.classes} "
                                       f"message, expected {self.dim} x {self.classes}")
        if key in self._done:  # a re-send or a recovered copy of a message already summed
            if self._done[key] != chunk.digest:
                raise StatsValidationError("format", f"{sender} message {chunk.msg} arrives "
                                           "again with other content")
            last = chunk.index == chunk.total - 1
            return Assembled(duplicate=chunk.msg if last else None)
        kind = "dense" if isinstance(chunk, DenseChunk) else "raw"
        data = (chunk.data,) if isinstance(chunk, DenseChunk) else (chunk.X, chunk.Y)
        if _crc(*data) != chunk.crc:
            self._refuse(key, "crc mismatch")
            raise StatsValidationError("format", f"chunk {chunk.index} of {sender} message "
                                       f"{chunk.msg} fails its crc32: the message is refused")
        part = self._partial.get(key)
        if part is None:
            part = self._start(key, kind, chunk)
        elif part.ident != _ident(kind, chunk):
            self._refuse(key, "inconsistent chunk headers")
            raise StatsValidationError("format", f"chunks of {sender} message {chunk.msg} "
                                       "disagree on its header: the message is refused")
        if chunk.index in part.ranges:
            if part.crcs[chunk.index] != chunk.crc:
                self._refuse(key, "two different chunks with one index")
                raise StatsValidationError("format", f"chunk {chunk.index} of {sender} "
                                           f"message {chunk.msg} arrives twice, different")
            return Assembled()
        self._place(key, part, chunk)
        if len(part.ranges) < chunk.total:
            return Assembled()
        return Assembled(body=self._finish(key, part, kind, chunk))

    def _start(self, key: tuple[str, int], kind: str, chunk: Chunk) -> _Partial:
        if isinstance(chunk, DenseChunk):
            words = triangle_len(self.dim) + self.dim * self.classes + self.classes
            buffers, size = [bytearray(words * WORD)], words
        else:
            if chunk.xdtype not in X_DTYPES or chunk.ydtype not in Y_DTYPES:
                raise StatsValidationError(
                    "format", f"unknown raw dtypes {chunk.xdtype!r}, {chunk.ydtype!r}")
            xrow = self.dim * X_DTYPES[chunk.xdtype].itemsize
            yrow = (4 if chunk.ydtype == "idx32"
                    else Y_DTYPES[chunk.ydtype].itemsize * self.classes)
            buffers, size = [bytearray(chunk.count * xrow), bytearray(chunk.count * yrow)], \
                chunk.count
        mine = sorted(m for s, m in self._partial if s == key[0])
        while len(mine) >= self.max_partial:  # a newer message: the oldest is given up
            self._refuse((key[0], mine.pop(0)), "evicted by a newer message, incomplete")
        part = _Partial(_ident(kind, chunk), buffers, {}, {}, size)
        self._partial[key] = part
        return part

    def _place(self, key: tuple[str, int], part: _Partial, chunk: Chunk) -> None:
        if isinstance(chunk, DenseChunk):
            n = len(chunk.data) // WORD
            lo, pieces, units = chunk.offset, [chunk.data], [WORD]
            if len(chunk.data) % WORD:
                lo = -1
        else:
            xrow = len(part.buffers[0]) // max(1, part.size)
            yrow = len(part.buffers[1]) // max(1, part.size)
            n = len(chunk.X) // xrow if xrow else 0
            lo, pieces, units = chunk.row, [chunk.X, chunk.Y], [xrow, yrow]
            if xrow == 0 or len(chunk.X) % xrow or len(chunk.Y) != n * yrow:
                lo = -1
        if lo < 0 or n == 0 or lo + n > part.size:
            self._refuse(key, "chunk outside the message")
            raise StatsValidationError("shape", f"chunk {chunk.index} of {key[0]} message "
                                       f"{key[1]} lies outside it: the message is refused")
        for buf, piece, unit in zip(part.buffers, pieces, units, strict=True):
            buf[lo * unit:(lo + n) * unit] = piece
        part.ranges[chunk.index] = (lo, lo + n)
        part.crcs[chunk.index] = chunk.crc

    def _finish(self, key: tuple[str, int], part: _Partial, kind: str,
                chunk: Chunk) -> StatsBody:
        del self._partial[key]
        end = 0
        for lo, hi in sorted(part.ranges.values()):
            if lo != end:
                self._refuse(key, "chunks do not tile the message", forget=False)
                raise StatsValidationError("shape", f"{key[0]} message {key[1]}: its chunks "
                                           "overlap or leave a gap: the message is refused")
            end = hi
        if end != part.size:
            self._refuse(key, "chunks do not cover the message", forget=False)
            raise StatsValidationError("shape", f"{key[0]} message {key[1]}: its chunks do "
                                       "not cover it: the message is refused")
        if isinstance(chunk, DenseChunk):
            buf = part.buffers[0]
            t, q = triangle_len(self.dim) * WORD, self.dim * self.classes * WORD
            body: StatsBody = StatsDense(seq=chunk.msg, dim=self.dim, classes=self.classes,
                                         count=chunk.count, R=bytes(buf[:t]),
                                         Q=bytes(buf[t:t + q]), yy=bytes(buf[t + q:]))
            parts = [body.R, body.Q, body.yy]
        else:
            body = StatsRaw(seq=chunk.msg, dim=self.dim, classes=self.classes,
                            count=chunk.count, xdtype=chunk.xdtype, ydtype=chunk.ydtype,
                            X=bytes(part.buffers[0]), Y=bytes(part.buffers[1]))
            parts = [body.X, body.Y]
        if _digest(kind, body, parts) != chunk.digest:
            self._refuse(key, "digest mismatch", forget=False)
            raise StatsValidationError("format", f"{key[0]} message {key[1]} does not match "
                                       "its digest: the message is refused")
        self._done[key] = chunk.digest
        return body

    def _refuse(self, key: tuple[str, int], why: str, *, forget: bool = True) -> None:
        if forget:
            self._partial.pop(key, None)
        self.dropped.append((key[0], key[1], why))


def _ident(kind: str, c: Chunk) -> tuple:
    dtypes = (c.xdtype, c.ydtype) if isinstance(c, RawChunk) else ()
    return (kind, c.total, c.dim, c.classes, c.count, c.digest, dtypes)
