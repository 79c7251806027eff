"""Is this host real-time? A short calibration of sleep jitter before a HIL run, and the limits
(testbench/criteria_realtime.py) the run is held to on it.

:func:`calibrate` sleeps to ``n`` absolute deadlines one control period apart, as the run
loop will (but without its final spin), and records how late each wake-up came, with the
scheduling the run has (the clock calls it after ``enter_realtime``). :func:`choose` then
picks the HIL file's profile: ``[realtime.strict]`` when the host is real-time (a
PREEMPT_RT kernel, SCHED_FIFO granted, no wake-up a whole period late, and the latest one
within the strict ``max_lateness_us`` plus the clock's spin), else ``[realtime.shared]``;
``realtime.host`` in the HIL file forces either. For each criterion of the chosen profile
it says whether the calibration held it, so the user learns before the run what it will be
judged by and what this host can hold. A machine that is quiet for the calibration may still
stall later: the criteria judge the run itself.

Usage::

    cal = calibrate(1_000_000, 0.3, sched_fifo=True, mlockall=True)
    choice = choose("auto", cal, strict, shared, spin_us=100, n_steps=20_000)
    print(*choice.lines, sep="\\n"); limits = choice.limits
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .criteria_realtime import RealtimeLimits

HostSetting = Literal["auto", "realtime", "shared"]
HOST_SETTINGS: tuple[str, ...] = ("auto", "realtime", "shared")


@dataclass(frozen=True)
class Calibration:
    period_us: float
    late_us: np.ndarray  # each wake-up's lateness past its deadline, µs
    sched_fifo: bool
    mlockall: bool
    rt_kernel: bool = False  # a PREEMPT_RT kernel (:func:`rt_kernel`)

    @property
    def late_periods(self) -> int:
        """Wake-ups a whole period or more late: in the run, each would be a lost step."""
        return int(np.count_nonzero(self.late_us >= self.period_us))

    def pct(self) -> dict[str, float]:
        x = self.late_us
        return {"p50": round(float(np.percentile(x, 50)), 1),
                "p99": round(float(np.percentile(x, 99)), 1), "max": round(float(x.max()), 1)}

    def to_json(self) -> dict:
        return {"wakeups": int(self.late_us.size), "period_us": self.period_us,
                "late_us": self.pct(), "late_periods": self.late_periods,
                "sched_fifo": self.sched_fifo, "mlockall": self.mlockall,
                "rt_kernel": self.rt_kernel}


def rt_kernel() -> bool:
    """Whether the kernel is a PREEMPT_RT one (``/sys/kernel/realtime`` reads 1, or the
    version string says so): without it a sleeper's wake-up has no bound, however quiet the
    calibration's 0.3 s was (here: 0.3 s with a 136 µs worst wake-up, then a run of 2 s with
    258 skipped periods)."""
    try:
        with open("/sys/kernel/realtime") as f:
            if f.read().strip() == "1":
                return True
    except OSError:
        pass
    return "PREEMPT_RT" in os.uname().version


def calibrate(period_ns: int, seconds: float, sched_fifo: bool, mlockall: bool) -> Calibration:
    """Sleep to ``seconds / period`` absolute deadlines (at least 20); each wake-up's
    lateness. A late wake-up does not shift the deadlines after it (as in the run)."""
    n = max(20, int(seconds * 1e9 / period_ns))
    late = np.zeros(n, dtype=np.int64)
    t0 = time.monotonic_ns()
    for k in range(n):
        deadline = t0 + (k + 1) * period_ns
        now = time.monotonic_ns()
        if deadline > now:
            time.sleep((deadline - now) * 1e-9)
        while (t := time.monotonic_ns()) < deadline:  # the ns -> s -> ns rounding of sleep
            pass
        late[k] = t - deadline
    return Calibration(period_ns / 1e3, late / 1e3, sched_fifo, mlockall, rt_kernel())


@dataclass(frozen=True)
class Choice:
    profile: str  # "strict" or "shared"
    realtime: bool  # what the calibration found (whatever the setting)
    limits: RealtimeLimits
    calibration: Calibration
    can_hold: dict[str, bool]
    lines: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"realtime": self.realtime, "profile": self.profile,
                "limits": self.limits.to_json(), "can_hold": self.can_hold,
                "calibration": self.calibration.to_json()}


def is_realtime(cal: Calibration, strict: RealtimeLimits, spin_us: float) -> bool:
    allowed = (strict.max_lateness_us if strict.max_lateness_us is not None
               else cal.period_us / 2) + spin_us
    return (cal.rt_kernel and cal.sched_fifo and cal.late_periods == 0
            and float(cal.late_us.max()) <= allowed)


def choose(setting: str, cal: Calibration, strict: RealtimeLimits, shared: RealtimeLimits,
           spin_us: float, n_steps: int, watchdog_ms: float | None = None) -> Choice:
    """The profile for ``setting`` ("auto": by the calibration), what of it the calibration
    held, and the lines that say so; ``watchdog_ms``: the host's link watchdog, which a
    stall of the host itself as long as it ends the run as link lost."""
    rt = is_realtime(cal, strict, spin_us)
    profile = {"realtime": "strict", "shared": "shared"}.get(setting,
                                                              "strict" if rt else "shared")
    lim = strict if profile == "strict" else shared
    p = cal.pct()
    # a wake-up later than the spin starts the step late by the difference
    start_late = max(0.0, float(cal.late_us.max()) - spin_us)
    rate = cal.late_periods / cal.late_us.size
    can, notes = {}, []
    if lim.max_lost_steps is not None:
        can["max_lost_steps"] = cal.late_periods == 0 or rate * n_steps <= lim.max_lost_steps
        notes.append(f"max_lost_steps = {lim.max_lost_steps}: " + (
            "held" if cal.late_periods == 0 else
            f"{'held' if can['max_lost_steps'] else 'NOT held'}: {cal.late_periods} of "
            f"{cal.late_us.size} wake-ups were a whole period late (at that rate ~"
            f"{rate * n_steps:.0f} lost steps in this run's {n_steps})"))
    if lim.max_lateness_us is not None:
        can["max_lateness_us"] = start_late <= lim.max_lateness_us
        notes.append(f"max_lateness_us = {lim.max_lateness_us:g}: "
                     f"{'held' if can['max_lateness_us'] else 'NOT held'} (a step would "
                     f"have started up to {start_late:.0f} µs late)")
    if lim.max_overruns is not None:
        # a wake-up later than half a period leaves the step half a period to finish in
        half = int(np.count_nonzero(cal.late_us >= cal.period_us / 2))
        can["max_overruns"] = half * n_steps / cal.late_us.size <= lim.max_overruns
        notes.append(f"max_overruns = {lim.max_overruns}: "
                     f"{'held' if can['max_overruns'] else 'NOT held'} ({half} wake-ups "
                     f"half a period late or more)")
    watchdog_ms = lim.host_watchdog_ms or watchdog_ms
    if watchdog_ms is not None and float(cal.late_us.max()) >= watchdog_ms * 500:
        notes.append(f"link.host_watchdog_ms = {watchdog_ms:g}: at risk (a sleep woke "
                     f"{float(cal.late_us.max()) / 1e3:.1f} ms late; a host stall as long "
                     "while waiting for a reading ends the run as link lost, exit 4)")
    stops = (f"stops after {lim.overrun_limit} consecutive overruns"
             + (f" or {lim.skip_limit} consecutive skipped periods" if lim.skip_limit else ""))
    why = ("forced by realtime.host" if setting != "auto" else
           "real-time host" if rt else "not a real-time host")
    lines = [f"host timing: {cal.late_us.size} sleeps to {cal.period_us:g} µs deadlines woke "
             f"late by p50 {p['p50']:.0f} µs, p99 {p['p99']:.0f} µs, max {p['max']:.0f} µs "
             f"({cal.late_periods} a whole period late); PREEMPT_RT kernel "
             f"{'yes' if cal.rt_kernel else 'no'}, SCHED_FIFO "
             f"{'yes' if cal.sched_fifo else 'no'}, mlockall {'yes' if cal.mlockall else 'no'}",
             f"host: {why}: [realtime.{profile}] limits ({stops}); " + "; ".join(notes)]
    return Choice(profile, rt, lim, cal, can, lines)
