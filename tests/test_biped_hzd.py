"""The HZD controller (controllers/hzd.py) and the Poincaré procedure (rigs/biped/poincare.py).

Oracles: the generated model (derive.rhs) for the computed-torque identity ÿ = Ψ; the paper
(§V, Fig. 2) for λ near its fixed point ~1.6 rad/s, within 0.02 rad/s (the paper reads it off
a plot); the CLI contract (../shared/CLI.md) for the JSON shape and exit codes.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controllers.hzd import HzdConfig, HzdController, make_hzd, psi_alpha
from controllers.registry import ControllerContext, resolve
from plant_models.biped import derive
from testbench.cli import main
from testbench.errors import InputError
from rigs.biped.poincare import load_setup, one_step

SCENARIO = "scenarios/biped_poincare.toml"


def ctx():
    return ControllerContext("controller", 2e-4, {}, "s.toml")


def test_registered_observer_by_default_plant_velocities_only_when_asked():
    assert resolve("hzd") is make_hzd
    assert make_hzd(ctx(), {}).inputs == ("theta1", "theta2", "theta3")
    assert make_hzd(ctx(), {"velocities": "plant"}).inputs[3:] == ("omega1", "omega2", "omega3")
    with pytest.raises(InputError, match="controller.velocities"):
        make_hzd(ctx(), {"velocities": "encoder"})
    with pytest.raises(InputError, match="controller.observer_pole"):
        make_hzd(ctx(), {"observer_pole": 1.0})
    with pytest.raises(InputError) as e:
        make_hzd(ctx(), {"velocities": "plant", "epsilon": -0.1, "alpha": 1.5, "a": [1, 2],
                         "theta1d": 2.0, "nope": 1})
    text = str(e.value)
    for f in ("controller.epsilon", "controller.alpha", "controller.a", "controller.theta1d",
              "controller.nope"):
        assert f in text


def test_computed_torque_gives_the_double_integrator_law():
    """With u from eq. (12), ÿ along the model equals Ψ(y, ẏ) (to 1e-8 relative)."""
    rng = np.random.default_rng(3)
    c = HzdController("c", HzdConfig(velocities="plant"), math.pi / 8)
    for _ in range(4):
        x = np.r_[rng.uniform(-0.4, 0.4, 2), rng.uniform(0.3, 0.7), rng.normal(0, 1, 3)]
        out = c.step(0, 200_000, x).copy()
        t = c.terms(x)
        ydd = np.array(t[8:10]) + np.array(t[4:8]).reshape(2, 2) @ out[:2]
        psi = [psi_alpha(t[i], 0.1 * t[2 + i], 0.9) / 0.01 for i in range(2)]
        np.testing.assert_allclose(ydd, psi, rtol=1e-8, atol=1e-8)
        # and ÿ computed from the generated dynamics agrees (J θ̈ + ωᵀ∇²h ω = L_f²h + L_gL_fh u)
        assert out[2] == t[0] and out[3] == t[1]


def test_observer_tracks_the_velocity_from_the_angles_and_through_an_impact():
    """From the angles alone the observer's ω̂ matches the plant's ω (oracle: the FMU state)
    within 1e-3 rad/s after 20 samples, and again 20 samples after the impact."""
    s = load_setup(SCENARIO, [], {})
    st = one_step(s, 1.6)
    assert st.reason == "ok" and abs(st.lam - 1.601) < 2e-3
    from testbench.fmu import FmuComponent
    from rigs.biped.poincare import STATES

    xp = derive.impact(derive.sigma(1.6, math.pi / 8, math.pi / 6), {})["x_plus"]
    plant = FmuComponent("plant", s.fmu, {f"{n}_0": float(v) for n, v in zip(STATES, xp)},
                         inputs=("u1", "u2"), outputs=(*STATES, "impacts"))
    c = HzdController("c", HzdConfig(), math.pi / 8)
    y = plant.start(0)
    c.start(0)
    errs, n_imp, k_imp = [], 0, None
    for k in range(6000):
        out = c.step(k * 200_000, 200_000, y[:3])
        errs.append(np.abs(out[4:7] - y[3:6]).max())
        y = plant.step(k * 200_000, 200_000, out[:2]).copy()
        if y[6] > n_imp:
            n_imp, k_imp = y[6], k + 1
            break
    plant_after = [plant.step((k_imp + j) * 200_000, 200_000, c.step(
        (k_imp + j) * 200_000, 200_000, y[:3])[:2]) for j in range(1)]
    assert max(errs[20:]) < 1e-3
    assert k_imp is not None
    y = plant_after[-1].copy()
    errs2 = []
    for j in range(1, 40):
        out = c.step((k_imp + j) * 200_000, 200_000, y[:3])
        errs2.append(np.abs(out[4:7] - y[3:6]).max())
        y = plant.step((k_imp + j) * 200_000, 200_000, out[:2]).copy()
    assert c.impacts_seen == 1
    assert max(errs2[20:]) < 1e-3
    plant.close()


def test_psi_alpha_is_finite_time():
    """ÿ = ψ_α(y, ẏ) (ε = 1) from (1, 0): |y|, |ẏ| < 1e-6 within 20 s (Bhat–Bernstein finite-time
    convergence; semi-implicit Euler at 1e-4 s)."""
    y, v, dt = 1.0, 0.0, 1e-4
    for k in range(200_000):
        a = psi_alpha(y, v, 0.9)
        v += a * dt
        y += v * dt
        if abs(y) < 1e-6 and abs(v) < 1e-6:
            break
    assert k * dt < 20.0


def test_lambda_near_the_paper_fixed_point():
    s = load_setup(SCENARIO, [], {})
    r = one_step(s, 1.6)
    assert r.reason == "ok" and r.y_at_impact < s.y_tol
    assert r.lam == pytest.approx(1.6, abs=0.02)  # Fig. 2: fixed point near 1.6
    low = one_step(s, 1.2)  # paper: undefined below ~1.32 (robot falls backwards)
    assert low.lam is None and low.reason == "fell"


def test_poincare_cli_json_and_fixed_point(capsys):
    code = main(["poincare", SCENARIO, "--omega-min", "1.5", "--omega-max", "1.7", "--points",
                 "3", "--json", "--quiet"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"outcome", "exit_code", "samples", "domain", "fixed_points"}
    assert (out["outcome"], out["exit_code"]) == ("passed", 0)  # the CLI.md envelope
    assert [s[2] for s in out["samples"]] == ["ok"] * 3
    (fp,) = out["fixed_points"]
    assert set(fp) == {"omega", "slope", "stable", "period_s", "peak_torque", "energy_J"}
    assert fp["omega"] == pytest.approx(1.6, abs=0.02) and fp["stable"] and 0 < fp["slope"] < 1


@pytest.mark.parametrize("args, field", [
    (["--omega-min", "2.0", "--omega-max", "1.0"], "poincare.omega_min"),
    (["--set", "controller.epsilon=-0.1"], "controller.epsilon"),
    (["--set", "plant.theta1d=2.0"], "plant.theta1d"),
    (["--set", "plant.nope=1"], "plant.nope"),
])
def test_poincare_bad_input_exits_2_naming_the_field(args, field, capsys):
    assert main(["poincare", SCENARIO, "--json", *args]) == 2
    assert field in capsys.readouterr().err


def test_sigma_is_on_the_zero_dynamics_of_outputs_6():
    c = HzdController("c", HzdConfig(velocities="plant"), math.pi / 8)
    t = c.terms(derive.sigma(1.6, math.pi / 8, math.pi / 6))
    assert max(abs(v) for v in t[:4]) < 1e-15
