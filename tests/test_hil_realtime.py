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


def test_consecutive_skipped_periods_stop_the_run_as_a_fault():
    """``skip_limit = 3``: one step of 10 ms in a 2 ms period leaves at least 4 periods
    wholly passed (a busy machine only adds), all skipped at once: the clock stops the run
    (kind ``skip_limit``) rather than go on after that long without control."""
    clock = RealtimeClock(2_000_000, 100, overrun_limit=1000, quiet=True, skip_limit=3)
    clock.start()
    k = 0
    with pytest.raises(ComponentError, match=r"consecutive periods of 2 ms skipped.*"
                       r"skip_limit = 3") as e:
        while k < 100:
            if k == 5:
                time.sleep(0.010)
            k = clock.wait_until(k + 1)
    assert e.value.kind == "skip_limit" and clock.skipped_steps >= 4
    clock.stats()


def _cal(late_us, fifo=True):
    from testbench.realtime_host import Calibration

    return Calibration(1000.0, np.asarray(late_us, float), fifo, fifo, rt_kernel=fifo)


def test_the_host_profile_follows_the_calibration():
    """Synthetic calibrations (no timing): a PREEMPT_RT kernel, SCHED_FIFO, no wake-up a period
    late and the latest within strict max_lateness_us + spin is a real-time host (strict
    limits); a 2 ms wake-up, or no SCHED_FIFO / PREEMPT_RT, is not (shared limits);
    ``realtime.host`` forces either. What the calibration held is said per criterion, with the
    expected lost steps at the calibration's rate."""
    from testbench.criteria_realtime import RealtimeLimits
    from testbench.realtime_host import choose

    strict = RealtimeLimits(10, 20, 0, 500.0, 0)
    shared = RealtimeLimits(200, 100, 0, 1000.0, None)
    quiet = [40.0] * 299 + [450.0]
    loaded = [40.0] * 297 + [2000.0, 1500.0, 900.0]
    c = choose("auto", _cal(quiet), strict, shared, spin_us=100, n_steps=3000)
    assert c.profile == "strict" and c.realtime and c.limits == strict
    assert c.can_hold == {"max_lost_steps": True, "max_lateness_us": True, "max_overruns": True}
    c = choose("auto", _cal(quiet, fifo=False), strict, shared, 100, 3000)
    assert c.profile == "shared" and not c.realtime
    c = choose("auto", _cal(loaded), strict, shared, 100, 3000, watchdog_ms=2.0)
    assert c.profile == "shared" and c.limits == shared
    # 2 of 300 wake-ups a period late: ~20 lost steps in 3000; a step starting 1900 µs late
    assert c.can_hold == {"max_lost_steps": False, "max_lateness_us": False}
    text = "\n".join(c.lines)
    assert "2 of 300 wake-ups were a whole period late" in text and "~20 lost steps" in text
    assert "max 2000 µs" in text and "up to 1900 µs late" in text
    assert "link.host_watchdog_ms = 2: at risk" in text and "[realtime.shared]" in text
    assert choose("realtime", _cal(loaded), strict, shared, 100, 3000).profile == "strict"
    assert choose("shared", _cal(quiet), strict, shared, 100, 3000).profile == "shared"


def test_calibration_measures_wakeups_to_absolute_deadlines():
    from testbench.realtime_host import calibrate

    cal = calibrate(1_000_000, 0.05, sched_fifo=False, mlockall=False)
    assert cal.late_us.size == 50 and np.all(cal.late_us >= 0)  # never woken before time
    j = cal.to_json()
    assert j["wakeups"] == 50 and j["late_periods"] == int(np.sum(cal.late_us >= 1000))


def test_realtime_criteria_judge_the_clock_figures():
    from testbench.criteria_realtime import RealtimeLimits, evaluate_realtime

    figures = {"lost_steps": 81, "skipped_steps": 78, "overruns": 39,
               "lateness_us": {"p50": 3.0, "p99": 420.0, "max": 950.0}, "steps": 20000}
    res = {r.name: r for r in evaluate_realtime(RealtimeLimits(10, 20, 0, 500.0, 0), figures,
                                                "leg.toml")}
    assert [r.passed for r in res.values()] == [False, False, False]
    assert res["max_lost_steps"].value == 81 and res["max_lost_steps"].limit == 0
    assert "lost 81 steps of 20000 (78 skipped, 3 started a whole period late)" in \
        res["max_lost_steps"].message
    assert res["max_lateness_us"].value == 950.0 and res["max_overruns"].value == 39
    # the user says 100 lost steps may be, and does not judge overruns: those pass
    res = evaluate_realtime(RealtimeLimits(10, 20, 100, 1000.0, None), figures)
    assert [(r.name, r.passed) for r in res] == [("max_lost_steps", True),
                                                 ("max_lateness_us", True)]


@pytest.fixture(scope="module")
def controllers(fmu_path):
    """The shipped LQR (leg_settle) and μ controller (leg_mu_settle), as a HIL run builds
    them (1 kHz, θ1o = 90°)."""
    from rigs.leg.assemble import assemble
    from testbench.scenario import load_scenario

    fmu_path("Leg")
    return {name: assemble(load_scenario(f"scenarios/{name}_settle.toml", [])).system
            .component("controller") for name in ("leg", "leg_mu")}


@pytest.mark.parametrize("name", ["leg", "leg_mu"])
def test_a_controller_is_stepped_over_the_periods_a_skip_jumps(controllers, name):
    """The leg moving at a steady 1 mrad/s in θ1 and −4.7 mrad/s in θ2 from its equilibrium
    (along the equilibrium family, -4.7:1), read every 1 ms for 100 ms; then a stall: the next
    reading comes 50 periods later. Stepped once there, as before, the controller reads the gap's
    motion as one period's; the GapStepper steps it over the 49 missed periods on measurements
    interpolated between the two readings, which for this linear motion are the readings it
    missed, so its command after the gap is the one of a controller that saw every period, to
    rounding: the gains are ~1e4 N·m/rad, the interpolated angles differ from the ramp by
    ~1e-16 rad, so 1e-9 N·m."""
    from testbench.realtime_gap import GapStepper

    ctl = controllers[name]
    th0 = np.array([np.pi / 2, -0.054781])  # at rest: the equilibrium (θ2o = -3.1387°)
    v = np.array([1e-3, -4.7e-3])
    dt = 1_000_000

    def y(k):
        return th0 + v * k * 1e-3

    def run(c, ks):
        c.start(0)
        out = None
        for k in ks:
            out = float(c.step(k * dt, dt, y(k))[0])
        return out

    every = run(ctl, range(151))
    gapped = list(range(101)) + [150]
    stepped = run(GapStepper(ctl), gapped)
    once = run(ctl, gapped)
    assert stepped == pytest.approx(every, abs=1e-9)
    g = GapStepper(ctl)
    run(g, gapped)
    assert g.replayed == 49 and g.gaps == 1
    print(f"{name}: after the gap {stepped:.4f} N·m (every period {every:.4f}; stepped once "
          f"{once:.4f})")
    # the flaw this removes: stepped once, the command is off by 2.2 N·m (LQR: 4.20 against
    # 6.37) and 2.7 N·m (μ: 3.57 against 0.87), computed here; the test asks for 1 N·m
    assert abs(once - every) > 1.0, (once, every)
