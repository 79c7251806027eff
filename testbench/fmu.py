"""An FMU (FMI 2.0 or 3.0, co-simulation or model exchange) as a
:class:`~testbench.component.Component`, on fmpy.

This module is the only place where FMI status codes become
:class:`~testbench.errors.ComponentError`. Everything checkable before the first step is
checked in the constructor and raised as one :class:`~testbench.errors.InputError` (exit 2):
the archive, version, kind and binary (:mod:`testbench.fmu_archive`), the signal names, and
parameter/start values against the model description's types and min/max
(:mod:`testbench.fmu_vars`).

    plant = FmuComponent("plant", "Model.fmu", parameters={"k": 2.0}, start={"x": 1.0},
                         interface="me", max_step=1e-3)
    plant.signal_info["x"]   # {"unit", "description", "min", "max", "type", ...}

``interface``: ``"cs"`` (co-simulation) or ``"me"`` (model exchange, integrated inside the
component by :mod:`testbench.fmu_me`: fixed-step RK4, ``max_step`` its longest sub-step,
``event_tol`` the width in seconds to which a state event is located); default: CS when the
FMU has it. Signals are every numeric input/output in model-description order (FMI 3 arrays
flattened as ``y[0]``, ``y[1]``, …; Boolean as 0/1) unless ``inputs``/``outputs`` name them.

The per-step path calls the library's ctypes functions directly with value-reference arrays
and buffers built once: for an all-Real FMI 2 co-simulation FMU (the leg, the biped) a step
is one fmi2SetReal, one fmi2DoStep and one fmi2GetReal, and no Python lists are made
(the co-simulation step paths: :mod:`testbench.fmu_cs`).
"""

from __future__ import annotations

import ctypes
import logging
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import calloc, free
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, fmi2Real, fmi2ValueReference)
from fmpy.fmi3 import FMU3Model, FMU3Slave, fmi3IntermediateUpdateCallback, \
    fmi3LogMessageCallback, fmi3ValueReference

from .errors import ComponentError, InputError, Problem
from .fmu_archive import Interface, acquire_extraction, open_fmu, release_extraction, \
    resource_location
from .fmu_cs import CoSimulationSteps
from .fmu_vars import Signal, TypedIO, check_values, info, select, start_values

log = logging.getLogger("testbench.fmu")
_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
_LEVEL = {0: logging.INFO, 1: logging.WARNING, 2: logging.WARNING, 5: logging.INFO}  # else ERROR
_START_CAUSALITIES = ("input", "output", "local", "parameter")


