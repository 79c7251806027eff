"""A component's compiled block, stepped one call at a time from the Python run loop.

The real-time loop (a HIL run: its clock paces every step, its serial plant is Python) does
not run blocks of steps in native code (testbench/native.py): each step waits for its
deadline. A component that declares a :class:`~testbench.native_blocks.StateSpace`
(``native()``: the leg's LQR with its Kalman filter, the μ controller) can still have its
step computed by the compiled block, one ``tb_ss_step`` call per step, the rest of the loop
unchanged::

    controller = compiled_step(controller) or controller

The wrapper has the component's name, ports and every other attribute (``design``,
``linear()``…); its step gives the component's own bits (native_blocks.py: the same BLAS
calls, the same elementwise order), a non-finite output is the component's fault with the
message the compiled loop gives (``non_finite_message``), ``safe_stop`` zeroes its output as
well as the component's. The block keeps its own state, started from the component's reset
state at ``start``.
"""

from __future__ import annotations

import ctypes

import numpy as np

from .errors import ComponentError
from .native import ss_block
from .native_blocks import StateSpace
from .native_build import library


class CompiledStep:
    """``inner``'s step through its compiled state-space block (module docstring); its own
    ``step`` when, after ``start``, it declares none that the block can stand for."""

    def __init__(self, inner, lib):
        self.inner = inner
        self.name = inner.name
        self.inputs = tuple(inner.inputs)
        self.outputs = tuple(inner.outputs)
        self.compiled = False  # set by start: the block steps it
        self._fn = lib.tb_ss_step
        self._fn.restype = ctypes.c_int32
        self._fn.argtypes = (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)
        self._y = np.zeros(len(self.outputs))

    def __getattr__(self, name: str):
        if name == "inner":  # not set yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    def start(self, t0_ns: int) -> np.ndarray:
        y0 = self.inner.start(t0_ns)
        spec = self.inner.native()  # declared after start (native_blocks.py)
        block = ss_block(spec, len(self.inputs), len(self.outputs)) \
            if isinstance(spec, StateSpace) else None
        self.compiled = block is not None
        if block is not None:  # a fresh block: the state the component starts from
            ss, self._u, self._y, self._keep = block
            self._ss, self._pu, self._py = ctypes.addressof(ss), self._u.ctypes.data, \
                self._y.ctypes.data
        return y0

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        if not self.compiled:
            return self.inner.step(t_ns, dt_ns, u)
        self._u[:] = u
        if self._fn(self._ss, self._pu, self._py):
            msg = getattr(self.inner, "non_finite_message",
                          "non-finite output {output} at t = {t:.6f} s")
            raise ComponentError(self.name, msg.format(output=self.outputs[0],
                                                       t=t_ns * 1e-9))
        return self._y

    def safe_stop(self) -> None:
        self._y[:] = 0.0
        self.inner.safe_stop()

    def close(self) -> None:
        self.inner.close()


def compiled_step(component) -> CompiledStep | None:
    """``component`` to be stepped by its compiled block, or None: it declares no block
    (no ``native``), or the library cannot be had (it stays as it is)."""
    if not callable(getattr(component, "native", None)):
        return None
    lib = library()
    return CompiledStep(component, lib) if lib is not None else None


__all__ = ["CompiledStep", "compiled_step"]
