"""Packs the MCAP Message records of many steps at once: the MCAP logger's bulk path.

The logger keeps each step's bus in a preallocated block (one row copy per step) and, when
the block holds about a chunk's worth, calls :meth:`BlockEncoder.encode` on it:

- every number of the block is written by one ``orjson.dumps`` of the float64 array: the
  shortest text that reads back as the same float64 (Ryu), ``null`` for NaN and ±inf, as the
  per-message path's ``%.17g`` / ``null`` (Python's ``%.17g`` costs ~1.5 us a number here,
  correctly rounded through big integers; it was nine tenths of the logger's cost);
- the numbers' lengths come from the commas' positions (one numpy scan), hence every
  message's length, and the record headers of all messages are filled in one numpy
  structured array;
- one bytes ``%`` call writes every record of the block: a template of whole records
  (``%b`` for the header, the message's text with ``%b`` for each number), the arguments
  laid out with one extended-slice assignment per header or number position of a step.

The messages decode to the same values, key for key and bit for bit, as those of
:meth:`McapLogger`'s per-message path (``bulk=False``); the text of a number may be shorter
(``0.1`` for ``0.10000000000000001``). ``tests/test_mcap_block.py`` compares the two.

    enc = BlockEncoder(channel_ids, templates)   # each with %s where a number goes
    records, starts = enc.encode(t_ns, seq, values)   # values: (steps, values per step)
    writer.add_encoded(records, starts, t_ns, channel_ids)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import orjson

from .mcap_schema import as_bytes_template

# Message record: opcode u8, record length u64, channel u16, sequence u32, log time u64,
# publish time u64 (MCAP spec, "Message"); numpy packs the fields with no padding: 31 bytes.
HEADER = np.dtype([("op", "<u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                   ("log", "<u8"), ("pub", "<u8")])
_FIXED = 2 + 4 + 8 + 8  # record length counts these before the body
_OP_MESSAGE = 0x05
assert HEADER.itemsize == 31


class BlockEncoder:
    """The records of ``channels`` for a block of steps.

    ``templates[j]`` is channel j's message with ``%s`` for each value (``%%`` for a
    literal ``%``); a step's values are the channels' values in order.
    """

    def __init__(self, channels: Sequence[int], templates: Sequence[str]):
        self._channels = np.asarray(channels, dtype=np.uint16)
        self._c = len(channels)
        counts = [t.replace("%%", "").count("%s") for t in templates]
        self._v = sum(counts)  # numbers per step
        # each channel's text without its numbers, in bytes (what its length is beyond them)
        self._fixed = np.array([len((t % (("",) * k)).encode()) for t, k in zip(templates, counts)],
                               dtype=np.int64)
        bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)
        self._first, self._end = bounds[:-1], bounds[1:]
        self._step = b"".join(b"%b" + as_bytes_template(t) for t in templates)
        # where a step's headers and numbers go among its %-arguments: channel j's header,
        # then its numbers
        width = self._v + self._c
        self._head_at = [int(self._first[j]) + j for j in range(self._c)]
        self._num_at = [int(p) + j + 1 for j in range(self._c)
                        for p in range(self._first[j], self._end[j])]
        self._width = width
        self._templates: dict[int, bytes] = {}

    def _template(self, n: int) -> bytes:
        t = self._templates.get(n)
        if t is None:
            t = self._step * n
            if len(self._templates) > 8:  # odd sizes (a block cut by time or an event)
                self._templates.clear()
            self._templates[n] = t
        return t

    def encode(self, t_ns: np.ndarray, seq: np.ndarray, values: np.ndarray
               ) -> tuple[bytes, np.ndarray]:
        """(records, start offset of each record) for ``len(t_ns)`` steps, channel-major
        within a step. ``values`` is (steps, values per step) float64; ``seq`` each step's
        sequence number (taken modulo 2**32)."""
        n, c, v = len(t_ns), self._c, self._v
        if n == 0 or c == 0:
            return b"", np.zeros(0, dtype=np.int64)
        m = n * c
        if v:
            flat = np.ascontiguousarray(values, dtype=np.float64).ravel()
            text = orjson.dumps(flat, option=orjson.OPT_SERIALIZE_NUMPY)
            commas = np.flatnonzero(np.frombuffer(text, dtype=np.uint8) == 44)  # ","
            bounds = np.empty(len(commas) + 2, dtype=np.int64)
            bounds[0], bounds[1:-1], bounds[-1] = 0, commas, len(text) - 1
            lens = (np.diff(bounds) - 1).reshape(n, v)  # each number's text
            csum = np.zeros((n, v + 1), dtype=np.int64)
            np.cumsum(lens, axis=1, out=csum[:, 1:])
            body = (csum[:, self._end] - csum[:, self._first] + self._fixed).ravel()
            numbers = text[1:-1].split(b",")
        else:
            body = np.tile(self._fixed, n)
            numbers = []
        hdr = np.empty(m, dtype=HEADER)
        hdr["op"] = _OP_MESSAGE
        hdr["len"] = body + _FIXED
        hdr["ch"] = np.tile(self._channels, n)
        hdr["seq"] = np.repeat(np.asarray(seq, dtype=np.int64) & 0xFFFFFFFF, c)
        hdr["log"] = hdr["pub"] = np.repeat(np.asarray(t_ns, dtype=np.int64), c)
        raw = hdr.tobytes()
        heads = [raw[i:i + 31] for i in range(0, 31 * m, 31)]
        w = self._width
        args: list[bytes] = [b""] * (n * w)
        for j, at in enumerate(self._head_at):
            args[at::w] = heads[j::c]
        for p, at in enumerate(self._num_at):
            args[at::w] = numbers[p::v]
        records = self._template(n) % tuple(args)
        starts = np.empty(m, dtype=np.int64)
        starts[0] = 0
        np.cumsum(body[:-1] + 31, out=starts[1:])
        return records, starts
