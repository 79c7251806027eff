"""Generic blocks a component can declare itself to be, so the compiled loop steps it natively.

A component offers ``native() -> NativeSpec | None`` (called after its ``start``); None, or no
such method, keeps its ``step`` a Python call (testbench/native.py calls it back from the
compiled loop). The kinds know no robot:

- :class:`StateSpace`: a single-output linear state-space block with an input offset, an
  output offset, clipping and a saturation correction (the leg's LQR with its Kalman filter,
  the μ controller);
- :class:`Quantiser`: ``q·round(u/q)`` per signal (round half to even; q = 0 passes through);
- :class:`Saturation`: ``min(max(u, lo), hi)`` per signal;
- FMI 2 / FMI 3 co-simulation FMUs need no declaration: testbench/native.py takes their
  function pointers from :class:`~testbench.fmu.FmuComponent`.

A declaration states what the component's own ``step`` computes, in the same operations: the
compiled block (``tb_ss_step`` in testbench/native/tbnative.c) calls the BLAS numpy calls for
``@`` with numpy's arguments, and does each elementwise operation once in numpy's order, so it
gives the component's bits on whatever BLAS kernel the CPU selects. That holds for
C-contiguous float64 matrices (what numpy hands to BLAS unchanged); :func:`contiguous` tells.
The component's Python state is not advanced by the compiled loop: the block has its own,
started from the component's reset state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def contiguous(*arrays: np.ndarray) -> bool:
    """True when every array is a C-contiguous float64 array (a block may stand for it)."""
    return all(isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
               for a in arrays)


@dataclass(frozen=True)
class StateSpace:
    """One period, y = u − u0 (the block's inputs minus an offset), z = [x; y]:

        v   = yoff + Cz·z                (``split``: yoff + (C·x + D·y), Cz = [C, D])
        out = min(max(v, lo), hi)        (a fault of the component if v is not finite)
        x⁺  = Az·z                       (``split``: A·x + B·y, Az = [A, B])
        x⁺ += G·(out − yoff)             (``correction = "applied"``)
        x⁺ += G·(out − v) if out ≠ v     (``correction = "clipped"``)

    ``·`` is numpy's ``@`` (ddot, dgemv); at the first step, ``init = "copy"`` sets
    x = (y, 0, …), ``init = "gain"`` sets x = M·y when y is finite; None leaves x = 0.
    """

    Az: np.ndarray   # n_x × (n_x + n_y), or A when split
    Cz: np.ndarray   # n_x + n_y, or C when split
    G: np.ndarray    # n_x
    u0: np.ndarray   # n_y
    yoff: float
    lo: float
    hi: float
    split: bool = False
    B: np.ndarray | None = None   # n_x × n_y, split only
    D: np.ndarray | None = None   # n_y, split only
    correction: str = "applied"
    init: str | None = None
    M: np.ndarray | None = None   # n_x × n_y, init "gain"

    @property
    def n_x(self) -> int:
        return int(self.Az.shape[0])

    @property
    def n_y(self) -> int:
        return int(len(self.u0))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """Every array the block reads (for :func:`contiguous`)."""
        more = (self.B, self.D) if self.split else ()
        return (self.Az, self.Cz, self.G, self.u0, *more,
                *((self.M,) if self.init == "gain" else ()))


@dataclass(frozen=True)
class Quantiser:
    """``q·round(u/q)`` per signal, round half to even (numpy's ``round``); q = 0: u."""

    resolution: tuple[float, ...]


@dataclass(frozen=True)
class Saturation:
    """``min(max(u, lo), hi)`` per signal."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]


NativeSpec = StateSpace | Quantiser | Saturation

__all__ = ["NativeSpec", "Quantiser", "Saturation", "StateSpace", "contiguous"]
