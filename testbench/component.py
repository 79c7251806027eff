"""The one protocol every part of a co-simulation implements: FMU, controller, HIL device.

Call sequence, driven only by :mod:`testbench.algorithm` and :mod:`testbench.runner`::

    y0 = c.start(t0_ns)                 # once; returns outputs at t0
    y  = c.step(t_ns, dt_ns, u)         # k = 0, 1, ...: advance over [t, t+dt) (in real
                                        # time a late run may skip slots: t jumps ahead)
    c.safe_stop()                       # on every exit path, may be called more than once
    c.close()                           # once, last

``u`` and the returned ``y`` are float64 arrays ordered like ``inputs`` and ``outputs``
(SI units). In Gauss-Seidel order a component sees the outputs its predecessors produced in
the same step: a discrete controller samples ``u`` at ``t`` and returns the command it holds
over the step; a plant integrates over the step with ``u`` held and returns its state at
``t + dt``. The returned array may be reused by the component on the next call: the caller
copies it onto the bus.

An exception from ``start`` or ``step`` is a fault of that component: the run loop stops
every component safely, logs the fault and exits with the error's exit code
(:class:`~testbench.errors.ComponentError` 3, :class:`~testbench.errors.LinkError` 4; any
other exception is wrapped as a ComponentError). ``safe_stop`` must never raise: for a
device it commands zero torque and disables the drive.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Component(Protocol):
    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def start(self, t0_ns: int) -> np.ndarray: ...

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray: ...

    def safe_stop(self) -> None: ...

    def close(self) -> None: ...


class FunctionComponent:
    """A component built from plain functions: for tests and small glue blocks.

    ``fn(t_s, u) -> y`` is called every step; ``y0`` is the output before the first step.
    """

    def __init__(self, name, inputs, outputs, fn, y0=None):
        self.name = name
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self._fn = fn
        self._y0 = np.zeros(len(self.outputs)) if y0 is None else np.asarray(y0, float)
        self.stopped = 0
        self.closed = False

    def start(self, t0_ns: int) -> np.ndarray:
        return self._y0.copy()

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        return np.asarray(self._fn(t_ns * 1e-9, u), dtype=float)

    def safe_stop(self) -> None:
        self.stopped += 1

    def close(self) -> None:
        self.closed = True
