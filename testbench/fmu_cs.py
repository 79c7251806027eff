"""The co-simulation step paths of :class:`testbench.fmu.FmuComponent` (a base class it
inherits; not used alone): the all-Real FMI 2 path (one fmi2SetReal, fmi2DoStep, fmi2GetReal
on value-reference arrays and buffers made at start), the all-Float64 FMI 3 path, the general
path over typed groups, and what happens when the FMU ends the simulation (its outputs held).
The attributes they use (``_comp``, ``_in``, ``_outio``, ``_out_np``, ``_check`` ...) are
FmuComponent's, set in its ``start``."""

from __future__ import annotations

import ctypes
import logging
from typing import Any

import numpy as np
from fmpy.fmi2 import fmi2Real, fmi2ValueReference

log = logging.getLogger("testbench.fmu")


class CoSimulationSteps:
    """FmuComponent's co-simulation steps (module docstring)."""

    # ------------------------------------------------------------ co-simulation
    def _setup_cs2(self, dll: Any) -> None:
        self._do = dll.fmi2DoStep
        if self.step != self._step_cs2_real:
            return
        # the leg's path: the single Real group's own value references and buffers
        self._set, self._get = dll.fmi2SetReal, dll.fmi2GetReal
        self._n_in, self._n_out = len(self.inputs), len(self.outputs)
        gi, go = self._in.single, self._outio.single
        self._in_vr, self._in_buf = (gi.vr, gi.buf) if gi else (
            (fmi2ValueReference * 0)(), (fmi2Real * 0)())
        self._in_np = gi.view if gi else np.zeros(0)
        self._out_vr, self._out_buf = (go.vr, go.buf) if go else (
            (fmi2ValueReference * 0)(), (fmi2Real * 0)())

    def _setup_cs3(self, dll: Any) -> None:
        self._do = dll.fmi3DoStep
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last_t = ctypes.c_double()
        self._flag_refs = (*(ctypes.byref(f) for f in self._flags), ctypes.byref(self._last_t))

    def _step_cs2_real(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        if self._held:
            return self._out_np
        comp = self._comp
        if self._n_in:
            self._in_np[:] = u
            st = self._set(comp, self._in_vr, self._n_in, self._in_buf)
            if st:
                self._check("fmi2SetReal", st, t_ns)
        st = self._do(comp, t_ns * 1e-9, dt_ns * 1e-9, 1)
        if st and not self._ended(st, t_ns + dt_ns):
            self._check("fmi2DoStep", st, t_ns)
        st = self._get(comp, self._out_vr, self._n_out, self._out_buf)
        if st:
            self._check("fmi2GetReal", st, t_ns)
        return self._out_np

    def _step_cs3_f64(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        """FMI 3, every signal Float64 (scalars or arrays): one fmi3SetFloat64, one
        fmi3DoStep, one fmi3GetFloat64 on buffers made at start."""
        if self._held or (self._in.single is None and self.inputs) or \
                self._outio.single is None:
            return self._step_cs(t_ns, dt_ns, u)  # a subset of an array: the general path
        comp = self._comp
        if self.inputs:
            gi = self._in.single
            gi.view[:] = u
            st = gi.fn(comp, gi.vr, gi.nvr, gi.buf, gi.n)
            if st:
                self._check("fmi3SetFloat64", st, t_ns)
        ev, term, early, last = self._flag_refs
        st = self._do(comp, t_ns * 1e-9, dt_ns * 1e-9, True, ev, term, early, last)
        if self._flags[1].value and st < 2:
            self._hold(self._last_t.value)
        if st and not self._ended(st, t_ns + dt_ns):
            self._check("fmi3DoStep", st, t_ns)
        go = self._outio.single
        st = go.fn(comp, go.vr, go.nvr, go.buf, go.n)
        if st:
            self._check("fmi3GetFloat64", st, t_ns)
        return self._out_np

    def _step_cs(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        if self._held:
            return self._out_np
        comp = self._comp
        if self.inputs:
            st, fn = self._in.write(comp, u)
            if st:
                self._check(fn, st, t_ns)
        if self.version == 2:
            st = self._do(comp, t_ns * 1e-9, dt_ns * 1e-9, 1)
        else:
            ev, term, early, last = self._flag_refs
            st = self._do(comp, t_ns * 1e-9, dt_ns * 1e-9, True, ev, term, early, last)
            if self._flags[1].value and st < 2:
                self._hold(self._last_t.value)
        if st and not self._ended(st, t_ns + dt_ns):
            self._check("fmi2DoStep" if self.version == 2 else "fmi3DoStep", st, t_ns)
        self._read(t_ns)
        return self._out_np

    def _ended(self, status: int, t_ns: int) -> bool:
        """A Discard from doStep with the FMU's terminated status set (FMI 2.0 §4.2.3;
        FMI 3 reports it as terminateSimulation): the FMU ended the simulation."""
        if status != 2:
            return False
        if self.version == 2:
            flag = ctypes.c_int()
            if self._slave.dll.fmi2GetBooleanStatus(self._comp, 3, ctypes.byref(flag)) or \
                    not flag.value:  # 3 = fmi2Terminated
                return False
        elif not self._flags[1].value:
            return False
        self._hold(t_ns * 1e-9)
        return True

    def _hold(self, t: float) -> None:
        """The FMU asked to end the simulation: its outputs are held from here on (the
        rest of the system runs on; one warning)."""
        if not self._held:
            log.warning("%s: the FMU requested the end of the simulation at t = %.9f s; "
                        "its outputs are held from there", self.name, t)
        self._held = True
