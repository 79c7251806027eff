"""Packs the MCAP Message records of many steps at once: the MCAP logger's bulk path.

The logger keeps each step's bus in a preallocated block (one row copy per step) and, when
the block holds about a chunk's worth, calls :meth:`BlockEncoder.encode` on it: one ``%``
call formats every value of every channel of every step in the block (the messages split
at NUL, which JSON text never holds raw), the record headers of all messages are filled in
one numpy structured array, and the records are joined in one ``bytes.join``. The result is
the same bytes, record for record, as :meth:`McapWriter.add_messages` writes one step at a
time (``tests/test_mcap_block.py`` compares them).

    enc = BlockEncoder(channel_ids, fast_templates, slow_templates, number)
    records, starts = enc.encode(t_ns, seq, values)   # values: (steps, values per step)
    writer.add_encoded(records, starts, t_ns, channel_ids)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from itertools import chain

import numpy as np

# Message record: opcode u8, record length u64, channel u16, sequence u32, log time u64,
# publish time u64 (MCAP spec, "Message"); numpy packs the fields with no padding: 31 bytes.
HEADER = np.dtype([("op", "<u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                   ("log", "<u8"), ("pub", "<u8")])
_FIXED = 2 + 4 + 8 + 8  # record length counts these before the body
_OP_MESSAGE = 0x05
assert HEADER.itemsize == 31


class BlockEncoder:
    """The records of ``channels`` for a block of steps.

    ``fast[j]`` is channel j's message template with ``%.17g`` for each value, ``slow[j]``
    the same with ``%s`` (for blocks holding a NaN or an infinity: ``number`` formats each
    value then, non-finite as ``null``). A step's values are the channels' values in order.
    """

    def __init__(self, channels: Sequence[int], fast: Sequence[str], slow: Sequence[str],
                 number: Callable[[float], str]):
        self._channels = np.asarray(channels, dtype=np.uint16)
        self._c = len(channels)
        self._fast_step = "\0".join(fast)
        self._slow_step = "\0".join(slow)
        self._number = number
        self._templates: dict[tuple[bool, int], str] = {}

    def _template(self, fast: bool, n: int) -> str:
        key = (fast, n)
        t = self._templates.get(key)
        if t is None:
            step = self._fast_step if fast else self._slow_step
            t = "\0".join([step] * n)
            if len(self._templates) > 8:  # odd sizes (a chunk cut by time or an event)
                self._templates.clear()
            self._templates[key] = t
        return t

    def encode(self, t_ns: np.ndarray, seq: np.ndarray, values: np.ndarray
               ) -> tuple[bytes, np.ndarray]:
        """(records, start offset of each record) for ``len(t_ns)`` steps, channel-major
        within a step. ``seq`` is each step's sequence number (taken modulo 2**32)."""
        n = len(t_ns)
        if n == 0 or self._c == 0:
            return b"", np.zeros(0, dtype=np.int64)
        vals = values.ravel().tolist()
        if math.isfinite(sum(vals)):  # as in the per-step path: a NaN/inf makes it non-finite
            text = self._template(True, n) % tuple(vals)
        else:
            text = self._template(False, n) % tuple(map(self._number, vals))
        bodies = text.encode().split(b"\0")
        m = n * self._c
        lens = np.fromiter(map(len, bodies), dtype=np.int64, count=m)
        hdr = np.empty(m, dtype=HEADER)
        hdr["op"] = _OP_MESSAGE
        hdr["len"] = lens + _FIXED
        hdr["ch"] = np.tile(self._channels, n)
        hdr["seq"] = np.repeat(np.asarray(seq, dtype=np.int64) & 0xFFFFFFFF, self._c)
        hdr["log"] = hdr["pub"] = np.repeat(np.asarray(t_ns, dtype=np.int64), self._c)
        raw = memoryview(hdr.tobytes())
        heads = [raw[i:i + 31] for i in range(0, 31 * m, 31)]
        records = b"".join(chain.from_iterable(zip(heads, bodies)))
        starts = np.empty(m, dtype=np.int64)
        starts[0] = 0
        np.cumsum(lens[:-1] + 31, out=starts[1:])
        return records, starts
