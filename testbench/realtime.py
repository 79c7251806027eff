"""Real time for HIL runs: a clock with absolute deadlines, and logging off the hot path.

:class:`RealtimeClock` implements the run loop's clock (``start``/``wait_until``/``stats``,
see :class:`testbench.runner.Clock`). Deadlines are absolute, ``t0 + k * dt`` on
``time.monotonic_ns``, so a late step never shifts the ones after it. ``wait_until`` sleeps
until ``spin`` before the deadline (the OS wakes a sleeper up to a few hundred µs late), then
spins on the clock to the deadline itself.

Per step it records, in preallocated arrays:

- lateness[k]: how far past its deadline step k started (ns, >= 0);
- compute[k]: how long step k took, from its start to the call that waits for step k+1;
- an *overrun* when step k finished after step k+1's deadline. After ``overrun_limit``
  consecutive overruns the clock raises a ComponentError (kind ``overrun``, exit 3), which
  takes the run loop's one fault path: safe stop, logged fault, finished log;
- a *lost step* when a slot's step did not run on time: it started a whole period or more
  late (``burst``), or it was skipped (``skip``).

What happens to the slots a long step (a stall of the host or the board) ran over is the
*overrun policy*:

- ``skip`` (the default): the slots whose whole period has passed are not executed; the
  next step is that of the slot the clock is in, at once (late by less than a period, like
  any overrun: it is not a lost step). They count as lost steps (and as ``skipped_steps``).
  ``wait_until`` returns that slot's index, and the run loop goes on from there, so the
  step counter stays the wall-clock slot: step k covers [k·dt, (k+1)·dt) of
  world time whatever ran before it. Sim time jumps over the skipped slots (the log has no
  row for them and its ``/clock`` channel's ``skipped`` says how many came before a step),
  so the disturbance schedule (the emulator applies it on world time), the criteria's
  recovery times and the MCAP timestamps all stay on the wall clock. The alternative,
  sim time advancing one step per executed step, would slide the run's time against the
  world by every stall, and the log would put a pulse, and the leg's answer to it, at the
  wrong times. The controller steps once after the gap, as over any one period (its
  discrete design knows one dt), on the newest reading: no burst of commands.
- ``burst`` (the old behaviour): every slot is executed, the late ones back to back until
  the loop has caught up; after a 50 ms stall the controller integrates 50 periods of its
  own dynamics in ~10 ms on nearly unchanged readings, and the board gets ~50 commands.

:func:`enter_realtime` asks for SCHED_FIFO and mlockall; when the OS refuses (no
CAP_SYS_NICE / RLIMIT_RTPRIO, no CAP_IPC_LOCK) it warns and the run goes on in SCHED_OTHER.
For the run it also freezes and stops the garbage collector (a full collection of the run
process's ~150 000 tracked objects, sympy's included, takes 80-100 ms here: a whole series
of lost steps) and, if asked (``cpu``), pins the thread to one CPU.
The clock does not pin by default (parallel runs would share the one CPU). On this 2-CPU
machine pinning alone measured no better; pinned away from the emulator (``emulate --cpu 0``,
``realtime.cpu = -1``), with the plant's wait woken every 100 µs (hil/component.py
WAIT_SLICE_S), the round-trip stalls behind the pty's kernel worker halved.

:class:`QueuedObserver` moves an observer (the MCAP logger) to a writer thread: the run loop
only copies the bus into a queue, and every step is still written, in order. The writer
works outside the loop's :class:`QuietWindow`, so it never holds the GIL while the loop
exchanges frames with the board.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import logging
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from .errors import ComponentError

_log = logging.getLogger(__name__)

MCL_CURRENT, MCL_FUTURE = 1, 2
OverrunPolicy = Literal["skip", "burst"]
OVERRUN_POLICIES: tuple[str, ...] = get_args(OverrunPolicy)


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
    warn = warn or _log.warning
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


class RealtimeClock:
    """Absolute monotonic deadlines every ``dt_ns``, for up to ``n_steps`` steps; ``policy``
    says what happens to the slots a late step ran over (module docstring)."""

    realtime = True

    def __init__(self, dt_ns: int, n_steps: int, overrun_limit: int = 10, spin_us: float = 300,
                 priority: int = 50, lock_memory: bool = True, quiet: bool = False,
                 cpu: int | None = None, stop_gc: bool = True,
                 policy: OverrunPolicy = "skip"):
        if policy not in OVERRUN_POLICIES:
            raise ValueError(f"overrun policy {policy!r}: expected one of {OVERRUN_POLICIES}")
        self.dt_ns = int(dt_ns)
        self.n = int(n_steps)
        self.overrun_limit = int(overrun_limit)
        self.spin_ns = int(spin_us * 1000)
        self.priority = priority
        self.lock_memory = lock_memory
        self.quiet = quiet
        self.cpu = cpu
        self.stop_gc = stop_gc
        self.policy = policy
        # per slot k (index n: the end of the run's last period): lateness[k] of the step
        # that ran in slot k, compute[k] of that step, skipped[k] the slots skipped right
        # before it, ran[k] whether it ran (a skipped slot has none of these figures)
        self.lateness = np.zeros(self.n + 1, dtype=np.int64)
        self.compute = np.zeros(self.n + 1, dtype=np.int64)
        self.skipped = np.zeros(self.n + 1, dtype=np.int64)
        self.ran = np.zeros(self.n + 1, dtype=bool)
        self.overruns = 0
        self.consecutive = 0
        self.skipped_steps = 0
        self.steps = 0  # the slot of the step running now (after the run: the last waited for)
        self.rt: RealtimeState | None = None
        self._t0 = 0
        self._step_start = 0
        self._last_compute = 0

    # the running step's figures, for the `clock` component that logs them
    @property
    def last(self) -> tuple[float, float, int, int]:
        """(lateness µs, the previous executed step's compute time µs, overruns so far,
        slots skipped right before this step)."""
        k = self.steps
        return (self.lateness[k] * 1e-3, self._last_compute * 1e-3, self.overruns,
                int(self.skipped[k]))

    def start(self) -> None:
        warn = (lambda m: None) if self.quiet else None
        self.rt = enter_realtime(self.priority, self.lock_memory, warn, self.cpu, self.stop_gc)
        QUIET.enter(self.dt_ns * 1e-9)
        self._t0 = time.monotonic_ns()
        self._step_start = self._t0
        self._last_compute = 0
        self.ran[0] = True

    def wait_until(self, k: int) -> int:
        """Wait for slot ``k``'s deadline, the step in slot ``steps`` having just finished.
        Returns the slot whose step runs next: ``k``, or with ``skip`` a later one when
        slot ``k``'s whole period (and maybe more) has passed already."""
        now = time.monotonic_ns()
        self._last_compute = self.compute[self.steps] = now - self._step_start
        deadline = self._t0 + k * self.dt_ns
        if now > deadline:
            self.overruns += 1
            self.consecutive += 1
            behind = (now - deadline) // self.dt_ns  # slots whose whole period has passed
            if self.policy == "skip" and behind and k < self.n:
                j = min(k + behind, self.n)
                self.skipped[j] = j - k
                self.skipped_steps += j - k
                k, deadline = j, self._t0 + j * self.dt_ns
            if self.consecutive == 1 and not self.quiet and self.overruns in (1, 10, 100, 1000):
                _log.warning("step %d overran its period by %.0f µs (%d overruns so far)",
                             self.steps, (now - self._t0 - (self.steps + 1) * self.dt_ns) / 1e3,
                             self.overruns)
            if self.consecutive >= self.overrun_limit:
                self.steps = k
                self.lateness[k] = now - deadline
                self.ran[k] = True
                raise ComponentError("clock", f"{self.consecutive} consecutive overruns of "
                                     f"the {self.dt_ns / 1e6:g} ms period", kind="overrun")
        else:
            self.consecutive = 0
            wake = deadline - self.spin_ns
            if wake > now:
                QUIET.leave()  # the log writer's turn (overrunning, it waits)
                time.sleep((wake - now) * 1e-9)
                QUIET.enter((deadline - time.monotonic_ns()) * 1e-9 - 20e-6)
            while time.monotonic_ns() < deadline:
                pass
        start = time.monotonic_ns()
        if k <= self.n:
            self.lateness[k] = start - deadline
            self.ran[k] = True
        self._step_start = start
        self.steps = k
        return k

    def stats(self) -> dict:
        """The CLI.md ``realtime`` object (plus compute time, the overrun policy, what the
        OS granted). ``lost_steps``: slots whose step did not run on time, started a whole
        period late or skipped (``skipped_steps``, those of them that never ran). Also
        leaves real-time scheduling: the run loop calls this once, at the end."""
        QUIET.leave()
        if self.rt is not None:
            leave_realtime(self.rt)
        n = self.steps
        ran = self.ran[:n + 1]
        late_ns = self.lateness[1:n + 1][ran[1:]]
        late = late_ns / 1e3 if late_ns.size else np.zeros(1)
        comp_ns = self.compute[:n][ran[:n]]
        comp = comp_ns / 1e3 if comp_ns.size else np.zeros(1)

        def pct(x):
            return {"p50": round(float(np.percentile(x, 50)), 1),
                    "p99": round(float(np.percentile(x, 99)), 1),
                    "max": round(float(x.max()), 1)}

        return {"lateness_us": pct(late), "overruns": int(self.overruns),
                "lost_steps": int(np.count_nonzero(late_ns >= self.dt_ns)) + self.skipped_steps,
                "overrun_policy": self.policy, "skipped_steps": int(self.skipped_steps),
                "compute_us": pct(comp), "period_us": self.dt_ns / 1e3,
                "overrun_limit": self.overrun_limit,
                "sched_fifo": bool(self.rt and self.rt.sched_fifo),
                "mlockall": bool(self.rt and self.rt.mlockall),
                "cpu": self.rt.cpu if self.rt else None, "gc_stopped": self.stop_gc}


class ClockStats:
    """Component ``clock``: logs each step's lateness, the previous executed step's compute
    time (µs), the overrun count and the slots skipped right before the step (``skip``
    policy), so the MCAP log carries them per step and accounts for every slot. No inputs."""

    inputs: tuple[str, ...] = ()
    outputs = ("lateness_us", "compute_us", "overruns", "skipped")

    def __init__(self, clock: RealtimeClock, name: str = "clock"):
        self.name = name
        self.clock = clock
        self._y = np.zeros(len(self.outputs))

    def start(self, t0_ns: int) -> np.ndarray:
        return np.zeros(len(self.outputs))

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        self._y[:] = self.clock.last
        return self._y

    def safe_stop(self) -> None:
        pass

    def close(self) -> None:
        pass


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

    def on_event(self, event) -> None:
        self._q.put((self.inner.on_event, (event,)))

    def on_stop(self, summary) -> None:
        self._q.put((self.inner.on_stop, (summary,)))
        self._q.put(_STOP)
        self._thread.join()
        if self._error is not None:
            raise self._error
