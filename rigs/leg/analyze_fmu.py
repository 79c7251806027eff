"""The leg's symbolic linearisation against its FMU: central differences of fmi2GetDerivatives.

The FMU is loaded for model exchange (fmpy ``FMU2Model``): instantiate, set the physical
parameters in initialisation mode, enter continuous-time mode, then for each state and input
set x0 ± δ·e_i (``fmi2SetContinuousStates`` / ``fmi2SetReal``) and read ``fmi2GetDerivatives``.

Step and tolerance. Central differences err by δ²/6·|f'''| (truncation) plus ε·|f|/δ (rounding,
ε = 2.2e-16, f the terms summed inside ẋ). For the leg |f'''| ~ |A| ~ 15 s⁻² and the torques
inside ẋ are ~100 N·m times |h⁻¹| ~ 0.15, so δ = 1e-5 gives ~3e-10 from each; ẋ is
quadratic in ω and linear in the torques, where central differences are exact up to rounding.
The tolerance 1e-6 (s⁻², s⁻¹, 1/(kg·m²)) leaves three orders of margin and is still six orders
below any physics error worth finding (the paper's A(3,2) erratum is off by 3.6).
"""

from __future__ import annotations

import contextlib
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbench.errors import ComponentError, InputError, Problem

FD_STEP = 1e-5       # rad, rad/s, N·m: see the module docstring
TOLERANCE = 1e-6     # max |symbolic − FD| accepted, per entry
STATES = ("theta1", "theta2", "omega1", "omega2")
INPUTS = ("tau_knee", "d1", "d2")


@dataclass(frozen=True)
class FmuCheck:
    path: str
    fd_step: float
    tolerance: float
    A_fd: np.ndarray             # 4×4, ∂ẋ/∂x by central differences of the FMU
    BE_fd: np.ndarray            # 4×3, ∂ẋ/∂(tau_knee, d1, d2)
    max_abs_diff_A: float
    max_abs_diff_B: float
    max_abs_diff_E: float
    residual_at_equilibrium: float  # max |ẋ| the FMU returns at (x0, u0)

    @property
    def max_abs_diff(self) -> float:
        return max(self.max_abs_diff_A, self.max_abs_diff_B, self.max_abs_diff_E)

    @property
    def matches(self) -> bool:
        return self.max_abs_diff < self.tolerance and self.residual_at_equilibrium < self.tolerance

    def to_json(self) -> dict[str, Any]:
        return {"fmu": self.path, "fd_step": self.fd_step, "tolerance": self.tolerance,
                "A_fd": self.A_fd.tolist(), "BE_fd": self.BE_fd.tolist(),
                "max_abs_diff": self.max_abs_diff, "max_abs_diff_A": self.max_abs_diff_A,
                "max_abs_diff_B": self.max_abs_diff_B, "max_abs_diff_E": self.max_abs_diff_E,
                "residual_at_equilibrium": self.residual_at_equilibrium,
                "fmu_matches": self.matches}


@contextlib.contextmanager
def _fmi(what: str):
    """The one place here where fmpy's exceptions (FMICallException, bare Exception from
    instantiate) become ComponentError."""
    try:
        yield
    except (ComponentError, InputError):
        raise
    except Exception as e:  # noqa: BLE001 - fmpy raises bare Exception
        raise ComponentError("Leg", f"model exchange {what}: {e}") from e


class _MEDerivatives:
    """ẋ = f(x, u) through one model-exchange instance; FMI failures become ComponentError."""

    def __init__(self, path: Path, params: dict[str, float]):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Model

        md = read_model_description(str(path), validate=False)
        if md.modelExchange is None:
            raise InputError(Problem(str(path), "ModelExchange", "a model-exchange FMU", "none"))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        missing = [n for n in (*params, *INPUTS) if n not in vr]
        if missing:
            raise InputError([Problem(str(path), n, "a variable of the Leg FMU", "no such variable")
                              for n in missing])
        if md.numberOfContinuousStates != len(STATES):
            raise InputError(Problem(str(path), "numberOfContinuousStates", "4",
                                     str(md.numberOfContinuousStates)))
        self._in_vr = [vr[n] for n in INPUTS]
        self._live = False
        self._fmu = None
        self._dir = extract(str(path))
        try:
            with _fmi("set-up"):
                self._fmu = FMU2Model(guid=md.guid, unzipDirectory=self._dir,
                                      modelIdentifier=md.modelExchange.modelIdentifier,
                                      instanceName="analyze")
                self._fmu.instantiate()
                self._live = True
                self._fmu.setupExperiment(startTime=0.0)
                self._fmu.enterInitializationMode()
                self._fmu.setReal([vr[n] for n in params], [float(v) for v in params.values()])
                self._fmu.exitInitializationMode()
                self._fmu.newDiscreteStates()
                self._fmu.enterContinuousTimeMode()
        except BaseException:
            self.close()
            raise

    def __call__(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        from fmpy.fmi2 import fmi2Real

        with _fmi("derivatives"):
            self._fmu.setReal(self._in_vr, [float(v) for v in u])
            self._fmu.setContinuousStates((fmi2Real * 4)(*map(float, x)), 4)
            dx = (fmi2Real * 4)()
            self._fmu.getDerivatives(dx, 4)
        out = np.array(dx, dtype=float)
        if not np.all(np.isfinite(out)):
            raise ComponentError("Leg", f"non-finite derivatives {out.tolist()} at x = {x.tolist()}")
        return out

    def close(self) -> None:
        try:
            if self._live:
                self._live = False
                self._fmu.terminate()
                self._fmu.freeInstance()
            if self._fmu is not None:
                self._fmu.freeLibrary()
        except Exception:  # noqa: BLE001 - tearing down after an FMI failure: keep the first error
            pass
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)


def central_jacobian(f, x0: np.ndarray, u0: np.ndarray, step: float = FD_STEP):
    """(∂f/∂x, ∂f/∂u) at (x0, u0) by central differences with one step for every variable."""
    def column(dx, du):
        return (f(x0 + dx, u0 + du) - f(x0 - dx, u0 - du)) / (2 * step)

    ex, eu = np.eye(len(x0)) * step, np.eye(len(u0)) * step
    zx, zu = np.zeros(len(x0)), np.zeros(len(u0))
    Jx = np.column_stack([column(ex[i], zu) for i in range(len(x0))])
    Ju = np.column_stack([column(zx, eu[j]) for j in range(len(u0))])
    return Jx, Ju


def check_fmu(path: Path, params: dict[str, float], x0: np.ndarray, u0: np.ndarray,
              A: np.ndarray, BE: np.ndarray, step: float = FD_STEP,
              tolerance: float = TOLERANCE) -> FmuCheck:
    """Compare A (4×4) and [B E] (4×3, columns tau_knee, d1, d2) with the FMU at (x0, u0)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(Problem(str(path), "", "the Leg FMU (python -m plant_models.build)",
                                 "no such file"))
    f = _MEDerivatives(path, params)
    try:
        residual = float(np.abs(f(x0, u0)).max())
        Jx, Ju = central_jacobian(f, x0, u0, step)
    finally:
        f.close()
    diff_u = np.abs(Ju - BE)
    return FmuCheck(
        path=str(path), fd_step=step, tolerance=tolerance, A_fd=Jx, BE_fd=Ju,
        max_abs_diff_A=float(np.abs(Jx - A).max()), max_abs_diff_B=float(diff_u[:, 0].max()),
        max_abs_diff_E=float(diff_u[:, 1:].max()),
        residual_at_equilibrium=residual if math.isfinite(residual) else math.inf)
