"""The run loop's single fault path, with mock components and the real MCAP logger.

Every log is read back through the real reader (``mcap.reader.make_reader`` for the footer,
summary and per-channel counts; ``testbench.log.logread.read_log`` for the content). Oracles:
DESIGN.md's fault path (any fault -> safe_stop on every component -> the fault is logged ->
the MCAP file is finished -> components are closed), the exit codes of CLI.md, and the
logger's promise (testbench/log/mcap_log.py): one message per component channel at t0 and one
per completed step, log_time = t_ns. All counts and times are exact integers.
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
from mcap.reader import make_reader

from testbench.algorithm import Algorithm
from testbench.component import FunctionComponent
from testbench.criteria import CriterionResult
from testbench.errors import (EXIT_CRITERIA, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_LINK,
                              EXIT_PASSED, ComponentError, LinkError)
from testbench.log.logread import read_log
from testbench.log.mcap_log import McapLogger
from testbench.observer import Event, RunInfo
from testbench.runner import run
from testbench.system import System

DT_NS = 1_000_000
N = 100
K = 37  # the step at which things go wrong


class Traced(FunctionComponent):
    """A FunctionComponent that writes its lifecycle calls into a shared trace."""

    def __init__(self, trace, *a, **kw):
        super().__init__(*a, **kw)
        self.trace = trace

    def safe_stop(self):
        super().safe_stop()
        self.trace.append(f"safe_stop:{self.name}")

    def close(self):
        super().close()
        self.trace.append(f"close:{self.name}")


class TraceObserver:
    def __init__(self, trace):
        self.trace = trace

    def on_start(self, system, info, bus):
        self.trace.append("on_start")

    def on_step(self, k, t_ns, bus):
        pass

    def on_event(self, event):
        self.trace.append(f"event:{event.kind}")

    def on_stop(self, summary):
        self.trace.append("on_stop")


def leg(controller_fn, trace=None):
    """controller (theta -> tau) then plant (tau, d -> theta); a damped integrator."""
    trace = [] if trace is None else trace
    state = {"theta": 0.1}

    def plant_fn(t, u):
        tau, d = u
        state["theta"] += 1e-3 * (tau + d)
        return [state["theta"]]

    ctl = Traced(trace, "controller", ["theta"], ["tau"], controller_fn)
    plant = Traced(trace, "plant", ["tau", "d"], ["theta"], plant_fn, y0=[0.1])
    system = System([ctl, plant], ["plant.theta -> controller.theta",
                                   "controller.tau -> plant.tau"], externals=["plant.d"])
    return system, ctl, plant


def raising_at(k_fault, exc):
    calls = [0]

    def fn(t, u):
        if calls[0] == k_fault:
            raise exc
        calls[0] += 1
        return [-2.0 * u[0]]

    return fn


def info(n=N):
    return RunInfo("scenarios/unit.toml", DT_NS, n * DT_NS, {"git_revision": "test"},
                   (("unit.toml", b"[run]\n"),))


def summary_counts(path):
    """(footer present, {topic: message count}) from the file's summary section."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {summary.channels[cid].topic: n
                  for cid, n in summary.statistics.channel_message_counts.items()}
        f.seek(-8, os.SEEK_END)
        magic_at_end = f.read() == b"\x89MCAP0\r\n"
    return magic_at_end, counts


def check_complete_log(path, completed_steps):
    footer, counts = summary_counts(path)
    assert footer
    log = read_log(path)
    assert log.complete and log.error == ""
    for name in ("controller", "plant"):
        assert counts[f"/{name}"] == completed_steps + 1  # t0 + one per completed step
        assert log.channels[name].t_ns.tolist() == [k * DT_NS
                                                    for k in range(completed_steps + 1)]
    assert log.metadata["run"]["git_revision"] == "test"
    assert log.attachments == {"unit.toml": b"[run]\n"}
    return log


