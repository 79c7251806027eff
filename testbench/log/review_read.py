"""Read a testbench MCAP log fast and tolerantly, for ``testbench review`` and ``recover``.

Why not :func:`testbench.log.logread.read_log`: it decodes every message with ``json.loads``
through ``mcap.reader``, ~160 s per hour of 1 kHz leg log (3 channels, 10.8 million
messages), against ~9 s here (bench/review_speed.py measures both). Here the file is walked once at the top level
(a few records per 32 KiB chunk); each chunk is CRC-checked and decompressed; the Message
Index records that follow it give, per channel, the offset and log time of every message;
batches of ~4 MB of chunks, once their indexes are checked against the data, go to
:class:`testbench.log.review_columns.Columns`, which parses the numbers of a channel with numpy.
Only the channels (and fields) asked for are parsed; the others are counted.

The walk also reads files without a footer (killed runs) and damaged files: a record that
fails its CRC or its parse is skipped and the walk resumes at the next plausible record
(:mod:`testbench.log.mcap_scan`, which also says what the skipped span held: ``ReadLog.damaged``);
it stops where nothing readable follows (the tear), and says where. A chunk without a complete set of message
indexes (the kill tore them, or another writer left them out) is walked record by record.

Bad input (not MCAP, empty, unreadable, an MCAP file with neither a testbench component
channel nor testbench events) raises :class:`~testbench.errors.InputError`.
"""

from __future__ import annotations

import io
import json
import mmap
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Header, Metadata, Schema

from .logread import LogData
from .mcap_losses import Losses
from .mcap_scan import (MAGIC, OP_ATTACHMENT, OP_CHANNEL, OP_CHUNK, OP_FOOTER, OP_HEADER,
                        OP_MESSAGE, OP_MESSAGE_INDEX, OP_METADATA, OP_SCHEMA, Summary, Torn,
                        bad, decompress_chunk, footer_state, message_index, open_log,
                        read_summary)
from .review_schema import _rebuilt_schema, _schema_lost, component_schema  # noqa: F401
from .walk import COMPLETE, walk
from ..observer import Event
from .review_columns import MSG_FIXED as _MSG_FIXED
from .review_columns import Columns as _Columns
from .review_columns import u16 as _u16
from .review_columns import u64 as _u64

_U64 = struct.Struct("<Q")
_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_BATCH_BYTES = 4 << 20  # decompressed bytes parsed per numpy pass: amortises ~20 calls

# (channel, its JSON schema) -> parse it? True: every field; a set of names: those fields
Select = Callable[[Channel, dict[str, Any]], "bool | set[str] | frozenset[str]"]


@dataclass
class ReadLog:
    """What one walk found. ``data`` has the parsed channels (those selected) and events."""

    path: Path
    data: LogData
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages seen
    end_offset: int = 0  # file offset after the last record read whole
    last_ns: int = 0  # largest log time read
    file_size: int = 0
    unordered: list[str] = field(default_factory=list)  # topics whose log_time decreased
    damaged: list[dict[str, Any]] = field(default_factory=list)  # mcap_scan.Losses.report()
    orphans: int = 0  # messages on a channel no surviving Channel record defines
    # topic -> why its schema is unusable (never defined: damaged or lost; or not JSON);
    # its JSON messages are decoded without it, the schema rebuilt from their field names
    schema_lost: dict[str, str] = field(default_factory=dict)


def read(path: str | Path, select: Select | None = None) -> ReadLog:
    """Walk ``path``; parse the component channels ``select`` accepts (default: all)."""
    path = Path(path)
    with open_log(path) as f:
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            log = _Walker(path, mm, select).run()
        finally:
            try:
                mm.close()
            except BufferError:  # an exception's frames still view the map: let GC close it
                pass
    if not any(component_schema(log.schemas.get(c.schema_id)) for c in log.channels.values()) \
            and not _testbench_events(log):
        topics = ", ".join(sorted({c.topic for c in log.channels.values()})) or "none"
        raise bad(path, f"not a testbench run log: no component channel (/<component> with "
                  f"a JSON schema of inputs and outputs); written by "
                  f"{log.library or 'an unnamed writer'!r}, topics: {topics}")
    return log


