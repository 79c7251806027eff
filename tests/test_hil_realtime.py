"""testbench/realtime.py: absolute deadlines, overrun policy, the queued log writer."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from testbench.errors import ComponentError
from testbench.realtime import (ClockStats, QueuedObserver, RealtimeClock, enter_realtime,
                                leave_realtime)


def test_deadlines_are_absolute_and_stats_have_the_cli_fields():
    """The ``burst`` policy: every slot runs, the late ones as soon as they can."""
    clock = RealtimeClock(2_000_000, 50, overrun_limit=1000, quiet=True, policy="burst")
    clock.start()
    for k in range(50):
        if k == 10:
            time.sleep(0.005)  # one long step: the steps after it are not shifted
        assert clock.wait_until(k + 1) == k + 1
    wall = time.monotonic_ns() - clock._t0  # from the clock's own t0: step 50's deadline
    st = clock.stats()
    assert set(st) >= {"lateness_us", "overruns", "lost_steps"}
    assert set(st["lateness_us"]) == {"p50", "p99", "max"}
    assert st["overruns"] >= 1
    # the step after the 5 ms one starts >= 3 ms past its deadline t0 + 11 * 2 ms: the
    # deadline was not shifted by the late step (only lower bounds: a busy box adds, never
    # takes away)
    assert clock.lateness[11] >= 3_000_000
    assert wall >= 0.1e9
    assert st["overrun_policy"] == "burst" and st["skipped_steps"] == 0


def test_skip_runs_the_current_slot_next_and_counts_the_skipped_ones_lost():
    """The ``skip`` policy (the default): after a 5 ms step of a 2 ms period, slot 11's whole
    period (22-24 ms) has passed before step 10 (started at 20 ms or later) ends, so it is
    not run; the next step runs in a later slot, the deadlines after it still absolute."""
    clock = RealtimeClock(2_000_000, 50, overrun_limit=1000, quiet=True)
    stats = ClockStats(clock)
    clock.start()
    ran, logged = [], []
    k = 0
    while k < 50:
        ran.append(k)
        logged.append(stats.step(k * 2_000_000, 2_000_000, np.zeros(0)).copy())
        if k == 10:
            time.sleep(0.005)
        k = clock.wait_until(k + 1)
    wall = time.monotonic_ns() - clock._t0
    st = clock.stats()
    after = ran[ran.index(10) + 1]
    assert 11 not in ran and after >= 12 and ran == sorted(set(ran)) and k == 50
    assert clock.skipped[after] == after - 11 == logged[ran.index(after)][3]
    assert st["overrun_policy"] == "skip" and st["skipped_steps"] >= after - 11
    assert len(ran) + st["skipped_steps"] == 50  # every slot ran or was skipped
    late = clock.lateness[ran[1:]]
    assert st["lost_steps"] == st["skipped_steps"] + np.count_nonzero(late >= 2_000_000)
    assert wall >= 0.1e9  # the run still ends at the last slot's deadline
    # the clock component's ``skipped`` accounts for every skipped slot (the wait after the
    # last step has no slot left to skip)
    assert sum(int(x[3]) for x in logged) == st["skipped_steps"]


@pytest.mark.parametrize("policy", ["burst", "skip"])
def test_consecutive_overruns_stop_the_run_as_a_fault(policy):
    """Steps of 1.5 ms in a 1 ms period: each overruns, under either policy (skipping
    slots does not hide a loop that cannot keep up)."""
    clock = RealtimeClock(1_000_000, 100, overrun_limit=3, quiet=True, policy=policy)
    clock.start()
    k = 0
    with pytest.raises(ComponentError, match="3 consecutive overruns") as e:
        while k < 100:
            time.sleep(0.0015)
            k = clock.wait_until(k + 1)
    assert e.value.kind == "overrun" and clock.overruns == 3
    if policy == "burst":
        assert clock.steps == 3
    clock.stats()


def test_an_unknown_overrun_policy_is_refused():
    with pytest.raises(ValueError, match="catch-up"):
        RealtimeClock(1_000_000, 10, policy="catch-up")


def test_clock_component_reports_the_last_step():
    clock = RealtimeClock(1_000_000, 10, quiet=True)
    c = ClockStats(clock)
    assert c.inputs == () and len(c.start(0)) == len(c.outputs) == 4
    clock.start()
    clock.wait_until(1)
    y = c.step(0, 1_000_000, np.zeros(0))
    assert y[0] >= 0 and y[1] >= 0 and y[2] == clock.overruns and y[3] == clock.skipped[1]
    clock.stats()


class _Rec:
    def __init__(self):
        self.calls = []

    def on_start(self, system, info, bus):
        self.calls.append(("start", bus[0]))

    def on_step(self, k, t_ns, bus):
        self.calls.append(("step", k, bus[0]))

    def on_event(self, event):
        self.calls.append(("event", event))

    def on_stop(self, summary):
        self.calls.append(("stop", summary))


def test_queued_observer_keeps_order_and_copies_the_bus():
    inner = _Rec()
    q = QueuedObserver(inner)
    bus = np.zeros(2)
    q.on_start(None, None, bus)
    for k in range(1000):
        bus[0] = k  # the loop reuses its bus: the writer must see each step's values
        q.on_step(k, k, bus)
        if k == 500:
            q.on_event("e")
    q.on_stop({"ok": 1})
    steps = [c for c in inner.calls if c[0] == "step"]
    assert [c[2] for c in steps] == list(range(1000))
    assert inner.calls[0] == ("start", 0.0) and inner.calls[-1] == ("stop", {"ok": 1})
    assert inner.calls.index(("event", "e")) == 502


def test_queued_observer_runs_on_stop_after_a_failure():
    class Bad(_Rec):
        def on_step(self, k, t_ns, bus):
            raise OSError("disk full")

    inner = Bad()
    q = QueuedObserver(inner)
    q.on_step(0, 0, np.zeros(1))
    with pytest.raises(OSError, match="disk full"):
        q.on_stop({})
    assert inner.calls[-1] == ("stop", {})


def test_the_log_writer_waits_outside_the_run_loops_window():
    """Between clock.start() and the end of the run the loop holds the quiet window while
    it steps; the writer thread formats a queued step only once the loop lets go."""
    released = []
    seen = []

    class Probe(_Rec):
        def on_step(self, k, t_ns, bus):
            seen.append(bool(released))

    clock = RealtimeClock(1_000_000, 10, quiet=True)
    q = QueuedObserver(Probe())
    q.wait_s = 600.0  # no fallback within the test (a loaded box may pause it for 50 ms)
    clock.start()
    q.on_step(0, 0, np.zeros(1))  # the loop is inside its window: the writer must wait
    released.append(True)
    clock.stats()  # the run is over: the window is left
    q.on_stop({})
    assert seen == [True]


def test_gc_is_off_during_the_run_and_restored_after():
    import gc

    assert gc.isenabled()
    clock = RealtimeClock(1_000_000, 10, quiet=True)
    clock.start()
    try:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    finally:
        st = clock.stats()
    assert gc.isenabled() and gc.get_freeze_count() == 0 and st["gc_stopped"]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to pin to one")
def test_pinning_to_a_cpu_is_undone():
    before = os.sched_getaffinity(0)
    state = enter_realtime(lock_memory=False, warn=lambda m: None, cpu=-1)
    try:
        assert os.sched_getaffinity(0) == {state.cpu} and state.cpu == max(before)
    finally:
        leave_realtime(state)
    assert os.sched_getaffinity(0) == before


def test_the_log_writer_goes_on_if_the_window_is_never_left():
    """A clock that is never stopped (a bug, or an overrun streak) holds the window: after
    ``wait_s`` per item the writer works anyway, so the log is still complete."""
    inner = _Rec()
    clock = RealtimeClock(1_000_000, 10, quiet=True)
    q = QueuedObserver(inner)
    q.wait_s = 0.001
    clock.start()
    try:
        for k in range(3):
            q.on_step(k, k, np.zeros(1))
        q.on_stop({})
    finally:
        clock.stats()
    assert [c[1] for c in inner.calls if c[0] == "step"] == [0, 1, 2]