# ------------------------------------------------------------------ component fault
def test_controller_exception_takes_the_single_fault_path(tmp_path):
    trace = []
    system, ctl, plant = leg(raising_at(K, RuntimeError("sensor glitch")), trace)
    path = tmp_path / "fault.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path), TraceObserver(trace)],
              externals=np.zeros((N, 1)))
    assert (res.outcome, res.exit_code) == ("fault", EXIT_FAULT)
    assert res.fault == {"kind": "component_fault", "component": "controller", "step": K,
                         "t": K * DT_NS * 1e-9, "message": "controller: RuntimeError: sensor glitch"}
    assert res.steps == K and res.sim_time_s == K * DT_NS * 1e-9
    assert ctl.stopped == 1 and plant.stopped == 1
    assert ctl.closed and plant.closed
    # the order DESIGN.md promises: safe stop, then the fault logged, the log finished, close
    assert trace == ["on_start", "safe_stop:controller", "safe_stop:plant", "event:fault",
                     "on_stop", "close:controller", "close:plant"]

    log = check_complete_log(path, K)
    faults = [e for e in log.events if e.kind == "fault"]
    assert len(faults) == 1
    (f,) = faults
    assert (f.t_ns, f.source, f.message) == (K * DT_NS, "controller",
                                             "controller: RuntimeError: sensor glitch")
    assert f.data == res.fault
    (end,) = [e for e in log.events if e.kind == "run_end"]
    assert end.data["outcome"] == "fault" and end.data["steps"] == K
    assert log.metadata["result"]["outcome"] == "fault"
    assert log.metadata["result"]["exit_code"] == "3"
    # the plant's state at the fault is in the log: the bus after the last completed step
    assert log["plant.theta"][-1] == res.recorder["plant.theta"][-1]


def test_typed_errors_keep_their_kind_and_exit_code(tmp_path):
    system, _, _ = leg(raising_at(3, LinkError("controller", "no reading in 5 ms")))
    res = run(Algorithm(system, DT_NS), 10, info(10), [McapLogger(tmp_path / "l.mcap")],
              externals=np.zeros((10, 1)))
    assert (res.outcome, res.exit_code) == ("link_lost", EXIT_LINK)
    assert res.fault["kind"] == "link_lost" and res.fault["component"] == "controller"
    assert res.fault["message"] == "controller: no reading in 5 ms"
    check_complete_log(tmp_path / "l.mcap", 3)


def test_fault_in_start_still_writes_a_finished_log(tmp_path):
    class BadStart(Traced):
        def start(self, t0_ns):
            raise ComponentError(self.name, "initialisation failed: no license")

    trace = []
    ctl = Traced(trace, "controller", ["theta"], ["tau"], lambda t, u: [0.0])
    plant = BadStart(trace, "plant", ["tau"], ["theta"], lambda t, u: [0.0])
    system = System([ctl, plant], ["plant.theta -> controller.theta",
                                   "controller.tau -> plant.tau"])
    path = tmp_path / "start.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path)])
    assert (res.outcome, res.exit_code, res.steps) == ("fault", EXIT_FAULT, 0)
    assert res.fault["component"] == "plant" and res.fault["step"] == 0
    assert trace == ["safe_stop:controller", "safe_stop:plant", "close:controller",
                     "close:plant"]
    footer, counts = summary_counts(path)
    # the run's channels are described (McapLogger.on_start_failed) but hold no sample
    assert footer and counts == {"/events": 2, "/controller": 0, "/plant": 0}
    log = read_log(path)
    assert "run" in log.metadata and "result" in log.metadata
    assert [e.kind for e in log.events] == ["fault", "run_end"]
    assert log.events[0].message == "plant: initialisation failed: no license"


def test_a_failing_safe_stop_or_close_does_not_stop_the_others(tmp_path, caplog):
    trace = []

    class Rude(Traced):
        def safe_stop(self):
            super().safe_stop()
            raise OSError("drive gone")

        def close(self):
            super().close()
            raise OSError("port gone")

    ctl = Rude(trace, "controller", ["theta"], ["tau"], raising_at(2, ValueError("x")))
    plant = Traced(trace, "plant", ["tau"], ["theta"], lambda t, u: [0.0])
    system = System([ctl, plant], ["plant.theta -> controller.theta",
                                   "controller.tau -> plant.tau"])
    res = run(Algorithm(system, DT_NS), 10, info(10), [McapLogger(tmp_path / "r.mcap")])
    assert res.exit_code == EXIT_FAULT and res.fault["message"] == "controller: ValueError: x"
    assert plant.stopped == 1 and plant.closed
    assert "closing controller failed: port gone" in caplog.text  # logged as an error
    check_complete_log(tmp_path / "r.mcap", 2)


