"""The MCAP logger: an observer that writes a run to an MCAP file Foxglove can open.

Layout of the file:

- one channel per component, topic ``/<component>``, JSON messages
  ``{"inputs": {name: value}, "outputs": {name: value}}`` with a JSON Schema per channel, one
  message at t0 and one per step; ``log_time = publish_time = t_ns`` (simulation time);
- ``/events``: every :class:`~testbench.observer.Event`, and a ``run_end`` event with the summary;
- metadata ``run`` (RunInfo.metadata, dt_ns, stop_ns, scenario) and ``result`` (the summary);
- every RunInfo attachment (the scenario file).

Non-finite values are written as JSON ``null``; the schemas allow it. Read a log back with
:func:`testbench.log.logread.read_log`.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .mcap_writer import Compression, McapWriter
from ..observer import Event, RunInfo
from ..system import System

_log = logging.getLogger(__name__)

# Chunk size, measured by bench/mcap_logger.py on the 2-component leg layout (controller:
# 2 in / 1 out, plant: 2 in / 4 out): 363 bytes of message records per step (+32 bytes of
# message index outside the chunk), i.e. 363 kB/s at 1 kHz. A 32 KiB chunk is then ~90 ms of
# data: what a hard kill can lose. Closing a chunk costs ~90 us (lz4 ~60 us of it, CRC, index,
# one write), ~1 us per step amortised; that cost is per byte, so bigger chunks would not make
# it much cheaper, only the loss bigger. Chunks also close after DEFAULT_MAX_CHUNK_NS of
# simulation time, so a system with few signals or a slow rate keeps the bound.
DEFAULT_CHUNK_SIZE = 32 * 1024
DEFAULT_MAX_CHUNK_NS = 250_000_000
_NUMBER = {"type": ["number", "null"]}  # null stands for NaN/inf: JSON has neither


# ---------------------------------------------------------------------------------- JSON
def _jsonable(value: Any) -> Any:
    """``value`` as plain JSON data: non-finite floats become None, numpy becomes Python."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (str, int, bool)):
        return value
    if isinstance(value, (np.ndarray, np.generic)):
        return _jsonable(value.tolist())
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return str(value)


def _dumps(value: Any) -> str:
    return json.dumps(_jsonable(value), separators=(",", ":"), allow_nan=False)


def flatten(data: dict[str, Any]) -> dict[str, str]:
    """Metadata values must be strings: non-strings are written as JSON."""
    return {str(k): v if isinstance(v, str) else _dumps(v) for k, v in data.items()}


def _number(v: float) -> str:
    return "%.17g" % v if math.isfinite(v) else "null"


def _field(info: Mapping[str, Any] | None) -> dict[str, Any]:
    """A number field; with the component's ``signal_info`` (an FMU's unit, description,
    min, max) as ``unit``, ``description`` (unit in brackets, which Foxglove shows) and
    ``x-min``/``x-max`` (annotations: a value out of range must not fail validation)."""
    if not info:
        return _NUMBER
    field: dict[str, Any] = dict(_NUMBER)
    unit, text = info.get("unit"), info.get("description")
    if unit:
        field["unit"] = unit
    if unit or text:
        field["description"] = " ".join(x for x in (f"[{unit}]" if unit else "", text or "") if x)
    for key in ("min", "max"):
        if info.get(key) is not None:
            field[f"x-{key}"] = info[key]
    return field


