"""Real-time scheduling of the calling thread, for a HIL run (and the board emulator).

:func:`enter_realtime` asks for SCHED_FIFO and mlockall; when the OS refuses (no
CAP_SYS_NICE / RLIMIT_RTPRIO, no CAP_IPC_LOCK) it warns and the run goes on in SCHED_OTHER.
For the run it also freezes and stops the garbage collector (a full collection of the run
process's ~150 000 tracked objects, sympy's included, takes 80-100 ms here: a whole series
of lost steps) and, if asked (``cpu``), pins the thread to one CPU. :func:`leave_realtime`
undoes all of it. The clock does not pin by default (parallel runs would share the one CPU).
On this 2-CPU machine pinning alone measured no better; pinned away from the emulator
(``emulate --cpu 0``, ``realtime.cpu = -1``), with the plant's wait woken every 100 µs
(hil/component.py WAIT_SLICE_S), the round-trip stalls behind the pty's kernel worker halved.

Usage::

    state = enter_realtime(50, cpu=-1, stop_gc=True)
    try:
        ...  # the real-time loop
    finally:
        leave_realtime(state)
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import sys
from dataclasses import dataclass

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class RealtimeState:
    sched_fifo: bool
    mlockall: bool
    warnings: list[str]
    previous_policy: int | None = None
    previous_switch: float | None = None
    cpu: int | None = None  # the CPU the thread was pinned to
    previous_affinity: set[int] | None = None
    gc_stopped: bool = False
    gc_was_enabled: bool = True


def enter_realtime(priority: int = 50, lock_memory: bool = True, warn=None,
                   cpu: int | None = None, stop_gc: bool = False) -> RealtimeState:
    """SCHED_FIFO for the calling thread (and threads it creates later), mlockall, a short
    GIL switch interval (a busy thread would otherwise hold the GIL for 5 ms), optionally
    the thread pinned to ``cpu`` (a negative index counts from the last CPU) and, with
    ``stop_gc``, the garbage collector frozen and off: a full collection takes 80-100 ms.
    Reference counting still frees everything but cycles."""
    warn = warn or logging.getLogger(__name__).warning
    warnings: list[str] = []
    fifo = False
    prev = None
    pinned, prev_aff = None, None
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            prev_aff = os.sched_getaffinity(0)
            allowed = sorted(prev_aff)
            if len(allowed) > 1:  # pinning to the only CPU there is would gain nothing
                pinned = allowed[cpu % len(allowed)]
                os.sched_setaffinity(0, {pinned})
        except (OSError, IndexError) as e:
            pinned = None
            warnings.append(f"could not pin the real-time thread to CPU {cpu} ({e})")
    try:
        prev = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        fifo = True
    except (OSError, AttributeError) as e:
        warnings.append(f"SCHED_FIFO not permitted ({e}); running with the normal scheduler, "
                        "expect more lateness (grant CAP_SYS_NICE or an rtprio limit)")
    locked = False
    if lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                locked = True
            else:
                err = ctypes.get_errno()
                warnings.append(f"mlockall not permitted ({os.strerror(err)}); page faults "
                                "may add lateness (grant CAP_IPC_LOCK or a memlock limit)")
        except (OSError, AttributeError) as e:
            warnings.append(f"mlockall unavailable ({e})")
    for w in warnings:
        warn(w)
    state = RealtimeState(fifo, locked, warnings, prev if fifo else None, sys.getswitchinterval(),
                          pinned, prev_aff if pinned is not None else None, stop_gc,
                          gc.isenabled())
    sys.setswitchinterval(1e-4)
    if stop_gc:
        gc.collect()
        gc.freeze()  # what exists now is never scanned again
        gc.disable()
    return state


def leave_realtime(state: RealtimeState) -> None:
    if state.previous_policy is not None:
        try:
            os.sched_setscheduler(0, state.previous_policy, os.sched_param(0))
        except OSError:
            pass
    if state.mlockall:
        try:
            ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").munlockall()
        except OSError:
            pass
    if state.previous_switch is not None:
        sys.setswitchinterval(state.previous_switch)
    if state.previous_affinity is not None:
        try:
            os.sched_setaffinity(0, state.previous_affinity)
        except OSError:
            pass
    if state.gc_stopped:
        state.gc_stopped = False
        gc.unfreeze()
        if state.gc_was_enabled:
            gc.enable()
