"""The run loop, with its single fault path.

    start every component -> observers.on_start -> for k: externals, edge events,
    algorithm.step(k), clock, observers.on_step
    (compiled, testbench/native.py, when the clock never waits: for each block of steps up
    to the next edge, at most native.BLOCK_STEPS: the stop check, edge events, the block in
    native code, observers.on_block; a fault inside a block is raised after the observers
    have the steps before it, so the log and the step count agree as on the Python path; an
    observer failing on a block counts the run's steps up to that block's start; after the
    last block, observers.sync where they have it: the MCAP logger's writer thread has
    written everything, or its error is the run's fault)
    (k is the slot: a real-time clock with the ``skip`` overrun policy may return a later
    slot than k+1 after a late step; the slots between are not run and not logged)
    except anything -> the fault (kind, component, step, t, message)
    finally -> safe_stop() on every component -> fault event -> criteria events ->
               observers.on_stop (the MCAP log is finished) -> components closed

Whatever happens inside, ``run`` returns a :class:`RunResult`; it never raises for a fault
in a component, an observer or an interrupt.
"""

from __future__ import annotations

import logging
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .algorithm import Algorithm, as_slice
from .errors import EXIT_CRITERIA, EXIT_PASSED, BenchError, Interrupted
from .native import block_end
from .observer import Event, Observer, Recorder, RunInfo, on_block

_log = logging.getLogger(__name__)

Evaluate = Callable[[Recorder, bool], list]  # (recorder, faulted) -> CriterionResults


class Clock:
    """Simulation clock: never waits. A real-time clock (HIL) implements the same methods.

    ``wait_until(k)`` waits for step k's deadline and returns the step to run next: k, or a
    later one when the clock skips slots it has missed (testbench/realtime.py)."""

    realtime = False

    def start(self) -> None:
        pass

    def wait_until(self, k: int) -> int:
        return k

    def stats(self) -> dict | None:
        return None


@dataclass
class RunResult:
    outcome: str
    exit_code: int
    steps: int
    sim_time_s: float
    wall_s: float
    fault: dict[str, Any] | None
    criteria: list = field(default_factory=list)
    recorder: Recorder | None = None
    realtime: dict | None = None

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_s if self.wall_s > 0 else float("inf")


