"""Find the readable records of a damaged MCAP file: the summary and resynchronisation.

Used by the two readers that walk a file front to back (:mod:`testbench.log.review_read` and
:mod:`testbench.log.recover`). A record that fails its check (a chunk whose CRC or decompression
fails, a record that cannot be parsed, a length that runs past the end of the file) no
longer ends the walk:

* :func:`read_summary` reads the summary section when the file ends with an intact footer
  and magic (and the footer's CRC holds): its schemas, channels, statistics and the offset
  of every chunk, metadata and attachment record;
* :meth:`Resync.next` finds where the next whole record starts after a bad one: right after
  the bad record when its framing is intact (a flipped byte inside a chunk), else the first
  offset past it that is a plausible record (opcode, a length that fits the file, the
  record's own structure, a plausible record after it) or, with a summary, the next
  indexed record, whichever comes first.

Also the record helpers both walkers share (:func:`open_log` with its bad-input checks,
:func:`chunk_header`, :func:`decompress_chunk`); :mod:`testbench.log.mcap_losses` keeps the
account of what was skipped. A span the walker skips is *damage*; what follows the last
readable record with nothing plausible after it is the *tear* of a file that was cut
(kill -9, power cut).
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.records import (AttachmentIndex, Channel, ChunkIndex, MetadataIndex, Schema,
                          Statistics)

from ..errors import InputError

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = range(1, 8)
OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_STATISTICS = 8, 9, 10, 11
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 12, 13, 14, 15
_VALID = frozenset(range(1, 16))
# where the walk may pick up again (not a Header: there is one, at the start)
_RESYNC = np.zeros(256, bool)
_RESYNC[list(range(2, 16))] = True
_U64 = struct.Struct("<Q")
_FOOTER = struct.Struct("<BQQQI")  # opcode, length (20), summary start, offsets start, crc
_WINDOW = 1 << 20


class Torn(Exception):
    """A record fails its check: the walker skips it (damage) or stops (the tear)."""


def bad(path: Path, what: str) -> InputError:
    return InputError(f"{path}: {what}")


def chunk_header(body: memoryview) -> tuple[int, int, str, int, int]:
    """(uncompressed size, uncompressed CRC, compression, data offset, data length) of a
    Chunk record's body; the data may run past the end of a torn ``body``."""
    usize = _U64.unpack_from(body, 16)[0]
    crc, clen = struct.unpack_from("<II", body, 24)
    compression = bytes(body[32:32 + clen]).decode()
    dlen = _U64.unpack_from(body, 32 + clen)[0]
    return usize, crc, compression, 40 + clen, dlen


def decompress_chunk(body: memoryview, pos: int) -> bytes:
    """The records of a whole Chunk record's body, checked against its size and CRC."""
    usize, crc, compression, at, dlen = chunk_header(body)
    packed = body[at:at + dlen]
    if compression == "":
        data = bytes(packed)
    elif compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(packed)
    elif compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(packed, max_output_size=usize)
    else:
        raise Torn(f"chunk at byte {pos}: unknown compression {compression!r}")
    if len(data) != usize or (crc and zlib.crc32(data) != crc):
        raise Torn(f"chunk at byte {pos} fails its size or CRC check")
    return data


def open_log(path: Path):
    """``path`` opened for reading, after the checks every command makes (bad input)."""
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise bad(path, "no such file") from None
    except IsADirectoryError:
        raise bad(path, "is a directory, not an MCAP log") from None
    except OSError as e:
        raise bad(path, f"cannot open: {e.strerror or e}") from None
    size = f.seek(0, io.SEEK_END)
    f.seek(0)
    head = f.read(len(MAGIC))
    if size == 0:
        f.close()
        raise bad(path, "empty file (0 bytes), not an MCAP log")
    if head != MAGIC:
        f.close()
        raise bad(path, f"not an MCAP file (it starts with {head[:8]!r}, not the MCAP "
                  f"magic {MAGIC!r})")
    return f


