"""A minimal one-pass chunked MCAP writer, built for a per-step hot path.

Why not ``mcap.writer.Writer``: its ``add_message`` builds a dataclass, updates statistics
and makes five small buffer writes per message, 3.2-3.5 us each on the reference machine
(bench/mcap_logger.py), so two channels at 1 kHz would take the whole logging budget. Here
every record comes from :mod:`mcap.records` except Message and Message Index records, which
are packed with one ``struct`` call each; ``tests/test_mcap_log.py`` reads the result back
through ``mcap.reader.make_reader`` with CRC checks.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from .. import __version__

Compression = Literal["lz4", "zstd", "none"]

_MAGIC = b"\x89MCAP0\r\n"
# Message record: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE_HEADER = struct.Struct("<BQHIQQ").pack
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_INDEX_HEADER = struct.Struct("<BQHI").pack  # Message Index: opcode, length, channel, bytes
_FOOTER_PREFIX = struct.Struct("<BQQQ").pack
_CHUNK_FIELDS = struct.Struct("<QQQII").pack  # start, end, size, CRC, compression length
# Chunk Index record (MCAP spec), as mcap.records.ChunkIndex.write lays it out: start and end
# time, chunk offset and length, the u32-prefixed (channel u16, offset u64) map, index
# length, the u32-prefixed compression, compressed and uncompressed size
_CHUNK_INDEX_HEAD = struct.Struct("<BQQQQQI").pack
_CHUNK_INDEX_OFFSET = struct.Struct("<HQ").pack
_CHUNK_INDEX_TAIL = struct.Struct("<QI").pack
_CHUNK_INDEX_SIZES = struct.Struct("<QQ").pack
_SEQ_MASK = 0xFFFFFFFF
_OP_MESSAGE = int(Opcode.MESSAGE)  # a plain int: enum lookups cost on the hot path


def _encode(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _compressor(compression: Compression) -> Callable[[bytes], bytes] | None:
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=1).compress  # level 1: speed over size
    return None


class McapWriter:
    """Writes ``path`` front to back; :meth:`finish` adds the summary and footer.

    A chunk closes when its uncompressed records reach ``chunk_size`` bytes or its messages
    span ``max_chunk_ns``. Schemas and channels go to the data section outside chunks, so a
    reader of a killed file meets them before any message. After every chunk the file object
    is flushed to the OS: a SIGKILL then loses only the open chunk (a power cut may lose more;
    no fsync, it would cost milliseconds).
    """

    def __init__(self, path: Path, chunk_size: int, max_chunk_ns: int, compression: Compression):
        self._f = open(path, "wb")
        self._pos = 0
        self._crc = 0
        self._chunk_size = chunk_size
        self._max_chunk_ns = max_chunk_ns
        self._deadline = max_chunk_ns
        self._compression = "" if compression == "none" else compression
        self._compress = _compressor(compression)
        self._buf = bytearray()  # records of the open chunk, uncompressed
        self._index: dict[int, list[int]] = {}  # channel -> [t, offset, t, offset, ...]
        self._blocks: dict[int, list[np.ndarray]] = {}  # channel -> (t, offset) arrays
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._chunk_index_raw: list[bytes] = []  # the same, packed (finish writes these)
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._t_min: int | None = None
        self._t_max = 0
        self.finished = False
        self._failed: BaseException | None = None  # a write failed: every later one raises it
        self._write(_MAGIC)
        self._write(_encode(Header(profile="", library=f"testbench/{__version__}")))

    def _write(self, data: bytes) -> int:
        if self._failed is not None:  # the file's state after a failed write is unknown
            raise self._failed
        offset = self._pos
        try:
            self._f.write(data)
        except BaseException as e:
            self._failed = e
            raise
        self._pos += len(data)
        self._crc = zlib.crc32(data, self._crc)
        return offset

    def add_schema(self, name: str, schema: dict[str, Any]) -> int:
        rec = Schema(id=len(self._schemas) + 1, name=name, encoding="jsonschema",
                     data=json.dumps(schema).encode())
        self._schemas.append(rec)
        self._write(_encode(rec))
        return rec.id

    def add_channel(self, topic: str, schema_id: int) -> int:
        rec = Channel(id=len(self._channels) + 1, topic=topic, message_encoding="json",
                      schema_id=schema_id, metadata={})
        self._channels.append(rec)
        self._index[rec.id] = []
        self._blocks[rec.id] = []
        self._counts[rec.id] = 0
        self._write(_encode(rec))
        return rec.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        raw = _encode(Metadata(name=name, metadata=data))
        offset = self._write(raw)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(raw), name=name))

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        raw = _encode(Attachment(create_time=0, log_time=0, name=name,
                                 media_type=media_type, data=data))
        offset = self._write(raw)
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=len(raw), log_time=0, create_time=0, data_size=len(data),
            name=name, media_type=media_type))

    def add_messages(self, t_ns: int, seq: int, channels: Sequence[int],
                     bodies: Sequence[bytes]) -> None:
        """One message per channel at ``t_ns``: the per-step hot path."""
        buf = self._buf
        index = self._index
        seq &= _SEQ_MASK
        for cid, body in zip(channels, bodies):
            entries = index[cid]
            entries.append(t_ns)
            entries.append(len(buf))
            buf += _MESSAGE_HEADER(_OP_MESSAGE, _MESSAGE_FIXED + len(body), cid, seq, t_ns, t_ns)
            buf += body
        if len(buf) >= self._chunk_size or t_ns >= self._deadline:
            self.flush_chunk()

    def set_chunk_size(self, chunk_size: int) -> None:
        """Change the size at which chunks close (before the first message)."""
        self._chunk_size = chunk_size

    @property
    def deadline(self) -> int:
        """The log time at which the open chunk closes, whatever its size."""
        return self._deadline

    @property
    def buffered(self) -> int:
        """Uncompressed bytes in the open chunk."""
        return len(self._buf)

    def add_encoded(self, records: bytes, starts: np.ndarray, t_ns: np.ndarray,
                    channels: Sequence[int]) -> None:
        """Many steps' Message records at once, already packed (``testbench/log/mcap_block.py``).

        ``records`` holds ``len(t_ns) * len(channels)`` records in step order, a step's
        channels in ``channels`` order; ``starts[i]`` is record i's offset in ``records``.
        Chunks close at the same steps as if each step came through :meth:`add_messages`
        (after the step that reaches ``chunk_size`` or the time bound), so the file is the
        same; each piece between closes is one bulk append and one index extension per channel.
        """
        n, c = len(t_ns), len(channels)
        if n == 0 or c == 0:
            return
        view = memoryview(records)
        t_ns = np.asarray(t_ns, dtype=np.int64)
        step_end = np.empty(n, dtype=np.int64)
        step_end[:-1] = starts[c::c]
        step_end[-1] = len(records)
        i = 0
        while i < n:
            base = len(self._buf)
            off0 = int(starts[i * c])
            by_size = int(np.searchsorted(step_end[i:], self._chunk_size - base + off0))
            by_time = int(np.searchsorted(t_ns[i:], self._deadline))
            close = i + min(by_size, by_time)  # the step after which the chunk closes
            last = min(close, n - 1)
            self._buf += view[off0:int(step_end[last])]
            ts = t_ns[i:last + 1]
            for j, cid in enumerate(channels):
                pairs = np.empty((len(ts), 2), dtype=np.int64)
                pairs[:, 0] = ts
                pairs[:, 1] = starts[i * c + j:(last + 1) * c:c]
                pairs[:, 1] += base - off0
                self._blocks[cid].append(pairs)
            if close < n:
                self.flush_chunk()
            i = last + 1

    def open_messages(self) -> int:
        """Messages in the open chunk (not on disk yet)."""
        return (sum(len(e) // 2 for e in self._index.values())
                + sum(len(b) for bs in self._blocks.values() for b in bs))

    def flush_chunk(self) -> None:
        """Compress the open chunk, write it with its message indexes, flush the file."""
        if not self._buf:
            return
        if self._failed is not None:
            raise self._failed
        data = bytes(self._buf)
        entries: dict[int, np.ndarray] = {}  # channel -> (t, offset) pairs, in file order
        for cid, listed in self._index.items():
            blocks = self._blocks[cid]
            if listed:
                blocks.append(np.array(listed, dtype=np.int64).reshape(-1, 2))
                listed.clear()  # in place: the lists stay bound to their channel
            if blocks:
                entries[cid] = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
                blocks.clear()
        t0 = int(min(e[:, 0].min() for e in entries.values()))
        t1 = int(max(e[:, 0].max() for e in entries.values()))
        packed = self._compress(data) if self._compress else data
        comp = self._compression.encode()
        # Chunk record (MCAP spec): start, end, uncompressed size, uncompressed CRC,
        # compression (u32-prefixed string), records (u64-prefixed bytes)
        fields = _CHUNK_FIELDS(t0, t1, len(data), zlib.crc32(data), len(comp))
        head = (struct.pack("<BQ", Opcode.CHUNK, len(fields) + len(comp) + 8 + len(packed))
                + fields + comp + struct.pack("<Q", len(packed)))
        chunk_len = len(head) + len(packed)
        chunk_offset = self._pos
        out = [head, packed]
        offsets: dict[int, int] = {}
        at = chunk_offset + chunk_len
        for cid, pairs in entries.items():
            body = pairs.astype("<u8").tobytes()
            rec = _INDEX_HEADER(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body)) + body
            offsets[cid] = at
            at += len(rec)
            out.append(rec)
            self._counts[cid] += len(pairs)
        self._write(b"".join(out))
        try:
            self._f.flush()
        except BaseException as e:
            self._failed = e
            raise
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_offset,
            chunk_length=chunk_len, message_index_offsets=offsets,
            message_index_length=at - chunk_offset - chunk_len,
            compression=self._compression, compressed_size=len(packed),
            uncompressed_size=len(data)))
        # packed here by struct: mcap's RecordBuilder took ~1/4 of finish() for a long run
        pairs = b"".join([_CHUNK_INDEX_OFFSET(cid, off) for cid, off in offsets.items()])
        tail = (_CHUNK_INDEX_TAIL(at - chunk_offset - chunk_len, len(comp)) + comp
                + _CHUNK_INDEX_SIZES(len(packed), len(data)))
        self._chunk_index_raw.append(_CHUNK_INDEX_HEAD(
            Opcode.CHUNK_INDEX, 8 * 4 + 4 + len(pairs) + len(tail), t0, t1, chunk_offset,
            chunk_len, len(pairs)) + pairs + tail)
        self._t_min = t0 if self._t_min is None else min(self._t_min, t0)
        self._t_max = max(self._t_max, t1)
        self._deadline = t1 + self._max_chunk_ns
        self._buf.clear()

    def finish(self) -> None:
        """Write the last chunk, the summary section and the footer, and close the file."""
        if self.finished:
            return
        self.flush_chunk()
        self._write(_encode(DataEnd(data_section_crc=self._crc)))
        summary_start = self._pos
        groups: list[SummaryOffset] = []
        section = bytearray()

        def group(opcode: Opcode, records: Sequence[McapRecord | bytes]) -> None:
            if records:
                raw = b"".join(r if isinstance(r, bytes) else _encode(r) for r in records)
                groups.append(SummaryOffset(group_opcode=opcode,
                                            group_start=summary_start + len(section),
                                            group_length=len(raw)))
                section.extend(raw)

        stats = Statistics(
            message_count=sum(self._counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min or 0, message_end_time=self._t_max,
            channel_message_counts=dict(self._counts))
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_index_raw)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offsets_start = summary_start + len(section)
        section.extend(b"".join(_encode(g) for g in groups))
        # The footer CRC covers the summary section and the footer fields before the CRC.
        prefix = _FOOTER_PREFIX(Opcode.FOOTER, 8 + 8 + 4, summary_start, offsets_start)
        crc = zlib.crc32(prefix, zlib.crc32(section))
        self._f.write(bytes(section))
        self._f.write(_encode(Footer(summary_start=summary_start,
                                     summary_offset_start=offsets_start, summary_crc=crc)))
        self._f.write(_MAGIC)
        self.finished = True
        self._f.close()

    def close(self) -> None:
        """Close the file without finishing it (after a failed finish)."""
        self._f.close()
