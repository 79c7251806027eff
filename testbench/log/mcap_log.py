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

Two encoders write the same messages: the bulk path (the default for a file) copies each
step's bus into a block and encodes a chunk's worth of steps at once
(:mod:`testbench.log.mcap_block`; also ``on_block`` for many steps from one call, the
compiled loop's blocks, encoded whole on a writer thread: :mod:`testbench.log.mcap_thread`); the
per-message path (``bulk=False``, and always for the live view's socket) formats each step
as it comes. Both write every number as orjson does (the shortest text that reads back as
the same float64, ``null`` for NaN/inf), so file and socket carry the same bytes; until
2026-12-21 numbers were ``%.17g``, which decodes to the same floats
(tests/test_mcap_block.py checks both against a ``%.17g`` reference encoder).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from .mcap_block import BlockEncoder
from .mcap_schema import (EVENT_SCHEMA, _dumps, _jsonable, _media_type,  # noqa: F401
                          _number, _template, as_bytes_template, component_schema,
                          flatten)  # (some re-exported: tests, bench, review_schema)
from .mcap_thread import WriterThread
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
# The bulk path keeps at most this many steps' buses before it encodes them (a chunk's worth
# is usually far fewer: ~90 steps of the leg layout); it bounds the block's memory.
MAX_BLOCK_STEPS = 4096
# A wide system (50 FMUs: ~20 kB of messages a step) would close a 32 KiB chunk every step or
# two, and pay a chunk's compress, index and write that often. By default a chunk therefore
# holds at least this many steps (a hard kill still loses at most max_chunk_ns of the run).
MIN_CHUNK_STEPS = 16


class McapLogger:
    """Observer that writes the run to ``path`` (parent directories are created).

    ``chunk_size`` bounds the uncompressed bytes of a chunk (default: DEFAULT_CHUNK_SIZE, or
    MIN_CHUNK_STEPS steps if those are more) and ``max_chunk_ns`` its span in simulation
    time: together they bound what a hard kill can lose. ``on_step`` raises
    ``OSError`` if the disk fails; ``on_stop`` never raises and may be called twice.

    ``bulk=True`` (the default, for a file): each step's bus is copied into a preallocated
    block, and a chunk's worth of steps is encoded at once (:mod:`testbench.log.mcap_block`),
    when the block would fill the open chunk, when the chunk's time bound is reached, and
    before any event; a hard kill still loses at most the open chunk (its steps are either
    in the block or in the writer's chunk buffer, neither of which is on disk).
    ``bulk=False`` encodes and appends every step's messages as the step comes (the path a
    sink without ``add_encoded``, the live view's, always takes).

    ``on_block`` (the compiled loop's blocks, bulk path) encodes each block whole, and with
    ``thread=True`` (the default when the process may run on more than one CPU: with one,
    a thread only adds its hand-overs) on a writer thread (:mod:`testbench.log.mcap_thread`) while
    the next block is stepped: the file is byte for byte the same; a hard kill may then also
    lose the block being written (``mcap_thread.IN_FLIGHT``). The thread's first
    error is raised by the next ``on_block`` or by :meth:`sync`, which the run loop calls
    after the last block, so a failed write is the run's fault as it is without the thread.
    """

    def __init__(self, path: str | Path, chunk_size: int | None = None,
                 compression: Compression = "lz4", max_chunk_ns: int = DEFAULT_MAX_CHUNK_NS,
                 bulk: bool = True, thread: bool | None = None):
        self.path = Path(path)
        self._grow = chunk_size is None  # the default: DEFAULT_CHUNK_SIZE or MIN_CHUNK_STEPS
        chunk_size = DEFAULT_CHUNK_SIZE if chunk_size is None else chunk_size
        self._bulk = bulk
        self._threaded = _cpus() > 1 if thread is None else thread
        self._thread: WriterThread | None = None  # started by the first on_block
        self._raised = False  # the thread's error reached the run (on_block or sync)
        self._ts: list[int] = []  # times of the steps in the block (bulk path)
        self._ks: list[int] = []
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
        channels, slow, gather = [], [], []
        for c in system.components:
            sid = w.add_schema(c.name, component_schema(c.name, c.inputs, c.outputs,
                                                        getattr(c, "signal_info", None)))
            channels.append(w.add_channel(f"/{c.name}", sid))
            slow.append(_template(c.inputs, c.outputs, "%s"))
            gather += [system.in_idx[c.name], system.out_idx[c.name]]
        self._channels = tuple(channels)
        # One bytes template for all channels, messages split at NUL (JSON text never holds
        # a raw NUL): one '%' call per step instead of one per channel; the numbers are
        # orjson's, as in the bulk path, so both paths (and the live view) write the same bytes
        self._step_template = as_bytes_template("\0".join(slow))
        self._gather = np.concatenate(gather).astype(np.intp) if gather else np.zeros(0, np.intp)
        if self._grow and hasattr(w, "set_chunk_size"):
            step_bytes = sum(len(t) + 31 for t in slow) + len(self._gather) * 20
            self._chunk_size = max(self._chunk_size, MIN_CHUNK_STEPS * step_bytes)
            w.set_chunk_size(self._chunk_size)
        if self._bulk and hasattr(w, "add_encoded"):
            self._start_block(system.size, slow)
        if bus is not None:
            self.on_step(-1, 0, bus)  # the t0 sample: sequence number 0

    def on_start_failed(self, system: System, info: RunInfo) -> None:
        """The run faulted before its first sample: write its metadata, attachments and
        channels (which hold no message), so the log says what was run; nothing more when
        our own on_start failed part way (the file is open: it holds what could be written)."""
        if self._w is None:
            self.on_start(system, info, None)

    def _start_block(self, size: int, slow: list[str]) -> None:
        self._enc = BlockEncoder(self._channels, slow)
        self._size = size
        self._raw = bytearray()  # the block: each step's bus, float64, back to back
        # bytes per step: the templates' text, a record header per message, ~20 per number
        n_vals = len(self._gather)
        self._per_row = sum(len(t) + 31 for t in slow) + n_vals * (20 - len("%s"))
        self._cap = self._room()
        self._deadline = self._w.deadline
        self.on_step = self._step_block  # the runner binds on_step after on_start
        self.on_block = self._block

    def _room(self) -> int:
        """Steps that fill the open chunk to ``chunk_size``, at the last block's bytes/step."""
        room = self._chunk_size - self._w.buffered
        return min(MAX_BLOCK_STEPS, max(1, math.ceil(room / max(self._per_row, 1.0))))

    def _step_block(self, k: int, t_ns: int, bus: np.ndarray) -> None:
        if self._thread is not None:  # after blocks (not a path the runner takes): in order
            self._thread.submit(self._step_block_now, k, t_ns, bus.copy())
            return
        self._step_block_now(k, t_ns, bus)

    def _step_block_now(self, k: int, t_ns: int, bus: np.ndarray) -> None:
        # bytearray += tobytes(): ~0.15 us, a quarter of rows[n] = bus (bench/mcap_logger.py)
        self._raw += bus.tobytes()
        ts = self._ts
        ts.append(t_ns)
        self._ks.append(k)
        self._t_last = t_ns
        if len(ts) >= self._cap or t_ns >= self._deadline:
            self._drain()

    def _block(self, k0: int, t_ns: np.ndarray, rows: np.ndarray) -> None:
        """Many steps at once: rows[i] is the bus after step k0 + i, at t_ns[i] (the
        caller may reuse both arrays: the writer thread gets copies)."""
        if not len(t_ns):
            return
        self._t_last = int(t_ns[-1])
        if not self._threaded:
            self._block_now(k0, t_ns, rows)
            return
        if self._thread is None:
            self._thread = WriterThread(f"mcap {self.path.name}")
        try:
            self._thread.submit(self._block_now, k0, np.array(t_ns, dtype=np.int64),
                                np.array(rows, dtype=np.float64))
        except BaseException:
            self._raised = True
            raise

    def _block_now(self, k0: int, t_ns: np.ndarray, rows: np.ndarray) -> None:
        """Encode the block whole (at most MAX_BLOCK_STEPS at a time): the writer closes
        chunks at the same steps as for any other cut (``add_encoded``), so the file is the
        same as the per-step path's."""
        if self._ts:
            self._drain()  # the steps before, as they came (the t0 sample)
        rows = np.ascontiguousarray(rows, dtype=np.float64)
        t_ns = np.asarray(t_ns, dtype=np.int64)
        for i in range(0, len(t_ns), MAX_BLOCK_STEPS):
            j = min(len(t_ns), i + MAX_BLOCK_STEPS)
            t = t_ns[i:j]
            records, starts = self._enc.encode(t, np.arange(k0 + i + 1, k0 + j + 1),
                                               rows[i:j, self._gather])
            self._per_row = len(records) / (j - i)
            self._w.add_encoded(records, starts, t, self._channels)
        self._deadline = self._w.deadline
        self._cap = self._room()

    def sync(self) -> None:
        """Wait until the writer thread has written every block handed over; raise its
        error (the run loop calls this after the last block, inside its fault path)."""
        if self._thread is not None:
            try:
                self._thread.sync()
            except BaseException:
                self._raised = True
                raise

    def _drain(self) -> None:
        """Encode the block's steps and hand them to the writer (which may close a chunk)."""
        n = len(self._ts)
        if not n:
            return
        t = np.array(self._ts, dtype=np.int64)
        seq = np.array(self._ks, dtype=np.int64) + 1
        values = np.frombuffer(self._raw, dtype=np.float64).reshape(n, self._size)[
            :, self._gather]  # a copy: the bytearray is free to be cleared
        records, starts = self._enc.encode(t, seq, values)
        self._raw.clear()
        self._ts.clear()
        self._ks.clear()
        self._per_row = len(records) / n
        self._w.add_encoded(records, starts, t, self._channels)
        self._deadline = self._w.deadline
        self._cap = self._room()

    @property
    def pending_messages(self) -> int:
        """Messages not yet on disk: those of the block and of the writer's open chunk."""
        if self._w is None:
            return len(self._pending)
        if self._thread is not None:
            try:
                self._thread.sync()
            except BaseException:  # noqa: BLE001 - a count: the error is the run's to raise
                pass
        return self._w.open_messages() + len(self._ts) * len(getattr(self, "_channels", ()))

    def on_block(self, k0: int, t_ns: np.ndarray, rows: np.ndarray) -> None:
        """Many steps at once (the per-message path: one on_step per row)."""
        for i in range(len(t_ns)):
            self.on_step(k0 + i, int(t_ns[i]), rows[i])

    def on_step(self, k: int, t_ns: int, bus: np.ndarray) -> None:
        vals = bus[self._gather]
        # the numbers' text as the bulk path writes it: shortest round trip, null for NaN/inf
        nums = orjson.dumps(vals, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",") \
            if len(vals) else ()
        text = self._step_template % tuple(nums)
        self._w.add_messages(t_ns, k + 1, self._channels, text.split(b"\0"))
        self._t_last = t_ns

    def on_event(self, event: Event) -> None:
        if self._stopped:
            return
        if self._w is None:
            self._pending.append(event)
            return
        if self._thread is not None:  # after the blocks before it; dropped once it failed
            if self._thread.error is None:
                self._thread.submit(self._event_now, event)
            return
        self._event_now(event)

    def _event_now(self, event: Event) -> None:
        if self._ts:
            self._drain()  # the steps before the event go first, as they came
        body = _dumps({"t_ns": event.t_ns, "kind": event.kind, "source": event.source,
                       "message": event.message, "data": event.data})
        self._w.add_messages(event.t_ns, 0, (self._events_channel,), (body.encode(),))
        if self._bulk and hasattr(self, "_enc"):
            self._deadline = self._w.deadline
            self._cap = self._room()

    def on_stop(self, summary: dict[str, Any]) -> None:
        if self._stopped:
            return
        if self._thread is not None:  # everything handed over is written first
            thread, self._thread = self._thread, None
            thread.close()
            if thread.error is not None and not self._raised:
                _report(self.path, "the writer thread failed", thread.error)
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


def _cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _report(path: Path, what: str, exc: BaseException) -> None:
    _log.error("MCAP log %s: %s: %s: %s", path, what, type(exc).__name__, exc)