def run(algorithm: Algorithm, n_steps: int, info: RunInfo, observers: Sequence[Observer] = (),
        externals: np.ndarray | None = None, edges: Sequence[tuple[int, Event]] = (),
        evaluate: Evaluate | None = None, clock: Clock | None = None) -> RunResult:
    """Run ``n_steps`` steps. ``externals[k]`` is written to the external inputs before
    step k; ``edges`` are (k, event) pairs emitted before step k (or, when the clock skipped
    step k, before the first step after it). The result's ``steps`` counts slots, run or
    skipped: ``steps * dt`` is the time the run covered."""
    system = algorithm.system
    dt_ns = algorithm.dt_ns
    clock = clock or Clock()
    recorder = Recorder()
    observers = [recorder, *observers]
    bus = system.new_bus()
    ext_idx = as_slice(system.external_idx)
    has_ext = externals is not None and len(system.external_idx) > 0
    edges = sorted(edges, key=lambda e: e[0])
    k = -1
    done = 0
    fault: BenchError | None = None
    started: list[Observer] = []
    wall0 = time.perf_counter()
    stop_requested: list[int] = []  # signals noted by the handler, acted on between steps
    previous_handlers = _install_handlers(stop_requested)
    try:
        if has_ext:
            bus[ext_idx] = externals[0]
        algorithm.start(bus, 0)
        for obs in observers:
            obs.on_start(system, info, bus)
            started.append(obs)
        emit = [o.on_event for o in observers]
        on_step = [o.on_step for o in observers]
        step = algorithm.step
        ei, n_edges = 0, len(edges)
        next_edge = edges[0][0] if edges else -1
        clock.start()
        k = 0
        engine = algorithm.native_engine(bus) if type(clock) is Clock else None
        if engine is not None:  # compiled blocks: observers, edges and signals between them
            while k < n_steps:
                if stop_requested:
                    raise KeyboardInterrupt
                while 0 <= next_edge <= k:
                    for f in emit:
                        f(edges[ei][1])
                    ei += 1
                    next_edge = edges[ei][0] if ei < n_edges else -1
                k1 = block_end(externals if has_ext else None, k,
                               min(n_steps, next_edge) if next_edge > k else n_steps)
                n, exc = engine.run(k, k1, externals)
                if n:
                    t_ns = np.arange(k + 1, k + n + 1, dtype=np.int64) * dt_ns
                    rows = engine.rows[:n]
                    for o in observers:
                        on_block(o, k, t_ns, rows)
                done = k = k + n
                if exc is not None:
                    raise exc
            for o in observers:  # a writer thread's last blocks: its failure is a fault
                sync = getattr(o, "sync", None)
                if sync is not None:
                    sync()
        while k < n_steps:
            if stop_requested:  # a signal came in: stop before step k, the log is whole
                raise KeyboardInterrupt
            if has_ext:
                bus[ext_idx] = externals[k]
            while 0 <= next_edge <= k:
                for f in emit:
                    f(edges[ei][1])
                ei += 1
                next_edge = edges[ei][0] if ei < n_edges else -1
            step(k, bus)
            k_next = clock.wait_until(k + 1)
            t_ns = (k + 1) * dt_ns
            for f in on_step:
                f(k, t_ns, bus)
            done = k = min(k_next, n_steps)
    except KeyboardInterrupt:
        fault = Interrupted("interrupted (Ctrl-C or SIGTERM)")
    except BaseException as e:  # noqa: BLE001 - the single fault path takes everything
        fault = algorithm.wrap(e)
    finally:
        stop_requested.append(0)  # from here a signal is only noted: the log must be finished
        for c in system.components:
            try:
                c.safe_stop()
            except BaseException:  # noqa: BLE001 - safe_stop must not stop the others
                pass
        wall = time.perf_counter() - wall0
        fault_info = None
        if fault is not None:
            step_k = max(k, 0)
            fault_info = {
                "kind": getattr(fault, "kind", fault.outcome),
                "component": getattr(fault, "component", None),
                "step": step_k,
                "t": step_k * dt_ns * 1e-9,
                "message": str(fault),
            }
            for obs in observers:  # a fault before the first sample: the run's description
                describe = getattr(obs, "on_start_failed", None)
                if obs not in started and describe is not None:
                    try:
                        describe(system, info)
                    except BaseException as e:  # noqa: BLE001 - must not lose the fault
                        print(f"observer {type(obs).__name__}: {e}", file=sys.stderr)
            # every observer, started or not: a fault in start() still gets its log file
            _emit(observers, Event(step_k * dt_ns, "fault",
                                   fault_info["component"] or "master", str(fault),
                                   dict(fault_info)))
        results = []
        evaluated = True
        if evaluate is not None and recorder in started:
            try:
                results = evaluate(recorder, fault is not None)
            except BaseException as e:  # noqa: BLE001 - a criterion bug must not lose the log
                _log.error("criteria evaluation failed: %s", e)
                evaluated = False  # criteria that could not be checked have not passed
            for r in results:
                _emit(started, Event(done * dt_ns, "criterion", "scenario", r.message or r.name,
                                     r.to_json()))
        if fault is not None:
            outcome, code = fault.outcome, fault.exit_code
        elif evaluated and all(r.passed for r in results):
            outcome, code = "passed", EXIT_PASSED
        else:
            outcome, code = "criteria_failed", EXIT_CRITERIA
        realtime = _realtime_stats(clock, system.components)
        result = RunResult(outcome, code, done, done * dt_ns * 1e-9, wall, fault_info, results,
                           recorder, realtime)
        summary = {"outcome": outcome, "exit_code": code, "steps": done,
                   "sim_time_s": result.sim_time_s, "fault": fault_info,
                   "criteria": [r.to_json() for r in results]}
        if realtime is not None:  # into the log's run_end event and result metadata too
            summary["realtime"] = realtime
        for obs in observers:  # on every exit path (McapLogger opens its file if need be)
            try:
                obs.on_stop(summary)
            except BaseException as e:  # noqa: BLE001
                _log.error("observer %s failed to stop: %s", type(obs).__name__, e)
        for c in system.components:
            try:
                c.close()
            except BaseException as e:  # noqa: BLE001
                _log.error("closing %s failed: %s", c.name, e)
        _restore_handlers(previous_handlers)
    return result


def _realtime_stats(clock: Clock, components: Sequence) -> dict | None:
    """The clock's ``realtime`` object, with ``links``: each component that reports link
    figures (``realtime_stats()``, e.g. the HIL plant's round trip) under its name."""
    try:
        stats = clock.stats()
    except BaseException as e:  # noqa: BLE001 - statistics must not lose the log
        _log.error("real-time statistics failed: %s", e)
        return None
    if stats is None:
        return None
    for c in components:
        fn = getattr(c, "realtime_stats", None)
        if fn is not None:
            try:
                stats.setdefault("links", {})[c.name] = fn()
            except BaseException as e:  # noqa: BLE001
                _log.error("%s: link statistics failed: %s", c.name, e)
    return stats


def _emit(observers: Sequence[Observer], event: Event) -> None:
    for obs in observers:
        try:
            obs.on_event(event)
        except BaseException as e:  # noqa: BLE001
            _log.error("observer %s lost an event: %s", type(obs).__name__, e)


def _install_handlers(stop_requested: list[int]) -> dict:
    """SIGINT and SIGTERM take one path (exit 130), when we are the main thread.

    The first signal is only noted; the loop raises KeyboardInterrupt before the next step
    starts, so the bus, the log and the step count agree (an interrupt raised inside an
    observer could tear an MCAP record or log a step the count leaves out). A second signal
    raises at once, for a component that hangs (in its start or a step), but not once the
    run is stopping (``0`` in ``stop_requested``): then the log is being finished, and every
    signal is only noted, until the handlers are restored as ``run`` returns.
    """
    def handler(signum, frame):
        if stop_requested and 0 not in stop_requested:
            raise KeyboardInterrupt
        stop_requested.append(signum)

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread
            pass
    return previous


def _restore_handlers(previous: dict) -> None:
    for sig, handler in previous.items():
        try:
            signal.signal(sig, handler)
        except (ValueError, TypeError):
            pass


__all__ = ["Clock", "RunResult", "run"]
