"""The only stepping code: fixed-step Gauss-Seidel (default) and Jacobi master algorithms.

Time is integer: step k covers [k·dt_ns, (k+1)·dt_ns). A component with rate divider m
steps only when k is a multiple of m, over m·dt_ns, and holds its outputs in between
(a 1 kHz controller over a 10 kHz plant has m = 10).

Gauss-Seidel: components step in list order and each sees the outputs its predecessors
wrote in the same step. Jacobi: every component sees the bus as it was at the start of
the step (outputs are written after all have stepped).

Every output a component writes in a step is checked where it is produced: a NaN, an
infinity or a None (which numpy stores as NaN) is a fault of that component (ComponentError,
exit 3), before any other component reads it. (``start`` may return NaN for "nothing
measured yet", as the encoder model does; a step must not.) The check is one dot product
per component per step: ``v @ 1``, the sum of its outputs, is finite unless one is NaN or
infinite (or the sum overflows 1.8e308: then the exact ``isfinite`` test decides).

``step`` is the reference; testbench/native.py runs the same plan in compiled blocks (the
default, ``engine = "native"``) with the same calls in the same order and the same checks.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import math

import numpy as np

from .errors import BenchError, ComponentError
from .system import System

AlgorithmName = Literal["gauss-seidel", "jacobi"]
EngineName = Literal["native", "python"]


def as_slice(idx: np.ndarray) -> np.ndarray | slice:
    """A run of consecutive bus indices as a slice: basic slicing is several times cheaper
    than fancy indexing on the per-step path (a component's outputs always are one run)."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class Algorithm:
    """Steps a :class:`System` over its bus. ``current`` names the component being called,
    so a fault can be attributed to it."""

    def __init__(self, system: System, dt_ns: int, kind: AlgorithmName = "gauss-seidel",
                 dividers: Mapping[str, int] | None = None, engine: EngineName = "native"):
        if dt_ns <= 0:
            raise ValueError("dt_ns must be a positive integer")
        self.system = system
        self.engine = engine  # "native": runner.run steps in blocks on testbench/native.py
        self.dt_ns = int(dt_ns)
        self.kind = kind
        dividers = dict(dividers or {})
        self._plan = [
            (c, c.step, as_slice(system.in_idx[c.name]), as_slice(system.out_idx[c.name]),
             int(dividers.get(c.name, 1)))
            for c in system.components
        ]
        self.current: str | None = None
        self._bus: np.ndarray | None = None
        self._views: list[np.ndarray] = []
        self._sum = [np.ones(len(c.outputs)) for c, *_ in self._plan]  # v @ 1 = sum(v)

    def _views_of(self, bus: np.ndarray) -> list[np.ndarray]:
        """Each component's outputs on ``bus`` (views, made once per bus)."""
        if bus is not self._bus:
            self._bus, self._views = bus, [bus[out] for _, _, _, out, _ in self._plan]
        return self._views


    def start(self, bus: np.ndarray, t0_ns: int = 0) -> None:
        """Start every component in order and write its initial outputs onto the bus."""
        for c, _, _, out_idx, _ in self._plan:
            self.current = c.name
            y0 = c.start(t0_ns)
            if y0 is None or len(y0) != len(c.outputs):
                got = "None" if y0 is None else f"{len(y0)} values"
                raise ComponentError(c.name, f"start returned {got} for "
                                     f"{len(c.outputs)} outputs")
            bus[out_idx] = y0  # NaN allowed here: "nothing measured yet" (the encoder model)
        self.current = None

    @staticmethod
    def _non_finite(c, view: np.ndarray, y, t_ns: int, call: str) -> None:
        """Raise the fault of ``c`` if an output it just wrote is not finite."""
        bad = ~np.isfinite(view)
        if not bad.any():  # the sum overflowed on finite outputs near 1.8e308
            return
        names = [f"{n} = {v!r}" for n, v, b in zip(c.outputs, view.tolist(), bad) if b]
        raise ComponentError(c.name, f"non-finite output {', '.join(names)} from {call} at "
                             f"t = {t_ns * 1e-9:.6f} s ({call} returned {_show(y)})")

    def step(self, k: int, bus: np.ndarray) -> None:
        """Advance every component from t_k to t_{k+1}."""
        t_ns = k * self.dt_ns
        dt = self.dt_ns
        isfinite = math.isfinite
        views = self._views_of(bus)
        if self.kind == "gauss-seidel":
            for (c, step, in_idx, out_idx, m), v, one in zip(self._plan, views, self._sum):
                if m == 1:
                    self.current = c.name
                    bus[out_idx] = y = step(t_ns, dt, bus[in_idx])
                elif k % m == 0:
                    self.current = c.name
                    bus[out_idx] = y = step(t_ns, dt * m, bus[in_idx])
                else:
                    continue
                if not isfinite(v @ one):
                    self._non_finite(c, v, y, t_ns, "step")
        else:
            snapshot = bus.copy()
            for (c, step, in_idx, out_idx, m), v, one in zip(self._plan, views, self._sum):
                if k % m == 0:
                    self.current = c.name
                    bus[out_idx] = y = step(t_ns, dt * m, snapshot[in_idx])
                    if not isfinite(v @ one):
                        self._non_finite(c, v, y, t_ns, "step")
        self.current = None

    def native_engine(self, bus: np.ndarray):
        """The compiled loop over this plan and ``bus`` (testbench/native.py), or None: the
        Python path (``engine = "python"``, no library, or no component it can compile)."""
        if self.engine != "native":
            return None
        from .native import Engine
        from .native_build import library

        if library() is None:
            return None
        eng = Engine(self, bus)
        return eng if eng.n_native else None

    def wrap(self, exc: BaseException) -> BenchError:
        """Turn any exception raised inside a component call into a BenchError naming it."""
        if isinstance(exc, BenchError):
            return exc
        who = self.current or "master"
        return ComponentError(who, f"{type(exc).__name__}: {exc}")


def _show(y) -> str:
    """A component's return value, short, for a fault message."""
    if y is None:
        return "None"
    text = " ".join(repr(y).split())
    return text if len(text) <= 80 else text[:77] + "..."
