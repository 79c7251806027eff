"""Model exchange inside one component: a fixed-step RK4 integrator with event handling.

:class:`~testbench.fmu.FmuComponent` with ``interface="me"`` owns one :class:`MeIntegrator`.
Over a communication step [t, t + dt] with the inputs held it takes RK4 sub-steps of at most
``max_step`` (default: the communication step itself), and:

- **state events**: after each sub-step the event indicators are compared with their
  values before it; on a sign change (or a move onto zero) the crossing is bracketed and
  located by re-integrating one RK4 step from the sub-step's start with a shorter length,
  shortened by the Illinois variant of regula falsi until the bracket is narrower than
  ``event_tol`` (1e-12 s by default). The event is handled at the bracket's right end,
  where the indicator has changed sign (what the FMU tests in event mode);
- **time events**: a sub-step never passes the FMU's ``nextEventTime``; the event is
  handled exactly there;
- **step events**: ``fmiCompletedIntegratorStep`` after every accepted sub-step, when the
  FMU needs it;
- **event iteration** (FMI 2.0 §3.2.2, FMI 3.0 §3.2.1): enter event mode, call
  ``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates`` until no new discrete states are
  needed, re-read the continuous states when their values changed, re-enter continuous-time
  mode. A discrete input that changes between communication points is set in event mode
  and iterated the same way.

Why RK4 and not CVode: the step sizes here are the master's (a communication step, or a
fixed division of it), so the result depends only on the FMU and the step, not on an
adaptive controller's tolerance; every buffer is a ctypes array made once; and a polynomial
trajectory of degree ≤ 4 (BouncingBall's free flight) is integrated exactly, so its event
times are exact to the location tolerance. The integrator's error is that of classical RK4:
O(h⁴) globally, for the test models at h = 1e-3 s below 1e-9 (tests/test_fmu_me.py).
Stiff models want an implicit integrator (CVode), which this module does not offer.
"""

from __future__ import annotations

import ctypes
import math
from typing import Any

import numpy as np

from fmpy.fmi2 import fmi2EventInfo

from .errors import ComponentError

_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal"}


