"""Real time for HIL runs: a clock with absolute deadlines, and its per-step figures.

:class:`RealtimeClock` implements the run loop's clock (``start``/``wait_until``/``stats``,
see :class:`testbench.runner.Clock`). Deadlines are absolute, ``t0 + k * dt`` on
``time.monotonic_ns``, so a late step never shifts the ones after it. ``wait_until`` sleeps
until ``spin`` before the deadline (the OS wakes a sleeper up to a few hundred µs late), then
spins on the clock to the deadline itself. Its ``start`` enters real-time scheduling
(testbench/realtime_os.py) and, given a :class:`HostPolicy`, first calibrates the host's
sleep jitter and takes the limits of the profile the host can hold
(testbench/realtime_host.py; the criteria they feed: testbench/criteria_realtime.py).

Per step it records, in preallocated arrays:

- lateness[k]: how far past its deadline step k started (ns, >= 0);
- compute[k]: how long step k took, from its start to the call that waits for step k+1;
- an *overrun* when step k finished after step k+1's deadline. After ``overrun_limit``
  consecutive overruns, or ``skip_limit`` consecutive skipped periods, the clock raises a
  ComponentError (kind ``overrun`` / ``skip_limit``, exit 3), which takes the run loop's one
  fault path: safe stop, logged fault, finished log;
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
  recovery times and the MCAP timestamps all stay on the wall clock. A controller sees the
  jump in ``t`` (testbench/realtime_gap.py steps it over the periods it missed, so its
  estimates span the real elapsed time).
- ``burst`` (the old behaviour): every slot is executed, the late ones back to back until
  the loop has caught up; after a 50 ms stall the controller integrates 50 periods of its
  own dynamics in ~10 ms on nearly unchanged readings, and the board gets ~50 commands.

:class:`ClockStats` is the ``clock`` component that logs each step's figures.
The scheduling (``enter_realtime``) and the queued log writer (``QueuedObserver``) live in
realtime_os.py and realtime_log.py; they are re-exported here.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from .criteria_realtime import RealtimeLimits
from .errors import ComponentError
from .realtime_host import HOST_SETTINGS, Choice, calibrate, choose
from .realtime_log import QUIET, QueuedObserver, QuietWindow
from .realtime_os import RealtimeState, enter_realtime, leave_realtime

_log = logging.getLogger(__name__)

OverrunPolicy = Literal["skip", "burst"]
OVERRUN_POLICIES: tuple[str, ...] = get_args(OverrunPolicy)

__all__ = ["ClockStats", "HostPolicy", "OVERRUN_POLICIES", "OverrunPolicy", "QUIET",
           "QueuedObserver", "QuietWindow", "RealtimeClock", "RealtimeState",
           "enter_realtime", "leave_realtime", "HOST_SETTINGS"]


@dataclass(frozen=True)
class HostPolicy:
    """How the clock picks its limits: ``setting`` "auto" (by a calibration of
    ``calibration_s`` seconds), "realtime" (strict) or "shared"; the two profiles."""

    strict: RealtimeLimits
    shared: RealtimeLimits
    setting: str = "auto"
    calibration_s: float = 0.3
    watchdog_ms: float | None = None  # the link's host watchdog, to warn about


class RealtimeClock:
    """Absolute monotonic deadlines every ``dt_ns``, for up to ``n_steps`` steps; ``policy``
    says what happens to the slots a late step ran over (module docstring)."""

    realtime = True

    def __init__(self, dt_ns: int, n_steps: int, overrun_limit: int = 10, spin_us: float = 300,
                 priority: int = 50, lock_memory: bool = True, quiet: bool = False,
                 cpu: int | None = None, stop_gc: bool = True,
                 policy: OverrunPolicy = "skip", skip_limit: int | None = None,
                 host: HostPolicy | None = None):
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
        self.skip_limit = skip_limit
        self.host = host
        self.choice: Choice | None = None  # the host calibration's verdict (``host``)
        self.limits: RealtimeLimits | None = host.strict if host else None
        # called with the limits the calibration chose (the HIL plant's link watchdog)
        self.on_limits: list[Callable[[RealtimeLimits], None]] = []
        # per slot k (index n: the end of the run's last period): lateness[k] of the step
        # that ran in slot k, compute[k] of that step, skipped[k] the slots skipped right
        # before it, ran[k] whether it ran (a skipped slot has none of these figures)
        self.lateness = np.zeros(self.n + 1, dtype=np.int64)
        self.compute = np.zeros(self.n + 1, dtype=np.int64)
        self.skipped = np.zeros(self.n + 1, dtype=np.int64)
        self.ran = np.zeros(self.n + 1, dtype=bool)
        self.overruns = 0
        self.consecutive = 0
        self.consecutive_skipped = 0  # periods skipped since the last step on time
        self.skipped_steps = 0
        self.steps = 0  # the slot of the step running now (after the run: the last waited for)
        self.rt: RealtimeState | None = None
        self._t0 = 0
        self._step_start = 0
        self._last_compute = 0
        self.started = False
        self.rt_granted: tuple = (False, False, None)  # (SCHED_FIFO, mlockall, cpu), after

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
        self.started = True
        if self.host is not None:
            self._calibrate(self.host)
        QUIET.enter(self.dt_ns * 1e-9)
        self._t0 = time.monotonic_ns()
        self._step_start = self._t0
        self._last_compute = 0
        self.ran[0] = True

    def _calibrate(self, host: HostPolicy) -> None:
        """Measure the host's sleep jitter (testbench/realtime_host.py), take the limits
        of the profile it calls for, and say so (stderr) unless ``quiet``."""
        cal = calibrate(self.dt_ns, host.calibration_s, self.rt.sched_fifo, self.rt.mlockall)
        self.choice = choose(host.setting, cal, host.strict, host.shared,
                             self.spin_ns / 1e3, self.n, host.watchdog_ms)
        self.limits = lim = self.choice.limits
        self.overrun_limit, self.skip_limit = lim.overrun_limit, lim.skip_limit
        for fn in self.on_limits:
            fn(lim)
        if not self.quiet:
            for line in self.choice.lines:  # shown by default (not a warning), hidden by -q
                _log.warning("%s", line, extra={"plain": True})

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
                self.consecutive_skipped += j - k
                k, deadline = j, self._t0 + j * self.dt_ns
            if self.consecutive == 1 and not self.quiet and self.overruns in (1, 10, 100, 1000):
                _log.warning("step %d overran its period by %.0f µs (%d overruns so far)",
                             self.steps, (now - self._t0 - (self.steps + 1) * self.dt_ns) / 1e3,
                             self.overruns)
            skips = self.skip_limit is not None and self.consecutive_skipped >= self.skip_limit
            if self.consecutive >= self.overrun_limit or skips:
                self.steps = k
                self.lateness[k] = now - deadline
                self.ran[k] = True
                if skips:
                    raise ComponentError(
                        "clock", f"{self.consecutive_skipped} consecutive periods of "
                        f"{self.dt_ns / 1e6:g} ms skipped (no control for "
                        f"{self.consecutive_skipped * self.dt_ns / 1e6:g} ms; "
                        f"skip_limit = {self.skip_limit})", kind="skip_limit")
                raise ComponentError("clock", f"{self.consecutive} consecutive overruns of "
                                     f"the {self.dt_ns / 1e6:g} ms period", kind="overrun")
        else:
            self.consecutive = 0
            self.consecutive_skipped = 0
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
        """The CLI.md ``realtime`` object (:meth:`figures`). Also leaves real-time
        scheduling: the run loop calls this once, at the end."""
        QUIET.leave()
        if self.rt is not None:
            leave_realtime(self.rt)
            self.rt_granted = (self.rt.sched_fifo, self.rt.mlockall, self.rt.cpu)
            self.rt = None
        return self.figures()

    def figures(self) -> dict:
        """The run's figures so far (plus compute time, the overrun policy, what the OS
        granted, the host calibration and the limits). ``lost_steps``: slots whose step did
        not run on time, started a whole period late or skipped (``skipped_steps``, those
        of them that never ran)."""
        n = self.steps
        ran = self.ran[:n + 1]
        late_ns = self.lateness[1:n + 1][ran[1:]]
        late = late_ns / 1e3 if late_ns.size else np.zeros(1)
        comp_ns = self.compute[:n][ran[:n]]
        comp = comp_ns / 1e3 if comp_ns.size else np.zeros(1)
        granted = ((self.rt.sched_fifo, self.rt.mlockall, self.rt.cpu) if self.rt else
                   self.rt_granted)

        def pct(x):
            return {"p50": round(float(np.percentile(x, 50)), 1),
                    "p99": round(float(np.percentile(x, 99)), 1),
                    "max": round(float(x.max()), 1)}

        return {"lateness_us": pct(late), "overruns": int(self.overruns),
                "lost_steps": int(np.count_nonzero(late_ns >= self.dt_ns)) + self.skipped_steps,
                "overrun_policy": self.policy, "skipped_steps": int(self.skipped_steps),
                "compute_us": pct(comp), "period_us": self.dt_ns / 1e3,
                "overrun_limit": self.overrun_limit, "skip_limit": self.skip_limit,
                "sched_fifo": bool(granted[0]), "mlockall": bool(granted[1]),
                "cpu": granted[2], "gc_stopped": self.stop_gc,
                **({"profile": self.choice.profile, "host": self.choice.to_json()}
                   if self.choice else {})}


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
