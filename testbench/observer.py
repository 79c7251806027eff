"""Observers watch a run: an in-memory recorder (criteria, tests), the MCAP logger, a live view.

Call sequence, driven by :mod:`testbench.runner`::

    obs.on_start(system, info, bus)     # once, before step 0; bus holds the outputs at t0
    obs.on_step(k, t_ns, bus)           # after each step k; t_ns = (k+1)*dt_ns, the bus at t_ns
                                        # (real time, ``skip`` policy: k may jump past slots
                                        # the clock skipped; testbench/realtime.py)
    obs.on_event(event)                 # any time: disturbance edges, criteria, faults
    obs.on_stop(summary)                # once, from a ``finally``: on every exit path

``bus`` is the live bus array: copy what you keep. ``on_step`` runs at every step and must be
cheap. Observers must not raise from ``on_stop``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .system import System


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


class Recorder:
    """Keeps every bus sample in memory (preallocated), for criteria and tests."""

    def __init__(self, capacity: int | None = None):
        self._capacity = capacity
        self.t_ns = np.zeros(0, dtype=np.int64)  # empty until on_start (a start that failed)
        self._n = 0
        self.events: list[Event] = []
        self.summary: dict[str, Any] | None = None

    def on_start(self, system: System, info: RunInfo, bus: np.ndarray) -> None:
        self.system = system
        n = self._capacity or (info.stop_ns // info.dt_ns) + 1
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
