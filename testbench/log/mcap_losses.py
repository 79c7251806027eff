"""What the spans a walk of a damaged MCAP file skipped held, per channel.

The walkers (:mod:`testbench.log.review_read`, :mod:`testbench.log.recover`) call
:meth:`Losses.kept` for what they keep, :meth:`Losses.skip` for each span
:class:`testbench.log.mcap_scan.Resync` made them skip and :meth:`Losses.indexed` for the
Message Index records of a lost chunk; :meth:`Losses.report` says per span and channel how
many messages were lost and when (exactly from those indexes, confirmed by the summary's
statistics when it survives; else between the messages kept around the span).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class _Gap:
    offset: int
    end: int
    why: str
    before: dict[int, int]
    after: dict[int, int] = field(default_factory=dict)
    # file offset of a lost chunk's Message Index record -> (channel, log times)
    lost: dict[int, tuple[int, np.ndarray]] = field(default_factory=dict)
    chunks: int = 0


class Losses:
    """The spans a walk skipped and what they held. The walker calls :meth:`kept` for the
    messages it keeps (per channel, in file order, first and last time), :meth:`skip` for a
    span it skips, :meth:`indexed` for the message index of a chunk it could not read."""

    def __init__(self) -> None:
        self.gaps: list[_Gap] = []
        self._last: dict[int, int] = {}
        self._waiting: list[_Gap] = []  # gaps that do not know every channel's next time

    def kept(self, cid: int, first_ns: int, last_ns: int) -> None:
        if self._waiting:
            for g in self._waiting:
                g.after.setdefault(cid, first_ns)
        self._last[cid] = last_ns

    def skip(self, offset: int, end: int, why: str, chunk: bool = False) -> None:
        g = _Gap(offset, end, why, dict(self._last), chunks=int(chunk))
        if self.gaps and self.gaps[-1].end == offset and not self.gaps[-1].after:
            prev = self.gaps[-1]  # the same damage, seen record by record
            prev.end, prev.chunks = end, prev.chunks + int(chunk)
            return
        self.gaps.append(g)
        self._waiting.append(g)
        if len(self._waiting) > 64:
            self._waiting.pop(0)

    def indexed(self, cid: int, times: np.ndarray, key: int) -> None:
        """The log times of a lost chunk's messages on ``cid``, from the Message Index
        record at file offset ``key`` (each record counts once)."""
        if self.gaps:
            self.gaps[-1].lost[key] = (cid, times)

    def report(self, topics: dict[int, str],
               totals: dict[int, int] | None = None) -> list[dict[str, Any]]:
        """One entry per skipped span: where, why, and per topic what was lost.

        Counts and time ranges come from the lost chunks' Message Index records where they
        survive. ``totals`` (messages lost per channel over the file, from the statistics)
        confirm them, or give the count of a lone span whose indexes are gone; then the
        time range is the one between the messages kept around the span (exclusive)."""
        per_gap = []
        for g in self.gaps:
            idx: dict[int, list[np.ndarray]] = {}
            for cid, t in g.lost.values():
                idx.setdefault(cid, []).append(t)
            per_gap.append({cid: np.concatenate(v) for cid, v in idx.items()})
        confirmed = totals is not None and all(
            sum(len(p.get(cid, ())) for p in per_gap) == n for cid, n in totals.items())
        out = []
        for g, idx in zip(self.gaps, per_gap):
            chans: dict[str, Any] = {}
            lone = totals is not None and len(self.gaps) == 1
            vague = not confirmed and (not idx or lone)
            cids = set(idx) | (set(g.before) | set(g.after) if vague else set())
            for cid in sorted(cids):
                t = idx.get(cid)
                n = None if t is None else len(t)
                exact = t is not None and (confirmed or totals is None)
                if lone and not confirmed:
                    n = totals.get(cid, 0)
                    if n == 0:
                        continue
                if exact:
                    lo, hi = float(t.min()) * 1e-9, float(t.max()) * 1e-9
                else:
                    b, a = g.before.get(cid), g.after.get(cid)
                    lo, hi = (None if b is None else b * 1e-9), (None if a is None else a * 1e-9)
                chans[topics.get(cid, f"channel {cid}")] = {
                    "messages": n, "exact": exact, "from_s": lo, "to_s": hi}
            out.append({"offset": g.offset, "bytes": g.end - g.offset, "why": g.why,
                        "chunks": g.chunks, "lost": chans})
        return out


def describe(gap: dict[str, Any]) -> str:
    """One line for a :meth:`Losses.report` entry."""
    parts = []
    for topic, x in gap["lost"].items():
        span = f"{_s(x['from_s'])}..{_s(x['to_s'])} s"
        if x["exact"]:
            parts.append(f"{topic} {x['messages']} messages at {span}")
        elif x["messages"] is not None:
            parts.append(f"{topic} {x['messages']} messages between {span} (exclusive)")
        else:
            parts.append(f"{topic} between {span} (exclusive)")
    what = "; ".join(parts) or "no message of a known channel"
    return (f"bytes {gap['offset']}..{gap['offset'] + gap['bytes']} skipped "
            f"({gap['why']}): {what}")


def _s(v: float | None) -> str:
    return "?" if v is None else f"{v:.3f}"
