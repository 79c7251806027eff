"""The robust μ design with integral action (issue 15 §2; controllers/mu_robust*.py,
controllers/mu_integral.py). The tests read the committed design
``controllers/designs/leg_mu_robust.json``; one slow test regenerates a design.

Oracles: stability of a linear loop is the sign of its eigenvalues' real parts (a margin of
1e-9 rad/s is far below the slowest designed pole, ~0.05 rad/s, and far above rounding); a μ
upper bound below 1 is what robust performance means (main loop theorem), and the D-G bound is
valid for whatever scales the optimiser returns (controllers/mu_mixed.py), so "< 1" is not a
tolerance on digits.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers import mu, mu_robust as mr
from controllers.linear_loop import leg_zoh
from controllers.mu_integral import integral_gains
from plant_models.leg import derive
from testbench.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
ROBUST = ROOT / "controllers" / "designs" / "leg_mu_robust.json"


@pytest.fixture(scope="module")
def design():
    f = mu.load(ROBUST)
    import control

    return f, control.ss(f.A, f.B, f.C, f.D)


def test_robust_file_has_integral_input_and_nominal_file_does_not(design):
    f, _ = design
    assert f.integral is not None and f.B.shape[1] == 3 and f.D.shape == (1, 3)
    nominal = mu.load(mu.DEFAULT_FILE)
    assert nominal.integral is None and nominal.B.shape[1] == 2


def test_robust_loop_is_stable_at_every_corner_of_its_box(design):
    """All 2⁹ vertices of the box the file was designed for, each the exact leg linearised at
    its own equilibrium (not the first-order LFT), with the continuous K and the integrator."""
    f, K = design
    c = mr.corners(K, f.theta1o, f.meta["box_pct"] / 100)
    assert c["vertices"] == 512
    assert c["stable"] == 512, c
    assert c["worst_growth_rad_s"] < -1e-9


def test_mixed_mu_bounds_hold_robust_stability_on_the_box(design):
    """Recompute the mixed real/complex upper bound of robust stability (Δ1 complex, the 14
    parametric rows real) at the worst vertex's crossing frequency and at the two grid points
    where the recorded bound is largest: below 1 there, and at the crossing it is at least the
    vertex lower bound 1/α* (an upper bound below a lower bound would be a bug in one of them;
    real-parameter μ peaks at the crossing, so that is where the sandwich is tight).
    Robust *performance* is not asserted: its bound is 1.32 for this design
    (controllers/README.md)."""
    f, K = design
    rec, c = f.meta["mixed"], f.meta["corners"]
    assert rec["rs_mixed_peak"] < 1
    om = np.append(np.array(rec["omega"])[np.argsort(rec["rs_mixed"])[-2:]], c["crossing_omega"])
    from controllers.mu_plant import leg_plant
    from controllers.mu_robust_plant import IntegralWeight, box_factors, robust_plant

    spread = f.meta["box_pct"] / 100
    facs, reps = box_factors(f.theta1o, spread)
    P = robust_plant(leg_plant(f.theta1o), mr.weights_of(f.meta["weights"]), facs,
                     IntegralWeight(f.meta["integral_weight"], f.meta["integral_eps"]),
                     f.meta["perf_scale"])
    res = mr.RobustResult(K, K, None, [], P, None, None, None, spread, reps, om)
    out = mr.mixed_bounds(res, om)
    assert max(out["rs_mixed"]) < 1, out
    lower = c["mu_rs_lower_first_order"]
    assert lower <= out["rs_mixed"][-1] * (1 + 1e-6), (lower, out)


def _discrete_loop(c: mu.MuController, params=None):
    """The discrete loop of the leg (ZOH at the controller period) and c's augmented
    controller; inputs d1 (N·m, on link 1) and the state order [xp (4), xc]."""
    from plant_models.leg import derive as dv

    Ap, Bp = leg_zoh(c.file.theta1o, c.Ts, params)
    A, B, E = dv.linearize(c.file.theta1o, params)
    import scipy.linalg

    n = A.shape[0]
    M = scipy.linalg.expm(np.block([[A, E[:, :1]], [np.zeros((1, n + 1))]]) * c.Ts)
    Ed = M[:n, n:]
    Cp = np.eye(2, 4)
    Acl = np.block([[Ap + Bp @ c.Dd @ Cp, Bp @ c.Cd], [c.Bd @ Cp, c.Ad]])
    return Acl, np.vstack([Ed, np.zeros((c.Ad.shape[0], 1))])


def test_integral_removes_the_steady_state_theta1_error_under_a_constant_d1():
    """Constant d1 = 0.2 N·m on the linear loop: the steady state (I − Acl) x = Ed d1 has
    θ1 = 0 (the integrator's row forces it) while θ2 moves to −d1/g12 (it must: row 1 of
    h ẍ − g x = t has no actuator). The nominal design without integral keeps a θ1 offset."""
    ctx_ts = 1e-3
    f = mu.load(ROBUST)
    c = mu.MuController("k", f, ctx_ts)
    Acl, Ed = _discrete_loop(c)
    x = np.linalg.solve(np.eye(len(Acl)) - Acl, Ed[:, 0] * 0.2)
    assert abs(x[1]) > 1e-4  # θ2 moved (rad): a nontrivial steady state
    assert abs(x[0]) < 1e-9 * abs(x[1])
    n = mu.MuController("k", mu.load(mu.DEFAULT_FILE), ctx_ts)
    Acl, Ed = _discrete_loop(n)
    xn = np.linalg.solve(np.eye(len(Acl)) - Acl, Ed[:, 0] * 0.2)
    assert abs(xn[0]) > 1e-3 * abs(xn[1])


def test_conditional_integration_keeps_the_integrator_bounded_in_saturation():
    """Hold θ1 0.5° off for 3 s: the command sits at the 13.3 N·m limit. Without the hold
    x_I grows as t·Δθ1 (0.0087 rad·s per second, exactly); with it x_I stays where it was when
    the limit was reached, and the controller's state stays finite (K is stable)."""
    f = mu.load(ROBUST)
    y = np.array([f.theta1o + math.radians(0.5), f.theta2o])

    def run(c):
        c.start(0)
        xs, taus = [], []
        for k in range(3000):
            taus.append(float(c.step(k * 1_000_000, 1_000_000, y)[0]))
            xs.append(c._x[-1])
        return np.array(xs), np.array(taus)

    c = mu.MuController("k", f, 1e-3)
    xs, taus = run(c)
    clipped = np.isclose(np.abs(taus), 13.3, rtol=0, atol=1e-12)
    assert clipped[1:].all()
    assert np.all(xs[1:] == xs[1])  # held from the first clipped step on
    assert np.all(np.isfinite(c._x)) and np.abs(c._x).max() < 1e6
    c._freeze = None
    xs0, _ = run(c)
    free = math.radians(0.5) * 1.0  # rad·s per second of a free integrator
    assert xs0[-1] - xs0[-1001] == pytest.approx(free, rel=1e-6)


