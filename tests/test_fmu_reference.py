"""Every Modelica Reference FMU (FMI 2 and 3) through FmuComponent equals fmpy.

Oracle: ``fmpy.simulate_fmu`` on the same FMU (its own implementation of the FMI calling
sequence). Co-simulation at the same communication step: the FMU computes both
trajectories, so they agree to rounding; 1e-9 (relative to the signal's size, at least 1) is
the issue's bound. Model exchange: fmpy integrates with CVode at rtol 1e-10, we with RK4 at
``max_step`` 1e-3 s; the bound is stated per test from the RK4 error (step halving).
Inputs: continuous Float inputs 0.5 + sin(3t) sampled at every communication point (fmpy
interpolates linearly between samples, so both see the same value at t_k); other inputs
held at a non-default constant (fmpy's discrete-input rule then needs no care).
"""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu

from testbench.fmu import FmuComponent

from fmu_refs import MODELS, ref_fmu, run_system

CASES = [(v, m) for v in MODELS for m in MODELS[v]]
CONST = {"Boolean": 1.0, "Enumeration": 2.0}


def _experiment(fmu: FmuComponent) -> tuple[float, float]:
    de = fmu.model_description.defaultExperiment
    h = float(de.stepSize) if de is not None and de.stepSize else 0.01
    stop = float(de.stopTime) if de is not None and de.stopTime else 1.0
    return h, stop


def _inputs(fmu: FmuComponent, t: np.ndarray, constant: bool) -> dict[str, np.ndarray]:
    """Variable name -> values per row (an array variable: shape (n, size))."""
    out: dict[str, list] = {}
    for s in fmu._in_sigs:
        v = s.var
        if constant and v.type in ("Real", "Float64", "Float32"):
            col = np.full(len(t), 0.5 + 0.25 * s.index)
        elif v.type in ("Real", "Float64", "Float32") and v.variability == "continuous":
            col = 0.5 + np.sin(3.0 * t + s.index)
        else:
            col = np.full(len(t), CONST.get(v.type, 3.0 if "Int" in v.type else 0.25))
        out.setdefault(v.name, []).append(col)
    return {k: np.stack(c, axis=1) if len(c) > 1 else c[0] for k, c in out.items()}


def _fmpy_input(fmu: FmuComponent, t: np.ndarray, cols: dict[str, np.ndarray]):
    if not cols:
        return None
    dtype = [("time", float)] + [(k, float, (c.shape[1],)) if c.ndim > 1 else (k, float)
                                 for k, c in cols.items()]
    sig = np.zeros(len(t), dtype=dtype)
    sig["time"] = t
    for k, c in cols.items():
        sig[k] = c
    return sig


def _compare(fmu: FmuComponent, res, ref, rtol: float) -> int:
    """Compare every output on the rows both have; returns the number of rows. With inputs
    the t0 row is left out: Component.start gets no inputs, so an output that feeds an input
    through shows the input's start value at t0, where fmpy set the input before."""
    n = min(len(ref), len(res.recorder.t))
    k0 = 1 if fmu.inputs else 0
    assert n > 10
    np.testing.assert_allclose(res.recorder.t[:n], ref["time"][:n], rtol=0, atol=1e-12)
    for s in fmu._out_sigs:
        col = ref[s.var.name][k0:n]
        expected = (col[:, s.index] if col.ndim > 1 else col).astype(float)
        ours = res.recorder[f"m.{s.name}"][k0:n]
        scale = max(1.0, float(np.max(np.abs(expected))))
        assert np.max(np.abs(ours - expected)) <= rtol * scale, (s.name, ours, expected)
    return n


def _run(version: int, model: str, interface: str, constant: bool = False, **kw):
    path = ref_fmu(version, model)
    fmu = FmuComponent("m", path, interface=interface, **kw)
    h, stop = _experiment(fmu)
    dt_ns = round(h * 1e9)
    n = round(stop / h)
    t = np.arange(n + 1) * h
    cols = _inputs(fmu, t, constant)
    table = np.column_stack([cols[s.var.name][:, s.index] if cols[s.var.name].ndim > 1
                             else cols[s.var.name] for s in fmu._in_sigs]) if cols else None
    res = run_system([fmu], [], dt_ns, n, [f"m.{i}" for i in fmu.inputs], table)
    assert res.outcome == "passed", res.fault
    return fmu, res, path, h, stop, _fmpy_input(fmu, t, cols)


@pytest.mark.parametrize("version,model", CASES)
def test_co_simulation_equals_fmpy(version: int, model: str) -> None:
    fmu, res, path, h, stop, sig = _run(version, model, "cs")
    ref = simulate_fmu(str(path), stop_time=stop, step_size=h, output_interval=h,
                       fmi_type="CoSimulation", input=sig,
                       output=list(dict.fromkeys(s.var.name for s in fmu._out_sigs)))
    _compare(fmu, res, ref, 1e-9)


SMOOTH_ME = [(v, m) for v, m in CASES if m in ("Dahlquist", "VanDerPol", "StateSpace",
                                                 "Feedthrough")]


@pytest.mark.parametrize("version,model", SMOOTH_ME)
def test_model_exchange_equals_fmpy_within_rk4_error(version: int, model: str) -> None:
    """Smooth models (BouncingBall and Stair have their own event tests, test_fmu_me.py),
    inputs held constant (the master holds inputs over a step; fmpy's ME loop interpolates
    them, so only a constant input means the same to both).

    Bound: our RK4 at 1e-3 s has a global error ~C·h⁴; halving the step estimates it as
    |x(h) - x(h/2)|·16/15 (Richardson); it must be below 1e-7·scale. fmpy's CVode error is
    not bounded by its local rtol (VanDerPol over 20 s: 3e-6 at rtol 1e-8), so it is
    estimated the same way: |fmpy(rtol 1e-6) - fmpy(rtol 1e-8)| bounds the error of the
    rtol 1e-8 run (tighter rtol fails on StateSpace: "error test failed repeatedly"). We
    assert |ours - fmpy(1e-8)| ≤ 4·(our estimate) + (fmpy's estimate) + 1e-12·scale."""
    fmu, res, path, h, stop, sig = _run(version, model, "me", max_step=1e-3, constant=True)
    _, res2, *_ = _run(version, model, "me", max_step=5e-4, constant=True)
    names = list(dict.fromkeys(s.var.name for s in fmu._out_sigs))
    ref, coarse = (simulate_fmu(str(path), stop_time=stop, step_size=h, output_interval=h,
                                fmi_type="ModelExchange", input=sig, relative_tolerance=r,
                                record_events=False, output=names) for r in (1e-8, 1e-6))
    n = min(len(ref), len(coarse), len(res.recorder.t))
    assert n > 10
    k0 = 1 if fmu.inputs else 0  # the t0 row, as in _compare
    for s in fmu._out_sigs:
        a, b = res.recorder[f"m.{s.name}"][k0:n], res2.recorder[f"m.{s.name}"][k0:n]
        col, col0 = ref[s.var.name][k0:n], coarse[s.var.name][k0:n]
        expected = (col[:, s.index] if col.ndim > 1 else col).astype(float)
        rough = (col0[:, s.index] if col0.ndim > 1 else col0).astype(float)
        scale = max(1.0, float(np.max(np.abs(expected))))
        est = np.max(np.abs(a - b)) * 16 / 15
        est_fmpy = np.max(np.abs(rough - expected))
        assert est < 1e-7 * scale, (s.name, est)
        err = np.max(np.abs(a - expected))
        assert err <= 4 * est + est_fmpy + 1e-12 * scale, (s.name, err, est, est_fmpy)
