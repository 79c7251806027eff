"""A controller stepped over the real elapsed time when the real-time clock skipped periods.

With the ``skip`` overrun policy (testbench/realtime.py) the run loop does not run the
periods a stall ran over: the step after the gap comes at ``t`` several periods after the
last one. A discrete controller knows one period: stepped once there, it reads the motion of
the whole gap as the motion of one period. The LQR's Kalman filter (controllers/lqr.py)
then estimates the velocities from one period's prediction against a 50 ms move: 50 times
too fast; the μ controller's Tustin state (controllers/mu.py) takes the jump in one sample,
through its lead dynamics. :class:`GapStepper` wraps any controller component and, when
``t`` jumps, first steps it once for every period it missed, on the measurements
interpolated linearly between the last reading and the new one (its outputs from those
steps are dropped: nothing was sent in the gap), then the real step. The controller's
state thus spans the real elapsed time at its own period; where the leg moved linearly in
the gap, it ends exactly where stepping every period would have left it. The periods
replayed are bounded by the clock's ``skip_limit``.

Usage: ``controller = GapStepper(controller)`` (rigs/leg/assemble.py does this on a
``serial:`` plant). Other attributes (``linear()``, ``design``...) are the wrapped one's.
"""

from __future__ import annotations

import numpy as np


class GapStepper:
    """The Component ``inner`` (same name, inputs, outputs), stepped over skipped periods."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name
        self.inputs = tuple(inner.inputs)
        self.outputs = tuple(inner.outputs)
        self.replayed = 0  # periods stepped on interpolated measurements, over the run
        self.gaps = 0
        self._next_t: int | None = None
        self._u_last = np.zeros(len(self.inputs))
        self._u = np.zeros(len(self.inputs))

    def __getattr__(self, name: str):
        if name == "inner":  # not set yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    def start(self, t0_ns: int) -> np.ndarray:
        self._next_t = None
        self.replayed = self.gaps = 0
        return self.inner.start(t0_ns)

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        nxt = self._next_t
        if nxt is not None and t_ns > nxt:
            missed = (t_ns - nxt) // dt_ns
            u0, buf = self._u_last, self._u
            for i in range(1, missed + 1):
                np.multiply(u - u0, i / (missed + 1), out=buf)
                buf += u0
                self.inner.step(nxt + (i - 1) * dt_ns, dt_ns, buf)
            self.replayed += int(missed)
            self.gaps += 1
        y = self.inner.step(t_ns, dt_ns, u)
        self._u_last[:] = u
        self._next_t = t_ns + dt_ns
        return y

    def safe_stop(self) -> None:
        self.inner.safe_stop()

    def close(self) -> None:
        self.inner.close()

    def realtime_stats(self) -> dict:
        """For the run's ``realtime.links`` object: the gaps the controller was stepped over
        and the periods that took."""
        return {"gaps": self.gaps, "replayed_periods": self.replayed}