class MeIntegrator:
    """Integrates one instantiated, initialised model-exchange FMU (``fmi`` is fmpy's
    FMU2Model/FMU3Model, ``owner`` the FmuComponent: name, inputs, error reporting)."""

    def __init__(self, owner: Any, fmi: Any, t0: float):
        self.owner = owner
        self.version = owner.version
        md = owner.model_description
        self.nx = int(md.numberOfContinuousStates)
        self.nz = int(md.numberOfEventIndicators)
        self.max_step = owner.max_step
        self.tol = owner.event_tol
        me = md.modelExchange
        self.needs_completed = bool(me.needsCompletedIntegratorStep)  # fmpy maps FMI 2's
        dll, self.comp = fmi.dll, fmi.component
        p = "fmi2" if self.version == 2 else "fmi3"
        self._set_time = getattr(dll, p + "SetTime")
        self._set_x = getattr(dll, p + "SetContinuousStates")
        self._get_x = getattr(dll, p + "GetContinuousStates")
        self._get_dx = getattr(dll, "fmi2GetDerivatives" if self.version == 2
                               else "fmi3GetContinuousStateDerivatives")
        self._get_z = getattr(dll, p + "GetEventIndicators")
        self._completed = getattr(dll, p + "CompletedIntegratorStep")
        self._enter_event = getattr(dll, p + "EnterEventMode")
        self._enter_ct = getattr(dll, p + "EnterContinuousTimeMode")
        dbl = lambda n: (ctypes.c_double * n)()  # noqa: E731
        self._x, self._x0, self._xs = dbl(self.nx), dbl(self.nx), dbl(self.nx)
        self._k = [dbl(self.nx) for _ in range(4)]
        self._z, self._z0, self._zs = dbl(self.nz), dbl(self.nz), dbl(self.nz)
        v = lambda b: np.ctypeslib.as_array(b) if len(b) else np.zeros(0)  # noqa: E731
        self.x, self.x0, self.xs = v(self._x), v(self._x0), v(self._xs)
        self.k = [v(b) for b in self._k]
        self.z, self.z0, self.zs = v(self._z), v(self._z0), v(self._zs)
        self._flag_a, self._flag_b = ctypes.c_int(), ctypes.c_int()
        if self.version == 3:
            self._flag_a, self._flag_b = ctypes.c_bool(), ctypes.c_bool()
            self._b3 = [ctypes.c_bool() for _ in range(5)]
            self._next3 = ctypes.c_double()
            self._update3 = dll.fmi3UpdateDiscreteStates
        else:
            self._info2 = fmi2EventInfo()
            self._new_discrete2 = dll.fmi2NewDiscreteStates
        self.next_event: float | None = None
        self.terminated = False
        #: every handled event: (t, "state" | "time" | "step" | "input" | "terminate")
        self.events: list[tuple[float, str]] = []
        from .fmu_vars import TypedIO
        sigs = owner._in_sigs
        cont = [i for i, s in enumerate(sigs) if s.var.variability == "continuous"]
        disc = [i for i, s in enumerate(sigs) if s.var.variability != "continuous"]
        self._n_cont = len(cont)
        self._cont_idx = slice(0, len(sigs)) if len(cont) == len(sigs) else np.array(cont)
        self._in_cont = TypedIO(dll, self.version, [sigs[i] for i in cont], get=False)
        self._disc_idx = np.array(disc) if disc else None
        self._in_disc = TypedIO(dll, self.version, [sigs[i] for i in disc], get=False)
        self._u_disc: np.ndarray | None = None
        self.t = t0
        self._event_iteration(t0, initial=True)

    # ------------------------------------------------------------------ FMI calls
    def _ok(self, fn: str, st: int) -> None:
        if st > 1:
            self.owner._check(fn, st, round(self.t * 1e9))

    def _derivs(self, t: float, x: Any, out: Any) -> None:
        c, nx = self.comp, self.nx
        s1, s2, s3 = self._set_time(c, t), self._set_x(c, x, nx), self._get_dx(c, out, nx)
        if s1 > 1 or s2 > 1 or s3 > 1:  # the first failing call names the fault
            for fn, st in (("SetTime", s1), ("SetContinuousStates", s2),
                           ("GetDerivatives", s3)):
                self._ok(fn, st)

    def _indicators(self, out: Any) -> None:
        if self.nz:
            self._ok("GetEventIndicators", self._get_z(self.comp, out, self.nz))

    def _rk4(self, t: float, h: float) -> None:
        """xs <- one RK4 step of length h from (t, x0); leaves the FMU at (t + h, xs)."""
        k1, k2, k3, k4 = self.k
        x0, xs = self.x0, self.xs
        self._derivs(t, self._x0, self._k[0])
        np.multiply(k1, 0.5 * h, out=xs)
        xs += x0
        self._derivs(t + 0.5 * h, self._xs, self._k[1])
        np.multiply(k2, 0.5 * h, out=xs)
        xs += x0
        self._derivs(t + 0.5 * h, self._xs, self._k[2])
        np.multiply(k3, h, out=xs)
        xs += x0
        self._derivs(t + h, self._xs, self._k[3])
        k2 += k3
        k2 *= 2.0
        k2 += k1
        k2 += k4
        np.multiply(k2, h / 6.0, out=xs)
        xs += x0
        self._ok("SetTime", self._set_time(self.comp, t + h))
        self._ok("SetContinuousStates", self._set_x(self.comp, self._xs, self.nx))

    # ------------------------------------------------------------------ stepping
    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> None:
        if self.terminated:
            return
        t, t_end = t_ns * 1e-9, (t_ns + dt_ns) * 1e-9
        self.t = t
        if self._n_cont:
            st, fn = self._in_cont.write(self.comp, u[self._cont_idx])
            if st > 1:
                self.owner._check(fn, st, t_ns)
        if self._disc_idx is not None:
            ud = u[self._disc_idx]
            if self._u_disc is None or not np.array_equal(ud, self._u_disc):
                # a discrete input may change only in event mode (FMI 2.0 §3.2.3)
                self._ok("EnterEventMode", self._enter_event(self.comp))
                st, fn = self._in_disc.write(self.comp, ud)
                if st > 1:
                    self.owner._check(fn, st, t_ns)
                self._event_iteration(t, kind="input")
                self._u_disc = ud
        h_max = self.max_step or (t_end - t)
        n = max(1, math.ceil((t_end - t) / h_max - 1e-9))
        for i in range(1, n + 1):
            tb = t_end if i == n else t + (t_end - t) * i / n
            while self.t < tb and not self.terminated:
                self._substep(tb)
        if not self.terminated:
            self._ok("SetTime", self._set_time(self.comp, t_end))
            self.t = t_end

    def _substep(self, tb: float) -> None:
        """Advance from self.t towards tb, stopping at the first event."""
        t = self.t
        time_event = self.next_event is not None and self.next_event <= tb
        t1 = self.next_event if time_event else tb
        h = t1 - t
        if h <= 0:  # a time event now
            self._handle(t, "time")
            return
        self.x0[:] = self.x
        self._indicators(self._z0)
        self._rk4(t, h)
        crossed = self._crossed(self.z0)
        if crossed:
            h = self._locate(t, h)
            self.x[:] = self.xs
            self.t = t + h
            self._completed_step()
            self._handle(self.t, "state")
            return
        self.x[:] = self.xs
        self.t = t1
        step_event = self._completed_step()
        if time_event:
            self._handle(t1, "time")
        elif step_event:
            self._handle(t1, "step")

    def _crossed(self, z_before: np.ndarray) -> bool:
        """Indicators now (into zs) against z_before: did any change sign?"""
        if not self.nz:
            return False
        self._indicators(self._zs)
        zs = self.zs
        return bool(np.any((z_before > 0) & (zs <= 0) | (z_before < 0) & (zs >= 0)))

    def _locate(self, t: float, h: float) -> float:
        """The shortest step from (t, x0) after which an indicator has changed sign, to
        within ``tol``: Illinois regula falsi on the step length. Leaves xs, zs at it."""
        a, b = 0.0, h
        za, zb = self.z0.copy(), self.zs.copy()
        side = 0
        while b - a > self.tol:
            sign = ((za > 0) & (zb <= 0)) | ((za < 0) & (zb >= 0))
            fa, fb = za[sign], zb[sign]
            s = np.min(a + (b - a) * fa / (fa - fb)) if len(fa) else 0.5 * (a + b)
            if not a < s < b:
                s = 0.5 * (a + b)
            s = min(max(s, a + 0.25 * self.tol), b - 0.25 * self.tol)
            self._rk4(t, s)
            self._indicators(self._zs)
            if np.any(((za > 0) & (self.zs <= 0)) | ((za < 0) & (self.zs >= 0))):
                b, zb[:] = s, self.zs
                if side == -1:  # b moved twice: halve the stale end's weight (Illinois)
                    za *= 0.5
                side = -1
            else:
                a, za[:] = s, self.zs
                if side == 1:
                    zb *= 0.5
                side = 1
        self._rk4(t, b)
        self._indicators(self._zs)
        return b

    def _completed_step(self) -> bool:
        if not self.needs_completed:
            return False
        st = self._completed(self.comp, True, ctypes.byref(self._flag_a),
                             ctypes.byref(self._flag_b))
        self._ok("CompletedIntegratorStep", st)
        if self._flag_b.value:
            self._terminate(self.t)
        return bool(self._flag_a.value)

    def _handle(self, t: float, kind: str) -> None:
        self._ok("EnterEventMode", self._enter_event(self.comp))
        self._event_iteration(t, kind=kind)

    def _event_iteration(self, t: float, kind: str = "initial", initial: bool = False) -> None:
        """Iterate discrete states to a fixed point, then back to continuous-time mode.
        After initialisation the FMU is in event mode already (FMI 2 and 3)."""
        values_changed = False
        for _ in range(1000):
            if self.version == 2:
                inf = self._info2
                self._ok("fmi2NewDiscreteStates", self._new_discrete2(self.comp,
                                                                       ctypes.byref(inf)))
                more, term = inf.newDiscreteStatesNeeded, inf.terminateSimulation
                values_changed |= bool(inf.valuesOfContinuousStatesChanged)
                nxt = inf.nextEventTime if inf.nextEventTimeDefined else None
            else:
                b, nt = self._b3, self._next3
                self._ok("fmi3UpdateDiscreteStates", self._update3(
                    self.comp, *(ctypes.byref(x) for x in b), ctypes.byref(nt)))
                more, term = b[0].value, b[1].value
                values_changed |= bool(b[3].value)
                nxt = nt.value if b[4].value else None
            if term:
                self._terminate(t)
                return
            if not more:
                break
        else:
            raise ComponentError(self.owner.name, f"event iteration at t = {t:.9f} s did not "
                                 "converge in 1000 iterations")
        self.next_event = nxt
        self._ok("EnterContinuousTimeMode", self._enter_ct(self.comp))
        if initial or values_changed:
            self._ok("GetContinuousStates", self._get_x(self.comp, self._x, self.nx))
        if not initial:
            self.events.append((t, kind))

    def _terminate(self, t: float) -> None:
        """The FMU asked to end the simulation: its outputs are held from here on."""
        self.owner._hold(t)
        self.terminated = True
        self.events.append((t, "terminate"))


__all__ = ["MeIntegrator"]