def test_observer_failure_is_a_fault_and_the_log_is_still_finished(tmp_path):
    class DiskFull(TraceObserver):
        def on_step(self, k, t_ns, bus):
            if k == 5:
                raise OSError(28, "No space left on device")

    system, ctl, plant = leg(lambda t, u: [0.0])
    path = tmp_path / "o.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path), DiskFull([])],
              externals=np.zeros((N, 1)))
    assert res.exit_code == EXIT_FAULT and res.fault["component"] == "master"
    assert "No space left on device" in res.fault["message"]
    assert res.steps == 5
    # the logger ran before the failing observer in step 5: that step is in the log
    footer, counts = summary_counts(path)
    assert footer and counts["/plant"] == counts["/controller"] == 7


# ------------------------------------------------------------------ interrupts
def test_keyboard_interrupt_inside_a_component(tmp_path):
    system, ctl, plant = leg(raising_at(K, KeyboardInterrupt()))
    path = tmp_path / "int.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path)],
              externals=np.zeros((N, 1)))
    assert (res.outcome, res.exit_code) == ("interrupted", EXIT_INTERRUPTED)
    assert res.fault["kind"] == "interrupted" and res.fault["step"] == K
    assert res.steps == K
    assert ctl.stopped == 1 and plant.stopped == 1 and ctl.closed and plant.closed
    log = check_complete_log(path, K)
    (f,) = [e for e in log.events if e.kind == "fault"]
    assert f.data["kind"] == "interrupted" and f.source == "master"
    assert log.metadata["result"]["outcome"] == "interrupted"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_real_signal_stops_the_run_between_steps(tmp_path, sig):
    # the signal arrives in the middle of step K; the step in progress is completed and
    # logged, and the run stops before step K+1: the log and the step count agree
    calls = [0]

    def fn(t, u):
        if calls[0] == K:
            os.kill(os.getpid(), sig)
        calls[0] += 1
        return [0.0]

    system, _, _ = leg(fn)
    before = signal.getsignal(sig)
    path = tmp_path / "sig.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path)],
              externals=np.zeros((N, 1)))
    assert signal.getsignal(sig) is before  # handlers restored
    assert (res.outcome, res.exit_code) == ("interrupted", EXIT_INTERRUPTED)
    assert res.steps == K + 1 and res.fault["step"] == K + 1
    check_complete_log(path, K + 1)


def test_a_second_signal_interrupts_the_step_at_once(tmp_path):
    calls = [0]

    def fn(t, u):  # a component that hangs: the user presses Ctrl-C twice
        if calls[0] == K:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
            raise AssertionError("not reached: the second signal raises inside the step")
        calls[0] += 1
        return [0.0]

    system, _, _ = leg(fn)
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(tmp_path / "2.mcap")],
              externals=np.zeros((N, 1)))
    assert (res.outcome, res.steps) == ("interrupted", K)
    check_complete_log(tmp_path / "2.mcap", K)


# ------------------------------------------------------------------ criteria
def crit(name, passed, value=1.0, limit=2.0):
    return CriterionResult(name, passed, value, limit, f"{name}: {value} vs {limit}")


@pytest.mark.parametrize("results, outcome, code", [
    ([crit("a", True), crit("b", True)], "passed", EXIT_PASSED),
    ([crit("a", True), crit("b", False, 3.0)], "criteria_failed", EXIT_CRITERIA),
])
def test_criteria_results_become_events_and_decide_the_exit_code(tmp_path, results, outcome,
                                                                  code):
    seen = []

    def evaluate(recorder, faulted):
        seen.append((len(recorder.t), faulted))
        return results

    system, _, _ = leg(lambda t, u: [0.0])
    path = tmp_path / "c.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path)],
              externals=np.zeros((N, 1)), evaluate=evaluate)
    assert (res.outcome, res.exit_code, res.fault) == (outcome, code, None)
    assert seen == [(N + 1, False)]
    assert res.criteria == results
    log = check_complete_log(path, N)
    events = [e for e in log.events if e.kind == "criterion"]
    assert [(e.t_ns, e.source, e.message, e.data) for e in events] == [
        (N * DT_NS, "scenario", r.message, r.to_json()) for r in results]
    assert log.metadata["result"]["outcome"] == outcome


