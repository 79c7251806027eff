"""Parse the numbers of one testbench component channel from decompressed MCAP chunks.

The logger writes every message of a channel from one template: the same keys in the same
order, only the numbers change (``%.17g``, or ``null`` for NaN/inf). So the bytes between one
number's end and the next colon are the same in every message, and the colons alone locate
every number: one compare, a few index operations and one ``np.fromstring`` per batch,
instead of a ``json.loads`` per message. Each batch is checked against ``json.loads`` of its
first and last message, and falls back to that per message when anything does not fit (keys
with escapes or colons, another writer's layout). Used by :mod:`testbench.log.review_read`.
"""

from __future__ import annotations

import json
import struct

import numpy as np

from .logread import ChannelData

_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
MSG_FIXED = 9 + _MSG.size  # opcode + record length + the fields above: where a body starts


def u16(buf: np.ndarray, at: np.ndarray) -> np.ndarray:
    return buf[at].astype(np.uint16) | (buf[at + 1].astype(np.uint16) << 8)


def u64(buf: np.ndarray, at: np.ndarray) -> np.ndarray:
    return buf[at[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)


class Columns:
    """Accumulates one component channel: times and an (n, n_fields) float array of the
    fields wanted (all of them when ``wanted`` is None)."""

    def __init__(self, topic: str, wanted: frozenset[str] | None = None):
        self.topic = topic
        self.wanted = wanted
        self.names: tuple[list[str], list[str]] | None = None  # every key, message order
        self.columns: list[tuple[str, str]] = []  # (part, name) parsed, message order
        self.layout: tuple[int, np.ndarray, np.ndarray, int] | None = None
        self.times: list[np.ndarray] = []
        self.rows: list[np.ndarray] = []
        self.slow_t: list[int] = []
        self.slow_rows: list[list[float]] = []

    def _names_from(self, body: bytes) -> bool:
        obj = json.loads(body)
        names = (list(obj["inputs"]), list(obj["outputs"]))
        if self.names is None:
            self.names = names
            self.columns = [(part, n) for part, ns in zip(("inputs", "outputs"), names)
                            for n in ns if self.wanted is None or n in self.wanted]
            self.layout = _layout(body, names, self.columns)
        return names == self.names

    def _row(self, body: bytes) -> list[float]:
        obj = json.loads(body, parse_int=float)
        vals = [obj[part][n] for part, n in self.columns]
        return [np.nan if v is None else float(v) for v in vals]

    def add_one(self, t_ns: int, body: bytes) -> None:
        try:
            if not self._names_from(body):
                return
            self.slow_rows.append(self._row(body))
            self.slow_t.append(t_ns)
        except (ValueError, KeyError, TypeError):
            pass

    def add_fast(self, buf: np.ndarray, offs: np.ndarray, times: np.ndarray) -> None:
        """Parse the wanted numbers of the messages at ``offs`` of ``buf`` in one pass.

        Every message of a channel has the same keys in the same order, so the bytes
        between one number's end and the next colon are the same in each (``_layout``):
        the colons alone locate every number. Only the wanted numbers reach np.fromstring.
        """
        self._close_slow()  # keep file order between the slow and the fast pieces
        starts = offs + MSG_FIXED
        lengths = u64(buf, offs + 1) - _MSG.size
        first = bytes(buf[starts[0]:starts[0] + lengths[0]])
        last = bytes(buf[starts[-1]:starts[-1] + lengths[-1]])
        if not self._names_from(first) or not self._names_from(last) or self.layout is None:
            return self._fallback(buf, starts, lengths, times)
        n_keys, leaf, tail, colon0 = self.layout
        # the channel's bodies, in file order: a mask of alternating gap and body runs
        text = buf[_runs_mask(starts, starts + lengths, len(buf))]
        colons = np.flatnonzero(text == 58)  # ':'
        n = len(offs)
        if len(colons) != n * n_keys:
            return self._fallback(buf, starts, lengths, times)
        at = colons.reshape(n, n_keys)
        nxt = np.empty_like(at)  # the colon after each one; after the last, a virtual one
        nxt[:, :-1] = at[:, 1:]
        nxt[:-1, -1] = at[1:, 0]
        nxt[-1, -1] = len(text) + colon0
        num_start = (at[:, leaf] + 1).ravel()
        num_end = (nxt[:, leaf] - tail).ravel()
        if len(leaf) == 0 or (num_end <= num_start).any():
            return self._fallback(buf, starts, lengths, times)
        # each number with the one structural byte after it (',' or '}'): the separator
        kept = text[_runs_mask(num_start, num_end + 1, len(text))].tobytes()
        kept = kept.translate(_BRACE_TO_COMMA)
        if b"n" in kept:
            kept = kept.replace(b"null", b"nan")
        try:
            values = np.fromstring(kept, sep=",")
        except ValueError:  # something that is not a number: not our layout after all
            return self._fallback(buf, starts, lengths, times)
        if values.size != n * len(leaf):
            return self._fallback(buf, starts, lengths, times)
        rows = values.reshape(n, len(leaf))
        if not _same(rows[-1], self._row(last)) or not _same(rows[0], self._row(first)):
            return self._fallback(buf, starts, lengths, times)
        self.rows.append(rows)
        self.times.append(times)

    def _fallback(self, buf, starts, lengths, times) -> None:
        for s, n, t in zip(starts.tolist(), lengths.tolist(), times.tolist()):
            self.add_one(t, bytes(buf[s:s + n]))

    def _close_slow(self) -> None:
        """Move the messages parsed one by one into the pieces, after those before them."""
        if self.slow_t:
            self.rows.append(np.array(self.slow_rows, float).reshape(len(self.slow_t),
                                                                     len(self.columns)))
            self.times.append(np.array(self.slow_t, np.int64))
            self.slow_rows, self.slow_t = [], []

    def result(self) -> tuple[ChannelData | None, bool]:
        """The channel, in time order, and whether its log times decreased in file order."""
        if self.names is None:
            return None, False
        self._close_slow()
        width = len(self.columns)
        t = np.concatenate(self.times) if self.times else np.zeros(0, np.int64)
        m = np.concatenate(self.rows) if self.rows else np.zeros((0, width))
        unordered = bool(len(t) > 1 and (np.diff(t) < 0).any())
        if unordered:
            order = np.argsort(t, kind="stable")
            t, m = t[order], m[order]
        parts: dict[str, dict[str, np.ndarray]] = {"inputs": {}, "outputs": {}}
        for i, (part, name) in enumerate(self.columns):
            parts[part][name] = m[:, i]
        return ChannelData(self.topic, t, parts["inputs"], parts["outputs"]), unordered


_BRACE_TO_COMMA = bytes.maketrans(b"}", b",")
_NUMBER = frozenset(b"0123456789+-.eEnul")  # and null


def _layout(body: bytes, names: tuple[list[str], list[str]],
            columns: list[tuple[str, str]]) -> tuple[int, np.ndarray, np.ndarray, int] | None:
    """From one message: (colons per message, which colons precede a wanted number, the
    fixed byte count from each such number's end to the next colon, the first colon's
    offset), or None if the keys could hide a colon or break the JSON text."""
    keys = ["inputs", *names[0], "outputs", *names[1]]
    if any(set(k) & set(':"\\') or not k.isprintable() for k in keys):
        return None
    b = np.frombuffer(body, np.uint8)
    colons = np.flatnonzero(b == 58).tolist()
    if len(colons) != len(keys):
        return None
    key_of = [("", "inputs")] + [("inputs", n) for n in names[0]] + [("", "outputs")] + \
        [("outputs", n) for n in names[1]]
    where = {kn: i for i, kn in enumerate(key_of)}
    leaf, tail = [], []
    for part, name in columns:
        i = where[(part, name)]
        end = colons[i] + 1
        while end < len(body) and body[end] in _NUMBER:
            end += 1
        nxt = colons[i + 1] if i + 1 < len(colons) else len(body) + colons[0]
        leaf.append(i)
        tail.append(nxt - end)
    return len(keys), np.array(leaf, np.intp), np.array(tail, np.int64), colons[0]


def _runs_mask(starts: np.ndarray, ends: np.ndarray, size: int) -> np.ndarray:
    """A boolean mask of ``size`` that is True on each [start, end): sorted, disjoint."""
    runs = np.empty(2 * len(starts) + 1, np.int64)
    runs[0] = starts[0]
    runs[1:-1:2] = ends - starts
    runs[2:-1:2] = starts[1:] - ends[:-1]
    runs[-1] = size - ends[-1]
    return np.repeat((np.arange(len(runs)) & 1).astype(bool), runs)


def _same(a: np.ndarray, b: list[float]) -> bool:
    return bool(np.array_equal(a, np.array(b, float), equal_nan=True))