def _testbench_events(log: ReadLog) -> bool:
    """A testbench log without a component channel (the run faulted before its first
    sample): its /events channel has the testbench event schema and holds events."""
    for c in log.channels.values():
        s = log.schemas.get(c.schema_id)
        if c.topic == "/events" and s is not None and s.name == "testbench.Event":
            return bool(log.data.events) or "result" in log.data.metadata
    return False


class _Walker:
    def __init__(self, path: Path, mm: mmap.mmap, select: Select | None):
        self.path, self.mm, self.select = path, mm, select
        self.view = memoryview(mm)  # slices of it are zero-copy record bodies
        self.log = ReadLog(path, LogData({}, [], {}, {}, complete=False), file_size=len(mm))
        self.parse: dict[int, _Columns] = {}  # channel id -> accumulator (selected ones)
        self.events_id: int | None = None
        self.batch: list[bytes] = []  # decompressed chunks waiting for a numpy pass
        self.batch_size = 0
        self.losses = Losses()
        self.summary: Summary | None = None

    # ------------------------------------------------------------------ top level
    def run(self) -> ReadLog:
        """Walk the file (testbench/log/walk.py), this object the visitor."""
        log, size = self.log, len(self.mm)
        summary = read_summary(self.view, size)
        self.summary = summary
        self.pending = None  # (chunk data, its message indexes, at, end): read, not parsed
        self.torn_index = True  # the readable part may end inside the pending chunk's indexes
        stop = walk(self.view, size, summary, self)
        error = stop.why or ""
        if self.pending is not None:
            # the file ended among this chunk's indexes, which the kill may have torn: walk it
            try:
                self._chunk(self.pending[0], {} if self.torn_index else self.pending[1])
            except Torn as e:
                error = f"{error}; {e}"
        self._flush()
        log.data.error = error
        log.damaged = self.losses.report(
            {cid: c.topic for cid, c in {**(summary.channels if summary else {}),
                                          **log.channels}.items()}, self._totals())
        self._finish()
        return log

    def start(self, op: int, pos: int, end: int) -> None:
        if 1 <= op <= 15 and end > len(self.mm):
            self.torn_index = op == OP_MESSAGE_INDEX
        if op != OP_MESSAGE_INDEX and self.pending is not None:
            self._pending(self.pending)
            self.pending = None

    def record(self, op: int, body: memoryview, pos: int, end: int, lost_chunk: bool) -> str:
        if op == OP_CHUNK:
            self.pending = (decompress_chunk(body, pos), {}, pos, end)
        elif op == OP_MESSAGE_INDEX:
            if self.pending is not None:
                cid, n = struct.unpack_from("<HI", body)
                # a copy: nothing may point into the map once it closes
                pairs = np.frombuffer(body, "<u8", n // 8, 6).reshape(-1, 2).copy()
                self.pending[1][cid] = (pairs[:, 0], pairs[:, 1])
            elif lost_chunk:
                found = message_index(body)
                if found is not None:
                    self.losses.indexed(found[0], found[1].copy(), pos)
        elif op == OP_FOOTER:
            ok, why = footer_state(self.view, len(self.mm))
            if ok and end == len(self.mm) - len(MAGIC):
                self.log.end_offset = end
                self.log.data.complete = True
                return COMPLETE
            return why or f"a footer at byte {pos} that does not end the file"
        else:
            self._record(op, body)
        self.log.end_offset = end
        return ""

    def skipping(self, pos: int, nxt: int) -> None:
        if self.pending is not None:  # its indexes are damaged: walk the chunk itself
            self._pending((self.pending[0], {}, *self.pending[2:]))
            self.pending = None
        self._flush()

    def _pending(self, pending) -> None:
        """The chunk read before its indexes; a chunk that fails is a skipped span."""
        data, index, at, end = pending
        try:
            self._chunk(data, index)
        except Torn as e:
            self._flush()
            self.losses.skip(at, end, str(e), chunk=True)

    def _totals(self) -> dict[int, int] | None:
        """Messages lost per channel, from the summary's statistics."""
        stats = self.summary.statistics if self.summary is not None else None
        if stats is None:
            return None
        return {cid: n - self.log.counts.get(cid, 0)
                for cid, n in stats.channel_message_counts.items()}

    def _record(self, op: int, body: memoryview) -> None:
        log = self.log
        stream = ReadDataStream(io.BytesIO(body))
        if op == OP_HEADER:
            log.library = Header.read(stream).library
        elif op == OP_SCHEMA:
            s = Schema.read(stream)
            if self.summary is not None:  # an intact summary is CRC-checked; this is not
                s = self.summary.schemas.get(s.id, s)
            log.schemas[s.id] = s
        elif op == OP_CHANNEL:
            c = Channel.read(stream)
            if self.summary is not None:
                c = self.summary.channels.get(c.id, c)
            self._channel(c)
        elif op == OP_MESSAGE:
            self._slow_messages(bytes(body), 0, len(body), top_level=True)
        elif op == OP_METADATA:
            m = Metadata.read(stream)
            log.data.metadata[m.name] = dict(m.metadata)
        elif op == OP_ATTACHMENT:
            a = Attachment.read(stream)
            log.data.attachments[a.name] = a.data

    def _channel(self, ch: Channel) -> None:
        log = self.log
        if ch.id in log.channels:
            return
        log.channels[ch.id] = ch
        log.counts[ch.id] = 0
        if ch.topic == "/events":
            self.events_id = ch.id
            return
        schema = component_schema(log.schemas.get(ch.schema_id))
        if schema is None and ch.message_encoding == "json":
            lost = _schema_lost(log.schemas.get(ch.schema_id), ch.schema_id)
            if lost:  # decode its messages anyway: every field, the schema rebuilt after
                log.schema_lost[ch.topic] = lost
                self.parse[ch.id] = _Columns(ch.topic, None)
            return
        if schema is None or ch.message_encoding != "json":
            return
        want = True if self.select is None else self.select(ch, schema)
        if want:
            self.parse[ch.id] = _Columns(ch.topic, None if want is True else frozenset(want))

    # ------------------------------------------------------------------ chunks
    def _chunk(self, data: bytes, index: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        """One decompressed chunk: batched for the fast path if it has indexes for known
        channels (checked in :meth:`_flush`), else walked now."""
        if not index or not all(cid in self.log.channels for cid in index):
            self._flush()  # keep file order
            self._slow_messages(data, 0, len(data))
            return
        self.batch.append((data, index))
        self.batch_size += len(data)
        if self.batch_size >= _BATCH_BYTES:
            self._flush()

    def _flush(self) -> None:
        """Check the indexes of the batched chunks against their data, then parse them."""
        if not self.batch:
            return
        batch, self.batch, self.batch_size = self.batch, [], 0
        buf = np.frombuffer(b"".join(d for d, _ in batch), np.uint8)
        offsets: dict[int, list[np.ndarray]] = {}
        times: dict[int, list[np.ndarray]] = {}
        base = 0
        for data, index in batch:
            for cid, (t, o) in index.items():
                offsets.setdefault(cid, []).append(o.astype(np.int64) + base)
                times.setdefault(cid, []).append(t.astype(np.int64))
            base += len(data)
        offs = {cid: np.concatenate(v) for cid, v in offsets.items()}
        if not _indexes_tile(buf, offs):
            for data, _ in batch:  # an index that does not match its chunk: trust the data
                self._slow_messages(data, 0, len(data))
            return
        log = self.log
        for cid, o in offs.items():
            t = np.concatenate(times[cid])
            log.counts[cid] += len(o)
            if len(t):
                log.last_ns = max(log.last_ns, int(t.max()))
                self.losses.kept(cid, int(t[0]), int(t[-1]))
            if cid in self.parse and len(o):
                self.parse[cid].add_fast(buf, o, t)
            elif cid == self.events_id:
                raw = buf.data
                for at in o.tolist():
                    self._event(raw, at)

    def _slow_messages(self, data: bytes, start: int, stop: int, top_level: bool = False) -> None:
        """Message records one by one (a chunk without usable indexes, or top level)."""
        if top_level:  # ``data`` is one message record's body
            self._message(data, 0, len(data))
            return
        pos = start
        while pos + 9 <= stop:
            op = data[pos]
            length = _U64.unpack_from(data, pos + 1)[0]
            end = pos + 9 + length
            if end > stop:
                raise Torn(f"a record inside a chunk overruns it ({length} bytes)")
            if op == OP_MESSAGE:
                self._message(data, pos + 9, end)
            elif op in (OP_SCHEMA, OP_CHANNEL):
                self._record(op, memoryview(data)[pos + 9:end])
            pos = end

    def _message(self, data: bytes, start: int, end: int) -> None:
        cid, _, t_ns, _ = _MSG.unpack_from(data, start)
        ch = self.log.channels.get(cid)
        if ch is None and self.summary is not None and cid in self.summary.channels:
            ch = self.summary.channels[cid]  # its Channel record was lost: the summary's
            if ch.schema_id not in self.log.schemas and ch.schema_id in self.summary.schemas:
                self.log.schemas[ch.schema_id] = self.summary.schemas[ch.schema_id]
            self._channel(ch)
        if ch is None:
            self.log.orphans += 1
            return
        self.log.counts[cid] += 1
        self.losses.kept(cid, t_ns, t_ns)
        self.log.last_ns = max(self.log.last_ns, t_ns)
        body = data[start + _MSG.size:end]
        if cid == self.events_id:
            self._event_body(t_ns, body)
        elif cid in self.parse:
            self.parse[cid].add_one(t_ns, body)

    def _event(self, data: bytes, offset: int) -> None:
        length = _U64.unpack_from(data, offset + 1)[0]
        t_ns = _MSG.unpack_from(data, offset + 9)[2]
        self._event_body(t_ns, bytes(data[offset + _MSG_FIXED:offset + 9 + length]))

    def _event_body(self, t_ns: int, body: bytes) -> None:
        try:
            obj = json.loads(body)
            self.log.data.events.append(Event(t_ns, str(obj["kind"]), str(obj.get("source", "")),
                                              str(obj.get("message", "")),
                                              dict(obj.get("data") or {})))
        except (ValueError, KeyError, TypeError, AttributeError):
            pass  # an event we cannot read is not worth losing the review for

    def _finish(self) -> None:
        log = self.log
        for cid, cols in self.parse.items():
            cd, unordered = cols.result()
            if cd is not None:
                log.data.channels[cd.topic.lstrip("/")] = cd
                ch = log.channels.get(cid)
                if ch is not None and ch.topic in log.schema_lost:
                    log.schemas[ch.schema_id] = _rebuilt_schema(ch, cd)
            if unordered:
                log.unordered.append(cols.topic)
        log.data.events.sort(key=lambda e: e.t_ns)
        log.data.message_count = sum(log.counts.values())


def _indexes_tile(buf: np.ndarray, offs: dict[int, np.ndarray]) -> bool:
    """Every indexed offset is a message of its channel and the messages tile the batch
    exactly (chunks hold nothing unindexed): then the indexes can be trusted."""
    every = np.concatenate(list(offs.values())) if offs else np.zeros(0, np.int64)
    if every.size == 0 or int(every.max()) + _MSG_FIXED > len(buf) or int(every.min()) < 0:
        return False
    for cid, o in offs.items():
        if len(o) and not ((buf[o] == OP_MESSAGE).all() and (_u16(buf, o + 9) == cid).all()):
            return False
    every.sort()
    ends = every + 9 + _u64(buf, every + 1)
    return bool(every[0] == 0 and ends[-1] == len(buf) and (ends[:-1] == every[1:]).all())