def test_a_fault_wins_over_failed_criteria(tmp_path):
    system, _, _ = leg(raising_at(K, RuntimeError("boom")))
    faulted = []

    def evaluate(recorder, f):
        faulted.append(f)
        return [crit("no_fault", not f)]

    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(tmp_path / "f.mcap")],
              externals=np.zeros((N, 1)), evaluate=evaluate)
    assert faulted == [True]
    assert (res.outcome, res.exit_code) == ("fault", EXIT_FAULT)
    log = read_log(tmp_path / "f.mcap")
    assert [e.kind for e in log.events] == ["fault", "criterion", "run_end"]


def test_criteria_that_crash_do_not_pass(tmp_path, caplog):
    def evaluate(recorder, faulted):
        raise KeyError("plant.nope")

    system, _, _ = leg(lambda t, u: [0.0])
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(tmp_path / "e.mcap")],
              externals=np.zeros((N, 1)), evaluate=evaluate)
    assert (res.outcome, res.exit_code) == ("criteria_failed", EXIT_CRITERIA)
    assert "criteria evaluation failed: 'plant.nope'" in caplog.text  # logged as an error
    check_complete_log(tmp_path / "e.mcap", N)


# ------------------------------------------------------------------ externals and edges
def test_externals_and_edges_reach_the_bus_and_the_log(tmp_path):
    table = np.zeros((N, 1))
    table[20:30, 0] = 0.5
    edges = [(20, Event(20 * DT_NS, "disturbance_start", "d", "pulse")),
             (30, Event(30 * DT_NS, "disturbance_end", "d", "pulse"))]
    system, _, plant = leg(lambda t, u: [0.0])
    path = tmp_path / "x.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path)], externals=table,
              edges=edges)
    assert res.exit_code == EXIT_PASSED
    log = check_complete_log(path, N)
    # sample k+1 holds the input of step k: d = table[k]
    assert log.channels["plant"].inputs["d"][1:].tolist() == table[:, 0].tolist()
    assert [(e.t_ns, e.kind) for e in log.events if e.kind.startswith("disturbance")] == [
        (20 * DT_NS, "disturbance_start"), (30 * DT_NS, "disturbance_end")]


class SkippingClock:
    """A clock that skips slots 40-44 (as testbench.realtime.RealtimeClock with the
    ``skip`` policy does after a step that ran over them): wait_until(40) returns 45."""

    realtime = False

    def start(self):
        pass

    def wait_until(self, k):
        return 45 if k == 40 else k

    def stats(self):
        return None


def test_skipped_slots_are_not_run_and_the_rest_keep_their_slot_times(tmp_path):
    """Steps keep the slot's time after a skip (slot time = world time): the log has no row
    for slots 40-44, the disturbance table is read by slot, an edge at a skipped slot still
    reaches the log (before the next step run), and the run covers all N slots."""
    table = np.arange(N, dtype=float)[:, None] * 1e-3
    edges = [(42, Event(42 * DT_NS, "disturbance_start", "d", "pulse"))]
    seen = []
    system, _, _ = leg(lambda t, u: (seen.append(round(t * 1e9)), [0.0])[1])  # t in s
    path = tmp_path / "x.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path)], externals=table,
              edges=edges, clock=SkippingClock())
    ran = [k for k in range(N) if not 40 <= k <= 44]
    assert res.exit_code == EXIT_PASSED and res.steps == N and res.sim_time_s == N * 1e-3
    assert seen == [k * DT_NS for k in ran]
    log = read_log(path)
    assert log.complete
    t = log.channels["plant"].t_ns.tolist()
    assert t == [0] + [(k + 1) * DT_NS for k in ran]
    assert log.channels["plant"].inputs["d"][1:].tolist() == table[ran, 0].tolist()
    assert [(e.t_ns, e.kind) for e in log.events if e.kind.startswith("disturbance")] == [
        (42 * DT_NS, "disturbance_start")]
    assert res.recorder.t.size == len(ran) + 1


