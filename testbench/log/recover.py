"""``testbench recover BROKEN.mcap FIXED.mcap``: rewrite what a killed run left on disk as a
valid, indexed MCAP file.

The logger flushes a CRC-checked chunk every 32 KiB or 250 ms, so after kill -9 or a power
cut the file is a sequence of whole records, then a torn one, and no summary or footer.
Recovery walks the records front to back and rewrites, through ``mcap.writer.Writer`` (which
builds the chunk, message, attachment and metadata indexes, the statistics and the footer):
every schema and channel, every message of every chunk that passes its size and CRC check,
every message outside chunks, the metadata and the attachments. A record that fails its
check (damage, not a tear) is skipped: the walk picks up at the next plausible record
(:mod:`testbench.log.mcap_scan`; the intact summary's chunk index, schemas and channels help),
and ``damaged`` says per skipped span what it held, by channel and time range. The walk
ends where nothing readable follows (the tear). From an uncompressed torn chunk it also
keeps the complete message records before the tear, and counts them apart: no CRC vouches
for them. A chunk compressed as a whole (lz4, zstd) cannot be opened torn.

A ``recovered`` metadata record says what was kept and why the source ended.
Works on any MCAP file (it is a repair, nothing in it is testbench-specific); a complete
file is rewritten whole.
"""

from __future__ import annotations

import argparse
import io
import json
import mmap
import os
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Header, Metadata, Schema
from mcap.writer import CompressionType, Writer

from .. import __version__
from ..errors import EXIT_PASSED, InputError
from .mcap_losses import Losses, describe
from .mcap_scan import Summary, footer_state, message_index, read_summary
from .mcap_scan import (MAGIC, OP_ATTACHMENT, OP_CHANNEL, OP_CHUNK, OP_FOOTER, OP_HEADER,
                        OP_MESSAGE, OP_MESSAGE_INDEX, OP_METADATA, OP_SCHEMA,
                        chunk_header, decompress_chunk, open_log)
from .walk import COMPLETE, walk

_U64 = struct.Struct("<Q")
_MSG = struct.Struct("<HIQQ")


@dataclass
class Recovered:
    source: str
    target: str
    complete: bool  # the source had its footer
    messages: int = 0
    unverified: int = 0  # of which from a torn uncompressed chunk
    first_ns: int | None = None
    last_ns: int | None = None
    per_topic: dict[str, int] = field(default_factory=dict)
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    stopped: str = ""  # why the readable part ended
    kept_bytes: int = 0  # source bytes up to the last whole record
    source_bytes: int = 0
    skipped_bytes: int = 0  # source bytes skipped (damaged spans and the tear)
    damaged: list[dict[str, Any]] = field(default_factory=list)  # Losses.report()
    lost: dict[str, int] | None = None  # per topic, when the source's statistics survive
    orphans: int = 0  # messages on a channel no surviving Channel record defines
    schema_lost: dict[str, str] = field(default_factory=dict)  # topic -> what happened

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "target": self.target, "complete": self.complete,
                "messages": self.messages, "unverified_messages": self.unverified,
                "first_s": None if self.first_ns is None else self.first_ns * 1e-9,
                "last_s": None if self.last_ns is None else self.last_ns * 1e-9,
                "per_topic": self.per_topic, "schemas": self.schemas,
                "channels": self.channels, "metadata": self.metadata,
                "attachments": self.attachments, "stopped": self.stopped,
                "kept_bytes": self.kept_bytes, "source_bytes": self.source_bytes,
                "skipped_bytes": self.skipped_bytes, "intact": self.intact,
                "damaged": self.damaged, "lost_per_topic": self.lost,
                "orphan_messages": self.orphans, "schema_lost": self.schema_lost}

    @property
    def intact(self) -> bool:
        """The source was complete and nothing in it had to be skipped."""
        return self.complete and not self.damaged and not self.orphans \
            and not self.schema_lost


