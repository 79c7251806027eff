"""A writer thread for the MCAP logger: blocks are encoded and written beside the stepping.

The compiled loop (testbench/native.py) releases the GIL while it steps a block in C; the
MCAP logger's ``on_block`` then only copies the block's rows and hands them here, and this
thread encodes them (orjson, numpy), compresses (lz4 and zstd release the GIL) and writes,
while the next block is stepped. The wall time per step is then about the larger of stepping
and logging rather than their sum.

Work runs in the order it was handed over, so the file is byte for byte the one the same
calls would write synchronously. A double buffer: one piece is written while the caller
prepares the next, and :meth:`submit` waits for the one before to be written. So with blocks
of B steps a hard kill loses at most B steps more than without the thread (the block being
written, beside the writer's open chunk). The first exception a piece raises (disk full,
/dev/full, a closed file) is kept and every later piece is dropped, so nothing hangs:
:meth:`submit` and :meth:`sync` raise it in the caller's thread (the same exception object),
where the run loop makes it the run's fault, one block after the one that failed.

    w = WriterThread("mcap")
    w.submit(fn, *args)     # waits for the piece before; raises the thread's first error
    w.sync()                # waits for everything handed over; raises the first error
    w.close()               # waits and ends the thread; never raises
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

#: pieces being written while the caller prepares the next (the double buffer)
IN_FLIGHT = 1


class WriterThread:
    """Runs callables one after another on a daemon thread (module docstring)."""

    def __init__(self, name: str):
        self._q: queue.Queue = queue.Queue()  # holds at most IN_FLIGHT pieces (submit waits)
        self.error: BaseException | None = None
        self._closed = False
        self._t = threading.Thread(target=self._loop, name=name, daemon=True)
        self._t.start()

    def _loop(self) -> None:
        q = self._q
        while True:
            item = q.get()
            try:
                if item is None:
                    return
                if self.error is None:
                    fn, args = item
                    try:
                        fn(*args)
                    except BaseException as e:  # noqa: BLE001 - raised again by submit/sync
                        self.error = e
            finally:
                q.task_done()

    def check(self) -> None:
        """Raise the thread's first error, if there was one: the same exception object, so
        the run's fault reads as it would had the write failed in the run's own thread."""
        if self.error is not None:
            raise self.error

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        """Hand ``fn(*args)`` over, once the piece before it is written."""
        if self._closed:
            raise RuntimeError("the writer thread is closed")
        self._q.join()
        self.check()
        self._q.put((fn, args))

    def sync(self) -> None:
        """Wait until every piece handed over has run; raise the first error."""
        if not self._closed:
            self._q.join()
        self.check()

    def close(self) -> None:
        """Wait for every piece, then end the thread (idempotent; never raises)."""
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._t.join()

    @property
    def alive(self) -> bool:
        return self._t.is_alive()


__all__ = ["IN_FLIGHT", "WriterThread"]
