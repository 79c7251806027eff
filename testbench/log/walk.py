"""One walk over the records of an MCAP file, damaged or not: the loop that the log reader
(testbench/log/review_read.py) and ``testbench recover`` (testbench/log/recover.py) share.

:func:`walk` frames the records from the magic on (opcode, length, body), hands each whole
record to its visitor, and on a record that cannot be read (an opcode no MCAP record has, a
length past the end of the file, a body the visitor finds malformed) resumes at the next
plausible record (:class:`~testbench.log.mcap_scan.Resync`), counting the skipped span and
what the summary's indexes say it held in the visitor's ``losses``. What a visitor does with a
record is its own: the reader parses the selected channels, recover copies everything.

    class Visitor:
        losses: Losses
        def start(self, op, pos, end): ...          # every record header, before its checks
        def record(self, op, body, pos, end, lost_chunk) -> str: ...
            # "" kept, COMPLETE (the footer that ends the file: stop), else why it is bad;
            # lost_chunk: the record before was a chunk that could not be read
        def skipping(self, pos, nxt): ...           # before the span [pos, nxt) is counted

    stop = walk(view, size, summary, visitor)   # Stop: why the walk ended and where
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from .mcap_losses import Losses
from .mcap_scan import _U64, MAGIC, OP_CHUNK, OP_MESSAGE_INDEX, Resync, Summary, Torn

#: what :meth:`Visitor.record` returns for the footer that ends the file
COMPLETE = "complete"


class Visitor(Protocol):
    losses: Losses

    def start(self, op: int, pos: int, end: int) -> None: ...

    def record(self, op: int, body: memoryview, pos: int, end: int, lost_chunk: bool) -> str: ...

    def skipping(self, pos: int, nxt: int) -> None: ...


@dataclass(frozen=True)
class Stop:
    """Why a walk ended: ``why`` None for a complete file (its footer), else the tear
    (``op``, ``end``: the record that ran past the end of the file or could not be read and
    has nothing readable after it; None when the file ends between records)."""

    why: str | None
    pos: int
    op: int | None = None
    end: int | None = None


def walk(view: memoryview, size: int, summary: Summary | None, v: Visitor) -> Stop:
    """Every record of ``view[:size]`` after the magic to ``v`` (module docstring)."""
    sync = Resync(view, size, summary)
    pos = len(MAGIC)
    lost_chunk = False  # the record before was a chunk we could not read
    while True:
        if pos + 9 > size:
            return Stop(f"no footer: the file ends at byte {size}" if pos == size else
                        f"the file ends inside a record header at byte {pos}", pos)
        op = view[pos]
        length = _U64.unpack_from(view, pos + 1)[0]
        end = pos + 9 + length
        why = ""
        if op == OP_CHUNK:
            sync.messages = False
        v.start(op, pos, end)
        if not 1 <= op <= 15:
            why = f"byte {pos} holds opcode {op}, which starts no MCAP record"
        elif end > size:
            why = (f"record at byte {pos} (opcode {op}) needs {length} bytes, "
                   f"the file ends after {size - pos - 9}")
        else:
            try:
                why = v.record(op, view[pos + 9:end], pos, end, lost_chunk)
            except Torn as e:
                why = str(e)
            except Exception as e:  # noqa: BLE001 - a malformed record: skip it
                why = (f"record at byte {pos} (opcode {op}) is malformed: "
                       f"{type(e).__name__}: {e}")
            if why == COMPLETE:
                return Stop(None, pos, op, end)
        if not why:
            lost_chunk = lost_chunk and op == OP_MESSAGE_INDEX
            pos = end
            continue
        nxt = sync.next(pos, end if end <= size else None)
        if nxt is None:  # nothing readable follows: the tear of a cut file
            return Stop(why, pos, op, end)
        v.skipping(pos, nxt)
        v.losses.skip(pos, nxt, why, chunk=op == OP_CHUNK)
        for cid, t, at in sync.indexed_in(pos, nxt):
            v.losses.indexed(cid, t.copy(), at)
        lost_chunk = op == OP_CHUNK and nxt == end
        pos = nxt

__all__ = ["COMPLETE", "Stop", "Visitor", "walk"]
