"""An FMI 2.0 co-simulation FMU as a :class:`~testbench.component.Component`, on fmpy.

This module is the only place where FMI status codes become
:class:`~testbench.errors.ComponentError`. fmpy does the lifecycle (extract, load,
instantiate, initialise); the per-step path calls the library's ctypes functions directly
with value-reference and value arrays built once, so a step is one fmi2SetReal, one
fmi2DoStep and one fmi2GetReal, and no Python lists are made.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Real,
                       fmi2ValueReference)

from .errors import ComponentError, InputError, Problem

_log = logging.getLogger(__name__)

_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
_LEVEL = {0: logging.INFO, 1: logging.WARNING, 2: logging.WARNING, 5: logging.INFO}  # else ERROR


class FmuComponent:
    """A co-simulation FMU whose real inputs and outputs are the component's signals.

    ``inputs``/``outputs`` default to every real input/output of the FMU, in
    modelDescription order. ``parameters`` (name -> value) are set before initialisation.
    Time is converted from integer ns to the FMU's float seconds at this boundary.
    """

    def __init__(self, name: str, path: str | Path, parameters: Mapping[str, float] | None = None,
                 inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None):
        self.name = name
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(Problem(str(self.path), "", "an FMU file (run `make` to build it)",
                                     "no such file"))
        md = read_model_description(str(self.path), validate=False)
        if md.coSimulation is None:
            raise InputError(Problem(str(self.path), "CoSimulation", "a co-simulation FMU",
                                     "model exchange only"))
        self.model_description = md
        self.guid = md.guid
        self._vars = {v.name: v for v in md.modelVariables}
        reals = [v for v in md.modelVariables if v.type == "Real"]
        self.inputs = tuple(inputs) if inputs is not None else tuple(
            v.name for v in reals if v.causality == "input")
        self.outputs = tuple(outputs) if outputs is not None else tuple(
            v.name for v in reals if v.causality == "output")
        self.parameters = dict(parameters or {})
        problems = []
        for kind, names in (("input", self.inputs), ("output", self.outputs)):
            for n in names:
                v = self._vars.get(n)
                if v is None or v.causality != kind or v.type != "Real":
                    problems.append(Problem(str(self.path), n, f"a Real {kind} of the FMU",
                                            "no such variable" if v is None else v.causality))
        for n in self.parameters:
            v = self._vars.get(n)
            if v is None or v.causality != "parameter":
                known = sorted(x.name for x in md.modelVariables if x.causality == "parameter")
                problems.append(Problem(str(self.path), n, f"a parameter in {known}",
                                        "no such parameter"))
        if problems:
            raise InputError(problems)
        self._slave: FMU2Slave | None = None
        self._unzip: str | None = None
        self._instantiated = False
        self._failed = False  # a call returned Error/Fatal: fmi2Terminate is no longer allowed
        self._last_error = ""  # the FMU's last Error/Fatal log message, for the fault message

    def _callbacks(self) -> fmi2CallbackFunctions:
        """Callbacks whose logger writes to stderr (fmpy's default prints to stdout, which
        would break ``--json``) and keeps the last error text for :meth:`_check`."""
        def log(env, instance, status, category, message) -> None:
            # the message is a printf format; fmpy's native formatting proxy is one global
            # for the process (the last FMU registered would get every message), so take
            # the text as is: an FMU that pre-formats only escapes '%'
            text = message.decode("utf-8", "replace").replace("%%", "%") if message else ""
            if status > 1:
                self._last_error = text
            _log.log(_LEVEL.get(status, logging.ERROR), "%s: [%s] %s", self.name,
                     _STATUS.get(status, status), text, extra={"plain": True})  # has its level

        cb = fmi2CallbackFunctions()
        # the ctypes wrappers must outlive the instance: keep them on self
        self._cb_refs = (fmi2CallbackLoggerTYPE(log), fmi2CallbackAllocateMemoryTYPE(calloc),
                         fmi2CallbackFreeMemoryTYPE(free))
        cb.logger, cb.allocateMemory, cb.freeMemory = self._cb_refs
        self._cb = cb
        return cb

    # --------------------------------------------------------------- lifecycle
    def start(self, t0_ns: int) -> np.ndarray:
        md = self.model_description
        self._unzip = extract(str(self.path))
        self._slave = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip,
                                modelIdentifier=md.coSimulation.modelIdentifier,
                                instanceName=self.name)
        s = self._slave
        try:
            s.instantiate(callbacks=self._callbacks())
            self._instantiated = True
            s.setupExperiment(startTime=t0_ns * 1e-9)
            if self.parameters:
                s.setReal([self._vars[n].valueReference for n in self.parameters],
                          [float(v) for v in self.parameters.values()])
            s.enterInitializationMode()
            s.exitInitializationMode()
        except Exception as e:  # fmpy raises FMICallException with the function and status
            raise ComponentError(self.name, f"initialisation failed: {e}") from e
        vr = lambda names: (fmi2ValueReference * len(names))(  # noqa: E731
            *[self._vars[n].valueReference for n in names])
        self._in_vr, self._out_vr = vr(self.inputs), vr(self.outputs)
        self._in_buf = (fmi2Real * len(self.inputs))()
        self._out_buf = (fmi2Real * len(self.outputs))()
        self._in_np = np.ctypeslib.as_array(self._in_buf) if self.inputs else np.zeros(0)
        self._out_np = np.ctypeslib.as_array(self._out_buf) if self.outputs else np.zeros(0)
        dll, comp = s.dll, s.component
        self._set, self._do, self._get = dll.fmi2SetReal, dll.fmi2DoStep, dll.fmi2GetReal
        self._comp = comp
        self._n_in, self._n_out = len(self.inputs), len(self.outputs)
        self._check("fmi2GetReal", self._get(comp, self._out_vr, self._n_out, self._out_buf), 0)
        return self._out_np.copy()

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        comp = self._comp
        if self._n_in:
            self._in_np[:] = u
            st = self._set(comp, self._in_vr, self._n_in, self._in_buf)
            if st:
                self._check("fmi2SetReal", st, t_ns)
        st = self._do(comp, t_ns * 1e-9, dt_ns * 1e-9, 1)
        if st:
            self._check("fmi2DoStep", st, t_ns)
        st = self._get(comp, self._out_vr, self._n_out, self._out_buf)
        if st:
            self._check("fmi2GetReal", st, t_ns)
        return self._out_np

    def _check(self, function: str, status: int, t_ns: int) -> None:
        if status > 1:  # Warning is not a failure
            self._failed = status > 2
            detail = f": {self._last_error}" if self._last_error else ""
            raise ComponentError(self.name, f"{function} returned {_STATUS.get(status, status)} "
                                 f"at t = {t_ns * 1e-9:.6f} s{detail}")

    def safe_stop(self) -> None:
        """A simulated plant has no actuator to disable: nothing to do, never raises."""

    def close(self) -> None:
        s, self._slave = self._slave, None
        if s is not None:
            try:
                if self._instantiated and not self._failed:
                    s.terminate()
            except Exception:  # terminate after an error may fail: freeing still must happen
                pass
            try:
                s.freeInstance()
            except Exception:
                pass
        if self._unzip:
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._unzip = None

    def set_real(self, names: Sequence[str], values: Sequence[float]) -> None:
        """Set variables between steps (tests, tunable inputs)."""
        vr = (fmi2ValueReference * len(names))(*[self._vars[n].valueReference for n in names])
        buf = (fmi2Real * len(names))(*values)
        self._check("fmi2SetReal", self._set(self._comp, vr, len(names), buf), 0)


def parameter_names(path: str | Path) -> tuple[str, ...]:
    md = read_model_description(str(path), validate=False)
    return tuple(v.name for v in md.modelVariables if v.causality == "parameter")


__all__ = ["FmuComponent", "parameter_names"]
