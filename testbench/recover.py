"""``testbench recover BROKEN.mcap FIXED.mcap``: rewrite what a killed run left on disk as a
valid, indexed MCAP file.

The logger flushes a CRC-checked chunk every 32 KiB or 250 ms, so after kill -9 or a power
cut the file is a sequence of whole records, then a torn one, and no summary or footer.
Recovery walks the records front to back and rewrites, through ``mcap.writer.Writer`` (which
builds the chunk, message, attachment and metadata indexes, the statistics and the footer):
every schema and channel, every message of every chunk that passes its size and CRC check,
every message outside chunks, the metadata and the attachments. It stops at the first record
that is incomplete or fails its check. From an uncompressed torn chunk it also keeps the
complete message records before the tear, and counts them apart: no CRC vouches for them.
A chunk compressed as a whole (lz4, zstd) cannot be opened torn.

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

from . import __version__
from .errors import EXIT_PASSED, InputError
from .review_read import (MAGIC, OP_ATTACHMENT, OP_CHANNEL, OP_CHUNK, OP_FOOTER, OP_HEADER,
                          OP_MESSAGE, OP_METADATA, OP_SCHEMA, Torn, chunk_header,
                          decompress_chunk, open_log)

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

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "target": self.target, "complete": self.complete,
                "messages": self.messages, "unverified_messages": self.unverified,
                "first_s": None if self.first_ns is None else self.first_ns * 1e-9,
                "last_s": None if self.last_ns is None else self.last_ns * 1e-9,
                "per_topic": self.per_topic, "schemas": self.schemas,
                "channels": self.channels, "metadata": self.metadata,
                "attachments": self.attachments, "stopped": self.stopped,
                "kept_bytes": self.kept_bytes, "source_bytes": self.source_bytes}


class _Copier:
    def __init__(self, writer: Writer, rec: Recovered):
        self.w, self.rec = writer, rec
        self.schema_ids: dict[int, int] = {0: 0}  # source id -> target id
        self.channels: dict[int, tuple[int, str]] = {}  # source id -> (target id, topic)

    def record(self, op: int, body: memoryview | bytes, verified: bool = True) -> None:
        rec = self.rec
        if op == OP_MESSAGE:
            cid, seq, log_t, pub_t = _MSG.unpack_from(body, 0)
            if cid not in self.channels:
                raise Torn(f"a message on channel {cid}, which no Channel record defines")
            target, topic = self.channels[cid]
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
            if s.id not in self.schema_ids:
                self.schema_ids[s.id] = self.w.register_schema(s.name, s.encoding, s.data)
                rec.schemas += 1
        elif op == OP_CHANNEL:
            c = Channel.read(stream)
            if c.id not in self.channels:
                if c.schema_id not in self.schema_ids:
                    raise Torn(f"channel {c.topic!r} names schema {c.schema_id}, never defined")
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
    src, dst = Path(source), Path(target)
    if dst.exists() and src.exists() and os.path.samefile(src, dst):
        raise InputError(f"{dst}: the target is the source; write the recovered log elsewhere")
    if not dst.parent.exists():
        raise InputError(f"{dst}: the directory {dst.parent} does not exist")
    with open_log(src) as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        view = memoryview(mm)
        size = len(mm)
        library = ""
        if size >= len(MAGIC) + 9 and mm[len(MAGIC)] == OP_HEADER:
            n = _U64.unpack_from(mm, len(MAGIC) + 1)[0]
            try:
                library = Header.read(ReadDataStream(io.BytesIO(
                    view[len(MAGIC) + 9:len(MAGIC) + 9 + n]))).library
            except Exception:  # noqa: BLE001 - a torn header: no library name to keep
                library = ""
        rec = Recovered(str(src), str(dst), complete=False, source_bytes=size)
        try:
            out = open(dst, "wb")
        except OSError as e:
            raise InputError(f"{dst}: cannot write: {e.strerror or e}") from None
        try:
            with out:
                w = Writer(out, compression=CompressionType.LZ4)
                w.start(library=library or f"testbench/{__version__} recover")
                copier = _Copier(w, rec)
                _walk(view, size, copier, rec)
                w.add_metadata("recovered", {
                    "source": str(src), "by": f"testbench/{__version__} recover",
                    "complete": json.dumps(rec.complete), "messages": str(rec.messages),
                    "unverified_messages": str(rec.unverified),
                    "last_ns": str(rec.last_ns), "stopped": rec.stopped})
                w.finish()
        except BaseException:
            dst.unlink(missing_ok=True)
            raise
        del view
    return rec


def _walk(view: memoryview, size: int, copier: _Copier, rec: Recovered) -> None:
    pos = len(MAGIC)
    while True:
        if pos + 9 > size:
            rec.stopped = (f"no footer: the file ends at byte {size}" if pos == size else
                           f"the file ends inside a record header at byte {pos}")
            break
        op = view[pos]
        length = _U64.unpack_from(view, pos + 1)[0]
        end = pos + 9 + length
        if end > size:
            rec.stopped = (f"record at byte {pos} (opcode {op}) needs {length} bytes, "
                           f"the file ends after {size - pos - 9}")
            if op == OP_CHUNK:
                _torn_chunk(view[pos + 9:size], copier)
            break
        body = view[pos + 9:end]
        try:
            if op == OP_CHUNK:
                copier.records(decompress_chunk(body, pos), verified=True)
            elif op == OP_FOOTER:
                rec.complete = True
                rec.stopped = "the footer: the source was complete"
                rec.kept_bytes = size
                break
            else:
                copier.record(op, body)
        except Torn as e:
            rec.stopped = str(e)
            break
        except Exception as e:  # noqa: BLE001 - a malformed record ends the readable part
            rec.stopped = f"record at byte {pos} (opcode {op}) is malformed: " \
                          f"{type(e).__name__}: {e}"
            break
        pos = end
        rec.kept_bytes = end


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
    state = "was complete" if rec.complete else f"ended: {rec.stopped}"
    print(f"{rec.source}: {state}")
    extra = f" ({rec.unverified} from the torn last chunk, no CRC)" if rec.unverified else ""
    print(f"kept {rec.messages} messages{extra} up to {last}, {rec.schemas} schemas, "
          f"{rec.channels} channels, {rec.metadata} metadata, {rec.attachments} attachments; "
          f"{rec.source_bytes - rec.kept_bytes} bytes of the source dropped")
    for topic, n in sorted(rec.per_topic.items()):
        print(f"  {topic}: {n}")
    print(f"wrote {rec.target}")
    return EXIT_PASSED