class FmuComponent(CoSimulationSteps):
    """An FMU whose numeric inputs and outputs are the component's signals.

    ``parameters`` (name -> value; an FMI 3 array takes a sequence, ``A[4]`` one element)
    are variables of causality parameter; ``start`` sets the start value of any other
    variable that has a settable one (an input, a state such as BouncingBall's ``h``). Both
    are set before initialisation. Time is converted from integer ns to the FMU's float
    seconds at this boundary.
    """

    #: the FMI types whose parameters and start values it sets before initialisation
    settable_types = ("Real", "Float64", "Float32", "Integer", "Int8", "UInt8", "Int16",
                      "UInt16", "Int32", "UInt32", "Int64", "UInt64", "Enumeration", "Boolean")

    def __init__(self, name: str, path: str | Path, parameters: Mapping[str, Any] | None = None,
                 inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None, *,
                 start: Mapping[str, Any] | None = None, interface: Interface | None = None,
                 max_step: float | None = None, event_tol: float = 1e-12):
        self.name = name
        self.path = Path(path)
        fmu = open_fmu(self.path, interface)
        self.fmu = fmu
        md = fmu.md
        where = str(self.path)
        self.model_description = md
        self.version = fmu.version
        self.interface = fmu.interface
        self.guid = md.guid if fmu.version == 2 else md.instantiationToken
        problems: list[Problem] = []
        picked = []
        for kind, given in (("input", inputs), ("output", outputs)):
            sigs, bad = select(md, fmu.version, kind, given, where, f"{where} ({name})")
            picked.append(sigs)
            problems += bad
        self._in_sigs, self._out_sigs = picked
        self.inputs = tuple(s.name for s in self._in_sigs)
        self.outputs = tuple(s.name for s in self._out_sigs)
        self.parameters = dict(parameters or {})
        self.start_values = dict(start or {})
        p1, self._param_vals = check_values(where, md, fmu.version, self.parameters,
                                            ("parameter",), name)
        p2, self._start_vals = check_values(where, md, fmu.version, self.start_values,
                                            _START_CAUSALITIES, f"{name}.start")
        problems += p1 + p2
        if max_step is not None and not (max_step > 0):
            problems.append(Problem(where, "max_step", "a positive step in s", repr(max_step)))
        if fmu.interface == "me" and not event_tol > 0:
            problems.append(Problem(where, "event_tol", "a positive time in s", repr(event_tol)))
        if problems:
            raise InputError(problems)
        self.max_step = max_step
        self.event_tol = event_tol
        #: name -> unit, description, min, max, type, causality, variability (from the FMU)
        self.signal_info: dict[str, dict[str, Any]] = {
            s.name: info(s.var) for s in (*self._in_sigs, *self._out_sigs)}
        self._slave: Any = None  # fmpy FMU2Slave/FMU2Model/FMU3Slave/FMU3Model once started
        self._unzip: str | None = None
        self._instantiated = False
        self._failed = False  # a call returned Error/Fatal: terminate is no longer allowed
        self._last_error = ""  # the FMU's last Error/Fatal log message, for the fault message
        self._me = None
        self._held = False  # the FMU ended the simulation: outputs held (see _hold)
        # the step method is fixed now: the algorithm takes c.step before start()
        real2 = (fmu.version == 2 and all(s.var.type == "Real" for s in
                                          (*self._in_sigs, *self._out_sigs)))
        f64 = (fmu.version == 3 and all(s.var.type == "Float64" for s in
                                        (*self._in_sigs, *self._out_sigs)))
        if fmu.interface == "me":
            self.step = self._step_me
        elif real2:
            self.step = self._step_cs2_real
        elif f64:
            self.step = self._step_cs3_f64
        else:
            self.step = self._step_cs

    # ------------------------------------------------------------------ logging
    def _log(self, status: int, message: bytes | None) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        if status > 1:
            self._last_error = text
        log.log(_LEVEL.get(status, logging.ERROR), "%s: [%s] %s", self.name,
                _STATUS.get(status, status), text, extra={"plain": True})  # has its level

    def _callbacks2(self) -> fmi2CallbackFunctions:
        """Callbacks whose logger writes to stderr (fmpy's default prints to stdout, which
        would break ``--json``) and keeps the last error text for :meth:`_check`."""
        def log(env, instance, status, category, message) -> None:
            # the message is a printf format; fmpy's native formatting proxy is one global
            # for the process (the last FMU registered would get every message), so take
            # the text as is: an FMU that pre-formats only escapes '%'
            self._log(status, message.replace(b"%%", b"%") if message else message)

        cb = fmi2CallbackFunctions()
        # the ctypes wrappers must outlive the instance: keep them on self
        self._cb_refs = (fmi2CallbackLoggerTYPE(log), fmi2CallbackAllocateMemoryTYPE(calloc),
                         fmi2CallbackFreeMemoryTYPE(free))
        cb.logger, cb.allocateMemory, cb.freeMemory = self._cb_refs
        self._cb = cb
        return cb

    # --------------------------------------------------------------- lifecycle
    def start(self, t0_ns: int) -> np.ndarray:
        fmu, md = self.fmu, self.model_description
        self._unzip = acquire_extraction(fmu)
        cls = {(2, "cs"): FMU2Slave, (2, "me"): FMU2Model, (3, "cs"): FMU3Slave,
               (3, "me"): FMU3Model}[fmu.version, fmu.interface]
        try:
            self._slave = cls(guid=self.guid, unzipDirectory=self._unzip,
                              modelIdentifier=fmu.model_identifier, instanceName=self.name)
        except Exception as e:  # the library does not load (missing symbols, libraries)
            raise InputError(Problem(str(self.path), fmu.binary, "a shared library that "
                                     "loads", f"{type(e).__name__}: {e}")) from e
        s = self._slave
        t0 = t0_ns * 1e-9
        try:
            self._instantiate(s)
            self._instantiated = True
            if fmu.version == 2:
                s.setupExperiment(startTime=t0)
            self._apply_values(s, before_init=True)
            if fmu.version == 2:
                s.enterInitializationMode()
            else:
                s.enterInitializationMode(startTime=t0)
            self._apply_values(s, before_init=False)
            s.exitInitializationMode()
        except Exception as e:  # fmpy raises FMICallException with the function and status
            self._failed = True  # before the first step: the values (or the FMU) are bad input
            raise self._refused(e) from e
        dll, self._comp = s.dll, s.component
        self._in = TypedIO(dll, fmu.version, self._in_sigs, get=False)
        self._outio = TypedIO(dll, fmu.version, self._out_sigs, get=True)
        g = self._outio.single
        self._outio.direct = g is not None and g.suffix in ("Real", "Float64")
        self._out_np = g.view if self._outio.direct else np.zeros(len(self.outputs))
        if fmu.interface == "me":
            from .fmu_me import MeIntegrator
            self._me = MeIntegrator(self, s, t0)
        elif fmu.version == 2:
            self._setup_cs2(dll)
        else:
            self._setup_cs3(dll)
        self._read(t0_ns)
        return self._out_np.copy()

    def _refused(self, e: Exception) -> InputError:
        """The FMU refused to instantiate or initialise: bad input naming the file and the
        values set that its message names (else every value set; none: the FMU itself)."""
        said = e.message if isinstance(e, ComponentError) else f"initialisation failed: {e}"
        said += f": {self._last_error}" if self._last_error and self._last_error not in said \
            else ""
        given = [*self.parameters, *(f"start.{k}" for k in self.start_values)]
        named = [g for g in given if re.search(rf"\b{re.escape(g.rpartition('.')[2])}\b",
                                                self._last_error or said)]
        field = ", ".join(f"{self.name}.{g}" for g in named or given)
        what = "values the FMU accepts" if given else "an FMU that initialises with its " \
            "own start values"
        return InputError(Problem(str(self.path), field, f"{what} (it refused them before "
                                  "the first step)", said))

    def _instantiate(self, s: Any) -> None:
        fmu = self.fmu
        loc = resource_location(self._unzip, fmu.version)
        name, token = self.name.encode(), self.guid.encode()
        if fmu.version == 2:
            kind = 0 if fmu.interface == "me" else 1  # fmi2ModelExchange, fmi2CoSimulation
            s.callbacks = self._callbacks2()
            comp = s.fmi2Instantiate(name, kind, token, loc, ctypes.byref(s.callbacks),
                                     False, False)
        else:
            self._log3 = fmi3LogMessageCallback(
                lambda env, status, category, message: self._log(status, message))
            if fmu.interface == "me":
                comp = s.fmi3InstantiateModelExchange(name, token, loc, False, False, None,
                                                      self._log3)
            else:
                self._no_update = fmi3IntermediateUpdateCallback()
                comp = s.fmi3InstantiateCoSimulation(
                    name, token, loc, False, False, False, False, (fmi3ValueReference * 0)(),
                    0, None, self._log3, self._no_update)
        if not comp:
            raise ComponentError(self.name, "instantiation failed"
                                 + (f": {self._last_error}" if self._last_error else ""))
        s.component = comp

    def _apply_values(self, s: Any, before_init: bool) -> None:
        """Parameters and start values. Inputs are set in initialisation mode (FMI 2 and 3
        allow it there), everything else before it."""
        for vals in (self._param_vals, self._start_vals):
            for v, elems in vals.items():
                if (v.causality == "input") == before_init:
                    continue
                if v.type == "String":
                    s.setString([v.valueReference], [elems[0]])
                    continue
                full = [x if x is not None else d for x, d in zip(elems, start_values(v))]
                sigs = [Signal(v.name, v, i) for i in range(len(full))]
                st, fn = TypedIO(s.dll, self.version, sigs, get=False).write(
                    s.component, np.asarray(full, dtype=float))
                if st > 1:
                    shown = full if len(full) > 1 else full[0]
                    raise ComponentError(self.name, f"setting {v.name} = {shown!r}: {fn} "
                                         f"returned {_STATUS.get(st, st)}"
                                         + (f": {self._last_error}" if self._last_error else ""))

    def _read(self, t_ns: int) -> None:
        st, fn = self._outio.read(self._comp, self._out_np)
        if st:
            self._check(fn, st, t_ns)

    # ------------------------------------------------------------ model exchange
    def _step_me(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        self._me.step(t_ns, dt_ns, u)
        self._read(t_ns + dt_ns)
        return self._out_np

    @property
    def events(self) -> list[tuple[float, str]]:
        """Model exchange: every event handled so far, (t in s, "state" | "time" | "step" |
        "input" | "terminate"); empty in co-simulation (the FMU handles its own)."""
        return list(self._me.events) if self._me is not None else []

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
                if self._instantiated:
                    s.freeInstance()
                else:
                    s.freeLibrary()
            except Exception:
                pass
        if self._unzip:
            release_extraction(self._unzip)
            self._unzip = None

    def set_real(self, names: Sequence[str], values: Sequence[float]) -> None:
        """Set Float64/Real variables between steps (tests, tunable inputs)."""
        by_name = {v.name: v for v in self.model_description.modelVariables}
        vr = (fmi2ValueReference * len(names))(*[by_name[n].valueReference for n in names])
        buf = (fmi2Real * len(names))(*values)
        dll, n = self._slave.dll, len(names)
        st = dll.fmi2SetReal(self._comp, vr, n, buf) if self.version == 2 else \
            dll.fmi3SetFloat64(self._comp, vr, n, buf, n)
        self._check("set_real", st, 0)


def parameter_names(path: str | Path) -> tuple[str, ...]:
    md = open_fmu(path).md
    return tuple(v.name for v in md.modelVariables if v.causality == "parameter")


__all__ = ["FmuComponent", "parameter_names"]