# ------------------------------------------------------------------ hardening (issue 18)
@pytest.mark.parametrize("bad, shown", [(float("nan"), "nan"), (float("inf"), "inf"),
                                        (None, "nan")], ids=["nan", "inf", "None"])
def test_a_non_finite_output_is_the_fault_of_the_component_that_produced_it(tmp_path, bad,
                                                                            shown):
    # the controller goes bad in step K; the plant, which would integrate it, is never
    # called with it: the fault names the controller, the plant's state stays finite
    seen = []

    def ctl_fn(t, u):
        return [bad] if round(t * 1e9) == K * DT_NS else [-2.0 * u[0]]

    system, ctl, plant = leg(ctl_fn)
    orig = plant._fn
    plant._fn = lambda t, u: (seen.append(u.copy()), orig(t, u))[1]
    path = tmp_path / "nf.mcap"
    res = run(Algorithm(system, DT_NS), N, info(), [McapLogger(path)])
    assert (res.outcome, res.exit_code) == ("fault", EXIT_FAULT)
    f = res.fault
    assert (f["component"], f["step"], f["kind"]) == ("controller", K, "component_fault")
    assert f["message"].startswith(f"controller: non-finite output tau = {shown} from step "
                                   f"at t = {K * DT_NS * 1e-9:.6f} s (step returned ")
    assert len(seen) == K and np.isfinite(np.array(seen)).all()
    assert ctl.stopped and plant.stopped and ctl.closed and plant.closed
    check_complete_log(path, K)


def test_huge_but_finite_outputs_are_not_a_fault():
    # far beyond any physical value, yet finite: not a fault. Two outputs of 1e308 overflow
    # the check's fast sum (to inf), and the exact isfinite test lets them through
    big = FunctionComponent("big", [], ["a", "b"], lambda t, u: [1e308, 1e308])
    with pytest.warns(RuntimeWarning, match="overflow"):  # numpy says the sum overflowed
        res = run(Algorithm(System([big]), DT_NS), 3, info(3))
    assert res.outcome == "passed"
    assert res.recorder["big.a"][1:].tolist() == [1e308] * 3


def test_a_run_too_long_to_record_is_bad_input_before_it_starts():
    from testbench.observer import MAX_RECORDING_BYTES, recording_problem

    system, ctl, _ = leg(lambda t, u: [0.0])
    per_sample = 8 * (system.size + 1)  # the bus (tau, theta, d) and the time stamp
    most = MAX_RECORDING_BYTES // per_sample - 1
    assert recording_problem(most, system.size, DT_NS) is None
    p = recording_problem(most + 1, system.size, DT_NS, "x.toml")
    assert (p.file, p.field) == ("x.toml", "run.stop_time")
    assert p.expected.startswith(f"a run of at most {most} steps")
    res = run(Algorithm(system, DT_NS), most + 1, info(most + 1))
    assert (res.outcome, res.exit_code, res.steps) == ("bad_input", 2, 0)
    assert "a run of at most" in res.fault["message"] and ctl.closed


def test_a_signal_while_the_log_is_being_finished_does_not_tear_it(tmp_path):
    # SIGTERM in the loop stops the run; a second one arrives while an observer's on_stop
    # is running (the log is being finished): it is only noted, the log stays whole
    class SignalsInStop:
        def on_start(self, system, info, bus):
            pass

        def on_step(self, k, t_ns, bus):
            if k == K:
                os.kill(os.getpid(), signal.SIGTERM)

        def on_event(self, event):
            pass

        def on_stop(self, summary):
            os.kill(os.getpid(), signal.SIGTERM)

    system, _, _ = leg(lambda t, u: [-2.0 * u[0]])
    path = tmp_path / "s.mcap"
    before = signal.getsignal(signal.SIGTERM)
    res = run(Algorithm(system, DT_NS), N, info(), [SignalsInStop(), McapLogger(path)])
    assert (res.outcome, res.exit_code, res.steps) == ("interrupted", EXIT_INTERRUPTED, K + 1)
    check_complete_log(path, K + 1)
    assert signal.getsignal(signal.SIGTERM) is before  # restored as run returned