def _signals_schema(title: str, names: Sequence[str],
                    info: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    info = info or {}
    return {"type": "object", "title": title,
            "properties": {n: _field(info.get(n)) for n in names},
            "required": list(names), "additionalProperties": False}


def component_schema(name: str, inputs: Sequence[str], outputs: Sequence[str],
                     info: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """The channel's JSON Schema; ``info`` is the component's ``signal_info``, if any."""
    return {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": name, "type": "object",
        "properties": {"inputs": _signals_schema("inputs", inputs, info),
                       "outputs": _signals_schema("outputs", outputs, info)},
        "required": ["inputs", "outputs"], "additionalProperties": False,
    }


EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "http://json-schema.org/draft-07/schema#",
    "title": "testbench.Event", "type": "object",
    "properties": {"t_ns": {"type": "integer"}, "kind": {"type": "string"},
                   "source": {"type": "string"}, "message": {"type": "string"},
                   "data": {"type": "object"}},
    "required": ["t_ns", "kind", "source", "message", "data"],
}


def _template(inputs: Sequence[str], outputs: Sequence[str], number: str) -> str:
    """A '%' template of one message with the names baked in and ``number`` per value."""
    def part(names: Sequence[str]) -> str:
        return ",".join(json.dumps(n).replace("%", "%%") + ":" + number for n in names)
    return '{"inputs":{' + part(inputs) + '},"outputs":{' + part(outputs) + "}}"


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {".toml": "application/toml", ".json": "application/json"}.get(suffix, "text/plain")


# -------------------------------------------------------------------------------- logger
class McapLogger:
    """Observer that writes the run to ``path`` (parent directories are created).

    ``chunk_size`` bounds the uncompressed bytes of a chunk and ``max_chunk_ns`` its span in
    simulation time: together they bound what a hard kill can lose. ``on_step`` raises
    ``OSError`` if the disk fails; ``on_stop`` never raises and may be called twice.
    """

    def __init__(self, path: str | Path, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: Compression = "lz4", max_chunk_ns: int = DEFAULT_MAX_CHUNK_NS):
        self.path = Path(path)
        self._chunk_size = chunk_size
        self._compression: Compression = compression
        self._max_chunk_ns = max_chunk_ns
        self._w: McapWriter | None = None
        self._pending: list[Event] = []  # events before on_start
        self._stopped = False
        self._t_last = 0
        self._events_channel = 0

    def _make_writer(self) -> McapWriter:
        """Where the records go: the file. testbench/live.py overrides this to send the same
        schemas, channels and messages to a Foxglove WebSocket server instead."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return McapWriter(self.path, self._chunk_size, self._max_chunk_ns, self._compression)

    def _open(self) -> McapWriter:
        w = self._make_writer()
        self._events_channel = w.add_channel("/events", w.add_schema("testbench.Event",
                                                                     EVENT_SCHEMA))
        self._w = w
        for event in self._pending:
            self.on_event(event)
        self._pending.clear()
        return w

    def on_start(self, system: System, info: RunInfo, bus: np.ndarray | None) -> None:
        if self._w is not None:
            raise RuntimeError(f"{self.path}: on_start called twice")
        w = self._open()
        run = dict(info.metadata)
        run.update(dt_ns=info.dt_ns, stop_ns=info.stop_ns, scenario=info.scenario_path,
                   realtime=info.realtime)
        w.add_metadata("run", flatten(run))
        for name, data in info.attachments:
            w.add_attachment(name, _media_type(name), data)
        channels, fast, slow, gather = [], [], [], []
        for c in system.components:
            sid = w.add_schema(c.name, component_schema(c.name, c.inputs, c.outputs,
                                                        getattr(c, "signal_info", None)))
            channels.append(w.add_channel(f"/{c.name}", sid))
            fast.append(_template(c.inputs, c.outputs, "%.17g"))
            slow.append(_template(c.inputs, c.outputs, "%s"))
            gather += [system.in_idx[c.name], system.out_idx[c.name]]
        self._channels = tuple(channels)
        # One template for all channels, messages split at NUL (JSON text never holds a raw
        # NUL): one '%' call per step instead of one per channel. %.17g round-trips every
        # float64 and takes ~40% less time than %r (bench/mcap_logger.py measures both);
        # formatting is still half of on_step.
        self._fast = "\0".join(fast)
        self._slow = "\0".join(slow)
        self._gather = np.concatenate(gather).astype(np.intp) if gather else np.zeros(0, np.intp)
        if bus is not None:
            self.on_step(-1, 0, bus)  # the t0 sample: sequence number 0

    def on_start_failed(self, system: System, info: RunInfo) -> None:
        """The run faulted before its first sample: write its metadata, attachments and
        channels (which hold no message), so the log says what was run."""
        self.on_start(system, info, None)

    def on_step(self, k: int, t_ns: int, bus: np.ndarray) -> None:
        vals = bus[self._gather].tolist()
        # sum() is non-finite if any value is NaN/inf, ~8x cheaper than np.isfinite(bus)
        # .all(); an overflowing sum of finite values only takes the (exact) slow path.
        if math.isfinite(sum(vals)):
            text = self._fast % tuple(vals)
        else:
            text = self._slow % tuple(map(_number, vals))
        self._w.add_messages(t_ns, k + 1, self._channels, text.encode().split(b"\0"))
        self._t_last = t_ns

    def on_event(self, event: Event) -> None:
        if self._stopped:
            return
        if self._w is None:
            self._pending.append(event)
            return
        body = _dumps({"t_ns": event.t_ns, "kind": event.kind, "source": event.source,
                       "message": event.message, "data": event.data})
        self._w.add_messages(event.t_ns, 0, (self._events_channel,), (body.encode(),))

    def on_stop(self, summary: dict[str, Any]) -> None:
        if self._stopped:
            return
        try:
            w = self._w or self._open()  # a run that failed before on_start still gets a file
            self.on_event(Event(self._t_last, "run_end", "testbench", "", dict(summary)))
            w.add_metadata("result", flatten(summary))
        except Exception as exc:  # never raise from on_stop: report and still finish
            _report(self.path, "could not write the run result", exc)
        self._stopped = True
        if self._w is None:
            return
        try:
            self._w.finish()
        except Exception as exc:
            _report(self.path, "could not finish the file", exc)
            try:
                self._w.close()
            except Exception:
                pass


def _report(path: Path, what: str, exc: BaseException) -> None:
    _log.error("MCAP log %s: %s: %s: %s", path, what, type(exc).__name__, exc)
