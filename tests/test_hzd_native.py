"""The HZD controller's compiled step (controllers/hzd_native.py) gives its Python step's bits.

Oracle: the Python step itself (``HzdController(..., native=False)``), fed the same inputs in
the same process. Equality is exact (``np.array_equal``, ``==``): the claim is the same IEEE
operations in the same order on the same libm (hzd_native's docstring), not a tolerance. The
plant is the real Biped.fmu, across impacts (where the compiled step hands the sample back to
Python) and from the Poincaré set-up's initial states.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import hzd_native
from controllers.hzd import HzdConfig, HzdController
from plant_models.biped import derive
from rigs.biped.poincare import STATES, load_setup, one_step
from testbench.errors import ComponentError
from testbench.fmu import FmuComponent

SCENARIO = "scenarios/biped_poincare.toml"
DT_NS = 200_000  # the scenario's 5 kHz

pytestmark = pytest.mark.skipif(hzd_native.library() is None,
                                reason="no compiled HZD step (gcc missing or the build failed)")


def _pair(cfg: HzdConfig):
    py = HzdController("c", cfg, math.pi / 8, native=False)
    nat = HzdController("c", cfg, math.pi / 8)
    assert py._fn is None and nat._fn is not None
    return py, nat


@pytest.mark.parametrize("velocities", ["observer", "plant"])
def test_same_outputs_every_sample_across_impacts(velocities):
    """Both controllers see the plant the Python one drives, for three impacts (~2.5 s at
    5 kHz): every output of every sample is the same double."""
    s = load_setup(SCENARIO, [], {})
    xp = derive.impact(derive.sigma(1.6, s.theta1d, s.theta3d), {})["x_plus"]
    plant = FmuComponent("plant", s.fmu, {f"{n}_0": float(v) for n, v in zip(STATES, xp)},
                         inputs=("u1", "u2"), outputs=(*STATES, "impacts"))
    py, nat = _pair(HzdConfig(velocities=velocities))
    n_in = len(py.inputs)
    y = plant.start(0).copy()
    assert np.array_equal(py.start(0), nat.start(0))
    try:
        for k in range(20_000):
            a = py.step(k * DT_NS, DT_NS, y[:n_in]).copy()
            b = nat.step(k * DT_NS, DT_NS, y[:n_in]).copy()
            assert np.array_equal(a, b), k
            y = plant.step(k * DT_NS, DT_NS, a[:2]).copy()
            if y[6] >= 3:
                break
    finally:
        plant.close()
    assert y[6] >= 3
    if velocities == "observer":
        assert py.impacts_seen == nat.impacts_seen >= 2


def test_poincare_steps_are_the_python_paths(monkeypatch):
    """One Poincaré step (rigs/biped/poincare.py) from three ω1⁻: λ, the period, the peak
    torque, J and the impact's y are the same either way."""
    s = load_setup(SCENARIO, [], {})
    native = [one_step(s, w) for w in (1.35, 1.6, 2.1)]
    monkeypatch.setattr(hzd_native, "library", lambda: None)
    python = [one_step(s, w) for w in (1.35, 1.6, 2.1)]
    assert native == python
    assert any(st.lam is not None for st in native)


def test_a_non_finite_torque_is_the_python_paths_fault():
    py, nat = _pair(HzdConfig(velocities="plant"))
    u = np.array([0.1, -0.1, 0.5, np.nan, 0.0, 0.0])
    msgs = []
    for c in (py, nat):
        c.start(0)
        with pytest.raises(ComponentError) as e:
            c.step(0, DT_NS, u)
        msgs.append(str(e.value))
    assert msgs[0] == msgs[1] and "non-finite torque" in msgs[0]
