"""Observers watch a run: an in-memory recorder (criteria, tests), the MCAP logger, a live view.

Call sequence, driven by :mod:`testbench.runner`::

    obs.on_start(system, info, bus)     # once, before step 0; bus holds the outputs at t0
    obs.on_step(k, t_ns, bus)           # after each step k; t_ns = (k+1)*dt_ns, the bus at t_ns
    obs.on_block(k0, t_ns, rows)        # optional, instead of on_step for many steps at once:
                                        # rows[i] (one bus per step, 2-D float64) after step
                                        # k0 + i, at t_ns[i]; call it through on_block(obs, ...)
                                        # below, which falls back to on_step per row
                                        # (real time, ``skip`` policy: k may jump past slots
                                        # the clock skipped; testbench/realtime.py)
    obs.sync()                          # optional, after the last on_block: wait for work
                                        # done beside the run (a writer thread); raise its
                                        # failure, which becomes the run's fault
    obs.on_event(event)                 # any time: disturbance edges, criteria, faults
    obs.on_stop(summary)                # once, from a ``finally``: on every exit path

``bus`` is the live bus array: copy what you keep. ``on_step`` runs at every step and must be
cheap. Observers must not raise from ``on_stop``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .errors import InputError, Problem
from .system import System

# The Recorder keeps every bus sample of a run in memory: that is what the criteria are judged
# on (a recovery looks at every sample from a disturbance's end to the next start, a peak at
# the whole run). A run whose recording would exceed this is refused before it starts, with
# the longest run that fits; the MCAP log, written as the run goes, has no such limit.
MAX_RECORDING_BYTES = 1 << 30


def recording_problem(n_steps: int, n_signals: int, dt_ns: int, file: str = "<scenario>"
                      ) -> Problem | None:
    """The bad-input problem of a run too long to record (None when it fits)."""
    per_sample = 8 * (n_signals + 1)  # the bus and the time stamp
    if (n_steps + 1) * per_sample <= MAX_RECORDING_BYTES:
        return None
    most = MAX_RECORDING_BYTES // per_sample - 1
    return Problem(file, "run.stop_time",
                   f"a run of at most {most} steps ({most * dt_ns * 1e-9:g} s at this step: "
                   f"the in-memory recording the criteria are judged on, {n_signals} signals "
                   f"at 8 bytes a sample, is limited to {MAX_RECORDING_BYTES >> 20} MiB)",
                   f"{n_steps} steps ({n_steps * dt_ns * 1e-9:g} s, "
                   f"{(n_steps + 1) * per_sample / 2**30:.3g} GiB)")


@dataclass(frozen=True)
class Event:
    """Something that happened at one instant: kind is e.g. ``disturbance_start``,
    ``disturbance_end``, ``criterion``, ``fault``, ``overrun``."""

    t_ns: int
    kind: str
    source: str
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RunInfo:
    """What an observer may want to know about the run before it starts."""

    scenario_path: str
    dt_ns: int
    stop_ns: int
    metadata: dict[str, str] = field(default_factory=dict)  # flat strings, MCAP metadata
    attachments: tuple[tuple[str, bytes], ...] = ()  # (name, bytes), e.g. the scenario file
    realtime: bool = False


class Observer(Protocol):
    def on_start(self, system: System, info: RunInfo, bus: np.ndarray) -> None: ...

    def on_step(self, k: int, t_ns: int, bus: np.ndarray) -> None: ...

    def on_event(self, event: Event) -> None: ...

    def on_stop(self, summary: dict[str, Any]) -> None: ...


def on_block(obs: Observer, k0: int, t_ns: np.ndarray, rows: np.ndarray) -> None:
    """Give ``obs`` steps k0, k0+1, ... at once: its ``on_block`` if it has one, else one
    ``on_step`` per row (the default every observer gets)."""
    block = getattr(obs, "on_block", None)
    if block is not None:
        block(k0, t_ns, rows)
        return
    step = obs.on_step
    for i, t in enumerate(t_ns.tolist()):
        step(k0 + i, t, rows[i])


class Recorder:
    """Keeps every bus sample in memory (preallocated), for criteria and tests. A run longer
    than MAX_RECORDING_BYTES allows is refused (:func:`recording_problem`)."""

    def __init__(self, capacity: int | None = None):
        self._capacity = capacity
        self.t_ns = np.zeros(0, dtype=np.int64)  # empty until on_start (a start that failed)
        self._n = 0
        self.events: list[Event] = []
        self.summary: dict[str, Any] | None = None

    def on_start(self, system: System, info: RunInfo, bus: np.ndarray) -> None:
        self.system = system
        steps = info.stop_ns // info.dt_ns
        problem = recording_problem(steps, system.size, info.dt_ns, info.scenario_path)
        if problem is not None and self._capacity is None:
            raise InputError(problem)
        n = self._capacity or steps + 1
        self.t_ns = np.zeros(n, dtype=np.int64)
        self.data = np.zeros((n, system.size))
        self._n = 0
        self._store(0, bus)

    def _store(self, t_ns: int, bus: np.ndarray) -> None:
        if self._n >= len(self.t_ns):  # a run longer than announced: grow
            self.t_ns = np.concatenate([self.t_ns, np.zeros_like(self.t_ns)])
            self.data = np.concatenate([self.data, np.zeros_like(self.data)])
        self.t_ns[self._n] = t_ns
        self.data[self._n] = bus
        self._n += 1

    def on_step(self, k: int, t_ns: int, bus: np.ndarray) -> None:
        self._store(t_ns, bus)

    def on_block(self, k0: int, t_ns: np.ndarray, rows: np.ndarray) -> None:
        n, m = self._n, len(t_ns)
        if n + m > len(self.t_ns):  # a run longer than announced: grow
            more = max(len(self.t_ns), n + m - len(self.t_ns))
            self.t_ns = np.concatenate([self.t_ns, np.zeros(more, dtype=np.int64)])
            self.data = np.concatenate([self.data, np.zeros((more, self.data.shape[1]))])
        self.t_ns[n:n + m] = t_ns
        self.data[n:n + m] = rows
        self._n = n + m

    def on_event(self, event: Event) -> None:
        self.events.append(event)

    def on_stop(self, summary: dict[str, Any]) -> None:
        self.summary = summary

    @property
    def t(self) -> np.ndarray:
        """Sample times in seconds."""
        return self.t_ns[: self._n] * 1e-9

    def __getitem__(self, signal: str) -> np.ndarray:
        return self.data[: self._n, self.system.slot[signal]]