class _Copier:
    def __init__(self, writer: Writer, rec: Recovered):
        self.w, self.rec = writer, rec
        self.schema_ids: dict[int, int] = {0: 0}  # source id -> target id
        self.channels: dict[int, tuple[int, str]] = {}  # source id -> (target id, topic)
        self.summary: Summary | None = None  # the source's, when intact: lost records
        self.losses = Losses()
        self.kept: dict[int, int] = {}  # source channel id -> messages kept

    def record(self, op: int, body: memoryview | bytes, verified: bool = True) -> None:
        rec = self.rec
        if op == OP_MESSAGE:
            cid, seq, log_t, pub_t = _MSG.unpack_from(body, 0)
            if cid not in self.channels and not self._from_summary(cid):
                rec.orphans += 1
                return
            target, topic = self.channels[cid]
            self.losses.kept(cid, log_t, log_t)
            self.kept[cid] = self.kept.get(cid, 0) + 1
            self.w.add_message(target, log_t, bytes(body[_MSG.size:]), pub_t, seq)
            rec.messages += 1
            rec.unverified += not verified
            rec.per_topic[topic] = rec.per_topic.get(topic, 0) + 1
            rec.first_ns = log_t if rec.first_ns is None else min(rec.first_ns, log_t)
            rec.last_ns = log_t if rec.last_ns is None else max(rec.last_ns, log_t)
            return
        stream = ReadDataStream(io.BytesIO(body))
        if op == OP_SCHEMA:
            s = Schema.read(stream)
            if self.summary is not None and s.id in self.summary.schemas:
                s = self.summary.schemas[s.id]  # CRC-checked there; no CRC here
            if s.id not in self.schema_ids:
                self.schema_ids[s.id] = self.w.register_schema(s.name, s.encoding, s.data)
                rec.schemas += 1
        elif op == OP_CHANNEL:
            c = Channel.read(stream)
            if self.summary is not None and c.id in self.summary.channels:
                c = self.summary.channels[c.id]
            if c.id not in self.channels:
                if c.schema_id not in self.schema_ids and not self._schema_from_summary(
                        c.schema_id):
                    # its Schema record was damaged or lost: keep the channel and its
                    # messages without one (schema id 0), and say so
                    rec.schema_lost[c.topic] = (f"its schema (id {c.schema_id}) is in no "
                                                "surviving record: kept without a schema")
                    self.schema_ids[c.schema_id] = 0
                self.channels[c.id] = (self.w.register_channel(
                    c.topic, c.message_encoding, self.schema_ids[c.schema_id],
                    dict(c.metadata)), c.topic)
                rec.channels += 1
        elif op == OP_METADATA:
            m = Metadata.read(stream)
            self.w.add_metadata(m.name, dict(m.metadata))
            rec.metadata += 1
        elif op == OP_ATTACHMENT:
            a = Attachment.read(stream)
            self.w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            rec.attachments += 1

    def _from_summary(self, cid: int) -> bool:
        """Register a channel (and its schema) the data section lost, from the summary."""
        s = self.summary
        if s is None or cid not in s.channels:
            return False
        c = s.channels[cid]
        if c.schema_id not in self.schema_ids and not self._schema_from_summary(c.schema_id):
            return False
        self.channels[cid] = (self.w.register_channel(
            c.topic, c.message_encoding, self.schema_ids[c.schema_id], dict(c.metadata)),
            c.topic)
        self.rec.channels += 1
        return True

    def _schema_from_summary(self, sid: int) -> bool:
        s = self.summary
        if s is None or sid not in s.schemas:
            return False
        sc = s.schemas[sid]
        self.schema_ids[sid] = self.w.register_schema(sc.name, sc.encoding, sc.data)
        self.rec.schemas += 1
        return True

    def conclude(self) -> None:
        """Fill in what the walk lost: per span, and per topic from the statistics."""
        topics = {cid: t for cid, (_, t) in self.channels.items()}
        if self.summary is not None:
            for cid, c in self.summary.channels.items():
                topics.setdefault(cid, c.topic)
        stats = self.summary.statistics if self.summary is not None else None
        totals = None
        if stats is not None:
            totals = {cid: n - self.kept.get(cid, 0)
                      for cid, n in sorted(stats.channel_message_counts.items())}
            self.rec.lost = {topics.get(cid, f"channel {cid}"): n
                             for cid, n in totals.items() if n}
        self.rec.damaged = self.losses.report(topics, totals)

    def records(self, data: bytes, verified: bool) -> int:
        """The records inside a chunk; returns how many bytes were whole records."""
        pos = 0
        while pos + 9 <= len(data):
            op = data[pos]
            length = _U64.unpack_from(data, pos + 1)[0]
            if op == 0 or pos + 9 + length > len(data):
                break
            if op in (OP_MESSAGE, OP_SCHEMA, OP_CHANNEL):
                self.record(op, memoryview(data)[pos + 9:pos + 9 + length], verified)
            pos += 9 + length
        return pos


