"""The identification experiment's controller: the baseline LQR with a PRBS on its knee torque.

``[controller] type = "rigs.leg.excite:make_lqr_prbs"`` (scenarios/leg_identify.toml). The leg
is held by the LQR of ``controllers/lqr.py`` (same design, same Kalman filter); to its torque
command the controller adds a pseudo-random binary sequence e(t) = ±``amplitude`` N·m that
switches (or not) every ``bit_s`` seconds, from ``start_s`` on. The excitation goes through
the controller, not into d1, so the same experiment runs on the real leg, where nobody can
apply a torque on link 1 on cue, and the HIL log holds it in ``controller.tau`` like any
command. The Kalman filter is propagated with the torque actually commanded (excitation
included, after saturation), so it does not mistake the excitation for a disturbance.

Why a PRBS (rigs/leg/IDENTIFY.md): its spectrum is flat from 0 to about
0.44/bit_s, so one 60 s run excites the slow gravity stiffness terms and the fast inertia
terms at once, at every instant (a chirp visits one frequency at a time, and its low end
would take most of the run); a maximum-length sequence is persistently exciting of order far
above the six parameters, and its ±A levels use the actuator's amplitude best for a given
peak, which is what keeps the leg within a few degrees.

Outputs: ``tau`` (the command, N·m, saturated at ``torque_limit``) and ``excitation`` (e(t)).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.lqr import LqrController, make_lqr
from controllers.registry import ControllerContext
from testbench.errors import ComponentError, InputError

KEYS = {"amplitude": 2.0, "bit_s": 0.1, "start_s": 2.0, "seed": 1}


def prbs_bits(n: int, seed: int) -> np.ndarray:
    """n bits (±1) of the maximum-length sequence of the 15-bit LFSR x^15 + x^14 + 1 (period
    32767), started from state ``seed`` (1..32767)."""
    state = (int(seed) % 32767) or 1
    out = np.empty(n)
    for i in range(n):
        bit = ((state >> 14) ^ (state >> 13)) & 1
        state = ((state << 1) | bit) & 0x7FFF
        out[i] = 1.0 if bit else -1.0
    return out


class ExcitedLqr(LqrController):
    """The LQR with e(t) added to its command; outputs ``tau``, ``excitation``."""

    outputs = ("tau", "excitation")

    def __init__(self, inner: LqrController, amplitude: float, bit_s: float, start_s: float,
                 seed: int, stop_s: float = 3600.0):
        super().__init__(inner.name, inner.design, inner.limit)
        self.amplitude, self.bit_ns = float(amplitude), int(round(bit_s * 1e9))
        self.start_ns = int(round(start_s * 1e9))
        self._bits = prbs_bits(int(stop_s / bit_s) + 2, seed)
        self._out = np.zeros(2)

    def excitation(self, t_ns: int) -> float:
        if t_ns < self.start_ns or self.amplitude == 0.0:
            return 0.0
        k = (t_ns - self.start_ns) // self.bit_ns
        return self.amplitude * float(self._bits[k % len(self._bits)])

    def start(self, t0_ns: int) -> np.ndarray:
        self._started = False
        self._out[:] = (self.design.teq, 0.0)
        return self._out.copy()

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        d, w = self.design, self._w
        np.subtract(u, d.theta_o, out=w[4:])
        if not self._started:
            w[:4] = 0.0
            w[:2] = w[4:]
            self._started = True
        e = self.excitation(t_ns)
        tau = d.teq + float(self._Kw @ w) + e
        if not math.isfinite(tau):
            raise ComponentError(self.name, f"non-finite torque command at t = {t_ns * 1e-9:.6f} s")
        tau = min(max(tau, -self.limit), self.limit)
        xbar = self._Hw @ w
        xbar += self._bd * (tau - d.teq)
        w[:4] = xbar
        self._out[0], self._out[1] = tau, e
        return self._out

    def safe_stop(self) -> None:
        self._out[:] = 0.0


def make_lqr_prbs(ctx: ControllerContext, params: dict) -> ExcitedLqr:
    """Factory: the LQR's own parameters (controllers/lqr.py) plus ``amplitude`` (N·m ≥ 0),
    ``bit_s`` (s, > 0), ``start_s`` (s ≥ 0) and ``seed`` (integer 1..32767)."""
    own = {k: params.get(k, v) for k, v in KEYS.items()}
    problems = []
    for k, v in own.items():
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if k == "seed":
            ok = ok and float(v).is_integer() and 1 <= v <= 32767
        elif k == "bit_s":
            ok = ok and v >= ctx.dt_s
        else:
            ok = ok and v >= 0
        if not ok:
            want = {"seed": "an integer 1..32767", "bit_s": f"a number >= the controller "
                    f"period {ctx.dt_s:g} s"}.get(k, "a number >= 0")
            problems.append(ctx.bad(k, want, v))
    if problems:
        raise InputError(problems)
    inner = make_lqr(ctx, {k: v for k, v in params.items() if k not in KEYS})
    return ExcitedLqr(inner, own["amplitude"], own["bit_s"], own["start_s"], int(own["seed"]))
