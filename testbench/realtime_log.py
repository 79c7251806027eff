"""Logging off a real-time loop's hot path: the quiet window and the queued observer.

:class:`QueuedObserver` moves an observer (the MCAP logger) to a writer thread: the run loop
only copies the bus into a queue, and every step is still written, in order. The writer
works outside the loop's :class:`QuietWindow` (``QUIET``, entered and left by
testbench/realtime.py's clock), so it never holds the GIL while the loop exchanges frames
with the board.

Usage: ``logger = QueuedObserver(McapLogger(...))`` in place of the logger (testbench/cli.py
does this for a HIL run).
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading

import numpy as np


class QuietWindow:
    """The stretch of each period in which the run loop's thread works (from its wake-up
    before a deadline to the end of the step): background Python threads (the log writer)
    work only outside it. Python threads share one GIL, and a thread that gives it up for
    a system call (every serial write, select and read of the exchange) gets it back from a
    busy thread only after the switch interval; so a log writer formatting a step while the
    loop exchanges frames adds up to that interval to each of its calls (measured: the
    host write's p90 ~100 µs instead of ~25 µs). The run loop's ``enter`` waits for at most
    ``timeout_s`` (one item of the writer's work, normally tens of µs), then goes on."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._held = False

    def enter(self, timeout_s: float) -> None:
        if not self._held:
            self._held = self._lock.acquire(timeout=max(timeout_s, 0.0))

    def leave(self) -> None:
        if self._held:
            self._held = False
            self._lock.release()

    @contextlib.contextmanager
    def turn(self, timeout_s: float = 0.05):
        """For a background thread: one item of work outside the window. After
        ``timeout_s`` (a loop overrunning for long, or a clock never stopped) the item runs
        anyway: the log must not fall behind without bound."""
        got = self._lock.acquire(timeout=timeout_s)
        try:
            yield
        finally:
            if got:
                self._lock.release()


QUIET = QuietWindow()  # one real-time run loop per process


_STOP = object()


class QueuedObserver:
    """Runs ``inner``'s callbacks on a writer thread, in the order the run loop made them.
    ``on_step`` costs the loop one bus copy and one queue put; ``on_stop`` waits for the
    writer to drain, so the log is complete. An exception in the writer is re-raised there.
    ``wait_s``: how long the writer waits for the loop's quiet window before each item."""

    wait_s = 0.05

    def __init__(self, inner):
        self.inner = inner
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._drain, name="log-writer", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        # FIFO (low priority) when permitted: a normal-priority thread preempted while it
        # holds the GIL would stall the real-time loop behind every other process
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except (OSError, AttributeError):
            pass
        while True:
            item = self._q.get()
            if item is _STOP:
                return
            fn, args = item
            if self._error is not None and fn != self.inner.on_stop:
                continue  # after a failure only on_stop runs: it finishes the file
            try:
                with QUIET.turn(self.wait_s):  # between the run loop's steps
                    fn(*args)
            except BaseException as e:  # noqa: BLE001 - reported from on_stop
                self._error = self._error or e

    def on_start(self, system, info, bus) -> None:
        self._q.put((self.inner.on_start, (system, info, bus.copy())))

    def on_step(self, k: int, t_ns: int, bus: np.ndarray) -> None:
        self._q.put((self.inner.on_step, (k, t_ns, bus.copy())))

    def on_start_failed(self, system, info) -> None:
        fn = getattr(self.inner, "on_start_failed", None)
        if fn is not None:
            self._q.put((fn, (system, info)))

    def on_event(self, event) -> None:
        self._q.put((self.inner.on_event, (event,)))

    def on_stop(self, summary) -> None:
        self._q.put((self.inner.on_stop, (summary,)))
        self._q.put(_STOP)
        self._thread.join()
        if self._error is not None:
            raise self._error