def recover(source: str | Path, target: str | Path) -> Recovered:
    """Rewrite ``source`` into ``target``; bad input (either path) raises InputError, and a
    failed write removes the half-written target (a regular file only)."""
    src, dst = Path(source), Path(target)
    with open_log(src) as f:
        existed = _check_target(src, dst)
        try:
            out = open(dst, "wb")
        except OSError as e:
            raise InputError(f"{dst}: cannot write: {e.strerror or e}") from None
        try:
            with out, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                view = memoryview(mm)
                try:
                    rec = _rewrite(src, dst, view, out)
                finally:
                    view.release()
        except BaseException as e:
            try:
                if not existed and dst.is_file():  # never a device, a fifo or a directory
                    dst.unlink()
            except OSError:
                pass
            if isinstance(e, OSError):
                raise InputError(f"{dst}: cannot write: {e.strerror or e}") from None
            raise
    return rec


def _check_target(src: Path, dst: Path) -> bool:
    """Bad-input checks of the target; returns whether it exists already."""
    try:
        existed = dst.exists()
        if existed and os.path.samefile(src, dst):
            raise InputError(f"{dst}: the target is the source; write the recovered log "
                             f"elsewhere")
        if existed and dst.is_dir():
            raise InputError(f"{dst}: cannot write: it is a directory; name the file to write")
        if not dst.parent.exists():
            raise InputError(f"{dst}: the directory {dst.parent} does not exist")
    except OSError as e:  # a name too long, a loop of links...
        raise InputError(f"{dst}: cannot write: {e.strerror or e}") from None
    return existed


def _rewrite(src: Path, dst: Path, view: memoryview, out) -> Recovered:
    size = len(view)
    library = ""
    if size >= len(MAGIC) + 9 and view[len(MAGIC)] == OP_HEADER:
        n = _U64.unpack_from(view, len(MAGIC) + 1)[0]
        try:
            library = Header.read(ReadDataStream(io.BytesIO(
                view[len(MAGIC) + 9:len(MAGIC) + 9 + n]))).library
        except Exception:  # noqa: BLE001 - a torn header: no library name to keep
            library = ""
    rec = Recovered(str(src), str(dst), complete=False, source_bytes=size)
    w = Writer(out, compression=CompressionType.LZ4)
    w.start(library=library or f"testbench/{__version__} recover")
    copier = _Copier(w, rec)
    _walk(view, size, copier, rec)
    copier.conclude()
    w.add_metadata("recovered", {
        "source": str(src), "by": f"testbench/{__version__} recover",
        "complete": json.dumps(rec.complete), "messages": str(rec.messages),
        "unverified_messages": str(rec.unverified),
        "last_ns": str(rec.last_ns), "stopped": rec.stopped,
        "damaged": json.dumps(rec.damaged), "lost": json.dumps(rec.lost)})
    w.finish()
    out.flush()
    return rec


