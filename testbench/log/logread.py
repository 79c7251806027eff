"""Read a run log written by :class:`testbench.log.mcap_log.McapLogger` back into arrays.

A finished file is read through ``mcap.reader.make_reader`` (summary and indexes). A file
without its footer (the process was killed) is read linearly up to its last complete chunk,
and ``LogData.complete`` is False.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from ..observer import Event

_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class ChannelData:
    """One component's channel: sample times and each signal as a float64 array (NaN where
    the log holds null)."""

    topic: str
    t_ns: np.ndarray
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]

    @property
    def t(self) -> np.ndarray:
        """Sample times in seconds."""
        return self.t_ns * 1e-9


@dataclass
class LogData:
    channels: dict[str, ChannelData]  # by component name (topic without the slash)
    events: list[Event]
    metadata: dict[str, dict[str, str]]  # "run", "result"
    attachments: dict[str, bytes]
    complete: bool = True  # False: no footer, the data ends at the last complete chunk
    error: str = ""  # why a linear read of an unfinished file stopped
    message_count: int = field(default=0)

    def __getitem__(self, signal: str) -> np.ndarray:
        """``"plant.theta1"``: a component's output, or its input if it has no such output."""
        comp, _, name = signal.partition(".")
        ch = self.channels[comp]
        return ch.outputs[name] if name in ch.outputs else ch.inputs[name]


def _finished(f) -> bool:
    f.seek(0, os.SEEK_END)
    if f.tell() < 2 * len(_MAGIC):
        return False
    f.seek(-len(_MAGIC), os.SEEK_END)
    ok = f.read(len(_MAGIC)) == _MAGIC
    f.seek(0)
    return ok


def read_log(path: str | Path) -> LogData:
    path = Path(path)
    messages: list[tuple[Channel, Message]] = []
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    error = ""
    with open(path, "rb") as f:
        complete = _finished(f)
        if complete:
            reader = make_reader(f)
            # file order: within one channel it is time order, and it skips a heap merge
            messages = [(c, m) for _, c, m in reader.iter_messages(log_time_order=False)]
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: a.data for a in reader.iter_attachments()}
        else:
            records = []
            try:
                # validate_crcs: a chunk cut by the kill must fail, not decode as garbage
                for rec in StreamReader(f, validate_crcs=True).records:
                    records.append(rec)
            except Exception as exc:  # the tail of a killed file is garbage by definition
                error = f"{type(exc).__name__}: {exc}"
            channels: dict[int, Channel] = {}
            for rec in records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    messages.append((channels[rec.channel_id], rec))
                elif isinstance(rec, Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    attachments[rec.name] = rec.data
    data = _decode(messages)
    return LogData(channels=data[0], events=data[1], metadata=metadata,
                   attachments=attachments, complete=complete, error=error,
                   message_count=len(messages))


def _decode(messages: list[tuple[Channel, Message]]):
    by_topic: dict[str, tuple[list[int], list[dict[str, Any]]]] = {}
    events: list[Event] = []
    for channel, msg in messages:
        # parse_int=float: a value written as "-0" or "3" must come back as a float (-0.0)
        obj = json.loads(msg.data, parse_int=float) if channel.topic != "/events" \
            else json.loads(msg.data)
        if channel.topic == "/events":
            events.append(Event(msg.log_time, obj["kind"], obj["source"],
                                obj.get("message", ""), obj.get("data", {})))
            continue
        times, objs = by_topic.setdefault(channel.topic, ([], []))
        times.append(msg.log_time)
        objs.append(obj)
    out: dict[str, ChannelData] = {}
    for topic, (times, objs) in by_topic.items():
        order = np.argsort(np.array(times, dtype=np.int64), kind="stable")
        objs = [objs[i] for i in order]

        def column(part: str) -> dict[str, np.ndarray]:
            names = objs[0][part].keys() if objs else ()
            # None (null: the value was NaN or inf) becomes NaN with dtype=float
            return {n: np.array([o[part][n] for o in objs], dtype=float) for n in names}

        out[topic.lstrip("/")] = ChannelData(topic, np.array(times, dtype=np.int64)[order],
                                             column("inputs"), column("outputs"))
    events.sort(key=lambda e: e.t_ns)
    return out, events