@dataclass
class Summary:
    """What an intact summary section says about the data section."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunks: list[ChunkIndex] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)  # sorted: chunk, metadata, attachment
    data_end: int = 0  # where the summary section starts


def footer_state(view: memoryview, size: int) -> tuple[bool, str]:
    """(the file ends with a Footer record and the magic, why not)."""
    if size < 2 * len(MAGIC) + _FOOTER.size:
        return False, f"the file is too short ({size} bytes) to end with a footer"
    if bytes(view[size - len(MAGIC):size]) != MAGIC:
        return False, "the file does not end with the MCAP magic"
    op, length, _, _, _ = _FOOTER.unpack_from(view, size - len(MAGIC) - _FOOTER.size)
    if op != OP_FOOTER or length != 20:
        return False, "no footer record before the closing magic"
    return True, ""


def read_summary(view: memoryview, size: int) -> Summary | None:
    """The summary section, or None when the file has none or it fails its CRC."""
    ok, _ = footer_state(view, size)
    if not ok:
        return None
    at = size - len(MAGIC) - _FOOTER.size
    _, _, start, offsets_start, crc = _FOOTER.unpack_from(view, at)
    if not (len(MAGIC) < start < at) or (offsets_start and not start <= offsets_start <= at):
        return None
    if crc and zlib.crc32(view[start:at + _FOOTER.size - 4]) != crc:
        return None
    out = Summary(data_end=start)
    stop = offsets_start or at
    pos = start
    try:
        while pos + 9 <= stop:
            op = view[pos]
            end = pos + 9 + _U64.unpack_from(view, pos + 1)[0]
            if end > stop:
                return None
            stream = ReadDataStream(io.BytesIO(view[pos + 9:end]))
            if op == OP_SCHEMA:
                s = Schema.read(stream)
                out.schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = Channel.read(stream)
                out.channels[c.id] = c
            elif op == OP_STATISTICS:
                out.statistics = Statistics.read(stream)
            elif op == OP_CHUNK_INDEX:
                ci = ChunkIndex.read(stream)
                out.chunks.append(ci)
                out.offsets.append(ci.chunk_start_offset)
            elif op == OP_METADATA_INDEX:
                out.offsets.append(MetadataIndex.read(stream).offset)
            elif op == OP_ATTACHMENT_INDEX:
                out.offsets.append(AttachmentIndex.read(stream).offset)
            pos = end
    except Exception:  # noqa: BLE001 - a summary we cannot parse is no summary
        return None
    out.offsets.sort()
    return out


class Resync:
    """Finds the next whole record after a bad one (see the module docstring)."""

    def __init__(self, view: memoryview, size: int, summary: Summary | None):
        self.view, self.size, self.summary = view, size, summary
        self.limit = summary.data_end if summary else size
        # resume on a top-level Message record only in a file that has shown no chunk: in
        # a chunked file one is more likely the inside of an uncompressed chunk
        self.messages = True

    def next(self, pos: int, after: int | None = None) -> int | None:
        """The offset of the first plausible record after ``pos`` (``after``: where the
        bad record claims to end, tried first), or None: nothing readable follows."""
        if after is not None and pos < after < self.limit and self.plausible(after):
            return after
        if self.whole_chunk_header(pos):
            # a chunk whose own lengths agree: its data is not records to resume on (an
            # uncompressed chunk holds real message records, one of them maybe the bad one)
            pos = max(pos, (after or self.size) - 1)
            if pos + 1 >= self.limit:
                return None
        known = None
        if self.summary is not None:
            i = int(np.searchsorted(np.array(self.summary.offsets, np.int64), pos, "right"))
            known = self.summary.offsets[i] if i < len(self.summary.offsets) else \
                self.summary.data_end
        hit = self._scan(pos + 1, known if known is not None else self.limit)
        return hit if hit is not None else known

    def whole_chunk_header(self, pos: int) -> bool:
        """A Chunk record header at ``pos`` whose fields agree with its length (its data may
        run past the end of the file: a torn chunk)."""
        view, size = self.view, self.size
        if pos + 9 + 40 > size or view[pos] != OP_CHUNK:
            return False
        length = _U64.unpack_from(view, pos + 1)[0]
        clen = struct.unpack_from("<I", view, pos + 9 + 28)[0]
        if clen > 4 or pos + 9 + 40 + clen > size:
            return False
        if bytes(view[pos + 9 + 32:pos + 9 + 32 + clen]) not in (b"", b"lz4", b"zstd"):
            return False
        return 40 + clen + _U64.unpack_from(view, pos + 9 + 32 + clen)[0] == length

    def indexed_in(self, start: int, end: int) -> list[tuple[int, np.ndarray, int]]:
        """(channel, log times, record offset) of the messages of every chunk the summary places in
        [start, end), from their Message Index records where those are readable."""
        out = []
        for ci in self.summary.chunks if self.summary is not None else ():
            if not start <= ci.chunk_start_offset < end:
                continue
            for at in ci.message_index_offsets.values():
                if at + 9 <= self.size and self.view[at] == OP_MESSAGE_INDEX:
                    stop = at + 9 + _U64.unpack_from(self.view, at + 1)[0]
                    found = message_index(self.view[at + 9:stop]) if stop <= self.size \
                        else None
                    if found is not None:
                        out.append((*found, at))
        return out

    def _scan(self, start: int, stop: int) -> int | None:
        arr = np.frombuffer(self.view, np.uint8)
        at = start
        while at < stop:
            hi = min(stop, at + _WINDOW)
            w = arr[at:min(self.size, hi + 9)]
            n = hi - at
            if len(w) < 9:
                return None
            n = min(n, len(w) - 8)
            # an opcode, then a length below 2**40 (its top three bytes are zero)
            mask = _RESYNC[w[:n]] & (w[6:6 + n] == 0) & (w[7:7 + n] == 0) & (w[8:8 + n] == 0)
            for i in np.flatnonzero(mask).tolist():
                if self.plausible(at + i):
                    return at + i
            at = hi
        return None

    def plausible(self, pos: int) -> bool:
        """Whether a whole record of a kind the walker can resume on starts at ``pos``, and
        a record (or the end of the file) follows it."""
        view, size = self.view, self.size
        if pos + 9 > size or view[pos] not in _VALID or view[pos] == 1:
            return False
        op = view[pos]
        if op == OP_MESSAGE and not self.messages:
            return False
        length = _U64.unpack_from(view, pos + 1)[0]
        end = pos + 9 + length
        if end > size:
            return False
        body = view[pos + 9:end]
        if not _structure(op, body):
            return False
        if end == size or end + 9 > size:
            return True
        return view[end] in _VALID and _U64.unpack_from(view, end + 1)[0] < 1 << 40


def _structure(op: int, body: memoryview) -> bool:
    n = len(body)
    try:
        if op == OP_CHUNK:
            if n < 40:
                return False
            clen = struct.unpack_from("<I", body, 28)[0]
            if 40 + clen > n or bytes(body[32:32 + clen]) not in (b"", b"lz4", b"zstd"):
                return False
            return 40 + clen + _U64.unpack_from(body, 32 + clen)[0] == n
        if op == OP_MESSAGE_INDEX:
            return n >= 6 and struct.unpack_from("<I", body, 2)[0] == n - 6 and (n - 6) % 16 == 0
        if op == OP_DATA_END:
            return n == 4
        if op == OP_FOOTER:
            return n == 20
        if op == OP_MESSAGE:
            return n >= 22
        stream = ReadDataStream(io.BytesIO(body))
        reader = {OP_SCHEMA: Schema, OP_CHANNEL: Channel, OP_CHUNK_INDEX: ChunkIndex,
                  OP_STATISTICS: Statistics, OP_METADATA_INDEX: MetadataIndex,
                  OP_ATTACHMENT_INDEX: AttachmentIndex}.get(op)
        if reader is not None:
            reader.read(stream)
            return stream.count == n
        return True  # attachment, metadata, summary offset: checked when read
    except Exception:  # noqa: BLE001 - does not parse: not a record
        return False


def message_index(body: memoryview | bytes) -> tuple[int, np.ndarray] | None:
    """(channel id, the log times) of a Message Index record body, or None."""
    if not _structure(OP_MESSAGE_INDEX, memoryview(body)):
        return None
    cid, n = struct.unpack_from("<HI", body)
    pairs = np.frombuffer(body, "<u8", n // 8, 6).reshape(-1, 2)
    return cid, pairs[:, 0].astype(np.int64)