class _Walk:
    """recover's visitor of :func:`testbench.log.walk.walk`: every readable record copied."""

    def __init__(self, view: memoryview, size: int, copier: _Copier, rec: Recovered):
        self.view, self.size, self.copier, self.rec = view, size, copier, rec
        self.losses = copier.losses

    def start(self, op: int, pos: int, end: int) -> None:
        pass

    def record(self, op: int, body: memoryview, pos: int, end: int, lost_chunk: bool) -> str:
        if op == OP_CHUNK:
            self.copier.records(decompress_chunk(body, pos), verified=True)
        elif op == OP_MESSAGE_INDEX:
            if lost_chunk:  # what the chunk before held, for the report
                found = message_index(body)
                if found is not None:
                    self.losses.indexed(*found, pos)
        elif op == OP_FOOTER:
            ok, why = footer_state(self.view, self.size)
            if ok and end == self.size - len(MAGIC):
                self.rec.complete = True
                self.rec.stopped = "the footer: the source was complete"
                self.rec.kept_bytes = self.size
                return COMPLETE
            return why or f"a footer at byte {pos} that does not end the file"
        else:
            self.copier.record(op, body)
        self.rec.kept_bytes = end
        return ""

    def skipping(self, pos: int, nxt: int) -> None:
        self.rec.skipped_bytes += nxt - pos


def _walk(view: memoryview, size: int, copier: _Copier, rec: Recovered) -> None:
    summary = read_summary(view, size)
    copier.summary = summary
    stop = walk(view, size, summary, _Walk(view, size, copier, rec))
    if stop.why is None:
        return
    rec.stopped = stop.why
    if stop.op is not None:  # a record with nothing readable after it: the tear
        rec.skipped_bytes += size - stop.pos
        if stop.op == OP_CHUNK and stop.end > size:
            _torn_chunk(view[stop.pos + 9:size], copier)


def _torn_chunk(body: memoryview, copier: _Copier) -> None:
    """The whole message records of a torn uncompressed chunk (none for a compressed one)."""
    try:
        _, _, compression, at, _ = chunk_header(body)
    except (struct.error, UnicodeDecodeError):
        return
    if compression == "":
        copier.records(bytes(body[at:]), verified=False)


# ------------------------------------------------------------------------------ CLI
def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "recover", help="rewrite a truncated log (kill -9, power cut) as a valid MCAP file",
        description="Rewrite every complete message of BROKEN.mcap (and its schemas, "
                    "channels, metadata and attachments) into FIXED.mcap, a valid indexed "
                    "file, and say how many messages were kept and up to what time. "
                    "Exit 0; 2 on bad input.")
    p.add_argument("broken", metavar="BROKEN.mcap")
    p.add_argument("fixed", metavar="FIXED.mcap")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run_recover)


def run_recover(args: argparse.Namespace) -> int:
    rec = recover(args.broken, args.fixed)
    if args.json:
        sys.stdout.write(json.dumps({"outcome": "passed", "exit_code": EXIT_PASSED,
                                     **rec.to_json()}) + "\n")  # the CLI.md envelope
        return EXIT_PASSED
    last = "no message" if rec.last_ns is None else f"t = {rec.last_ns * 1e-9:.3f} s"
    state = ("was complete" if rec.intact else
             f"was complete but damaged in {len(rec.damaged)} places" if rec.complete else
             f"ended: {rec.stopped}")
    print(f"{rec.source}: {state}")
    extra = f" ({rec.unverified} from the torn last chunk, no CRC)" if rec.unverified else ""
    print(f"kept {rec.messages} messages{extra} up to {last}, {rec.schemas} schemas, "
          f"{rec.channels} channels, {rec.metadata} metadata, {rec.attachments} attachments; "
          f"{rec.skipped_bytes} bytes of the source dropped")
    for topic, n in sorted(rec.per_topic.items()):
        print(f"  {topic}: {n}")
    for gap in rec.damaged:
        print(f"damaged: {describe(gap)}")
    if rec.lost:
        print("lost (against the source's statistics): " + ", ".join(
            f"{t}: {n}" for t, n in rec.lost.items()))
    if rec.orphans:
        print(f"dropped {rec.orphans} messages on channels no surviving record defines")
    for topic, why in sorted(rec.schema_lost.items()):
        print(f"{topic}: {why}")
    print(f"wrote {rec.target}")
    return EXIT_PASSED