def test_robust_controller_starts_bumpless():
    """The first command is Teq: the release start chooses [xk; x_I] with u₀ = 0."""
    f = mu.load(ROBUST)
    c = mu.MuController("k", f, 1e-3)
    c.start(0)
    tau = float(c.step(0, 1_000_000, np.array([f.theta1o + 0.01, f.theta2o - 0.04]))[0])
    assert tau == pytest.approx(f.teq, abs=1e-9)
    assert integral_gains(*mu.tustin(f.A, f.B, f.C, f.D, 1e-3))[0] != 0


def test_bad_integral_table_is_an_input_error(tmp_path):
    doc = json.loads(ROBUST.read_text())
    doc["integral"] = {"antiwindup": "back_calculation"}
    p = tmp_path / "k.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError) as e:
        mu.load(p)
    assert "integral" in str(e.value)
    doc["integral"] = {"antiwindup": "conditional"}
    doc["controller"]["B"] = [row[:2] for row in doc["controller"]["B"]]
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError) as e:
        mu.load(p)
    assert "controller.B" in str(e.value)


@pytest.mark.parametrize("flags, field", [(["--box", "0"], "--box"),
                                          (["--perf-scale", "-1"], "--perf-scale"),
                                          (["--integral-weight", "0"], "--integral-weight")])
def test_robust_synth_bad_flags_exit_2(flags, field):
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "synth", "leg-mu", "--robust",
                        "--json", *flags], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    assert field in r.stdout + r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("scenario", ["leg_mu_robust_settle", "leg_mu_robust_disturbance_link2"])
def test_robust_controller_passes_settle_and_link2_on_the_fmu(tmp_path, scenario):
    """The nominal leg (FMU, quantised encoders, 13.3 N·m) with the robust design: the Fig. 5
    release from (1°, −4.7°) inside 0.1° at 15 s, and the link-2 pulses."""
    from testbench.cli import main

    code = main(["run", f"scenarios/{scenario}.toml", "--quiet",
                 "--out", str(tmp_path / "r.mcap")])
    assert code == 0


def test_robust_controller_on_fig6_recovers_the_small_pulses(tmp_path):
    """leg_mu_robust_disturbance on the nominal leg: the 0.2 and 0.1 N·m pulses are back inside
    0.1° before their deadlines (6.9 / 5.2 s here against 8 / 5.5 s) and the torque stays
    within 13.3 N·m. The 0.5 N·m pulse is not asserted: this design falls there (its
    unsaturated answer asks 17.7 N·m; controllers/README.md)."""
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "run",
                        "scenarios/leg_mu_robust_disturbance.toml", "--json",
                        "--out", str(tmp_path / "r.mcap")], capture_output=True, text=True,
                       cwd=ROOT, timeout=600)
    crit = {c["name"]: c for c in json.loads(r.stdout)["criteria"]}
    assert crit["recovers_after_0.2Nm_ccw"]["passed"]
    assert crit["recovers_after_0.1Nm_ccw"]["passed"]
    assert crit["peak_torque"]["passed"]


@pytest.mark.slow
def test_synth_robust_regenerates_a_design_stable_on_its_box(tmp_path):
    """``synth leg-mu --robust`` with the committed file's box and weights, one D-K iteration
    (the committed file has more): the result is a 3-input controller whose loop is stable at
    all 512 corners of that box."""
    f = mu.load(ROBUST)
    out = tmp_path / "k.json"
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "synth", "leg-mu", "--robust",
                        "--box", str(f.meta["box_pct"]), "--iterations", "1", "--points", "40",
                        "--mixed-points", "0", "--json", "--out", str(out)]
                       + [a for k in f.meta.get("synth_args", []) for a in k],
                       capture_output=True, text=True, cwd=ROOT, timeout=3000)
    assert r.returncode in (0, 1), r.stderr
    rep = json.loads(r.stdout)
    assert rep["corners"]["stable"] == 512
    g = mu.load(out)
    assert g.B.shape[1] == 3 and derive.PARAMS["M2"] == g.plant["M2"]
